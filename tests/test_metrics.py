"""Metrics of SPEC §2.4 on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from refusals import assert_refusal

from fashionnet import metrics
from fashionnet.data.labels import (
    CATEGORY_INDEX,
    CTU_CATEGORY_SETS,
    LANDMARK_NAMES,
    NUM_CATEGORIES,
    category_set_mask,
)


def _batch(landmarks, visible, categories, sets=None, attributes=None):
    n = len(categories)
    if sets is None:
        sets = np.stack(
            [category_set_mask([c]) if c >= 0 else np.zeros(50, bool) for c in categories]
        )
    batch = {
        "landmarks": torch.tensor(landmarks, dtype=torch.float32),
        "visible": torch.tensor(visible, dtype=torch.bool),
        "category": torch.tensor(categories, dtype=torch.long),
        "category_set": torch.from_numpy(np.asarray(sets, dtype=bool)),
    }
    if attributes is not None:
        batch["attributes"] = torch.as_tensor(attributes, dtype=torch.float32)
    assert batch["landmarks"].shape == (n, 8, 2)
    return batch


def test_landmark_errors_normalise_x_by_width_and_y_by_height():
    pred = torch.zeros(1, 2, 2)
    target = torch.tensor([[[3.0, 4.0], [10.0, 0.0]]])
    visible = torch.tensor([[True, False]])
    errors = metrics.landmark_errors(pred, target, visible, width=10, height=20)
    assert errors[0, 0].item() == pytest.approx(math.hypot(0.3, 0.2))
    assert math.isnan(errors[0, 1].item())


def test_ne_averages_visible_only_and_skips_slots_without_visible_landmarks():
    # Input 100 x 100. Slot 0: visible in both samples, errors 0.1 and 0.3 -> 0.2.
    # Slot 1: visible only in sample 0 with error 0.05; sample 1 is off by 50 px but invisible.
    # Slots 2..7: never visible -> None, excluded from the mean.
    target = np.zeros((2, 8, 2))
    pred = np.zeros((2, 8, 2))
    pred[0, 0] = (10, 0)
    pred[1, 0] = (0, 30)
    pred[0, 1] = (3, 4)
    pred[1, 1] = (50, 0)
    visible = np.zeros((2, 8), bool)
    visible[:, 0] = True
    visible[0, 1] = True
    acc = metrics.EvaluationAccumulator(width=100, height=100)
    batch = _batch(target, visible, [0, 1])
    acc.update(torch.tensor(pred), torch.zeros(2, 50), None, batch)
    result = acc.compute()
    assert result["ne"]["collar_left"] == pytest.approx(0.2)
    assert result["ne"]["collar_right"] == pytest.approx(0.05)
    for name in LANDMARK_NAMES[2:]:
        assert result["ne"][name] is None
    assert result["ne"]["mean"] == pytest.approx((0.2 + 0.05) / 2)
    assert result["n_images"] == 2


def test_symmetric_scoring_takes_the_better_of_prediction_and_swapped_prediction():
    target = np.zeros((1, 8, 2))
    target[0, 0] = (10, 50)  # collar left
    target[0, 1] = (90, 50)  # collar right
    pred = target.copy()
    pred[0, [0, 1]] = pred[0, [1, 0]]  # left/right confused, as in a mirrored robot view
    visible = np.zeros((1, 8), bool)
    visible[0, :2] = True
    batch = _batch(target, visible, [0])
    plain = metrics.EvaluationAccumulator(width=100, height=100)
    symmetric = metrics.EvaluationAccumulator(width=100, height=100, symmetric=True)
    for acc in (plain, symmetric):
        acc.update(torch.tensor(pred), torch.zeros(1, 50), None, batch)
    assert plain.compute()["ne"]["mean"] == pytest.approx(0.8)
    assert symmetric.compute()["ne"]["mean"] == pytest.approx(0.0)
    assert symmetric.compute()["symmetric"] is True


def test_topk_hits_hand_computed():
    logits = torch.tensor([[0.0, 3.0, 2.0, 1.0], [5.0, 4.0, 3.0, 2.0]])
    sets = torch.tensor([[False, False, False, True], [False, True, False, False]])
    hits = metrics.topk_hits(logits, sets, ks=(1, 2, 3))
    # sample 0: ranking 1, 2, 3, 0 -> class 3 is third; sample 1: ranking 0, 1 -> second.
    assert hits.tolist() == [[False, False, True], [False, True, True]]


def test_masking_removes_classes_outside_the_target_mapping():
    logits = torch.tensor([[9.0, 3.0, 2.0, 1.0]])
    sets = torch.tensor([[False, False, True, False]])
    allowed = torch.tensor([False, True, True, False])
    # Unmasked, class 0 then 1 lead; masked to {1, 2}, class 2 is second.
    assert metrics.topk_hits(logits, sets, ks=(1, 2)).tolist() == [[False, False]]
    assert metrics.topk_hits(logits, sets, ks=(1, 2), allowed=allowed).tolist() == [[False, True]]


def test_masked_cross_dataset_accuracy_with_ctu_sets_and_unscored_towels():
    tee, sweater, dress = (CATEGORY_INDEX[n] for n in ("Tee", "Sweater", "Dress"))
    sets = np.stack(
        [
            category_set_mask(CTU_CATEGORY_SETS["tshirt-long"]),  # Cardigan, Sweater, Tee
            category_set_mask(CTU_CATEGORY_SETS["tshirt"]),  # Tee
            category_set_mask(CTU_CATEGORY_SETS["towel"]),  # empty: not scored
        ]
    )
    logits = torch.full((3, NUM_CATEGORIES), -5.0)
    logits[0, dress] = 9.0  # Dress is not in CTU's mapping: masked away ...
    logits[0, sweater] = 8.0  # ... so Sweater is top-1: right for tshirt-long
    logits[1, sweater] = 8.0  # Sweater top-1 for a tshirt: wrong at top-1
    logits[1, tee] = 7.0  # Tee second: right at top-3
    logits[2, tee] = 9.0
    batch = _batch(np.zeros((3, 8, 2)), np.zeros((3, 8), bool), [-1, -1, -1], sets)
    allowed = torch.from_numpy(category_set_mask(set().union(*CTU_CATEGORY_SETS.values())))
    acc = metrics.EvaluationAccumulator(width=64, height=64, allowed=allowed)
    acc.update(torch.zeros(3, 8, 2), logits, None, batch)
    result = acc.compute()
    assert result["n_images"] == 3
    assert result["n_scored"] == 2
    assert result["top1"] == pytest.approx(0.5)
    assert result["top3"] == pytest.approx(1.0)
    assert result["per_class"] == {
        "tshirt": {"n": 1, "top1": 0.0, "top3": 1.0},
        "tshirt-long": {"n": 1, "top1": 1.0, "top3": 1.0},
    }
    assert "Dress" not in result["masked_classes"]
    assert all(v is None for k, v in result["ne"].items())


def test_dataset_mask_is_the_union_of_the_seen_sets():
    logits = torch.zeros(2, NUM_CATEGORIES)
    logits[:, 0] = 10.0  # class 0 never occurs in the data
    logits[:, 1] = 5.0
    batch = _batch(np.zeros((2, 8, 2)), np.zeros((2, 8), bool), [1, 2])
    acc = metrics.EvaluationAccumulator(width=32, height=32, allowed="dataset")
    acc.update(torch.zeros(2, 8, 2), logits, None, batch)
    result = acc.compute()
    assert result["masked_classes"] == ["Blazer", "Blouse"]
    assert result["top1"] == pytest.approx(0.5)  # sample 0 (Blazer) right, sample 1 wrong
    assert result["top3"] == pytest.approx(1.0)
    unmasked = metrics.EvaluationAccumulator(width=32, height=32)
    unmasked.update(torch.zeros(2, 8, 2), logits, None, batch)
    assert unmasked.compute()["top1"] == 0.0


def test_attribute_recall_is_hits_over_positives_summed_over_images():
    logits = torch.tensor(
        [
            [5.0, 4.0, 3.0, 2.0, 1.0, 0.0],
            [0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        ]
    )
    labels = torch.tensor(
        [
            [1, 0, 0, 1, 0, 1],  # top-3 = {0,1,2}: 1 hit of 3; top-5 adds 3: 2 hits
            [1, 0, 0, 0, 0, 0],  # top-3 = {5,4,3}: 0 of 1; top-5 = {5..1}: 0
            [-1, -1, -1, -1, -1, -1],  # unlabelled: not scored
        ],
        dtype=torch.float32,
    )
    hits, positives = metrics.attribute_hits(logits, labels)
    assert hits[:2].tolist() == [[1, 2], [0, 0]]
    assert positives.tolist() == [3, 1, 0]
    batch = _batch(np.zeros((3, 8, 2)), np.zeros((3, 8), bool), [0, 0, 0], attributes=labels)
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(3, 8, 2), torch.zeros(3, 50), logits, batch)
    result = acc.compute()
    assert result["attr_recall@3"] == pytest.approx(1 / 4)
    assert result["attr_recall@5"] == pytest.approx(2 / 4)


def test_no_attribute_keys_without_attribute_labels():
    batch = _batch(np.zeros((1, 8, 2)), np.zeros((1, 8), bool), [0], attributes=-np.ones((1, 1000)))
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(1, 8, 2), torch.zeros(1, 50), torch.zeros(1, 1000), batch)
    assert "attr_recall@3" not in acc.compute()


def test_merge_of_split_states_equals_one_pass():
    rng = np.random.default_rng(0)
    target = rng.uniform(0, 64, (6, 8, 2))
    pred = rng.uniform(0, 64, (6, 8, 2))
    visible = rng.random((6, 8)) > 0.3
    logits = torch.from_numpy(rng.normal(size=(6, 50)))
    batch = _batch(target, visible, [0, 3, 5, 17, 25, 40])
    whole = metrics.EvaluationAccumulator(width=64, height=64)
    whole.update(torch.from_numpy(pred), logits, None, batch)
    parts = []
    for rows in (slice(0, 2), slice(2, 6)):
        part = metrics.EvaluationAccumulator(width=64, height=64)
        sub = {k: v[rows] for k, v in batch.items()}
        part.update(torch.from_numpy(pred[rows]), logits[rows], None, sub)
        parts.append(part.state())
    merged = metrics.EvaluationAccumulator(width=64, height=64)
    merged.merge(parts)
    assert merged.compute() == whole.compute()


def test_report_prints_the_paper_tables():
    batch = _batch(np.zeros((1, 8, 2)), np.ones((1, 8), bool), [CATEGORY_INDEX["Tee"]])
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(1, 8, 2), torch.zeros(1, 50), None, batch)
    text = metrics.report(acc.compute(), label="Ours")
    assert "| Method | L.Collar | R.Collar |" in text
    assert "| Ours | 0.0000 |" in text
    assert "Tee top-1" in text and "Overall top-3" in text
    assert text.count("\n| Ours |") == 3 and "Model" not in text  # the label in every table
    plain = metrics.report(acc.compute(), label="Ours", fmt="plain")
    assert "L.Hem" in plain and "Model" not in plain
    assert [line.split()[0] for line in plain.splitlines() if "0.00" in line] == ["Ours"] * 3


def test_report_plain_is_a_fixed_width_table_and_markdown_the_default():
    batch = _batch(np.zeros((1, 8, 2)), np.ones((1, 8), bool), [CATEGORY_INDEX["Tee"]])
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(1, 8, 2), torch.zeros(1, 50), None, batch)
    result = acc.compute()
    plain = metrics.report(result, label="Ours", fmt="plain")
    assert "|" not in plain and "###" not in plain
    assert plain.startswith("Landmarks (normalised error)\n\n")
    table = plain.split("\n\n")[1].splitlines()
    assert set(table[1]) == {"-"} and len(table[1]) == len(table[0]) == len(table[2])
    assert table[2].split()[:2] == ["Ours", "0.0000"]
    assert metrics.report(result, label="Ours") == metrics.report(result, "Ours", "markdown")
    assert metrics.report(result, label="Ours").startswith("### Landmarks (normalised error)")


def test_an_empty_accumulator_scores_nothing():
    result = metrics.EvaluationAccumulator(width=32, height=32).compute()
    assert result["n_images"] == 0 and result["n_scored"] == 0
    assert result["ne"] == {**dict.fromkeys(LANDMARK_NAMES), "mean": None}


def test_bad_inputs_raise_with_the_value_seen():
    with pytest.raises(ValueError, match="same"):
        metrics.landmark_errors(torch.zeros(1, 8, 2), torch.zeros(1, 7, 2), torch.ones(1, 8), 8, 8)
    with pytest.raises(TypeError, match="list"):
        metrics.topk_hits([[1.0]], torch.ones(1, 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="allowed"):
        metrics.topk_hits(
            torch.zeros(1, 3), torch.ones(1, 3, dtype=torch.bool), allowed=torch.zeros(3)
        )


def test_merge_accepts_a_process_that_saw_no_samples():
    # a DDP rank whose validation shard is empty contributes empty arrays
    batch = _batch(np.zeros((2, 8, 2)), np.ones((2, 8), bool), [0, 1])
    seen = metrics.EvaluationAccumulator(width=32, height=32, symmetric=True)
    seen.update(torch.ones(2, 8, 2), torch.zeros(2, 50), None, batch)
    empty = metrics.EvaluationAccumulator(width=32, height=32, symmetric=True)
    merged = metrics.EvaluationAccumulator(width=32, height=32, symmetric=True)
    merged.merge([empty.state(), seen.state()])
    assert merged.compute() == seen.compute()
    assert merged.compute()["ne"]["mean"] == pytest.approx(2**0.5 / 32)


def test_per_class_rows_follow_the_category_order_not_the_alphabet():
    # Seen first: Dress, Jeans, Tee; the table lists DeepFashion's order (upper, lower and
    # full-body garments: Tee, Jeans, Dress), not the alphabet's.
    names = ("Dress", "Jeans", "Tee")
    batch = _batch(np.zeros((3, 8, 2)), np.zeros((3, 8), bool), [CATEGORY_INDEX[n] for n in names])
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(3, 8, 2), torch.zeros(3, NUM_CATEGORIES), None, batch)
    order = sorted(names, key=CATEGORY_INDEX.__getitem__)
    assert order != sorted(names)  # the two orders differ here
    assert list(acc.compute()["per_class"]) == order


def test_dataset_mask_without_any_labelled_class_scores_nothing():
    # Only towels (empty category sets): no class mask, no top-k, but the landmarks count.
    batch = _batch(np.zeros((2, 8, 2)), np.ones((2, 8), bool), [-1, -1], np.zeros((2, 50), bool))
    acc = metrics.EvaluationAccumulator(width=32, height=32, allowed="dataset")
    acc.update(torch.zeros(2, 8, 2), torch.zeros(2, NUM_CATEGORIES), None, batch)
    result = acc.compute()
    assert result["masked_classes"] is None
    assert result["n_scored"] == 0 and result["top1"] is None
    assert result["ne"]["mean"] == 0.0


@pytest.mark.parametrize(("width", "height"), [(0, 8), (8, 0), (-1, 8)])
def test_landmark_errors_need_a_positive_input_size(width, height):
    points, visible = torch.zeros(1, 8, 2), torch.ones(1, 8)
    with pytest.raises(ValueError, match=f"{width!r}, {height!r}"):
        metrics.landmark_errors(points, points, visible, width, height)


def test_markdown_report_has_the_default_label_and_github_table_rules():
    batch = _batch(np.zeros((1, 8, 2)), np.ones((1, 8), bool), [CATEGORY_INDEX["Tee"]])
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(1, 8, 2), torch.zeros(1, 50), None, batch)
    text = metrics.report(acc.compute())
    assert "| Method | top-1 | top-3 | top-5 | images |\n|---|---|---|---|---|\n| Model |" in text
    assert "\n|---|---|---|---|---|---|---|---|---|---|\n| Model | 0.0000 |" in text
    tables = (metrics.landmark_table, metrics.category_table, metrics.summary_table)
    assert [table(acc.compute())[1][0] for table in tables] == ["Model"] * 3


_P, _V = torch.zeros(1, 8, 2), torch.ones(1, 8, dtype=torch.bool)
_SETS = torch.ones(1, 3, dtype=torch.bool)
MESSAGE_CASES = [
    (
        lambda: metrics.landmark_errors([[0.0]], _P, _V, 8, 8),
        TypeError,
        "pred must be a torch tensor or numpy array, got list",
    ),
    (
        lambda: metrics.landmark_errors(torch.zeros(8, 2), _P, _V, 8, 8),
        ValueError,
        "pred must have 3 dimensions, got shape (8, 2)",
    ),
    (
        lambda: metrics.landmark_errors(_P, torch.zeros(8, 2), _V, 8, 8),
        ValueError,
        "target must have 3 dimensions, got shape (8, 2)",
    ),
    (
        lambda: metrics.landmark_errors(_P, _P, torch.ones(8), 8, 8),
        ValueError,
        "visible must have 2 dimensions, got shape (8,)",
    ),
    (
        lambda: metrics.landmark_errors(_P, torch.zeros(1, 7, 2), _V, 8, 8),
        ValueError,
        "pred and target must have the same (N, K, 2) shape, got (1, 8, 2) and (1, 7, 2)",
    ),
    (
        lambda: metrics.landmark_errors(torch.zeros(1, 8, 3), torch.zeros(1, 8, 3), _V, 8, 8),
        ValueError,
        "pred and target must have the same (N, K, 2) shape, got (1, 8, 3) and (1, 8, 3)",
    ),
    (
        lambda: metrics.landmark_errors(_P, _P, torch.ones(1, 7), 8, 8),
        ValueError,
        "visible must have shape (1, 8), got torch.Size([1, 7])",
    ),
    (
        lambda: metrics.landmark_errors(_P, _P, _V, 8, -2),
        ValueError,
        "width and height must be > 0, got 8, -2",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(3), _SETS),
        ValueError,
        "logits must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(1, 3), torch.ones(3)),
        ValueError,
        "category_set must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(1, 3), torch.ones(1, 4)),
        ValueError,
        "category_set must have shape (1, 3), got (1, 4)",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(1, 3), _SETS, allowed=torch.ones(1, 3)),
        ValueError,
        "allowed must have 1 dimensions, got shape (1, 3)",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(1, 3), _SETS, allowed=torch.ones(4)),
        ValueError,
        "allowed must be a non-empty (3,) mask",
    ),
    (
        lambda: metrics.topk_hits(torch.zeros(1, 3), _SETS, allowed=torch.zeros(3)),
        ValueError,
        "allowed must be a non-empty (3,) mask",
    ),
    (
        lambda: metrics.attribute_hits(torch.zeros(3), torch.zeros(1, 3)),
        ValueError,
        "logits must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: metrics.attribute_hits(torch.zeros(1, 3), torch.zeros(3)),
        ValueError,
        "attributes must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: metrics.attribute_hits(torch.zeros(1, 3), torch.zeros(1, 2)),
        ValueError,
        "attributes must have shape (1, 3), got (1, 2)",
    ),
    (
        lambda: metrics.EvaluationAccumulator(width=8, height=8, allowed="all"),
        ValueError,
        "allowed must be None, a mask or 'dataset', got 'all'",
    ),
    (
        lambda: metrics.EvaluationAccumulator(width=8, height=8, allowed=torch.ones(2, 2)),
        ValueError,
        "allowed must have 1 dimensions, got shape (2, 2)",
    ),
    (
        lambda: metrics.EvaluationAccumulator(width=0, height=8),
        ValueError,
        "width must be an int >= 1, got 0",
    ),
    (
        lambda: metrics.EvaluationAccumulator(width=8, height=2.0),
        ValueError,
        "height must be an int >= 1, got 2.0",
    ),
]


@pytest.mark.parametrize(("call", "kind", "message"), MESSAGE_CASES)
def test_every_refusal_names_the_argument_and_what_it_got(call, kind, message):
    assert_refusal(call, kind, message)


@pytest.mark.parametrize(
    ("key", "bad", "message"),
    [
        (
            "category_logits",
            torch.zeros(2),
            "category_logits must have 2 dimensions, got shape (2,)",
        ),
        (
            "category_set",
            torch.ones(2, dtype=torch.bool),
            "category_set must have 2 dimensions, got shape (2,)",
        ),
        (
            "category",
            torch.zeros(2, 1, dtype=torch.long),
            "category must have 1 dimensions, got shape (2, 1)",
        ),
        ("attributes", torch.zeros(2), "attributes must have 2 dimensions, got shape (2,)"),
    ],
)
def test_update_names_the_batch_key_or_prediction_of_a_wrong_rank(key, bad, message):
    batch = _batch(np.zeros((2, 8, 2)), np.ones((2, 8), bool), [0, 1])
    batch["attributes"] = torch.zeros(2, 4)
    logits = torch.zeros(2, NUM_CATEGORIES)
    if key == "category_logits":
        logits = bad
    else:
        batch[key] = bad
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    with pytest.raises(ValueError) as error:
        acc.update(torch.zeros(2, 8, 2), logits, torch.zeros(2, 4), batch)
    assert str(error.value) == message


def test_numpy_inputs_score_as_the_same_tensors():
    rng = np.random.default_rng(3)
    pred, target = rng.uniform(0, 32, (4, 8, 2)), rng.uniform(0, 32, (4, 8, 2))
    visible = rng.random((4, 8)) < 0.7
    from_numpy = metrics.landmark_errors(pred, target, visible, 32, 24)
    from_torch = metrics.landmark_errors(
        torch.from_numpy(pred), torch.from_numpy(target), torch.from_numpy(visible), 32, 24
    )
    torch.testing.assert_close(from_numpy, from_torch, equal_nan=True)
    logits, sets = rng.normal(size=(4, 6)), rng.random((4, 6)) < 0.3
    assert torch.equal(
        metrics.topk_hits(logits, sets),
        metrics.topk_hits(torch.from_numpy(logits), torch.from_numpy(sets)),
    )


def test_a_one_pixel_input_is_accepted():
    acc = metrics.EvaluationAccumulator(width=1, height=1)
    assert (acc.width, acc.height) == (1, 1)
    errors = metrics.landmark_errors(
        torch.ones(1, 8, 2), torch.zeros(1, 8, 2), torch.ones(1, 8), 1, 1
    )
    torch.testing.assert_close(errors, torch.full((1, 8), 2**0.5, dtype=torch.float64))


def test_tables_show_ne_to_4_decimals_and_accuracies_in_percent_to_2():
    ne = dict(
        zip(LANDMARK_NAMES, (0.01, 0.02, None, 0.04, 0.05, 0.06, 0.07, 0.123456), strict=True)
    )
    result = {
        "ne": {**ne, "mean": 0.0532},
        "top1": 0.5, "top3": 0.75, "top5": 1.0, "attr_recall@3": 0.25, "attr_recall@5": 1 / 3,
        "n_images": 4,
        "per_class": {"Tee": {"n": 3, "top1": 2 / 3, "top3": 1.0},
                      "Dress": {"n": 1, "top1": 0.0, "top3": None}},
    }  # fmt: skip
    assert metrics.landmark_table(result, "M")[1] == [
        "M", "0.0100", "0.0200", "n/a", "0.0400", "0.0500", "0.0600", "0.0700", "0.1235", "0.0532",
    ]  # fmt: skip
    assert metrics.category_table(result, "M") == [
        ["Method", "Tee top-1", "Tee top-3", "Dress top-1", "Dress top-3", "Overall top-1",
         "Overall top-3"],
        ["M", "66.67", "100.00", "0.00", "n/a", "50.00", "75.00"],
    ]  # fmt: skip
    assert metrics.summary_table(result, "M") == [
        ["Method", "top-1", "top-3", "top-5", "attr recall@3", "attr recall@5", "images"],
        ["M", "50.00", "75.00", "100.00", "25.00", "33.33", "4"],
    ]


def test_tied_logits_rank_the_lower_class_first():
    """A constant model (every logit equal) is scored deterministically: ties go to the lower
    class index, so its top-k is classes 0..k-1."""
    sets = torch.zeros(3, NUM_CATEGORIES, dtype=torch.bool)
    sets[0, 0] = sets[1, 2] = sets[2, 7] = True
    hits = metrics.topk_hits(torch.zeros(3, NUM_CATEGORIES), sets)
    assert hits.tolist() == [[True, True, True], [False, True, True], [False, False, False]]
    attributes = torch.zeros(2, 40)
    attributes[0, 1] = attributes[1, 30] = 1
    found, positives = metrics.attribute_hits(torch.zeros(2, 40), attributes)
    assert found.tolist() == [[1, 1], [0, 0]] and positives.tolist() == [1, 1]


def test_an_empty_state_has_the_dtypes_of_a_filled_one():
    """A rank that saw no samples gathers arrays of the same dtypes, so concatenating the
    ranks' states never promotes counts or flags to floats."""
    batch = _batch(np.zeros((2, 8, 2)), np.ones((2, 8), bool), [0, 1], attributes=np.ones((2, 5)))
    filled = metrics.EvaluationAccumulator(width=32, height=32, symmetric=True)
    filled.update(torch.zeros(2, 8, 2), torch.zeros(2, NUM_CATEGORIES), torch.zeros(2, 5), batch)
    empty = metrics.EvaluationAccumulator(width=32, height=32, symmetric=True).state()
    for key, value in filled.state().items():
        if isinstance(value, torch.Tensor):
            assert empty[key].dtype == value.dtype, key
            assert empty[key].shape[1:] == value.shape[1:] and len(empty[key]) == 0, key


