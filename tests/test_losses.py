"""Losses (fashionnet.losses): masked heatmap MSE, category cross-entropy, positive-weighted
attribute BCE, and their terms with the counts the trainer reduces over processes."""

import math

import pytest
import torch
from refusals import assert_refusal

from fashionnet.heatmaps import gaussian_heatmaps_torch
from fashionnet.losses import (
    DEFAULT_POS_WEIGHT,
    IGNORE_CATEGORY,
    TERMS,
    FashionNetLoss,
    attribute_loss,
    attribute_pos_weight,
    attribute_term,
    category_loss,
    heatmap_loss,
)


def test_heatmap_loss_ignores_invisible_landmarks():
    target = torch.zeros(2, 3, 4, 4)
    pred = torch.zeros(2, 3, 4, 4)
    pred[0, 1] = 1.0  # wildly wrong, but invisible
    visible = torch.tensor([[True, False, True], [True, True, False]])
    assert heatmap_loss(pred, target, visible).item() == 0.0
    pred[1, 1] = 0.5  # visible: squared error 0.25 on one of four visible maps
    assert heatmap_loss(pred, target, visible).item() == pytest.approx(0.25 / 4)


def test_heatmap_loss_all_invisible_is_zero_with_finite_gradient():
    pred = torch.rand(2, 8, 4, 4, requires_grad=True)
    target = torch.full((2, 8, 4, 4), float("nan"))
    loss = heatmap_loss(pred, target, torch.zeros(2, 8, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0.0
    assert torch.isfinite(pred.grad).all() and not pred.grad.any()


def test_category_loss_matches_cross_entropy_and_ignores_minus_one():
    logits = torch.randn(3, 5)
    target = torch.tensor([2, -1, 4])
    expected = torch.nn.functional.cross_entropy(logits[[0, 2]], target[[0, 2]])
    torch.testing.assert_close(category_loss(logits, target), expected)
    none = category_loss(logits.requires_grad_(), torch.full((3,), -1))
    none.backward()
    assert none.item() == 0.0 and torch.isfinite(logits.grad).all()


def test_attribute_loss_weights_positives_and_skips_unlabelled_rows():
    logits = torch.zeros(2, 3)
    target = torch.tensor([[1.0, 0.0, 0.0], [-1.0, -1.0, -1.0]])
    log2 = math.log(2.0)
    assert attribute_loss(logits, target, pos_weight=1.0).item() == pytest.approx(log2)
    # one positive of three labelled entries, weighted 10
    assert attribute_loss(logits, target, pos_weight=10.0).item() == pytest.approx(
        (10 * log2 + 2 * log2) / 3
    )
    unlabelled = attribute_loss(logits, torch.full((2, 3), -1.0))
    assert unlabelled.item() == 0.0


def test_attribute_pos_weight_from_frequencies():
    labels = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1, -1, -1]])
    weight = attribute_pos_weight(labels, max_weight=50.0)
    torch.testing.assert_close(weight, torch.tensor([1.0, 2.0, 50.0]))


def batch_of(size, visible):
    landmarks = torch.rand(size, 8, 2) * 15
    return {
        "landmarks": landmarks,
        "visible": visible,
        "heatmaps": gaussian_heatmaps_torch(landmarks, visible, 16, 16, 2.0),
        "category": torch.randint(0, 50, (size,)),
        "attributes": (torch.rand(size, 1000) > 0.9).float(),
    }


def model_outputs(size):
    return {
        "heatmaps": torch.rand(size, 8, 16, 16, requires_grad=True),
        "category": torch.randn(size, 50, requires_grad=True),
        "attributes": torch.randn(size, 1000, requires_grad=True),
    }


@pytest.mark.parametrize("size", [1, 3])
@pytest.mark.parametrize("any_visible", [True, False])
def test_total_loss_is_finite_on_edge_cases(size, any_visible):
    visible = torch.full((size, 8), any_visible)
    outputs = model_outputs(size)
    parts = FashionNetLoss(heatmap_weight=2.0, attribute_weight=0.5)(
        outputs, batch_of(size, visible)
    )
    assert set(parts) == {"total", "heatmap", "category", "attributes"}
    expected = 2.0 * parts["heatmap"] + parts["category"] + 0.5 * parts["attributes"]
    torch.testing.assert_close(parts["total"], expected)
    parts["total"].backward()
    for value in outputs.values():
        assert torch.isfinite(value.grad).all()
    assert (parts["heatmap"].item() == 0.0) is (not any_visible)


def test_targets_are_rendered_when_the_batch_has_no_heatmaps():
    visible = torch.ones(2, 8, dtype=torch.bool)
    batch = batch_of(2, visible)
    outputs = model_outputs(2)
    with_maps = FashionNetLoss(heatmap_sigma=2.0)(outputs, batch)
    del batch["heatmaps"]
    rendered = FashionNetLoss(heatmap_sigma=2.0)(outputs, batch)
    torch.testing.assert_close(rendered["heatmap"], with_maps["heatmap"])


