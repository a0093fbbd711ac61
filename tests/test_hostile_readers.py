"""Hostile inputs to the dataset readers (issue 15, "Data readers"): each case runs in a child
process with a timeout and a memory cap (tests/hostile.py) and must end in a DataFormatError
naming the file and line, or in a check-data problem, never in a hang, a traceback or a
runaway allocation."""

from __future__ import annotations

import os
import pickle
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from hostile import png_header, run_isolated
from reader_fixtures import (
    DF_FILES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    inlab_row,
    write_ctu,
    write_deepfashion,
    write_image,
    write_inlab,
)

from fashionnet.data import DataFormatError, open_dataset, read_image, read_records
from fashionnet.data.check import check_dataset, format_report
from fashionnet.data.images import image_size
from fashionnet.data.limits import LIMITS, MAX_YAML_DEPTH
from fashionnet.transforms import preset

TEE = "img/Tee_A/img_00000001.jpg"
BOM = b"\xef\xbb\xbf"


# ------------------------------------------------------------------ cases (run in the child)


def check_case(root: str, fmt: str, decode: bool = False) -> dict:
    """check-data's result as plain data."""
    good, problems = check_dataset(root, fmt, decode=decode)
    return {"good": good, "problems": [str(p) for p in problems]}


def read_case(root: str, fmt: str) -> int:
    """Number of records the strict reader returns."""
    return len(read_records(root, fmt))


def load_case(root: str, fmt: str, size: int = 32) -> list:
    """Shapes of every sample through the evaluation transform (BBoxCrop + Resize)."""
    dataset = open_dataset(root, fmt, transform=preset("none", size, heatmap_sigma=None))
    return [tuple(dataset[i]["image"].shape) for i in range(len(dataset))]


def report_case(root: str, fmt: str) -> tuple[int, int, str]:
    """(problems counted, problems kept, check-data's report)."""
    good, problems = check_dataset(root, fmt)
    return len(problems), len(problems.errors), format_report(root, fmt, good, problems)


def image_case(path: str) -> tuple:
    return read_image(path).shape


# ------------------------------------------------------------------ helpers


def _checked(root: Path, fmt: str, decode: bool = False, **environ) -> dict:
    outcome = run_isolated(check_case, str(root), fmt, decode, environ=environ)
    assert outcome.status == "returned", outcome.describe()
    return outcome.value


def _problem(result: dict, *fragments: str) -> str:
    """The one problem containing every fragment (fails listing all problems otherwise)."""
    found = [p for p in result["problems"] if all(f in p for f in fragments)]
    assert found, f"no problem with {fragments} in {result['problems']}"
    return found[0]


def _strict_error(func, *args, **environ):
    outcome = run_isolated(func, *args, environ=environ)
    assert outcome.raised("DataFormatError"), outcome.describe()
    return outcome


def _replace_line(path: Path, number: int, new: bytes) -> None:
    lines = path.read_bytes().split(b"\n")
    lines[number - 1] = new
    path.write_bytes(b"\n".join(lines))


def _rename_image(root: Path, old: str, new: str) -> None:
    for name in DF_FILES:
        path = root / name
        path.write_text(path.read_text().replace(old, new))


def _jpeg_with_size(path: Path, width: int, height: int) -> bytes:
    """The JPEG at ``path`` with its SOF0 frame header patched to declare width x height."""
    data = bytearray(path.read_bytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


# ------------------------------------------------------------------ CTU YAML

ALIAS_BOMB = """type: hoody
poly_c: [[1, 2], [3, 4], [5, 6]]
l0: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
l1: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
l2: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
l3: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
l4: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
l5: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
l6: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
l7: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
l8: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
path_c: *i
"""


def test_ctu_yaml_alias_bomb_is_refused_quickly(tmp_path):
    root = write_ctu(tmp_path)
    (root / "a.yaml").write_text(ALIAS_BOMB)
    result = _checked(root, "ctu")
    assert "alias" in _problem(result, "a.yaml:4:")
    assert result["good"] == 1  # b.yaml is still read
    outcome = _strict_error(load_case, str(root), "ctu")
    assert outcome.attributes["line"] == 4 and outcome.attributes["path"].endswith("a.yaml")


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "directory"])
def test_ctu_yaml_that_is_not_a_regular_file(tmp_path, kind):
    root = write_ctu(tmp_path)
    target = root / "a.yaml"
    target.unlink()
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "dev_zero":
        target.symlink_to("/dev/zero")
    else:
        target.mkdir()
    result = _checked(root, "ctu")
    assert "not a regular file" in _problem(result, "a.yaml")
    assert result["good"] == 1
    _strict_error(read_case, str(root), "ctu")


