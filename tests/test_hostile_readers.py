"""Hostile inputs to the dataset readers (issue 15, "Data readers"): each case runs in a child
process with a timeout and a memory cap (tests/hostile.py) and must end in a DataFormatError
naming the file and line, or in a check-data problem, never in a hang, a traceback or a
runaway allocation."""

from __future__ import annotations

import pickle
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from hostile import run_isolated
from reader_fixtures import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    write_ctu,
    write_deepfashion,
    write_image,
    write_inlab,
)

from fashionnet.data import DataFormatError, open_dataset, read_image
from fashionnet.data.check import check_dataset
from fashionnet.data.images import image_size
from fashionnet.transforms import preset

TEE = "img/Tee_A/img_00000001.jpg"


# ------------------------------------------------------------------ cases (run in the child)


def check_case(root: str, fmt: str, decode: bool = False) -> dict:
    """check-data's result as plain data."""
    good, problems = check_dataset(root, fmt, decode=decode)
    return {"good": good, "problems": [str(p) for p in problems]}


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


def _png_header(width: int, height: int) -> bytes:
    """A PNG whose IHDR declares width x height RGB (with a tiny IDAT)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _jpeg_with_size(path: Path, width: int, height: int) -> bytes:
    """The JPEG at ``path`` with its SOF0 frame header patched to declare width x height."""
    data = bytearray(path.read_bytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


# ------------------------------------------------------------------ images


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_image_header_declaring_40000_by_30000_is_refused_before_decoding(tmp_path, fmt):
    root = write_deepfashion(tmp_path)
    image = root / "Img" / TEE
    if fmt == "png":
        image.write_bytes(_png_header(40000, 30000))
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