def test_report_sections_are_titled_and_end_with_one_newline():
    batch = _batch(np.zeros((1, 8, 2)), np.ones((1, 8), bool), [CATEGORY_INDEX["Tee"]])
    acc = metrics.EvaluationAccumulator(width=32, height=32)
    acc.update(torch.zeros(1, 8, 2), torch.zeros(1, 50), None, batch)
    for fmt, prefix, start in (("markdown", "### ", "|"), ("plain", "", "Method")):
        text = metrics.report(acc.compute(), fmt=fmt)
        titles = ["Landmarks (normalised error)", "Categories (accuracy %, per class)", "Summary"]
        assert text.split("\n\n")[0::2] == [prefix + title for title in titles], fmt
        assert text.startswith(f"{prefix}Landmarks (normalised error)\n\n{start}"), fmt
        assert text.endswith(("| 1 |\n", "  1\n")) and not text.endswith("\n\n"), fmt


def test_symmetric_scoring_chooses_per_sample_even_with_one_visible_landmark():
    """Sample 0 is right as predicted (2 visible); sample 1, with only its left collar
    visible, has left and right confused: only sample 1 is scored swapped."""
    target = np.zeros((2, 8, 2))
    target[:, 0], target[:, 1] = (10, 50), (90, 50)
    pred = target.copy()
    pred[0, 0] += (1, 0)
    pred[1, [0, 1]] = pred[1, [1, 0]]
    visible = np.zeros((2, 8), bool)
    visible[0, :2] = visible[1, 0] = True
    acc = metrics.EvaluationAccumulator(width=100, height=100, symmetric=True)
    acc.update(torch.tensor(pred), torch.zeros(2, 50), None, _batch(target, visible, [0, 1]))
    ne = acc.compute()["ne"]
    assert ne[LANDMARK_NAMES[0]] == pytest.approx(0.005) and ne[LANDMARK_NAMES[1]] == 0.0
    assert ne["mean"] == pytest.approx(0.0025)