def test_ctu_yaml_over_the_size_limit_is_refused_before_reading(tmp_path):
    root = write_ctu(tmp_path)
    text = (root / "a.yaml").read_text()
    (root / "a.yaml").write_text(text + "# " + "x" * (2 * 2**20) + "\n")
    assert "FASHIONNET_MAX_YAML_BYTES" in _problem(_checked(root, "ctu"), "a.yaml", "bytes")
    raised = _checked(root, "ctu", FASHIONNET_MAX_YAML_BYTES=str(4 * 2**20))
    assert raised == {"good": 2, "problems": []}


def test_ctu_unhashable_type(tmp_path):
    root = write_ctu(tmp_path)
    _replace_line(root / "a.yaml", 3, b"type: [pants]")
    assert "type" in _problem(_checked(root, "ctu"), "a.yaml:3:")


def test_ctu_deep_nesting(tmp_path):
    root = write_ctu(tmp_path)
    _replace_line(root / "a.yaml", 5, b"poly_c: " + b"[" * 5000 + b"]" * 5000)
    for n in (6, 7, 8):
        _replace_line(root / "a.yaml", n, b"")
    assert "nest" in _problem(_checked(root, "ctu"), "a.yaml:5:")


def test_ctu_non_utf8_byte(tmp_path):
    root = write_ctu(tmp_path)
    _replace_line(root / "a.yaml", 4, b"shape: fl\xffat")
    assert "UTF-8" in _problem(_checked(root, "ctu"), "a.yaml:4:")


def test_ctu_character_yaml_does_not_allow(tmp_path):  # found by tests/test_fuzz_readers.py
    root = write_ctu(tmp_path)
    _replace_line(root / "a.yaml", 4, b"shape: fl\x00at")
    assert "#x0000" in _problem(_checked(root, "ctu"), "a.yaml:4:")


def test_ctu_bom_is_read(tmp_path):
    root = write_ctu(tmp_path)
    (root / "a.yaml").write_bytes(BOM + (root / "a.yaml").read_bytes())
    assert _checked(root, "ctu") == {"good": 2, "problems": []}


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_ctu_image_outside_the_root(tmp_path, how):
    root = write_ctu(tmp_path / "root")
    outside = write_image(tmp_path / "outside.png")
    if how == "symlink":
        (root / "a.png").unlink()
        (root / "a.png").symlink_to(outside)
    else:
        name = str(outside) if how == "absolute" else "../outside.png"
        _replace_line(root / "a.yaml", 1, f"path_c: {name}".encode())
    assert "outside" in _problem(_checked(root, "ctu"), "a.yaml")


def test_ctu_image_path_with_a_nul_character(tmp_path):
    root = write_ctu(tmp_path)
    _replace_line(root / "a.yaml", 1, b'path_c: "sub\\0dir/a.png"')
    assert "NUL" in _problem(_checked(root, "ctu"), "a.yaml:1:")


def test_ctu_landmark_csv_duplicate_rows(tmp_path):
    root = write_ctu(tmp_path / "root")
    write_inlab(tmp_path / "lm", [inlab_row("a.png"), inlab_row("a.png")])
    (tmp_path / "lm" / "info.csv").rename(root / "landmarks.csv")
    assert "duplicate" in _problem(_checked(root, "ctu"), "landmarks.csv:3:")


def test_ctu_landmarks_far_outside_the_image(tmp_path):
    root = write_ctu(tmp_path / "root")
    write_inlab(tmp_path / "lm", [inlab_row("a.png", lm_lc_x="-50000.0")])
    (tmp_path / "lm" / "info.csv").rename(root / "landmarks.csv")
    assert "outside" in _problem(_checked(root, "ctu"), "landmarks.csv:2:")


# ------------------------------------------------------------------ DeepFashion


