"""Hostile inputs to the dataset readers (issue 15, "Data readers"): each case runs in a child
process with a timeout and a memory cap (tests/hostile.py) and must end in a DataFormatError
naming the file and line, or in a check-data problem, never in a hang, a traceback or a
runaway allocation."""

from __future__ import annotations

import pickle

import pytest
import torch
from reader_fixtures import (
    write_ctu,
    write_deepfashion,
    write_inlab,
)

from fashionnet.data import DataFormatError, open_dataset
from fashionnet.data.check import check_dataset
from fashionnet.transforms import preset

TEE = "img/Tee_A/img_00000001.jpg"


def check_case(root: str, fmt: str, decode: bool = False) -> dict:
    """check-data's result as plain data."""
    good, problems = check_dataset(root, fmt, decode=decode)
    return {"good": good, "problems": [str(p) for p in problems]}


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
