"""A model on a device (fashionnet.runtime): building and restoring models, precision,
batches on the device, seeding, determinism, sharding."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet import runtime
from fashionnet.distributed import Context


def test_built_models_start_at_the_target_background():
    model = runtime.build_model(cfg.ModelConfig(width=0.125, input_size=32), 4.0)
    prior = math.pi * 4.0**2 / 32**2
    start = torch.sigmoid(model.landmark_branch.head.bias.detach()).tolist()
    assert start == pytest.approx([prior] * 8)
    assert model.config["rotation_invariant"]
    baseline = runtime.build_model(cfg.ModelConfig(kind="baseline", width=0.125, input_size=32), 4)
    assert not baseline.config["rotation_invariant"]


def test_a_model_comes_back_from_its_checkpoint(tmp_path):
    model = runtime.build_model(cfg.ModelConfig(width=0.125, input_size=32), 4.0)
    path = ckpt.save(
        {"model_hparams": model.config, "model": model.state_dict(), "config": {}, "stage": 1,
         "epoch": 0},
        tmp_path / "m.pt",
    )  # fmt: skip
    restored = runtime.model_from_checkpoint(ckpt.load(path), path)
    for key, value in model.state_dict().items():
        assert torch.equal(restored.state_dict()[key], value)
    state = ckpt.load(path)
    state["model_hparams"] = {"width": -1.0}
    with pytest.raises(ckpt.CheckpointError, match="cannot rebuild the model"):
        runtime.model_from_checkpoint(state, path)


def test_cpu_precision_is_plain_float32_and_batches_move():
    precision = runtime.Precision.for_device(torch.device("cpu"))
    assert precision.dtype is None and precision.memory_format == torch.contiguous_format
    batch = {"image": torch.zeros(2, 3, 4, 4), "category": torch.ones(2), "path": ["a", "b"]}
    moved = runtime.to_device(batch, torch.device("cpu"), precision)
    assert moved["path"] == ["a", "b"] and torch.equal(moved["category"], batch["category"])
    with precision.autocast(torch.device("cpu")):
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32


def test_seeding_repeats_every_stream():
    runtime.seed_everything(5)
    first = (np.random.rand(), torch.rand(1).item())  # noqa: NPY002 (the global stream)
    runtime.seed_everything(5)
    assert (np.random.rand(), torch.rand(1).item()) == first  # noqa: NPY002


def test_determinism_is_restored_afterwards():
    before = torch.are_deterministic_algorithms_enabled()
    with runtime.determinism(True):
        assert torch.are_deterministic_algorithms_enabled()
    assert torch.are_deterministic_algorithms_enabled() == before


def test_shards_cover_the_set_once():
    data = list(range(7))
    cpu = torch.device("cpu")
    assert runtime.shard(data, Context(0, 1, 0, cpu)) is data
    shards = [list(runtime.shard(data, Context(r, 3, r, cpu))) for r in range(3)]
    assert sorted(sum(shards, [])) == data and shards[1] == [1, 4]