def test_deepfashion_non_utf8_byte_is_reported_and_checking_continues(tmp_path):
    root = write_deepfashion(tmp_path)
    _replace_line(root / "Anno/list_bbox.txt", 4, b"img/Jeans_B/img_00000001.jpg  2 3 50 4\xff0")
    _replace_line(root / "Anno/list_landmarks.txt", 3, f"{TEE}  1  1  0 10 5".encode())
    result = _checked(root, "deepfashion")
    assert "UTF-8" in _problem(result, "list_bbox.txt:4:")
    _problem(result, "list_landmarks.txt:3:", "expected 21 columns")
    assert result["good"] == 1  # the dress
    outcome = _strict_error(read_case, str(root), "deepfashion")
    assert outcome.attributes["line"] in (3, 4)


@pytest.mark.parametrize("value", ["99999999999999999999", "--1", "1.5", "+-1", "１"])
def test_deepfashion_attribute_value_that_is_not_1_0_or_minus_1(tmp_path, value):
    root = write_deepfashion(tmp_path)
    path = root / "Anno/list_attr_img.txt"
    line = path.read_bytes().split(b"\n")[2].split(b" ")
    line[-1] = value.encode()
    _replace_line(path, 3, b" ".join(line))
    assert "attribute" in _problem(_checked(root, "deepfashion"), "list_attr_img.txt:3:")
    outcome = _strict_error(read_case, str(root), "deepfashion")
    assert outcome.attributes["line"] == 3


def test_deepfashion_bom_is_read(tmp_path):
    root = write_deepfashion(tmp_path)
    for name in DF_FILES:
        (root / name).write_bytes(BOM + (root / name).read_bytes())
    assert _checked(root, "deepfashion") == {"good": 3, "problems": []}


def test_deepfashion_bbox_far_outside_the_image(tmp_path):
    root = write_deepfashion(tmp_path)
    _replace_line(root / "Anno/list_bbox.txt", 3, f"{TEE}  -50000 -50000 60000 60000".encode())
    assert "outside" in _problem(_checked(root, "deepfashion"), "list_bbox.txt:3:", "bbox")
    # training would crop a 110001 x 110001 window (36 GB): it must stop at the load instead
    outcome = _strict_error(load_case, str(root), "deepfashion")
    assert outcome.attributes["line"] == 3 and "list_bbox.txt" in outcome.attributes["path"]


def test_deepfashion_landmark_far_outside_the_image(tmp_path):
    root = write_deepfashion(tmp_path)
    row = f"{TEE}  1  1  0 -50000 5 0 20 5 1 3 9 2 0 0 0 12 40 0 22 40"
    _replace_line(root / "Anno/list_landmarks.txt", 3, row.encode())
    assert "outside" in _problem(_checked(root, "deepfashion"), "list_landmarks.txt:3:")
    outcome = _strict_error(load_case, str(root), "deepfashion")
    assert outcome.attributes["line"] == 3


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_deepfashion_image_outside_the_root(tmp_path, how):
    root = write_deepfashion(tmp_path / "root")
    outside = write_image(tmp_path / "outside.jpg")
    if how == "symlink":
        (root / "Img" / TEE).unlink()
        (root / "Img" / TEE).symlink_to(outside)
    else:
        _rename_image(root, TEE, str(outside) if how == "absolute" else "../outside.jpg")
    result = _checked(root, "deepfashion")
    assert "outside" in _problem(result, "list_category_img.txt:3:")
    assert result["good"] == 2


def test_deepfashion_duplicate_rows(tmp_path):
    root = write_deepfashion(tmp_path)
    path = root / "Eval/list_eval_partition.txt"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(["4", *lines[1:], lines[2]]) + "\n")
    assert "duplicate" in _problem(_checked(root, "deepfashion"), "list_eval_partition.txt:6:")


# ------------------------------------------------------------------ images


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_image_header_declaring_40000_by_30000_is_refused_before_decoding(tmp_path, fmt):
    root = write_deepfashion(tmp_path)
    image = root / "Img" / TEE
    if fmt == "png":
        image.write_bytes(png_header(40000, 30000))
    else:
        image.write_bytes(_jpeg_with_size(image, 40000, 30000))
    outcome = _strict_error(image_case, str(image))
    assert (
        "1200000000 pixels" in outcome.message and "FASHIONNET_MAX_IMAGE_PIXELS" in outcome.message
    )
    for decode in (False, True):
        _problem(_checked(root, "deepfashion", decode), TEE, "pixels")


