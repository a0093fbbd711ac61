"""Landmarks and categories of image files (fashionnet.predict, ``fashionnet predict``)."""

from __future__ import annotations

import json
from pathlib import Path

from fashionnet import cli
from fashionnet import config as cfg
from fashionnet.data.labels import LANDMARK_NAMES


def test_predict_writes_json_and_overlays(tiny_run, tmp_path, capsys):
    config, out = tiny_run.config, tiny_run.run_dir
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


def test_predict_missing_image_is_a_clear_error(tiny_run, tmp_path, capsys):
    out = tiny_run.run_dir
    missing = tmp_path / "nope.jpg"
    assert cli.main(["predict", str(out / "best.pt"), str(missing)]) == cli.EXIT_ERROR
    assert str(missing) in capsys.readouterr().err
