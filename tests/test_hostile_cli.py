"""Hostile use of the command line and the run folder (issue 15, "Checkpoints and CLI"):
concurrent runs, full disks, killed writes, crafted checkpoints, diverging training, outputs
that would overwrite files, decompression bombs and out-of-range options. Cases that could
hang or allocate without bound run in a child process with a timeout and a memory cap
(tests/hostile.py) or as a ``fashionnet`` subprocess with a timeout."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
from hostile import run_isolated

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet import config as cfg


def _images(tiny_run, count: int) -> list[Path]:
    cache = Path(cfg.load(tiny_run.config).data.cache_dir)
    images = sorted(cache.glob("*/Img/img/*/*.jpg"))[:count]
    assert len(images) == count
    return images


# ------------------------------------------------------------------ options


@pytest.mark.parametrize("option", ["--seed", "--synthetic-n"])
def test_train_option_out_of_range_names_the_option(tmp_path, capsys, option):
    value = "4294967296" if option == "--seed" else "0"
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--config", "small", option, value, "--out", str(tmp_path / "r")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and value in err
    assert not (tmp_path / "r").exists()


def test_config_seed_beyond_32_bits_is_a_config_error(tmp_path, capsys):
    config = tmp_path / "big-seed.toml"
    config.write_text("[train]\nseed = 4294967296\n")
    code = cli.main(["train", "--config", str(config), "--out", str(tmp_path / "r")])
    assert code == cli.EXIT_ERROR
    assert "train.seed must be <= 4294967295, got 4294967296" in capsys.readouterr().err


def test_synth_seed_beyond_32_bits_names_the_option(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["synth", "--out", str(tmp_path / "s"), "--n", "10", "--seed", "4294967296"])
    assert "argument --seed" in capsys.readouterr().err


# ------------------------------------------------------------------ resume with overrides


def test_resume_with_a_runtime_override_keeps_the_saved_config(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run)
    args = ["train", "--resume", "--out", str(run), "--no-progress", "--no-figures"]
    assert cli.main([*args, "--device", "cpu", "--workers", "0"]) == 0, capsys.readouterr().err
    assert cfg.load(run / "config.toml").model.width == cfg.load(tiny_run.config).model.width


def test_resume_with_a_changed_setting_is_refused(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run)
    args = ["train", "--resume", "--out", str(run), "--lr", "0.5"]
    assert cli.main(args) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "different config" in err and "train.lr" in err and "model.width" not in err


# ------------------------------------------------------------------ outputs never overwrite


def test_predict_refuses_to_overwrite_its_outputs_without_force(tiny_run, tmp_path, capsys):
    (image,) = _images(tiny_run, 1)
    out = tmp_path / "pred"
    args = ["predict", str(tiny_run.run_dir / "best.pt"), str(image), "--out", str(out)]
    assert cli.main(args) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert cli.main(args) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "predictions.json" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert cli.main([*args, "--force"]) == 0


def test_predict_refuses_an_existing_overlay_without_force(tiny_run, tmp_path, capsys):
    (image,) = _images(tiny_run, 1)
    out = tmp_path / "pred"
    out.mkdir()
    overlay = out / f"000_{image.stem}_overlay.png"
    overlay.write_bytes(b"mine")
    args = ["predict", str(tiny_run.run_dir / "best.pt"), str(image), "--out", str(out)]
    assert cli.main(args) == cli.EXIT_ERROR
    assert overlay.name in capsys.readouterr().err
    assert overlay.read_bytes() == b"mine"


def test_predict_never_overwrites_an_input_image_even_with_force(tiny_run, tmp_path, capsys):
    first, second = _images(tiny_run, 2)
    out = tmp_path / "pred"
    out.mkdir()
    victim = out / f"000_{first.stem}_overlay.png"  # the name of the first image's overlay
    shutil.copy(second, victim)
    original = victim.read_bytes()
    checkpoint = str(tiny_run.run_dir / "best.pt")
    args = ["predict", checkpoint, str(first), str(victim), "--out", str(out), "--force"]
    assert cli.main(args) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "input image" in err and victim.name in err
    assert victim.read_bytes() == original
    assert not (out / "predictions.json").exists()


def test_synth_refuses_a_non_empty_folder_without_force(tmp_path, capsys):
    out = tmp_path / "syn"
    args = ["synth", "--out", str(out), "--n", "10", "--size", "32"]
    assert cli.main(args) == 0
    anno = {p.name: p.read_bytes() for p in (out / "Anno").iterdir()}
    capsys.readouterr()
    assert cli.main([*args, "--seed", "1"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert str(out) in err and "--force" in err
    assert {p.name: p.read_bytes() for p in (out / "Anno").iterdir()} == anno
    assert cli.main([*args, "--seed", "1", "--force"]) == 0
    assert {p.name: p.read_bytes() for p in (out / "Anno").iterdir()} != anno


# ------------------------------------------------------------------ the run folder

#: ``fashionnet train`` that stops before building its trainer (after checking the run
#: folder) until the file argv[4] exists, having touched argv[3].
HOLDER = """
import sys, time
from pathlib import Path
import torch
from fashionnet import cli, train
torch.set_num_threads(1)
ready, release = Path(sys.argv[3]), Path(sys.argv[4])
build = train.Trainer.__init__
def waiting(self, *args, **kwargs):
    ready.touch()
    deadline = time.monotonic() + 120
    while not release.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    build(self, *args, **kwargs)