@pytest.mark.parametrize(
    ("name", "options"),
    [("a.png", {}), ("a.jpg", {}), ("a.jpg", {"orientation": 6}), ("a.jpg", {"icc": 200_000}),
     ("a.webp", {}), ("a.bmp", {})],
)  # fmt: skip
def test_header_size_is_the_decoded_size(tmp_path, name, options):
    from PIL import Image

    picture = Image.fromarray(np.zeros((20, 40, 3), np.uint8))
    save = {}
    if "orientation" in options:  # the decoder turns the picture: the header size must too
        exif = Image.Exif()
        exif[0x0112] = options["orientation"]
        save["exif"] = exif
    if "icc" in options:  # a colour profile longer than the first read of image_size
        save["icc_profile"] = b"\0" * options["icc"]
    picture.save(tmp_path / name, **save)
    height, width = read_image(tmp_path / name).shape[:2]
    assert image_size(tmp_path / name) == (width, height)
    assert (width, height) == ((20, 40) if "orientation" in options else (40, 20))


def test_image_path_with_a_nul_character(tmp_path):
    outcome = _strict_error(image_case, str(tmp_path / "a\0.png"))
    assert "NUL" in outcome.message


def test_pixel_limit_is_overridable(tmp_path):
    image = write_image(tmp_path / "a.png")
    pixels = IMAGE_WIDTH * IMAGE_HEIGHT
    small = _strict_error(image_case, str(image), FASHIONNET_MAX_IMAGE_PIXELS=str(pixels - 1))
    assert f"{pixels} pixels" in small.message
    exact = run_isolated(
        image_case, str(image), environ={"FASHIONNET_MAX_IMAGE_PIXELS": str(pixels)}
    )
    assert exact.value == (IMAGE_HEIGHT, IMAGE_WIDTH, 3), exact.describe()


