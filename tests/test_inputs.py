"""What a run reads (fashionnet.inputs): the elastic warp rescaled to the input size, the
presets built with it, data roots and formats, splits."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import elasticwarp
from fashionnet import config as cfg
from fashionnet import inputs
from fashionnet.distributed import Context
from fashionnet.transforms import ElasticWarp

PAPER_RELATIVE_PEAK = elasticwarp.peak_displacement(500.0, 40.0) / 224


@pytest.mark.parametrize("size", [32, 64, 96, 224, 448])
def test_warp_keeps_the_papers_displacement_relative_to_the_image(size):
    alpha, sigma = inputs.warp_parameters(size)
    assert sigma == pytest.approx(40.0 * size / 224)
    assert elasticwarp.peak_displacement(alpha, sigma) / size == pytest.approx(PAPER_RELATIVE_PEAK)
    stages = [
        t for t in inputs.make_transform("R+EW", size, 2.0).transforms
        if isinstance(t, ElasticWarp)
    ]  # fmt: skip
    assert len(stages) == 1
    assert (stages[0].alpha, stages[0].sigma) == pytest.approx((alpha, sigma))


def test_warp_at_224_is_the_papers():
    assert inputs.warp_parameters(224) == pytest.approx((500.0, 40.0))


def test_cache_folder_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(inputs.CACHE_ENV, str(tmp_path / "mine"))
    assert inputs.default_cache_dir() == tmp_path / "mine"
    monkeypatch.delenv(inputs.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert inputs.default_cache_dir() == tmp_path / "xdg" / "fashionnet"


def test_synthetic_garments_are_read_as_deepfashion():
    assert inputs.data_format(cfg.DataConfig(source="synthetic", format="inlab")) == "deepfashion"
    assert inputs.data_format(cfg.DataConfig(source="/data", format="inlab")) == "inlab"


def test_a_missing_dataset_folder_and_an_empty_split_are_clear_errors(tmp_path, monkeypatch):
    ctx = Context(0, 1, 0, torch.device("cpu"))
    missing = cfg.DataConfig(source=str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        inputs.resolve_data_root(missing, ctx)
    root = inputs.resolve_data_root(
        cfg.DataConfig(synthetic_n=10, synthetic_size=32, cache_dir=str(tmp_path)), ctx
    )
    assert Path(root).parent == tmp_path
    assert len(inputs.open_split(root, "deepfashion", None)) == 10
    monkeypatch.setattr(inputs, "open_dataset", lambda *args, **kwargs: [])
    with pytest.raises(ValueError, match="split 'val' of deepfashion dataset .* has no images"):
        inputs.open_split(root, "deepfashion", "val")
