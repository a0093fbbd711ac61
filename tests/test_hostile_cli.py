"""Hostile use of the command line and the run folder (issue 15, "Checkpoints and CLI"):
concurrent runs, full disks, killed writes, crafted checkpoints, diverging training, outputs
that would overwrite files, decompression bombs and out-of-range options. Cases that could
hang or allocate without bound run in a child process with a timeout and a memory cap
(tests/hostile.py) or as a ``fashionnet`` subprocess with a timeout."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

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
