"""Two-process DDP on CPU (gloo, launched with torchrun) against a one-process run.

The global batch is the whole training split (16 images: one step per epoch, 8 per process),
without BatchNorm, dropout or augmentation, so both runs compute the same gradients up to
floating-point summation order. Tolerance: weights, logged losses and validation/test NE agree
to 1e-5 relative + 1e-5 absolute (measured: max weight difference 1.1e-6, losses equal to
7 digits). Only rank 0 writes: the folder holds exactly one set of files.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
import torch

from fashionnet import checkpoint as ckpt

TINY = """
[data]
synthetic_n = 20
synthetic_size = 64
cache_dir = "{cache}"
[model]
width = 0.125
input_size = 32
batch_norm = false
dropout = 0.0
[train]
batch_size = 16
val_batch_size = 16
lr = 0.001
epochs1 = 2
epochs2 = 2
workers = 0
device = "cpu"
deterministic = true
"""
RTOL, ATOL = 1e-5, 1e-5
TRAIN_FLAGS = ("train", "--no-progress", "--no-figures")


def _close(a, b, tol=RTOL) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=tol, abs_tol=ATOL)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, subprocess_env):
    base = tmp_path_factory.mktemp("ddp")
    config = base / "tiny.toml"
    config.write_text(TINY.format(cache=base / "cache"))
    single, double = base / "one", base / "two"
    common = ["--config", str(config)]
    one = subprocess.run(
        [sys.executable, "-m", "fashionnet", *TRAIN_FLAGS, *common, "--out", str(single)],
        env=subprocess_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert one.returncode == 0, one.stderr
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    two = subprocess.run(
        [
            *launcher,
            "--nproc_per_node",
            "2",
            "-m",
            "fashionnet",
            *TRAIN_FLAGS,
            *common,
            "--out",
            str(double),
        ],  # fmt: skip
        env=subprocess_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert two.returncode == 0, two.stderr[-3000:]
    return single, double, two.stdout


def test_two_processes_match_one(runs):
    single, double, _ = runs
    a, b = ckpt.load(single / "last.pt"), ckpt.load(double / "last.pt")
    assert b["world_size"] == 2 and a["world_size"] == 1
    for key, value in a["model"].items():
        if value.is_floating_point():
            torch.testing.assert_close(b["model"][key], value, rtol=RTOL, atol=ATOL)
    rows_a = [json.loads(x) for x in (single / "metrics.jsonl").read_text().splitlines()]
    rows_b = [json.loads(x) for x in (double / "metrics.jsonl").read_text().splitlines()]
    assert [(r["stage"], r["epoch"]) for r in rows_a] == [(r["stage"], r["epoch"]) for r in rows_b]
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for key in ra:
            if key.startswith(("loss_", "val_ne")):
                assert _close(ra[key], rb[key]), (key, ra[key], rb[key])
    test_a = json.loads((single / "metrics.json").read_text())
    test_b = json.loads((double / "metrics.json").read_text())
    assert test_a["n_images"] == test_b["n_images"]
    for name, value in test_a["ne"].items():
        assert _close(value, test_b["ne"][name]), name


def test_only_rank_zero_writes_and_logs(runs):
    single, double, stdout = runs
    assert sorted(p.name for p in double.iterdir()) == sorted(p.name for p in single.iterdir())
    assert not [p for p in double.iterdir() if p.name.startswith(".")]  # no stray temp files
    assert stdout.count("stage 1 epoch   1") == 1
    assert "processes 2" in stdout
