"""Fuzz of the readers on mutated valid datasets (issue 15): byte flips, truncations,
deletions, duplicated lines and insertions of each format's own tokens into one of its files.
Whatever comes out, check-data and the strict readers either succeed or raise a
DataFormatError naming a file of the dataset (and a line that exists) — never another
exception. FASHIONNET_FUZZ_EXAMPLES sets the examples per format (default keeps CI fast)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reader_fixtures import DF_FILES, write_ctu, write_deepfashion, write_inlab

from fashionnet.data import DataFormatError, open_dataset, read_image
from fashionnet.data.check import check_dataset
from fashionnet.transforms import preset

EXAMPLES = int(os.environ.get("FASHIONNET_FUZZ_EXAMPLES", "40"))
COMMON = [b"\n", b" ", b"\r\n", b"\x00", b"\xff", b"\xef\xbb\xbf", b"-", b"9" * 25, b"1e400",
          b"nan", b"inf", b"../", b"/"]  # fmt: skip
FORMATS = {
    "deepfashion": (write_deepfashion, list(DF_FILES) + ["Img/img/Tee_A/img_00000001.jpg"],
                    [b"-1", b"0", b"1", b"2", b"3", b"img/", b"\t", b"-50000", b"1.5"]),
    "inlab": (write_inlab, ["info.csv", "images/a.jpg"],
              [b",", b'"', b"1.0", b"-1.0", b"0.0", b"2.0", b"Tee", b"train", b"-50000.0"]),
    "ctu": (write_ctu, ["a.yaml", "b.yaml", "a.png"],
            [b": ", b"- ", b"[", b"]", b"{", b"}", b"&x ", b"*x", b"!!python/object ", b"? ",
             b"'", b'"', b"#", b"---\n", b"!!binary ", b"towel", b"[[", b"]]", b"path_c: ",
             b'"sub\\0dir/a.png"']),
}  # fmt: skip
OPERATIONS = ("flip", "truncate", "insert", "delete", "duplicate_line")


def mutate(data: bytes, edits) -> bytes:
    """Apply (operation, position in [0, 1], byte, token) edits in order."""
    for operation, where, byte, token in edits:
        i = min(int(where * len(data)), max(len(data) - 1, 0))
        if operation == "flip" and data:
            data = data[:i] + bytes([byte]) + data[i + 1 :]
        elif operation == "truncate":
            data = data[:i]
        elif operation == "insert":
            data = data[:i] + token + data[i:]
        elif operation == "delete":
            data = data[:i] + data[i + 1 + byte % 16 :]
        elif operation == "duplicate_line":
            start = data.rfind(b"\n", 0, i) + 1
            end = data.find(b"\n", i)
            end = len(data) if end < 0 else end + 1
            data = data[:end] + data[start:end] + data[end:]
    return data


def edits(tokens):
    edit = st.tuples(
        st.sampled_from(OPERATIONS), st.floats(0, 1), st.integers(0, 255),
        st.sampled_from(COMMON + tokens),
    )  # fmt: skip
    return st.lists(edit, min_size=1, max_size=3)


def _check_error(error: DataFormatError, root: Path) -> None:
    assert isinstance(error, DataFormatError), repr(error)
    assert error.path is not None, f"no file named: {error}"
    path = Path(error.path)
    assert path == root or root in path.parents, f"{error.path} is not in {root}: {error}"
    assert str(error).startswith(error.path)
    if error.line is not None:
        assert path.is_file(), error
        assert 1 <= error.line <= path.read_bytes().count(b"\n") + 1, error


def _run(root: Path, fmt: str) -> None:
    __tracebackhide__ = True
    _, problems = check_dataset(root, fmt, decode=True)  # never raises for file content
    for error in problems:
        _check_error(error, root)
    try:
        dataset = open_dataset(root, fmt, transform=preset("none", 32, heatmap_sigma=None))
        for i in range(len(dataset)):
            dataset[i]
    except DataFormatError as error:
        _check_error(error, root)


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_readers_survive_mutated_files(fmt):
    write, files, tokens = FORMATS[fmt]
    with tempfile.TemporaryDirectory() as base:
        valid = write(Path(base) / "valid")

        @settings(max_examples=EXAMPLES, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
        @given(target=st.sampled_from(files), changes=edits(tokens))
        def fuzz(target, changes):
            root = Path(base) / "mutated"
            shutil.rmtree(root, ignore_errors=True)
            shutil.copytree(valid, root)
            (root / target).write_bytes(mutate((valid / target).read_bytes(), changes))
            _run(root, fmt)

        fuzz()


@settings(max_examples=4 * EXAMPLES, deadline=None, database=None)
@given(suffix=st.sampled_from([".png", ".jpg"]), changes=edits([b"\xff\xd9", b"\xff\xc0",
       b"\xff\xda", b"IEND", b"IHDR", b"\xff\xff\xff\xff", b"Exif\x00\x00MM"]),
       verify=st.booleans())  # fmt: skip
def test_read_image_survives_mutated_images(suffix, changes, verify):
    from reader_fixtures import write_image

    with tempfile.TemporaryDirectory() as base:
        path = write_image(Path(base) / f"a{suffix}")
        path.write_bytes(mutate(path.read_bytes(), changes))
        try:
            image = read_image(path, verify=verify)
        except DataFormatError as error:
            assert error.path == str(path), error
        else:
            assert image.ndim == 3 and image.shape[2] == 3 and image.dtype.name == "uint8"
