"""A tiny run through the CLI: both stages, checkpoints, logs, evaluate (synthetic, in-lab,
CTU), predict; and the errors that must leave the user's files alone."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet import config as cfg
from fashionnet.data.labels import CATEGORY_INDEX, LANDMARK_NAMES

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
EPOCHS1, EPOCHS2 = 1, 2
TINY = """
[data]
synthetic_n = 30
synthetic_size = 64
cache_dir = "{cache}"
[model]
width = 0.125
input_size = 32
batch_norm = true
[train]
batch_size = 8
val_batch_size = 16
epochs1 = {epochs1}
epochs2 = {epochs2}
patience = 5
workers = 0
device = "cpu"
deterministic = true
"""


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished tiny run: (config path, run folder, captured stdout)."""
    base = tmp_path_factory.mktemp("e2e")
    config = base / "tiny.toml"
    config.write_text(TINY.format(cache=base / "cache", epochs1=EPOCHS1, epochs2=EPOCHS2))
    out = base / "run"
    torch.set_num_threads(1)
    code = cli.main(["train", "--config", str(config), "--out", str(out), "--no-progress"])
    assert code == 0
    return config, out


def test_run_folder_holds_config_logs_checkpoints_report_and_figures(run):
    config, out = run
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
    assert (last["stage"], last["epoch"]) == (2, EPOCHS2)
    best = ckpt.load(out / "best.pt")
    assert best["stage"] == 2 and 1 <= best["epoch"] <= EPOCHS2
    assert (out / "figures" / "training.png").stat().st_size > 0
    assert len(list((out / "figures").glob("test_*.png"))) > 0


def test_test_metrics_follow_the_spec_schema(run):
    _, out = run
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


def test_evaluate_writes_a_report_and_will_not_overwrite_it(run, tmp_path, capsys):
    _, out = run
    report = tmp_path / "eval"
    args = ["evaluate", str(out / "best.pt"), "--data", "synthetic", "--out", str(report)]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "L.Collar" in printed and "metrics.json" in printed
    evaluated = json.loads((report / "metrics.json").read_text())
    trained = json.loads((out / "metrics.json").read_text())
    assert evaluated == trained  # same checkpoint, same split, same numbers
    before = _digest(report / "metrics.json")
    assert cli.main(args) == cli.EXIT_ERROR
    assert "--force" in capsys.readouterr().err
    assert _digest(report / "metrics.json") == before
    assert cli.main([*args, "--force", "--split", "val"]) == 0


@pytest.mark.skipif(not (SHARED_DATA / "inlab-sample").is_dir(), reason="no ../shared/data")
def test_evaluate_on_the_inlab_sample_masks_to_its_classes(run, tmp_path):
    _, out = run
    report = tmp_path / "inlab"
    root = SHARED_DATA / "inlab-sample"
    args = ["evaluate", str(out / "best.pt"), "--data", str(root), "--format", "inlab"]
    assert cli.main([*args, "--split", "val", "--out", str(report), "--symmetric"]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["n_images"] == 10 and metrics["symmetric"] is True
    classes = {CATEGORY_INDEX[name] for name in metrics["masked_classes"]}
    assert classes and classes <= {
        CATEGORY_INDEX[n] for n in ("Tank", "Tee", "Sweater", "Hoodie", "Jacket", "Jeans")
    }
    assert set(metrics["per_class"]) <= set(metrics["masked_classes"])


@pytest.mark.skipif(not (SHARED_DATA / "ctu-sample").is_dir(), reason="no ../shared/data")
def test_evaluate_on_the_ctu_sample_uses_the_ctu_mapping(run, tmp_path):
    _, out = run
    report = tmp_path / "ctu"
    root = SHARED_DATA / "ctu-sample"
    args = ["evaluate", str(out / "best.pt"), "--data", str(root), "--format", "ctu"]
    assert cli.main([*args, "--out", str(report)]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["n_images"] == 3
    assert "Dress" not in metrics["masked_classes"] and "Hoodie" in metrics["masked_classes"]
    assert set(metrics["per_class"]) <= {"bluse", "hoody", "pants", "polo", "polo-long",
                                         "skirt", "tshirt", "tshirt-long"}  # fmt: skip


def test_predict_writes_json_and_overlays(run, tmp_path, capsys):
    config, out = run
    cache = Path(cfg.load(config).data.cache_dir)
    images = sorted(cache.glob("*/Img/img/*/*.jpg"))[:2]
    assert len(images) == 2
    folder = tmp_path / "pred"
    args = ["predict", str(out / "best.pt"), *map(str, images), "--out", str(folder)]
    assert cli.main([*args, "--topk", "3"]) == 0
    assert "figure:" in capsys.readouterr().out
    records = json.loads((folder / "predictions.json").read_text())
    assert [r["image"] for r in records] == [str(p) for p in images]
    for record in records:
        assert [lm["name"] for lm in record["landmarks"]] == list(LANDMARK_NAMES)
        for lm in record["landmarks"]:
            assert -0.5 <= lm["x"] <= record["width"] - 0.5
            assert -0.5 <= lm["y"] <= record["height"] - 0.5
            assert 0.0 <= lm["score"] <= 1.0
        probs = [c["probability"] for c in record["categories"]]
        assert len(probs) == 3 and probs == sorted(probs, reverse=True)
        assert Path(record["overlay"]).stat().st_size > 0


def test_predict_missing_image_is_a_clear_error(run, tmp_path, capsys):
    _, out = run
    missing = tmp_path / "nope.jpg"
    assert cli.main(["predict", str(out / "best.pt"), str(missing)]) == cli.EXIT_ERROR
    assert str(missing) in capsys.readouterr().err


def test_non_empty_folder_without_resume_is_refused_and_untouched(run, tmp_path, capsys):
    config, _ = run
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("my notes")
    args = ["train", "--config", str(config), "--out", str(folder)]
    assert cli.main(args) == cli.EXIT_ERROR
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]
    assert (folder / "notes.txt").read_text() == "my notes"


def test_missing_dataset_is_a_clear_error_and_creates_nothing(run, tmp_path, capsys):
    config, _ = run
    out = tmp_path / "run"
    missing = tmp_path / "no-such-dataset"
    args = ["train", "--config", str(config), "--data", str(missing), "--out", str(out)]
    assert cli.main(args) == cli.EXIT_ERROR
    assert str(missing) in capsys.readouterr().err
    assert not out.exists()


def test_resume_with_other_settings_or_a_broken_checkpoint_changes_nothing(run, tmp_path, capsys):
    config, out = run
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


def test_evaluate_with_a_checkpoint_of_another_model_is_a_clear_error(run, tmp_path, capsys):
    _, out = run
    state = ckpt.load(out / "best.pt")
    state["model_hparams"] = {**state["model_hparams"], "width": 0.25}
    other = ckpt.save(state, tmp_path / "other.pt")
    assert cli.main(["evaluate", str(other), "--out", str(tmp_path / "e")]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert str(other) in err and "do not fit" in err
    assert not (tmp_path / "e").exists()
