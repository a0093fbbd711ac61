"""``fashionnet evaluate --bbox auto|full``: crops of other boxes than the annotated ones, NE
still in the annotated crop, the IoU of the used boxes (test-double localisers)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from fashionnet import cli
from fashionnet import config as cfg
from fashionnet.data import SampleDataset, open_dataset, read_image
from fashionnet.evaluate import ReboxedSet, evaluate_checkpoint
from fashionnet.inputs import evaluation_set


@pytest.fixture(scope="module")
def garments(tiny_run):
    cache = Path(cfg.load(tiny_run.config).data.cache_dir)
    root = sorted(cache.glob("*/Img/img/*/*.jpg"))[0].parents[3]
    return tiny_run.run_dir / "best.pt", open_dataset(root, "deepfashion")


def _key(frame: np.ndarray) -> str:
    return hashlib.sha256(frame.tobytes()).hexdigest()


class TableLocaliser:
    """A test double of Localiser.locate: a fixed box per frame content."""

    def __init__(self, table: dict[str, np.ndarray]):
        self.table = table

    def locate(self, frames):
        return np.stack([self.table[_key(frame)] for frame in frames])


def _localiser(samples) -> TableLocaliser:
    """The annotated box of every sample's frame."""
    return TableLocaliser({_key(read_image(r["path"])): r["bbox"] for r in samples.records})


def _evaluate(checkpoint, folder, **options):
    return evaluate_checkpoint(checkpoint, split="all", out_dir=folder, device="cpu", **options)


def test_annotated_boxes_from_a_localiser_score_as_the_annotations(garments, tmp_path):
    checkpoint, samples = garments
    annotated = _evaluate(checkpoint, tmp_path / "a").metrics
    auto = _evaluate(checkpoint, tmp_path / "b", bbox="auto", localiser=_localiser(samples))
    found = dict(auto.metrics)
    used = found.pop("bbox")
    assert found == annotated
    assert used["mode"] == "auto" and used["n"] == len(samples) == 30
    assert used["mean_iou"] == 1.0 and used["iou_ge_0.5"] == used["iou_ge_0.75"] == 1.0
    assert "bbox" not in json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["bbox"] == used
    assert "mean IoU with the annotated boxes 1.000" in (tmp_path / "b" / "metrics.md").read_text()


def test_shifted_boxes_report_their_iou_computed_by_hand(garments, tmp_path):
    checkpoint, samples = garments

    # Box i moves right by a quarter of its width: IoU (3/4) / (5/4) = 0.6; the odd ones also
    # lose the lower half of their height: IoU (3/4 * 1/2) / (1 + 1/2 - 3/8) = 1/3.
    def move(index, box):
        x1, y1, x2, y2 = box
        shift, cut = (x2 - x1) / 4, (index % 2) * (y2 - y1) / 2
        return np.array([x1 + shift, y1, x2 + shift, y2 - cut])

    table = {_key(read_image(r["path"])): move(i, r["bbox"]) for i, r in enumerate(samples.records)}
    result = _evaluate(checkpoint, tmp_path / "s", bbox="auto", localiser=TableLocaliser(table))
    ious = np.array([1 / 3 if i % 2 else 0.6 for i in range(len(samples))])
    used = result.metrics["bbox"]
    assert used["mean_iou"] == pytest.approx(ious.mean(), rel=1e-9)
    assert used["iou_ge_0.5"] == pytest.approx(0.5) and used["iou_ge_0.75"] == 0.0
    annotated = _evaluate(checkpoint, tmp_path / "a").metrics
    assert result.metrics["ne"] != annotated["ne"]  # other crops, other predictions


def test_the_score_map_takes_the_used_crop_to_the_annotated_crop(garments):
    # The truth as evaluation places it in the used box's crop, through the score map, must
    # be the truth in the annotated crop: the same affine chain the predictions go through.
    _, samples = garments
    size = 32
    used = np.array([r["bbox"] * [0.9, 1.1, 1.05, 0.97] + [2, -1, 3, 1] for r in samples.records])
    reboxed = ReboxedSet(samples, used, size)
    for index in range(4):
        sample = reboxed[index]
        record = dict(samples.records[index], bbox=used[index])
        in_used = evaluation_set(SampleDataset([record]), size)[0]
        scale, offset = sample["score_map"].numpy()
        np.testing.assert_allclose(
            in_used["landmarks"].numpy() * scale + offset, sample["landmarks"].numpy(), atol=2e-4
        )
        np.testing.assert_array_equal(sample["image"].numpy(), in_used["image"].numpy())
        truth = evaluation_set(SampleDataset([samples.records[index]]), size)[0]
        np.testing.assert_array_equal(sample["landmarks"].numpy(), truth["landmarks"].numpy())


def test_evaluate_bbox_full_from_the_command_line(garments, tmp_path, capsys):
    checkpoint, samples = garments
    args = ["evaluate", str(checkpoint), "--split", "all", "--device", "cpu", "--bbox", "full"]
    assert cli.main(args) == 0
    (folder,) = Path(checkpoint).parent.glob("eval-synthetic-*-all-bbox-full")
    used = json.loads((folder / "metrics.json").read_text())["bbox"]
    boxes = np.stack([r["bbox"] for r in samples.records])
    inter = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    assert used["mean_iou"] == pytest.approx(np.mean(inter / (63.0 * 63.0)), rel=1e-9)
    assert used["n"] == len(samples) and used["mode"] == "full"
    assert "mean IoU" in capsys.readouterr().out
    assert cli.main([*args[:-1], "auto"]) == cli.EXIT_ERROR
    assert "--bbox auto needs --localiser" in capsys.readouterr().err
    assert cli.main([*args, "--localiser", str(tmp_path / "l.pt")]) == cli.EXIT_ERROR
    assert "--localiser needs --bbox auto" in capsys.readouterr().err
