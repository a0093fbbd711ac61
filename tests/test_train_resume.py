"""SIGKILL a tiny run right after a checkpoint, resume it, and get exactly the numbers of an
uninterrupted run with the same seed (CPU, one thread, deterministic kernels, workers 0).

Exact means: metrics.json equal as parsed JSON (float ==), every logged epoch equal except
its wall time, and bit-identical final weights.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fashionnet import checkpoint as ckpt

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
    [("stage 1 epoch   1", (1, 1)), ("stage 2 epoch   1", (2, 1))],
    ids=["mid-stage-1", "mid-stage-2"],
)
def test_killed_and_resumed_run_equals_the_uninterrupted_one(setup, subprocess_env, kill_at, saved):
    base, config, reference = setup
    run = base / f"killed-{saved[0]}"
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
