"""Checkpoints: atomic writes, safe loading (no code from the file), clear errors, RNG
capture, stage freezing and early stopping."""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet.model import FashionNet
from fashionnet.train import EarlyStopping, freeze_for_stage, set_train_mode


def _state(model: nn.Module) -> dict:
    return {
        "model_hparams": {"width": 0.125},
        "model": model.state_dict(),
        "config": {"train": {"seed": 0}},
        "stage": 1,
        "epoch": 3,
        "history": [{"stage": 1, "epoch": 1, "loss": 0.5, "val": None}],
    }


class _Payload:
    """Unpickling this would create the marker file: the attack a checkpoint must not run."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_round_trip(tmp_path):
    model = nn.Linear(3, 2)
    path = ckpt.save(_state(model), tmp_path / "last.pt")
    state = ckpt.load(path)
    assert state["format"] == ckpt.FORMAT and state["version"] == ckpt.VERSION
    assert state["epoch"] == 3 and state["history"][0]["loss"] == 0.5
    assert torch.equal(state["model"]["weight"], model.weight.detach())
    assert sorted(os.listdir(tmp_path)) == ["last.pt"]


def test_interrupted_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    path = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "last.pt")
    before = path.read_bytes()

    def dying_save(obj, stream):
        stream.write(b"PK\x03\x04 half a checkpoint")
        raise KeyboardInterrupt  # as if the process were stopped mid-write

    monkeypatch.setattr(ckpt.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save(_state(nn.Linear(3, 2)), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["last.pt"]  # no temp file left behind
    monkeypatch.undo()
    assert ckpt.load(path)["epoch"] == 3


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": ckpt.FORMAT, "version": 1, "model": _Payload(marker)}, evil)
    with pytest.raises(ckpt.CheckpointError, match="refused") as error:
        ckpt.load(evil)
    assert str(evil) in str(error.value)
    assert not marker.exists()
    # the same file given to the CLI
    assert cli.main(["evaluate", str(evil), "--out", str(tmp_path / "eval")]) == cli.EXIT_ERROR
    assert not marker.exists()
    # a raw pickle (not torch's zip format) is refused too
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps(_Payload(marker), protocol=2))
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load(raw)
    assert not marker.exists()


def test_truncated_foreign_and_missing_files(tmp_path):
    good = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ckpt.CheckpointError, match="truncated") as error:
        ckpt.load(truncated)
    assert str(truncated) in str(error.value)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weight": torch.zeros(2)}, foreign)
    with pytest.raises(ckpt.CheckpointError, match="not a fashionnet checkpoint"):
        ckpt.load(foreign)
    future = tmp_path / "future.pt"
    torch.save({"format": ckpt.FORMAT, "version": 99}, future)
    with pytest.raises(ckpt.CheckpointError, match="version 99"):
        ckpt.load(future)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ckpt.load(tmp_path / "absent.pt")


def test_weights_of_another_shape_are_a_clear_error(tmp_path):
    path = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "last.pt")
    with pytest.raises(ckpt.CheckpointError, match="do not fit this model") as error:
        ckpt.load_model_state(nn.Linear(4, 2), ckpt.load(path), path)
    assert str(path) in str(error.value)


def test_rng_capture_and_restore_survive_a_weights_only_round_trip(tmp_path):
    random.seed(1)
    np.random.seed(1)  # noqa: NPY002 - the global stream is what is captured
    torch.manual_seed(1)
    path = ckpt.save({"rng": ckpt.capture_rng()}, tmp_path / "rng.pt")
    first = (random.random(), np.random.rand(), torch.rand(1).item())  # noqa: NPY002
    ckpt.restore_rng(torch.load(path, weights_only=True)["rng"])
    again = (random.random(), np.random.rand(), torch.rand(1).item())  # noqa: NPY002
    assert first == again


def test_stage_two_freezes_encoder_landmark_branch_and_their_norms():
    torch.manual_seed(0)
    model = FashionNet(width=0.125, input_size=32, batch_norm=True)
    frozen_before = {
        k: v.clone()
        for k, v in model.state_dict().items()
        if k.startswith(("encoder.", "landmark_branch."))
    }
    attention_before = model.attention.fuse.weight.detach().clone()
    params = freeze_for_stage(model, 2, attributes=True)
    set_train_mode(model, 2, attributes=True)
    optimizer = torch.optim.Adam(params, lr=1e-2)
    out = model(torch.randn(4, 3, 32, 32))
    (out["category"].sum() + out["attributes"].sum()).backward()
    optimizer.step()
    after = model.state_dict()
    for key, value in frozen_before.items():
        assert torch.equal(after[key], value), key  # weights and BatchNorm running stats
    assert not torch.equal(model.attention.fuse.weight, attention_before)
    assert not model.encoder.training and model.conv5.training
    assert all(not p.requires_grad for p in model.landmark_branch.parameters())


def test_stage_one_trains_only_encoder_and_landmark_branch():
    model = FashionNet(width=0.125, input_size=32)
    params = freeze_for_stage(model, 1, attributes=True)
    expected = list(model.encoder.parameters()) + list(model.landmark_branch.parameters())
    assert {id(p) for p in params} == {id(p) for p in expected}


def test_early_stopping_patience():
    early = EarlyStopping(patience=2)
    assert early.update(0.5, 1)
    assert not early.update(0.5, 2)  # equal is no improvement
    assert early.update(0.6, 3)
    assert not early.update(None, 4) and not early.stopped
    assert not early.update(0.1, 5) and early.stopped
    assert (early.best, early.best_epoch) == (0.6, 3)
    again = EarlyStopping(patience=2)
    again.load_state_dict(early.state_dict())
    assert again == early