def test_terms_are_the_parts_with_their_counts_and_combine_across_shards():
    torch.manual_seed(0)
    visible = torch.rand(6, 8) > 0.4
    batch = batch_of(6, visible)
    batch["category"][1] = IGNORE_CATEGORY
    batch["attributes"][2] = -1.0
    outputs = model_outputs(6)
    criterion = FashionNetLoss()
    losses, counts = criterion.terms(outputs, batch)
    parts = criterion(outputs, batch)
    torch.testing.assert_close(losses, torch.stack([parts[name] for name in TERMS]))
    assert counts.tolist() == [visible.sum().item(), 5, 5 * 1000]
    # what the trainer does over processes: sum of (loss x count) / global count
    halves = [slice(0, 2), slice(2, 6)]
    shard_terms = [
        criterion.terms({k: v[h] for k, v in outputs.items()}, {k: v[h] for k, v in batch.items()})
        for h in halves
    ]
    total_counts = sum(c for _, c in shard_terms)
    combined = sum(loss * c for loss, c in shard_terms) / total_counts
    torch.testing.assert_close(combined, losses)
    only_heatmap, heatmap_counts = criterion.terms(outputs, batch, ("heatmap",))
    assert only_heatmap[1:].tolist() == [0.0, 0.0] and heatmap_counts[1:].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="names"):
        criterion.terms(outputs, batch, ("landmarks",))


def test_bad_arguments():
    with pytest.raises(ValueError, match="category_weight"):
        FashionNetLoss(category_weight=-1.0)
    with pytest.raises(ValueError, match="heatmap_sigma"):
        FashionNetLoss(heatmap_sigma=0.0)
    with pytest.raises(ValueError, match="visible"):
        heatmap_loss(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3, 3), torch.ones(1, 3))
    with pytest.raises(TypeError, match="logits"):
        category_loss([0.0], torch.zeros(1))


def test_term_shape_errors_name_the_argument_and_the_shapes():
    with pytest.raises(ValueError, match=r"^pred must have 4 dimensions, got shape \(2, 3, 3\)$"):
        heatmap_loss(torch.zeros(2, 3, 3), torch.zeros(1, 2, 3, 3), torch.ones(1, 2))
    with pytest.raises(ValueError, match=r"^target must have 4 dimensions, got shape \(1, 2, 3\)$"):
        heatmap_loss(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3), torch.ones(1, 2))
    with pytest.raises(ValueError, match="^target has 3 rows, logits 2$"):
        category_loss(torch.zeros(2, 3), torch.zeros(3))


def test_attribute_term_of_mismatched_shapes_names_both():
    with pytest.raises(ValueError, match=r"logits \(2, 3\) and target \(2, 4\) differ"):
        attribute_term(torch.zeros(2, 3), torch.zeros(2, 4))


_MAPS, _SHOWN = torch.zeros(1, 2, 3, 3), torch.ones(1, 2)
MESSAGE_CASES = [
    (
        lambda: heatmap_loss([0.0], _MAPS, _SHOWN),
        TypeError,
        "pred must be a torch tensor, got list",
    ),
    (
        lambda: heatmap_loss(_MAPS, 0.0, _SHOWN),
        TypeError,
        "target must be a torch tensor, got float",
    ),
    (
        lambda: heatmap_loss(_MAPS, _MAPS, torch.ones(2)),
        ValueError,
        "visible must have 2 dimensions, got shape (2,)",
    ),
    (
        lambda: heatmap_loss(_MAPS, torch.zeros(1, 2, 3, 4), _SHOWN),
        ValueError,
        "pred (1, 2, 3, 3) and target (1, 2, 3, 4) differ",
    ),
    (
        lambda: heatmap_loss(_MAPS, _MAPS, torch.ones(2, 1)),
        ValueError,
        "visible must have shape (1, 2), got (2, 1)",
    ),
    (
        lambda: category_loss(torch.zeros(2), torch.zeros(2)),
        ValueError,
        "logits must have 2 dimensions, got shape (2,)",
    ),
    (
        lambda: category_loss(torch.zeros(2, 3), torch.zeros(2, 1)),
        ValueError,
        "target must have 1 dimensions, got shape (2, 1)",
    ),
    (
        lambda: attribute_pos_weight(torch.zeros(3)),
        ValueError,
        "attributes must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: attribute_loss(torch.zeros(2, 3), torch.zeros(3)),
        ValueError,
        "target must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: attribute_loss(torch.zeros(3), torch.zeros(2, 3)),
        ValueError,
        "logits must have 2 dimensions, got shape (3,)",
    ),
    (
        lambda: FashionNetLoss(heatmap_weight=-0.5),
        ValueError,
        "heatmap_weight must be finite and >= 0, got -0.5",
    ),
    (
        lambda: FashionNetLoss(category_weight=float("nan")),
        ValueError,
        "category_weight must be finite, got nan",
    ),
    (
        lambda: FashionNetLoss(attribute_weight=-1),
        ValueError,
        "attribute_weight must be finite and >= 0, got -1",
    ),
    (
        lambda: FashionNetLoss(heatmap_sigma=0),
        ValueError,
        "heatmap_sigma must be finite and > 0, got 0",
    ),
    (
        lambda: FashionNetLoss(heatmap_weight="1"),
        TypeError,
        "heatmap_weight must be a number, got str '1'",
    ),
]


