"""Landmarks and categories of image files (fashionnet.predict, ``fashionnet predict``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from fashionnet import boxes, cli, predict
from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet.data import SampleDataset, open_dataset, read_image
from fashionnet.data.labels import LANDMARK_NAMES
from fashionnet.inputs import evaluation_set, frame_sample
from fashionnet.loader import make_loader
from fashionnet.runtime import model_from_checkpoint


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


def test_predict_equals_evaluations_prediction_on_the_same_image(tiny_run, tmp_path):
    """An image given to predict is preprocessed exactly as evaluation preprocesses a sample
    whose bbox is the full frame: same network input, same landmarks and probabilities."""
    cache = Path(cfg.load(tiny_run.config).data.cache_dir)
    images = sorted(cache.glob("*/Img/img/*/*.jpg"))
    root = images[0].parents[3]
    samples = open_dataset(root, "deepfashion")
    record = dict(samples.records[0])
    height, width = read_image(record["path"]).shape[:2]
    record["bbox"] = np.array([0.0, 0.0, width - 1.0, height - 1.0])
    checkpoint = tiny_run.run_dir / "best.pt"
    model = model_from_checkpoint(ckpt.load(checkpoint), checkpoint).eval()
    dataset = evaluation_set(SampleDataset([record]), model.input_size)
    batch = next(iter(make_loader(dataset, batch_size=1, shuffle=False, seed=0)))
    expected = model.predict(batch["image"])
    torch.testing.assert_close(
        evaluation_set([frame_sample(read_image(record["path"]), boxes.full_frame(width, height))],
                       model.input_size)[0]["image"], batch["image"][0],
        rtol=0, atol=0,
    )  # fmt: skip
    (found,) = predict.predict_images(checkpoint, [record["path"]], out_dir=tmp_path,
                                      device="cpu", figures=False, topk=3)  # fmt: skip
    points = boxes.to_frame(expected["landmarks"][0].numpy(), boxes.full_frame(width, height),
                            model.input_size)  # fmt: skip
    np.testing.assert_allclose([[lm["x"], lm["y"]] for lm in found["landmarks"]], points)
    top = torch.topk(expected["category_probs"][0], 3)
    assert [c["index"] for c in found["categories"]] == top.indices.tolist()
    np.testing.assert_allclose([c["probability"] for c in found["categories"]],
                               top.values.numpy(), rtol=1e-6)  # fmt: skip
