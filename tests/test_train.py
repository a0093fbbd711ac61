"""Training (fashionnet.train): a tiny run through the CLI (its run folder, logs, checkpoints,
test metrics), the errors that leave the user's files alone, what each stage trains and
freezes, early stopping."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet import config as cfg
from fashionnet.data.labels import LANDMARK_NAMES
from fashionnet.model import FashionNet
from fashionnet.train import EarlyStopping, freeze_for_stage, set_train_mode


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


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_run_folder_holds_config_logs_checkpoints_report_and_figures(tiny_run):
    config, out = tiny_run.config, tiny_run.run_dir
    names = {p.name for p in out.iterdir()}
    assert {"config.toml", "metrics.jsonl", "metrics.csv", "last.pt", "best.pt"} <= names
    assert {"metrics.json", "metrics.md", "figures"} <= names
    assert cfg.load(out / "config.toml") == cfg.load(config)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [(r["stage"], r["epoch"]) for r in rows] == [(1, 1), (2, 1), (2, 2)]
    assert "loss_heatmap" in rows[0] and "loss_category" in rows[1]
    assert all(r["lr"] == pytest.approx(2e-4) for r in rows)  # lr reset for stage 2
    csv_lines = (out / "metrics.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(rows) and csv_lines[0].startswith("stage,epoch,lr")
    last = ckpt.load(out / "last.pt")
    assert (last["stage"], last["epoch"]) == (2, tiny_run.epochs2)
    best = ckpt.load(out / "best.pt")
    assert best["stage"] == 2 and 1 <= best["epoch"] <= tiny_run.epochs2
    assert (out / "figures" / "training.png").stat().st_size > 0
    assert len(list((out / "figures").glob("test_*.png"))) > 0


def test_test_metrics_follow_the_spec_schema(tiny_run):
    out = tiny_run.run_dir
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics["ne"]) == [*LANDMARK_NAMES, "mean"]
    assert 0 <= metrics["ne"]["mean"] <= 2**0.5
    for key in ("top1", "top3", "top5", "attr_recall@3", "attr_recall@5"):
        assert 0.0 <= metrics[key] <= 1.0
    assert metrics["top1"] <= metrics["top3"] <= metrics["top5"]
    assert metrics["n_images"] == 3  # 10 % of 30
    assert sum(c["n"] for c in metrics["per_class"].values()) == metrics["n_scored"]
    table = (out / "metrics.md").read_text()
    assert "| Method | L.Collar | R.Collar |" in table and "Overall top-1" in table


def test_non_empty_folder_without_resume_is_refused_and_untouched(tiny_run, tmp_path, capsys):
    config = tiny_run.config
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("my notes")
    args = ["train", "--config", str(config), "--out", str(folder)]
    assert cli.main(args) == cli.EXIT_ERROR
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]
    assert (folder / "notes.txt").read_text() == "my notes"


def test_missing_dataset_is_a_clear_error_and_creates_nothing(tiny_run, tmp_path, capsys):
    config = tiny_run.config
    out = tmp_path / "run"
    missing = tmp_path / "no-such-dataset"
    args = ["train", "--config", str(config), "--data", str(missing), "--out", str(out)]
    assert cli.main(args) == cli.EXIT_ERROR
    assert str(missing) in capsys.readouterr().err
    assert not out.exists()


def test_a_refused_resume_changes_nothing(tiny_run, tmp_path, capsys):
    config, out = tiny_run.config, tiny_run.run_dir
    before = {p.name: _digest(p) for p in out.iterdir() if p.is_file()}
    args = ["train", "--config", str(config), "--out", str(out), "--resume"]
    assert cli.main([*args, "--width", "0.25"]) == cli.EXIT_ERROR
    assert "model.width: 0.125 != 0.25" in capsys.readouterr().err
    assert {p.name: _digest(p) for p in out.iterdir() if p.is_file()} == before
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "last.pt").write_bytes((out / "last.pt").read_bytes()[:1000])
    assert cli.main(["train", "--out", str(broken), "--resume"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert str(broken / "last.pt") in err and "truncated" in err
    assert [p.name for p in broken.iterdir()] == ["last.pt"]
