"""SIGKILL a tiny run right after a checkpoint, resume it, and get exactly the numbers of an
uninterrupted run with the same seed (CPU, one thread, deterministic kernels, workers 0).

Exact means: metrics.json equal as parsed JSON (float ==), every logged epoch equal except
its wall time, and bit-identical final weights.

Stage 1 draws nothing from the global random streams (no dropout in the landmark branch;
augmentation and order have their own seeded generators), so only the mid-stage-2 case sees
a resume that forgets the saved streams; the in-process test sees it at every resume point
by drawing from the streams before ``Trainer.run`` (as a user's transform may).
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet import train

TINY = """
[data]
synthetic_n = 30
synthetic_size = 64
cache_dir = "{cache}"
[model]
width = 0.125
input_size = 32
batch_norm = true
dropout = 0.5
[augment]
preset = "R"
[train]
batch_size = 8
val_batch_size = 16
epochs1 = 2
epochs2 = 2
patience = 5
workers = 0
device = "cpu"
deterministic = true
"""
#: Runs train() and SIGKILLs itself when the log line of the given epoch appears (rank 0 logs
#: after last.pt, best.pt and the logs are written).
KILLER = """
import os, signal, sys
import torch
from fashionnet import config, train
torch.set_num_threads(1)
target = sys.argv[3]
def log(line):
    if line.startswith(target):
        os.kill(os.getpid(), signal.SIGKILL)
train.train(config.load(sys.argv[1]), sys.argv[2], log=log, progress=False, figures=False)
"""


def _cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "fashionnet", "train", "--no-progress", "--no-figures"]
    return subprocess.run([*command, *args], env=env, capture_output=True, text=True, timeout=300)


def _epochs(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for row in rows:
        row.pop("seconds")
    return rows


@pytest.fixture(scope="module")
def setup(tmp_path_factory, subprocess_env):
    base = tmp_path_factory.mktemp("resume")
    config = base / "tiny.toml"
    config.write_text(TINY.format(cache=base / "cache"))
    reference = base / "reference"
    done = _cli(subprocess_env, "--config", str(config), "--out", str(reference))
    assert done.returncode == 0, done.stderr
    return base, config, reference


@pytest.mark.parametrize(
    ("kill_at", "saved"),
    [("stage 1 epoch   1", (1, 1)), ("stage 1 epoch   2", (1, 2)), ("stage 2 epoch   1", (2, 1))],
    ids=["mid-stage-1", "stage-boundary", "mid-stage-2"],
)
def test_killed_and_resumed_run_equals_the_uninterrupted_one(setup, subprocess_env, kill_at, saved):
    base, config, reference = setup
    run = base / f"killed-{saved[0]}-{saved[1]}"
    script = base / "killer.py"
    script.write_text(KILLER)
    killed = subprocess.run(
        [sys.executable, str(script), str(config), str(run), kill_at],
        env=subprocess_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    state = ckpt.load(run / "last.pt")  # the checkpoint survived the kill intact
    assert (state["stage"], state["epoch"]) == saved
    assert not (run / "metrics.json").exists()  # the run really was cut short

    resumed = _cli(subprocess_env, "--out", str(run), "--resume")
    assert resumed.returncode == 0, resumed.stderr

    assert json.loads((run / "metrics.json").read_text()) == json.loads(
        (reference / "metrics.json").read_text()
    )
    assert _epochs(run) == _epochs(reference)
    for name in ("last.pt", "best.pt"):
        mine, theirs = ckpt.load(run / name)["model"], ckpt.load(reference / name)["model"]
        assert mine.keys() == theirs.keys()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine), name


class _Stop(Exception):
    """Ends a training run early from inside its log or stage hook."""


def _stop_at(prefix: str):
    def log(line: str) -> None:
        if line.startswith(prefix):
            raise _Stop(line)

    return log


def _streams(state: dict) -> tuple:
    """The comparable content of a capture_rng() dict."""
    numpy_state = state["numpy"]
    return (
        state["python"]["version"],
        tuple(state["python"]["state"]),
        state["python"]["gauss"],
        numpy_state["keys"].tolist(),
        numpy_state["pos"],
        numpy_state["has_gauss"],
        numpy_state["cached"],
        state["torch"].tolist(),
    )


@pytest.mark.parametrize(
    "stop_at",
    ["stage 1 epoch   1", "stage 1 epoch   2", "stage 2 epoch   1"],
    ids=["mid-stage-1", "stage-boundary", "mid-stage-2"],
)
def test_resume_restores_the_saved_random_streams_whatever_was_drawn_since(
    setup, tmp_path, monkeypatch, stop_at
):
    _, config, _ = setup
    run = tmp_path / "run"
    with pytest.raises(_Stop):
        train.train(cfg.load(config), run, log=_stop_at(stop_at), progress=False, figures=False)
    saved = ckpt.load(run / "last.pt")["rng"][0]

    seen = []
    run_all = train.Trainer.run

    def draw_then_run(self):
        random.random(), np.random.rand(), torch.rand(3)  # noqa: NPY002 (the global stream)
        return run_all(self)

    def record_and_stop(self, stage, resume_state):
        seen.append(ckpt.capture_rng())
        raise _Stop(f"stage {stage}")

    monkeypatch.setattr(train.Trainer, "run", draw_then_run)
    monkeypatch.setattr(train.Trainer, "run_stage", record_and_stop)
    with pytest.raises(_Stop):
        train.train(None, run, resume=True, progress=False, figures=False)
    assert len(seen) == 1
    assert _streams(seen[0]) == _streams(saved)