def test_truncated_jpeg_is_a_problem_with_decode(tmp_path):
    root = write_deepfashion(tmp_path)
    image = root / "Img" / TEE
    image.write_bytes(image.read_bytes()[: image.stat().st_size * 2 // 3])
    assert "truncated" in _problem(_checked(root, "deepfashion", True), TEE)


# ------------------------------------------------------------------ in-lab


def test_inlab_non_utf8_byte_is_reported_and_checking_continues(tmp_path):
    root = write_inlab(tmp_path)
    path = root / "info.csv"
    _replace_line(path, 3, path.read_bytes().split(b"\n")[2].replace(b"Jeans", b"Je\xffns"))
    result = _checked(root, "inlab")
    assert "UTF-8" in _problem(result, "info.csv:3:")
    assert result["good"] == 1


def test_inlab_field_over_the_csv_limit(tmp_path):
    root = write_inlab(
        tmp_path, [inlab_row("a.jpg", category_name="x" * 200_000), inlab_row("b.jpg")]
    )
    result = _checked(root, "inlab")
    assert "field" in _problem(result, "info.csv:2:")
    assert result["good"] == 1


@pytest.mark.parametrize("value", ["2.0", "-1.0", "1e300", "0.5"])
def test_inlab_attribute_values_other_than_0_or_1(tmp_path, value):
    root = write_inlab(tmp_path, [inlab_row("a.jpg", attr_7=value)])
    assert "attr_7" in _problem(_checked(root, "inlab"), "info.csv:2:")


def test_inlab_duplicate_rows(tmp_path):
    root = write_inlab(tmp_path, [inlab_row("a.jpg"), inlab_row("b.jpg"), inlab_row("a.jpg")])
    assert "duplicate" in _problem(_checked(root, "inlab"), "info.csv:4:")


def test_inlab_bom_is_read(tmp_path):
    root = write_inlab(tmp_path)
    (root / "info.csv").write_bytes(BOM + (root / "info.csv").read_bytes())
    assert _checked(root, "inlab") == {"good": 2, "problems": []}


@pytest.mark.parametrize(
    "override",
    [{"x_1": "-50000.0", "x_2": "60000.0"}, {"lm_rc_y": "60000.0"}],
    ids=["bbox", "landmark"],
)
def test_inlab_geometry_far_outside_the_image(tmp_path, override):
    root = write_inlab(tmp_path, [inlab_row("a.jpg", **override)])
    assert "outside" in _problem(_checked(root, "inlab"), "info.csv:2:")
    outcome = _strict_error(load_case, str(root), "inlab")
    assert outcome.attributes["line"] == 2


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_inlab_image_outside_the_root(tmp_path, how):
    outside = write_image(tmp_path / "outside.jpg")
    root = tmp_path / "root"
    if how == "symlink":
        (root / "images").mkdir(parents=True)
        (root / "images" / "a.jpg").symlink_to(outside)
        name = "a.jpg"
    else:
        name = str(outside) if how == "absolute" else "../../outside.jpg"
        (root / "images").mkdir(parents=True)
    write_inlab(root, [inlab_row(name)])
    assert "outside" in _problem(_checked(root, "inlab"), "info.csv:2:")


# ------------------------------------------------------------------ check-data, limits


def test_check_data_keeps_the_first_problems_and_counts_the_rest(tmp_path):
    root = write_deepfashion(tmp_path)
    path = root / "Anno/list_bbox.txt"
    path.write_text(path.read_text() + "".join(f"junk{i}\n" for i in range(5000)))
    outcome = run_isolated(report_case, str(root), "deepfashion",
                           environ={"FASHIONNET_MAX_PROBLEMS": "100"})  # fmt: skip
    assert outcome.status == "returned", outcome.describe()
    counted, kept, text = outcome.value
    assert counted == 5001 and kept == 100  # 5000 short rows + the row count of line 1
    assert f"... and {counted - kept} more" in text and "5001 problem(s)" in text


@pytest.mark.parametrize("text", ["abc", "0", "-5", "1e9"])
def test_a_bad_limit_override_names_the_variable(monkeypatch, text):
    monkeypatch.setenv("FASHIONNET_MAX_YAML_DEPTH", text)
    with pytest.raises(ValueError, match="FASHIONNET_MAX_YAML_DEPTH must be a positive integer"):
        MAX_YAML_DEPTH.value()


def test_readme_documents_every_limit():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Reliability", 1)[1].split("\n## ", 1)[0]
    for limit in LIMITS:
        row = next((r for r in section.splitlines() if f"`{limit.env}`" in r), None)
        assert row is not None, f"README's Reliability table lacks {limit.env}"
        power = (
            f"2^{limit.default.bit_length() - 1}"
            if limit.default & (limit.default - 1) == 0
            else None
        )
        shown = {f"{limit.default:,}", str(limit.default), power} - {None}
        assert any(f"| {s} " in row or f"| {s} (" in row for s in shown), (limit.env, row)


# ------------------------------------------------------------------ the error type


def test_data_format_error_pickles_with_its_fields():
    error = DataFormatError("/data/Anno/list_bbox.txt", 7, "bbox has x_2 < x_1")
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.path, copy.line, copy.message, str(copy)) == (
        error.path, error.line, error.message, "/data/Anno/list_bbox.txt:7: bbox has x_2 < x_1"
    )  # fmt: skip
    bare = DataFormatError("something happened")
    assert str(pickle.loads(pickle.dumps(bare))) == "something happened"


def test_undecodable_image_in_a_dataloader_worker_reports_the_real_error(tmp_path):
    root = write_deepfashion(tmp_path)
    (root / "Img" / TEE).write_bytes(b"not an image at all")
    dataset = open_dataset(root, "deepfashion", transform=preset("none", 32, heatmap_sigma=None))
    loader = torch.utils.data.DataLoader(dataset, batch_size=1, num_workers=2)
    with pytest.raises(DataFormatError) as info:
        list(loader)
    assert TEE in str(info.value) and "could not be decoded" in str(info.value)


def test_valid_fixtures_are_clean(tmp_path):
    for fmt, write in (("deepfashion", write_deepfashion), ("inlab", write_inlab),
                       ("ctu", write_ctu)):  # fmt: skip
        result = check_case(str(write(tmp_path / fmt)), fmt, decode=True)
        assert result["problems"] == [] and result["good"] > 0, (fmt, result)