train.Trainer.__init__ = waiting
sys.exit(cli.main(["train", "--config", sys.argv[1], "--out", sys.argv[2], "--no-progress",
                   "--no-figures"]))
"""
#: ``fashionnet train`` SIGKILLed in the middle of its first checkpoint write.
FIRST_WRITE_KILLER = """
import os, signal, sys
import torch
from fashionnet import cli
torch.set_num_threads(1)
def dying(state, stream, *args, **kwargs):
    stream.write(b"PK\\x03\\x04 half a checkpoint")
    stream.flush()
    os.kill(os.getpid(), signal.SIGKILL)
torch.save = dying
cli.main(["train", "--config", sys.argv[1], "--out", sys.argv[2], "--no-progress",
          "--no-figures"])
"""
TRAIN = (sys.executable, "-m", "fashionnet", "train", "--no-progress", "--no-figures")


def _script(tmp_path: Path, text: str) -> list[str]:
    script = tmp_path / "script.py"
    script.write_text(text)
    return [sys.executable, str(script)]


def _temps(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_second_train_of_the_same_folder_is_refused(tiny_run, tmp_path, subprocess_env, capsys):
    run, ready, release = tmp_path / "run", tmp_path / "ready", tmp_path / "release"
    command = [*_script(tmp_path, HOLDER), str(tiny_run.config), str(run), str(ready), str(release)]
    first = subprocess.Popen(
        command, env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 120
        while not ready.exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists(), first.communicate()
        args = ["train", "--config", str(tiny_run.config), "--out", str(run), "--no-figures"]
        second = cli.main([*args, "--no-progress"])
        err = capsys.readouterr().err
    finally:
        release.touch()
        out, first_err = first.communicate(timeout=300)
    assert second == cli.EXIT_ERROR
    assert "in use by another fashionnet train" in err and str(run) in err
    assert first.returncode == 0, first_err
    assert (run / "metrics.json").is_file() and not (run / ".lock").exists()


def test_run_killed_in_its_first_write_starts_again(tiny_run, tmp_path, subprocess_env, capsys):
    run = tmp_path / "run"
    command = [*_script(tmp_path, FIRST_WRITE_KILLER), str(tiny_run.config), str(run)]
    killed = subprocess.run(command, env=subprocess_env, capture_output=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert [n for n in _temps(run) if n.startswith(".last.pt.")], sorted(os.listdir(run))
    assert not (run / "last.pt").exists()

    assert cli.main(["train", "--resume", "--out", str(run)]) == cli.EXIT_ERROR
    assert "start it again without --resume" in capsys.readouterr().err
    args = ["train", "--config", str(tiny_run.config), "--out", str(run), "--no-figures"]
    assert cli.main([*args, "--no-progress"]) == 0, capsys.readouterr().err
    assert _temps(run) == [] and (run / "metrics.json").is_file()


def test_resume_removes_temporary_files_of_killed_writes(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run)
    (run / ".last.pt.k1ll3d.tmp").write_bytes(b"PK\x03\x04 half a checkpoint")
    (run / ".config.toml.tmp").write_text("[train]\n")
    args = ["train", "--resume", "--out", str(run), "--device", "cpu", "--no-figures"]
    assert cli.main([*args, "--no-progress"]) == 0, capsys.readouterr().err
    assert "removed 2 temporary files" in capsys.readouterr().out
    assert _temps(run) == []


# ------------------------------------------------------------------ full disk

FILE_LIMIT = 64 * 1024  # RLIMIT_FSIZE: a write beyond it fails with EFBIG, as on a full disk


def _limit_file_size() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT, resource.RLIM_INFINITY))


def full_disk_case(folder: str, kind: str) -> None:
    """Write more than FILE_LIMIT bytes into ``folder`` with a file-size limit."""
    import torch

    from fashionnet import checkpoint, rundir

    _limit_file_size()
    target = Path(folder) / ("last.pt" if kind == "checkpoint" else "config.toml")
    if kind == "checkpoint":
        checkpoint.save({"weights": torch.zeros(4 * FILE_LIMIT)}, target)
    else:
        rundir.write_text_atomic(target, "x" * (2 * FILE_LIMIT))


@pytest.mark.parametrize("kind", ["checkpoint", "text"])
def test_full_disk_says_so_and_leaves_no_temporary_file(tmp_path, kind):
    outcome = run_isolated(full_disk_case, str(tmp_path), kind)
    assert outcome.raised("DiskFullError"), outcome.describe()
    assert "no space left on" in outcome.message and str(tmp_path) in outcome.message
    needed = int(outcome.message.split("(")[1].split(" bytes needed")[0])
    assert needed > FILE_LIMIT
    assert os.listdir(tmp_path) == []


def test_train_on_a_full_disk_is_a_clear_error(tiny_run, tmp_path, subprocess_env):
    run = tmp_path / "run"
    command = [*TRAIN, "--config", str(tiny_run.config), "--out", str(run)]
    done = subprocess.run(
        command, env=subprocess_env, capture_output=True, text=True, timeout=300,
        preexec_fn=_limit_file_size,
    )  # fmt: skip
    assert done.returncode == cli.EXIT_ERROR, done.stderr
    assert "fashionnet: error: no space left on" in done.stderr and "bytes needed" in done.stderr
    assert "Traceback" not in done.stderr
    assert _temps(run) == []


# ------------------------------------------------------------------ non-finite numbers


def _strict_json(text: str):
    def refuse(constant):
        raise AssertionError(f"invalid JSON constant {constant}")

    return json.loads(text, parse_constant=refuse)


def test_diverging_training_stops_with_a_clear_error(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--config", str(tiny_run.config), "--out", str(run), "--lr", "1e30"]
    assert cli.main([*args, "--no-progress", "--no-figures"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "training diverged" in err and "--lr" in err and "1e+30" in err
    log = run / "metrics.jsonl"
    for line in log.read_text().splitlines() if log.exists() else []:
        _strict_json(line)
    assert not (run / "metrics.json").exists()


def test_predict_refuses_a_checkpoint_with_nan_weights(tiny_run, tmp_path, capsys):
    state = ckpt.load(tiny_run.run_dir / "best.pt")
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][name].view(-1)[0] = float("nan")
    broken = ckpt.save({k: v for k, v in state.items() if k not in ("format", "version")},
                       tmp_path / "nan.pt")  # fmt: skip
    (image,) = _images(tiny_run, 1)
    out = tmp_path / "pred"
    assert cli.main(["predict", str(broken), str(image), "--out", str(out)]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "NaN or infinite" in err and name in err
    assert not (out / "predictions.json").exists()


# ------------------------------------------------------------------ crafted checkpoints


def _nested(depth: int):
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


def _shared(levels: int):
    """A list that reaches 2**levels leaves through shared references (a few bytes pickled)."""
    value: list = [0.0]
    for _ in range(levels):
        value = [value, value]
    return value


def _set(keys: tuple, value):
    def change(state):
        target = state
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value

    return change


CRAFTED = {
    "model-is-a-list": lambda s: s.update(model=list(s["model"].values())),
    "stage-is-text": _set(("stage",), "two"),
    "stage-out-of-range": _set(("stage",), 7),
    "epoch-negative": _set(("epoch",), -1),
    "early-stopping-empty": _set(("early_stopping",), {}),
    "optimizer-is-an-int": _set(("optimizer",), 5),
    "optimizer-state-garbled": _set(("optimizer", "param_groups"), [{"lr": "fast"}]),
    "history-is-an-int": _set(("history",), 5),
    "history-row-is-a-list": _set(("history",), [[1, 2]]),
    "rng-empty": _set(("rng",), []),
    "rng-garbled": _set(("rng", 0, "python"), {"version": 3}),
    "config-width-64": _set(("config", "model", "width"), 64.0),
    "hparams-width-64": _set(("model_hparams", "width"), 64.0),
    "deeply-nested": _set(("history", 0, "lr"), _nested(200)),
    "shared-2-to-the-64": _set(("history", 0, "lr"), _shared(64)),
    "weights-missing": lambda s: s["model"].popitem(),
}


def resume_case(run: str) -> str:
    """--resume of the run in ``run`` (what it raises is the outcome)."""
    from fashionnet.train import train

    return str(train(None, run, resume=True, progress=False, figures=False).run_dir)


def rebuild_case(path: str) -> str:
    """The model of a checkpoint, as evaluate and predict rebuild it."""
    from fashionnet.runtime import model_from_checkpoint

    return type(model_from_checkpoint(ckpt.load(path), path)).__name__


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_checkpoint_is_a_clear_error(tiny_run, tmp_path, name):
    import torch

    run = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run)
    state = ckpt.load(run / "last.pt")
    CRAFTED[name](state)
    torch.save(state, run / "last.pt")
    for case, argument in ((resume_case, run), (rebuild_case, run / "last.pt")):
        if case is rebuild_case and name.split("-")[0] in ("optimizer", "early", "rng", "config"):
            continue  # keys only a resume reads
        outcome = run_isolated(case, str(argument), timeout_s=120)
        assert outcome.raised("CheckpointError"), (case.__name__, outcome.describe())
        assert str(run / "last.pt") in outcome.message and len(outcome.message) < 1000


# ------------------------------------------------------------------ huge pictures


def predict_case(checkpoint: str, image: str, out: str) -> list[int]:
    """predict with figures; the overlay's (height, width)."""
    import cv2

    from fashionnet.predict import predict_images

    (record,) = predict_images(checkpoint, [image], out_dir=out, device="cpu")
    return list(cv2.imread(record["overlay"]).shape[:2])