@pytest.mark.parametrize(("call", "kind", "message"), MESSAGE_CASES)
def test_every_refusal_names_the_argument_and_what_it_got(call, kind, message):
    assert_refusal(call, kind, message)


def test_terms_refuses_unknown_names_listing_the_known_ones():
    outputs = {"heatmaps": torch.zeros(1, 8, 4, 4)}
    with pytest.raises(ValueError) as error:
        FashionNetLoss().terms(outputs, {}, ("heatmap", "landmarks"))
    assert str(error.value) == (
        "names must be a subset of ('heatmap', 'category', 'attributes'), "
        "got ['heatmap', 'landmarks']"
    )


def test_default_weights_are_one_and_each_weight_scales_its_own_term():
    torch.manual_seed(0)
    outputs = {
        "heatmaps": torch.rand(2, 8, 4, 4),
        "category": torch.randn(2, 5),
        "attributes": torch.randn(2, 3),
    }
    batch = {
        "heatmaps": torch.rand(2, 8, 4, 4),
        "visible": torch.ones(2, 8),
        "category": torch.tensor([1, 4]),
        "attributes": torch.tensor([[1.0, 0, 0], [0, 1, 0]]),
    }
    parts = FashionNetLoss()(outputs, batch)
    assert parts["total"] == pytest.approx(
        float(parts["heatmap"] + parts["category"] + parts["attributes"]), rel=1e-6
    )
    weighted = FashionNetLoss(heatmap_weight=2.0, category_weight=3.0, attribute_weight=0.5)(
        outputs, batch
    )
    expected = 2 * parts["heatmap"] + 3 * parts["category"] + 0.5 * parts["attributes"]
    assert float(weighted["total"]) == pytest.approx(float(expected), rel=1e-6)
    criterion = FashionNetLoss(attribute_pos_weight=3.0)
    assert criterion.attribute_pos_weight.dtype == torch.float32
    assert float(criterion(outputs, batch)["attributes"]) == pytest.approx(
        float(attribute_loss(outputs["attributes"], batch["attributes"], 3.0)), rel=1e-6
    )
    assert float(parts["attributes"]) == pytest.approx(
        float(attribute_loss(outputs["attributes"], batch["attributes"], DEFAULT_POS_WEIGHT)),
        rel=1e-6,
    )


def test_zero_weights_are_accepted_and_drop_their_term():
    outputs = {"heatmaps": torch.rand(1, 8, 4, 4), "category": torch.randn(1, 5),
               "attributes": torch.randn(1, 3)}  # fmt: skip
    batch = {"heatmaps": torch.rand(1, 8, 4, 4), "visible": torch.ones(1, 8),
             "category": torch.tensor([2]), "attributes": torch.tensor([[1.0, 0, 1]])}  # fmt: skip
    parts = FashionNetLoss(heatmap_weight=0, category_weight=0, attribute_weight=1)(outputs, batch)
    assert float(parts["total"]) == float(parts["attributes"]) and float(parts["heatmap"]) > 0
    assert FashionNetLoss(heatmap_sigma=1e-9).heatmap_sigma == 1e-9


def test_pos_weight_is_clipped_at_max_weight_100_by_default():
    labels = torch.zeros(300, 3)
    labels[0, 0] = 1  # 299 negatives per positive
    labels[:150, 1] = 1  # balanced; attribute 2 is never positive
    assert attribute_pos_weight(labels).tolist() == [100.0, 1.0, 100.0]
    assert attribute_pos_weight(labels, max_weight=50.0).tolist() == [50.0, 1.0, 50.0]


def test_one_labelled_entry_is_its_own_mean():
    logits, target = torch.tensor([[0.3, -2.0]]), torch.tensor([[1.0, -1.0]])
    term = attribute_term(logits, target, pos_weight=1.0)
    assert int(term.count) == 1
    assert float(term.loss) == pytest.approx(math.log1p(math.exp(-0.3)), rel=1e-6)


