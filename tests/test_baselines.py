"""The mean-layout baseline (fashionnet.baselines): its layout on hand-built records, its exact
NE on a hand-built dataset whose training mean is known, that it comes from the training split
only, and the baseline row that evaluate and train print."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from reader_fixtures import IMAGE_HEIGHT, IMAGE_WIDTH, write_image

from fashionnet import checkpoint as ckpt
from fashionnet import cli
from fashionnet.baselines import LABEL, STATE_KEY, MeanLayout, MeanLayoutPredictor
from fashionnet.data.labels import CATEGORY_INDEX, CATEGORY_NAMES, category_type
from fashionnet.data.sample import make_record
from fashionnet.evaluate import run_evaluation

FULL_BODY = 3


def _record(landmarks, visible=None, bbox=(0, 0, 99, 49), category=0):
    category_set = np.zeros(len(CATEGORY_NAMES), dtype=bool)
    category_set[category] = True
    return make_record(
        path="x.jpg",
        bbox=bbox,
        landmarks=landmarks,
        visible=np.ones(8, dtype=bool) if visible is None else visible,
        in_picture=np.ones(8, dtype=bool),
        clothes_type=FULL_BODY,
        category=category,
        category_set=category_set,
    )


def test_the_layout_is_the_mean_relative_position_of_visible_landmarks_in_the_crop():
    first = np.tile([[9.5, 19.5]], (8, 1))
    second = np.tile([[29.5, 39.5]], (8, 1))
    hidden = np.ones(8, dtype=bool)
    hidden[2] = False
    second[3] = [150.0, 20.0]  # outside the bbox window: not averaged
    layout = MeanLayout.from_records(
        [_record(first, category=5), _record(second, hidden, bbox=(0, 0, 99, 49), category=5)]
    )
    # window 100 x 50 px: u = (x + 0.5) / 100, v = (y + 0.5) / 50
    np.testing.assert_allclose(layout.positions[0], [0.2, 0.6])
    np.testing.assert_allclose(layout.positions[2], [0.1, 0.4])  # the first record only
    np.testing.assert_allclose(layout.positions[3], [0.1, 0.4])
    assert layout.counts.tolist() == [2, 2, 1, 1, 2, 2, 2, 2]
    assert layout.category_counts[5] == 2 and layout.category_counts.sum() == 2
    assert layout.n_train == 2
    again = MeanLayout.from_state(layout.to_state())
    np.testing.assert_array_equal(again.positions, layout.positions)


def test_a_slot_never_seen_in_training_is_predicted_at_the_box_centre():
    visible = np.zeros(8, dtype=bool)
    visible[0] = True
    layout = MeanLayout.from_records([_record(np.full((8, 2), 9.5), visible)])
    np.testing.assert_array_equal(layout.positions[1:], 0.5)
    predictor = MeanLayoutPredictor(layout, 64)
    out = predictor.predict(torch.zeros(3, 3, 64, 64))
    assert out["landmarks"].shape == (3, 8, 2)
    np.testing.assert_allclose(out["landmarks"][0, 1], [31.5, 31.5])  # 0.5 * 64 - 0.5


def test_no_training_records_is_an_error():
    with pytest.raises(ValueError, match="records"):
        MeanLayout.from_records([])


def test_categories_rank_by_training_frequency_and_ties_go_to_the_lower_index():
    records = [_record(np.zeros((8, 2)), category=c) for c in (7, 3, 7, 3, 9)]
    scores = MeanLayoutPredictor(MeanLayout.from_records(records), 32).category
    order = scores.argsort(descending=True, stable=True)[:3].tolist()
    assert order == [3, 7, 9]


def test_the_baseline_scores_the_exact_ne_of_its_constant_prediction():
    train = [_record(np.tile([[9.5, 9.5]], (8, 1))), _record(np.tile([[29.5, 19.5]], (8, 1)))]
    predictor = MeanLayoutPredictor(MeanLayout.from_records(train), 100)
    # mean relative (0.2, 0.3) -> input pixel (19.5, 29.5) at 100 px
    target = torch.tensor([[[19.5, 29.5]] * 8, [[49.5, 69.5]] * 8], dtype=torch.float64)
    category_set = torch.zeros(2, len(CATEGORY_NAMES), dtype=torch.bool)
    category_set[:, 0] = True
    batch = {
        "image": torch.zeros(2, 3, 100, 100),
        "landmarks": target,
        "visible": torch.ones(2, 8, dtype=torch.bool),
        "category": torch.zeros(2, dtype=torch.long),
        "category_set": category_set,
    }
    metrics = run_evaluation(predictor, [batch], torch.device("cpu"))
    expected = (0.0 + np.hypot(0.3, 0.4)) / 2
    assert metrics["ne"]["mean"] == pytest.approx(expected, abs=1e-7)
    assert metrics["top1"] == 1.0  # class 0 is the only (and most frequent) training class


# -- a hand-built DeepFashion dataset: three training garments, one test garment -------------

BBOX = (0, 0, IMAGE_WIDTH - 1, IMAGE_HEIGHT - 1)  # crop window = the whole 64 x 48 image
TRAIN = {  # image -> (category, the same (x, y) for all 8 landmarks)
    "img/Dress_A/img_1.jpg": ("Dress", (10, 6)),
    "img/Dress_B/img_1.jpg": ("Dress", (20, 30)),
    "img/Romper_C/img_1.jpg": ("Romper", (36, 18)),
}
VAL = {"img/Dress_D/img_1.jpg": ("Dress", (30, 30))}
TEST = {"img/Dress_E/img_1.jpg": ("Dress", (40, 40))}


def _list(path: Path, header: str, rows: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{len(rows)}\n{header}\n" + "".join(r + "\n" for r in rows))


def write_known_layout(root: Path, test=TEST) -> Path:
    splits = {**{n: "train" for n in TRAIN}, **{n: "val" for n in VAL}}
    splits |= {n: "test" for n in test}
    items = {**TRAIN, **VAL, **test}
    for name in items:
        write_image(root / "Img" / name)
    kinds = [category_type(i) for i in range(len(CATEGORY_NAMES))]
    _list(root / "Anno/list_category_cloth.txt", "category_name  category_type",
          [f"{c}  {k}" for c, k in zip(CATEGORY_NAMES, kinds, strict=True)])  # fmt: skip
    _list(root / "Anno/list_category_img.txt", "image_name  category_label",
          [f"{n}  {CATEGORY_INDEX[c] + 1}" for n, (c, _) in items.items()])  # fmt: skip
    _list(root / "Anno/list_bbox.txt", "image_name  x_1  y_1  x_2  y_2",
          [f"{n}  " + " ".join(map(str, BBOX)) for n in items])  # fmt: skip
    _list(root / "Anno/list_landmarks.txt", "image_name  clothes_type  variation_type  ...",
          [f"{n}  {FULL_BODY}  1  " + "  ".join([f"0 {x} {y}"] * 8)
           for n, (_, (x, y)) in items.items()])  # fmt: skip
    _list(root / "Anno/list_attr_cloth.txt", "attribute_name  attribute_type",
          [f"attr {i}  1" for i in range(1000)])  # fmt: skip
    _list(root / "Anno/list_attr_img.txt", "image_name  attribute_labels",
          [f"{n}  " + " ".join(["-1"] * 1000) for n in items])  # fmt: skip
    _list(root / "Eval/list_eval_partition.txt", "image_name  evaluation_status",
          [f"{n}  {s}" for n, s in splits.items()])  # fmt: skip
    return root


def _checkpoint_on(tiny_run, root: Path, out: Path) -> Path:
    """tiny_run's best.pt, its config pointing at ``root``, without a stored layout (so the
    evaluation recomputes it from the training split)."""
    state = ckpt.load(tiny_run.run_dir / "best.pt")
    state["config"]["data"]["source"] = str(root)
    state["config"]["data"]["format"] = "deepfashion"
    del state[STATE_KEY]
    return ckpt.save(state, out)


def _expected_ne() -> float:
    mean = np.mean([xy for _, xy in TRAIN.values()], axis=0)
    (x, y) = next(iter(TEST.values()))[1]
    return float(np.hypot((mean[0] - x) / IMAGE_WIDTH, (mean[1] - y) / IMAGE_HEIGHT))


def test_evaluate_prints_the_mean_layout_row_with_the_exact_ne(tiny_run, tmp_path, capsys):
    root = write_known_layout(tmp_path / "data")
    checkpoint = _checkpoint_on(tiny_run, root, tmp_path / "ckpt.pt")
    report = tmp_path / "eval"
    args = ["evaluate", str(checkpoint), "--data", str(root), "--out", str(report)]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert LABEL in printed and "only worth reading where it beats" in " ".join(printed.split())
    assert "3 training images" in " ".join(printed.split())
    baseline = json.loads((report / "metrics.json").read_text())["mean_layout"]
    assert baseline["n_train"] == 3 and baseline["n_images"] == 1
    for name, value in baseline["ne"].items():
        assert value == pytest.approx(_expected_ne(), abs=1e-9), name
    assert baseline["top1"] == 1.0  # Dress: 2 of the 3 training garments
    assert LABEL in (report / "metrics.md").read_text()


def test_the_layout_never_depends_on_the_test_split(tiny_run, tmp_path):
    moved = {"img/Dress_E/img_1.jpg": ("Dress", (5, 5))}
    results = []
    for name, test in (("a", TEST), ("b", moved)):
        root = write_known_layout(tmp_path / name, test)
        checkpoint = _checkpoint_on(tiny_run, root, tmp_path / f"{name}.pt")
        report = tmp_path / f"eval-{name}"
        args = ["evaluate", str(checkpoint), "--data", str(root), "--split", "val"]
        assert cli.main([*args, "--out", str(report)]) == 0
        results.append(json.loads((report / "metrics.json").read_text())["mean_layout"])
    assert results[0]["ne"] == results[1]["ne"]


def test_training_stores_the_layout_of_its_training_split(tiny_run):
    from fashionnet import config as cfg
    from fashionnet.baselines import training_layout

    state = ckpt.load(tiny_run.run_dir / "best.pt")
    stored = MeanLayout.from_state(state[STATE_KEY])
    recomputed = training_layout(cfg.from_dict(state["config"]))
    np.testing.assert_array_equal(stored.positions, recomputed.positions)
    assert stored.n_train == recomputed.n_train
    trained = json.loads((tiny_run.run_dir / "metrics.json").read_text())
    assert trained["mean_layout"]["n_train"] == stored.n_train
    assert LABEL in (tiny_run.run_dir / "metrics.md").read_text()