@pytest.mark.parametrize("shape", [(5000, 1), (1, 5000)], ids=["1x5000", "5000x1"])
def test_predict_overlay_of_a_strip_has_a_bounded_size(tiny_run, tmp_path, shape):
    import cv2
    import numpy as np

    image = tmp_path / "strip.png"
    cv2.imwrite(str(image), np.full((*shape, 3), 128, np.uint8))
    checkpoint = str(tiny_run.run_dir / "best.pt")
    outcome = run_isolated(predict_case, checkpoint, str(image), str(tmp_path / "out"),
                           timeout_s=120, memory_bytes=2**30)  # fmt: skip
    assert outcome.status == "returned", outcome.describe()
    assert max(outcome.value) <= 600 and min(outcome.value) >= 100, outcome.value


def _png_bomb(path: Path, side: int) -> None:
    """A grey PNG of side x side pixels of zeros: a few hundred KB that decode to side**2 B."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    packer = zlib.compressobj(9)
    row_block = bytes((side + 1) * 1000)  # 1000 rows: filter byte 0 + zeros
    data = b"".join(packer.compress(row_block) for _ in range(side // 1000)) + packer.flush()
    header = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", data)
                     + chunk(b"IEND", b""))  # fmt: skip


def test_predict_refuses_a_decompression_bomb_before_decoding(tiny_run, tmp_path):
    bomb = tmp_path / "bomb.png"
    _png_bomb(bomb, 20000)  # 400 Mpx
    assert bomb.stat().st_size < 2**20
    checkpoint = str(tiny_run.run_dir / "best.pt")
    outcome = run_isolated(predict_case, checkpoint, str(bomb), str(tmp_path / "out"),
                           timeout_s=120, memory_bytes=2**30)  # fmt: skip
    assert outcome.raised("DataFormatError"), outcome.describe()
    assert str(bomb) in outcome.message and "FASHIONNET_MAX_IMAGE_PIXELS" in outcome.message