def test_heatmap_loss_is_the_mean_squared_difference_over_visible_maps():
    pred = torch.arange(2 * 3 * 2 * 2, dtype=torch.float32).reshape(2, 3, 2, 2) / 10
    target = torch.full((2, 3, 2, 2), 0.5)
    visible = torch.tensor([[True, False, False], [False, False, False]])  # one visible map
    expected = float(((pred[0, 0] - target[0, 0]) ** 2).mean())
    assert float(heatmap_loss(pred, target, visible)) == pytest.approx(expected, rel=1e-6)
    visible[1, 2] = True
    both = (expected + float(((pred[1, 2] - target[1, 2]) ** 2).mean())) / 2
    assert float(heatmap_loss(pred, target, visible)) == pytest.approx(both, rel=1e-6)


def test_a_float64_pos_weight_tensor_gives_the_float32_loss():
    logits, target = torch.tensor([[0.3, -2.0, 1.0]]), torch.tensor([[1.0, 0.0, 1.0]])
    single = attribute_loss(logits, target, torch.tensor([2.0, 3.0, 4.0]))
    double = attribute_loss(logits, target, torch.tensor([2.0, 3.0, 4.0], dtype=torch.float64))
    assert single.dtype == double.dtype == torch.float32 and torch.equal(single, double)


def test_the_bce_heatmap_loss_is_the_binary_cross_entropy_over_visible_maps():
    # kills: "bce" computing the MSE, BCE over invisible maps, a NaN target of an invisible
    # map reaching the loss or the gradient, a divisor other than the visible count
    torch.manual_seed(0)
    pred = torch.rand(2, 3, 4, 4) * 0.9 + 0.05
    target = torch.rand(2, 3, 4, 4)
    target[1, 2] = float("nan")
    visible = torch.tensor([[True, False, True], [False, True, False]])
    per_map = [
        float(torch.nn.functional.binary_cross_entropy(pred[b, k], target[b, k]))
        for b, k in ((0, 0), (0, 2), (1, 1))
    ]
    leaf = pred.clone().requires_grad_(True)
    loss = heatmap_loss(leaf, target, visible, "bce")
    loss.backward()
    loss = float(loss.detach())
    assert loss == pytest.approx(sum(per_map) / 3, rel=1e-6)
    assert loss != pytest.approx(float(heatmap_loss(pred, target, visible)), rel=1e-2)
    assert torch.isfinite(leaf.grad).all() and not leaf.grad[0, 1].any()
    assert not leaf.grad[1, 2].any()
    criterion = FashionNetLoss(heatmap_loss="bce")
    batch = {"heatmaps": target, "visible": visible}
    assert float(criterion.terms({"heatmaps": pred}, batch, ("heatmap",))[0][0]) == loss


def test_the_bce_heatmap_gradient_does_not_vanish_at_the_background_level():
    # the reason for "bce": on the sigmoid's logit the MSE gradient at a peak pixel is
    # 2 (p - t) p (1 - p), about 0.01 at p = 0.005 (the branch's initial level), the BCE's
    # p - t, about 1 (kills: the option reaching the MSE)
    logit = torch.full((1, 1, 1, 1), math.log(0.005 / 0.995), requires_grad=True)
    visible = torch.ones(1, 1, dtype=torch.bool)
    grads = {}
    for kind in ("mse", "bce"):
        logit.grad = None
        heatmap_loss(torch.sigmoid(logit), torch.ones(1, 1, 1, 1), visible, kind).backward()
        grads[kind] = float(logit.grad.detach())
    assert grads["bce"] == pytest.approx(0.005 - 1, rel=1e-4)
    assert grads["mse"] == pytest.approx(2 * (0.005 - 1) * 0.005 * 0.995, rel=1e-4)


def test_an_unknown_heatmap_loss_is_refused_naming_it():
    with pytest.raises(ValueError, match="heatmap_loss must be one of .*'mse', 'bce'.*'l1'"):
        FashionNetLoss(heatmap_loss="l1")
    with pytest.raises(ValueError, match="kind must be one of"):
        heatmap_loss(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), torch.ones(1, 1).bool(), "x")


def test_the_bce_heatmap_loss_stays_finite_at_predictions_of_exactly_0_and_1():
    # kills: the clamp of the written-out BCE removed (log 0 = -inf, gradient inf / NaN)
    pred = torch.tensor([[[[0.0, 1.0], [0.5, 0.0]]]], requires_grad=True)
    target = torch.tensor([[[[1.0, 0.0], [0.5, 0.0]]]])
    loss = heatmap_loss(pred, target, torch.ones(1, 1, dtype=torch.bool), "bce")
    loss.backward()
    assert math.isfinite(float(loss.detach())) and torch.isfinite(pred.grad).all()
