"""Scoring a checkpoint (fashionnet.evaluate, ``fashionnet evaluate``) on synthetic garments,
the in-lab and the CTU samples; reports are never overwritten without --force."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet.data.labels import CATEGORY_INDEX
from fashionnet.evaluate import evaluate_checkpoint


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_evaluate_writes_a_report_and_will_not_overwrite_it(tiny_run, tmp_path, capsys):
    out = tiny_run.run_dir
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


def test_evaluate_on_the_inlab_sample_masks_to_its_classes(tiny_run, inlab_sample, tmp_path):
    out = tiny_run.run_dir
    report = tmp_path / "inlab"
    root = inlab_sample
    args = ["evaluate", str(out / "best.pt"), "--data", str(root), "--format", "inlab"]
    assert cli.main([*args, "--split", "val", "--out", str(report), "--symmetric"]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["n_images"] == 10 and metrics["symmetric"] is True
    classes = {CATEGORY_INDEX[name] for name in metrics["masked_classes"]}
    assert classes and classes <= {
        CATEGORY_INDEX[n] for n in ("Tank", "Tee", "Sweater", "Hoodie", "Jacket", "Jeans")
    }
    assert set(metrics["per_class"]) <= set(metrics["masked_classes"])


def test_evaluate_on_the_ctu_sample_uses_the_ctu_mapping(tiny_run, ctu_sample, tmp_path):
    out = tiny_run.run_dir
    report = tmp_path / "ctu"
    root = ctu_sample
    args = ["evaluate", str(out / "best.pt"), "--data", str(root), "--format", "ctu"]
    assert cli.main([*args, "--out", str(report)]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["n_images"] == 3
    assert "Dress" not in metrics["masked_classes"] and "Hoodie" in metrics["masked_classes"]
    assert set(metrics["per_class"]) <= {"bluse", "hoody", "pants", "polo", "polo-long",
                                         "skirt", "tshirt", "tshirt-long"}  # fmt: skip


def test_evaluate_with_a_checkpoint_of_another_model_is_a_clear_error(tiny_run, tmp_path, capsys):
    out = tiny_run.run_dir
    state = ckpt.load(out / "best.pt")
    state["model_hparams"] = {**state["model_hparams"], "width": 0.25}
    other = ckpt.save(state, tmp_path / "other.pt")
    assert cli.main(["evaluate", str(other), "--out", str(tmp_path / "e")]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert str(other) in err and "do not fit" in err
    assert not (tmp_path / "e").exists()


def test_evaluate_twice_gives_identical_metrics_with_0_and_2_workers(tiny_run, tmp_path):
    best = tiny_run.run_dir / "best.pt"
    runs = [
        evaluate_checkpoint(best, split="all", out_dir=tmp_path / f"w{workers}-{i}",
                            workers=workers, device="cpu").metrics
        for i, workers in enumerate((0, 0, 2))
    ]  # fmt: skip
    assert runs[0]["n_images"] == 30
    assert runs[0] == runs[1] == runs[2]
