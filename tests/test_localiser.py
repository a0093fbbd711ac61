"""The garment localiser (fashionnet.localiser): forward's box invariants, preprocess and
locate's pixel mapping on hand-made cases, the file round trip and its errors, and a tiny
training run on synthetic held scenes (needs the ImageNet weights of the [pretrained] extra)
that must beat a constant box and repeat exactly with the same seed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from fashionnet import localiser as loc
from fashionnet.boxes import box_iou
from fashionnet.cli import main
from fashionnet.snap import snap_box
from fashionnet.transforms import BBoxCrop
from fashionnet.vocab import IMAGENET_MEAN, IMAGENET_STD

SIZE = 64


def _random_localiser(seed: int = 0, refine: bool = False) -> loc.Localiser:
    torch.manual_seed(seed)
    return loc.Localiser(input_size=SIZE, head_channels=8, hidden=16, refine=refine)


def _fixed_box(model: loc.Localiser, parts_x, parts_y, head: str = "head") -> loc.Localiser:
    """Make ``head`` output the softmax splits ``parts_x`` / ``parts_y`` (before, extent,
    after) whatever the input: zero last-layer weights, log-probability biases."""
    last = getattr(model, head).fc[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.log(torch.tensor([*parts_x, *parts_y], dtype=torch.float32)))
    return model


def _expected(parts) -> tuple[float, float]:
    low = loc.BOX_EPS + (1 - 3 * loc.BOX_EPS) * parts[0]
    high = 1 - (loc.BOX_EPS + (1 - 3 * loc.BOX_EPS) * parts[2])
    return low, high


def test_forward_boxes_are_ordered_fractions_even_for_extreme_logits():
    model = _random_localiser()
    x = torch.randn(5, 3, SIZE, SIZE) * 3
    for scale in (1.0, 1e4):  # 1e4: saturated softmax splits
        with torch.no_grad():
            model.head.fc[-1].weight.mul_(scale)
            boxes = model(x)
        assert boxes.shape == (5, 4) and boxes.dtype == torch.float32
        assert torch.isfinite(boxes).all()
        assert (boxes >= 0).all() and (boxes <= 1).all()
        assert (boxes[:, 2] - boxes[:, 0] >= loc.BOX_EPS * 0.99).all()
        assert (boxes[:, 3] - boxes[:, 1] >= loc.BOX_EPS * 0.99).all()


def test_the_backbone_stays_frozen_and_in_eval_mode():
    model = _random_localiser(refine=True)
    model.train(True)
    assert not model.stem.training and not model.blocks.training and model.head.training
    trainable = {name for name, p in model.named_parameters() if p.requires_grad}
    heads = {name.split(".")[0] for name in trainable}
    assert heads == {"head", "refine_head"}


def test_preprocess_is_the_evaluation_resize_and_imagenet_normalisation():
    model = _random_localiser()
    colour = np.array([200, 30, 90], np.uint8)
    flat = np.broadcast_to(colour, (30, 50, 3)).copy()
    batch = model.preprocess([flat, np.zeros((7, 11, 3), np.uint8)])
    assert batch.shape == (2, 3, SIZE, SIZE) and batch.dtype == torch.float32
    expected = (colour / 255.0 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(batch[0].mean(dim=(1, 2)).numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(batch[0].std(dim=(1, 2)).numpy(), 0, atol=1e-5)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (72, 96, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        model.preprocess([frame])[0].numpy(),
        loc.normalise(loc.resize_frame(frame, SIZE)[None])[0].numpy(),
    )


@pytest.mark.parametrize(
    ("frames", "error", "match"),
    [
        (np.zeros((2, 8, 8, 3), np.uint8), TypeError, "sequence"),
        ([], ValueError, "at least one"),
        ([np.zeros((8, 8, 3), np.float32)], TypeError, r"frames\[0\].*float32"),
        ([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.uint8)], ValueError, r"frames\[1\]"),
        ([np.zeros((8, 8, 4), np.uint8)], ValueError, "shape"),
    ],
)
def test_bad_frames_are_rejected_naming_the_frame(frames, error, match):
    with pytest.raises(error, match=match):
        _random_localiser().preprocess(frames)


def test_locate_scales_fractions_by_each_frames_size_minus_one():
    parts_x, parts_y = (0.2, 0.5, 0.3), (0.1, 0.6, 0.3)
    model = _fixed_box(_random_localiser(), parts_x, parts_y)
    frames = [np.zeros((50, 100, 3), np.uint8), np.full((720, 960, 3), 128, np.uint8)]
    boxes = model.locate(frames)
    assert boxes.shape == (2, 4) and boxes.dtype == np.float64
    (x1, x2), (y1, y2) = _expected(parts_x), _expected(parts_y)
    for box, (height, width) in zip(boxes, [(50, 100), (720, 960)], strict=True):
        np.testing.assert_allclose(
            box, [x1 * (width - 1), y1 * (height - 1), x2 * (width - 1), y2 * (height - 1)],
            rtol=1e-6,
        )  # fmt: skip


def test_refine_window_is_the_bbox_crop_window_and_maps_back():
    box = np.array([10.0, 20.0, 50.0, 80.0])
    assert loc.refine_window(box, 0.25) == BBoxCrop(0.25).window(box) == (0.0, 5.0, 61, 91)
    assert loc.refine_window(box, 0.0) == (10.0, 20.0, 41, 61)
    assert loc.refine_window(np.array([5.0, 5.0, 5.2, 5.0]), 0.2)[2:] == (2, 2)  # >= 2 px
    window = (3.5, -2.0, 71, 40)
    for inside in (box * 0.45, np.array([3.5, -2.0, 73.5, 37.0])):
        np.testing.assert_allclose(
            loc.window_to_frame(loc.view_target(inside, window), window), inside, atol=1e-12
        )


def test_locate_refines_in_the_window_around_the_first_box():
    parts_x, parts_y = (0.2, 0.5, 0.3), (0.1, 0.6, 0.3)
    model = _fixed_box(_random_localiser(refine=True), parts_x, parts_y)
    refined_x, refined_y = (0.1, 0.7, 0.2), (0.25, 0.5, 0.25)
    model = _fixed_box(model, refined_x, refined_y, head="refine_head")
    frames = [np.zeros((50, 100, 3), np.uint8), np.full((720, 960, 3), 128, np.uint8)]
    first = model.locate(frames, refine=False)
    boxes = model.locate(frames)
    (x1, x2), (y1, y2) = _expected(refined_x), _expected(refined_y)
    for box, start in zip(boxes, first, strict=True):
        window = loc.refine_window(start, loc.REFINE_MARGIN)
        np.testing.assert_allclose(
            box, loc.window_to_frame([x1, y1, x2, y2], window), rtol=1e-6, atol=1e-6
        )
    assert not np.allclose(boxes, first)
    with pytest.raises(ValueError, match="no refinement head"):
        _random_localiser().forward_refine(torch.zeros(1, 3, SIZE, SIZE))


def test_refine_views_frame_the_true_box_with_the_drawn_margin():
    aug = dataclasses.replace(
        loc.AUGMENT, refine_jitter=0.0, refine_margins=(0.25, 0.25), flip_p=0.0
    )
    image = np.zeros((120, 160, 3), np.uint8)
    bbox = np.array([40.0, 30.0, 100.0, 90.0])
    rng = np.random.default_rng(0)
    view, target = loc.refine_view(rng, image, bbox, SIZE, aug)
    assert view.shape == (SIZE, SIZE, 3) and view.dtype == np.uint8
    # the window is 91 x 91 px from (25, 15): the box spans 15 .. 75 of it
    np.testing.assert_allclose(target, [15 / 90, 15 / 90, 75 / 90, 75 / 90])
    jittered = dataclasses.replace(aug, refine_jitter=0.1, refine_margins=(0.1, 0.3))
    targets = np.stack([loc.refine_view(rng, image, bbox, SIZE, jittered)[1] for _ in range(60)])
    assert (targets >= 0).all() and (targets <= 1).all()
    assert targets[:, 0].std() > 0.02 and np.ptp(targets[:, 2] - targets[:, 0]) > 0.05


def test_box_iou_on_hand_made_boxes():
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], float)
    np.testing.assert_allclose(box_iou(a, b), [1.0, 50 / 150, 0.0])


def test_view_target_maps_the_box_into_the_window_and_clips():
    box = np.array([10.0, 20.0, 50.0, 60.0])
    np.testing.assert_allclose(loc.view_target(box, (0, 0, 101, 81)), [0.1, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(loc.view_target(box, (30, 40, 11, 11)), [0, 0, 1, 1])


@pytest.mark.parametrize("refine", [False, True])
def test_save_load_round_trip_gives_bit_identical_boxes(tmp_path, refine):
    model = _random_localiser(3, refine)
    frames = [np.random.default_rng(1).integers(0, 256, (60, 80, 3), dtype=np.uint8)]
    path = model.save(tmp_path / "loc.pt")
    loaded = loc.Localiser.load(path)
    assert loaded.input_size == SIZE and not loaded.training
    assert (loaded.refine_head is not None) is refine
    np.testing.assert_array_equal(loaded.locate(frames), model.locate(frames))
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write left no temporary file


def test_a_snapping_localiser_snaps_each_box_and_keeps_snap_in_its_file(tmp_path):
    model = _random_localiser(5)
    snapping = loc.Localiser(input_size=SIZE, head_channels=8, hidden=16, snap=True)
    snapping.load_state_dict(model.state_dict())
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 256, (90, 120, 3), dtype=np.uint8) for _ in range(2)]
    frames[1][20:70, 30:100] = (200, 30, 30)  # a red garment on noise
    plain = model.locate(frames)
    np.testing.assert_array_equal(snapping.locate(frames, snap=False), plain)
    expected = np.stack([snap_box(f, b) for f, b in zip(frames, plain, strict=True)])
    np.testing.assert_array_equal(snapping.locate(frames), expected)
    np.testing.assert_array_equal(model.locate(frames, snap=True), expected)
    loaded = loc.Localiser.load(snapping.save(tmp_path / "snap.pt"))
    assert loaded.snap is True
    np.testing.assert_array_equal(loaded.locate(frames), expected)
    with pytest.raises(TypeError, match="snap must be a bool, got 1"):
        loc.Localiser(input_size=SIZE, snap=1)
    with pytest.raises(TypeError, match="snap must be None or a bool, got 'no'"):
        snapping.locate(frames, snap="no")


@pytest.mark.parametrize("version", [1, 2])
def test_older_files_load_without_refinement_or_snapping(tmp_path, version):
    model = _random_localiser(2)
    payload = torch.load(model.save(tmp_path / "loc.pt"), weights_only=True)
    dropped = ("refine", "snap") if version == 1 else ("snap",)
    arch = {k: v for k, v in payload["arch"].items() if not k.startswith(dropped)}
    torch.save({**payload, "version": version, "arch": arch}, tmp_path / "old.pt")
    loaded = loc.Localiser.load(tmp_path / "old.pt")
    assert loaded.refine_head is None and loaded.snap is False
    frames = [np.random.default_rng(4).integers(0, 256, (40, 30, 3), dtype=np.uint8)]
    np.testing.assert_array_equal(loaded.locate(frames), model.locate(frames))


def test_load_rejects_bad_files_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        loc.Localiser.load(tmp_path / "missing.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a loadable torch file"):
        loc.Localiser.load(garbage)
    other = tmp_path / "other.pt"
    torch.save({"model": {}}, other)
    with pytest.raises(ValueError, match="not a fashionnet localiser"):
        loc.Localiser.load(other)
    model = _random_localiser()
    path = model.save(tmp_path / "loc.pt")
    payload = torch.load(path, weights_only=True)
    for change, match in (
        ({"version": 99}, "version 99"),
        ({"arch": {"input_size": 64, "bogus": 1}}, "unknown localiser arch"),
        ({"arch": {**payload["arch"], "hidden": 7}}, "weights of another network"),
        ({"state_dict": None}, "lacks"),
    ):
        bad = tmp_path / "bad.pt"
        torch.save({**payload, **change}, bad)
        with pytest.raises(ValueError, match=match):
            loc.Localiser.load(bad)


@pytest.mark.parametrize("size", [0, 48, 65])
def test_input_size_must_be_a_multiple_of_32(size):
    with pytest.raises(ValueError, match="input_size"):
        loc.Localiser(input_size=size)


def test_bad_refine_arguments_are_named():
    with pytest.raises(TypeError, match="refine must be a bool, got 1"):
        loc.Localiser(input_size=SIZE, refine=1)
    with pytest.raises(ValueError, match="refine_margin"):
        loc.Localiser(input_size=SIZE, refine=True, refine_margin=-0.1)
    for change, match in (({"refine_views": 0}, "refine_views"), ({"refine": "yes"}, "refine")):
        with pytest.raises(ValueError, match=match):
            loc.train_localiser(dataclasses.replace(TINY, **change), scenes=([], []))


def test_cli_reports_a_bad_size_as_one_error_line(tmp_path, capsys):
    assert main(["train-localiser", "--out", str(tmp_path), "--size", "100"]) == 1
    assert "input_size must be a positive multiple of 32" in capsys.readouterr().err
    assert not (tmp_path / "localiser.pt").exists()


TINY = dataclasses.replace(
    loc.DEFAULTS,
    input_size=SIZE,
    views=2,
    epochs=40,
    batch_size=16,
    lr=1e-3,
    head_channels=16,
    hidden=32,
    dropout=0.0,
    device="cpu",
    refine=True,
)


@pytest.fixture(scope="module")
def tiny_scenes():
    scenes = loc.render_scenes(12, "train", 5, 96, progress=False)
    return scenes, scenes  # validation on the training scenes: this checks fitting only


@pytest.fixture(scope="module")
def tiny_result(weights_path, tiny_scenes):
    return loc.train_localiser(TINY, weights=weights_path, scenes=tiny_scenes, progress=False)


def test_training_reduces_the_loss_and_beats_a_constant_box(tiny_result, tiny_scenes):
    result = tiny_result
    for fit in (result.first, result.refined):
        assert len(fit.losses) == TINY.epochs and all(map(math.isfinite, fit.losses))
        assert np.mean(fit.losses[-5:]) < 0.5 * np.mean(fit.losses[:2])
    scenes = tiny_scenes[0]
    frames = [image for image, _ in scenes]
    truth = np.stack([box for _, box in scenes])
    found = result.localiser.locate(frames, snap=False)
    mean_box = truth.mean(axis=0, keepdims=True).repeat(len(truth), axis=0)
    iou, constant = box_iou(found, truth).mean(), box_iou(mean_box, truth).mean()
    assert iou > constant + 0.05, (iou, constant)
    for fit in (result.first, result.refined):
        assert len(fit.val_ious) == TINY.epochs and 1 <= fit.best_epoch <= TINY.epochs
        assert fit.val_iou == pytest.approx(max(fit.val_ious))
        assert fit.val_iou == fit.val_ious[fit.best_epoch - 1]
    # the validation score of each head is what locate gives with and without refinement
    first = box_iou(result.localiser.locate(frames, refine=False, snap=False), truth).mean()
    assert first == pytest.approx(result.first.val_iou, abs=1e-6)
    assert result.val_iou == result.refined.val_iou
    assert iou == pytest.approx(result.refined.val_iou, abs=1e-6)
    # TINY snaps (the default): the report scores locate's snapped boxes, which differ
    assert result.localiser.snap and result.localiser.arch["snap"]
    snapped = result.localiser.locate(frames)
    assert result.snapped_val_iou == pytest.approx(box_iou(snapped, truth).mean(), abs=1e-12)
    assert not np.allclose(snapped, found)


def test_same_seed_same_weights(tiny_result, weights_path, tiny_scenes):
    again = loc.train_localiser(TINY, weights=weights_path, scenes=tiny_scenes, progress=False)
    first, second = tiny_result.localiser.state_dict(), again.localiser.state_dict()
    assert first.keys() == second.keys()
    for key in first:
        assert torch.equal(first[key], second[key]), key


def test_giou_loss_on_hand_made_boxes_and_against_torchvision():
    a = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]])
    b = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.5, 0.0, 1.5, 1.0], [2.0, 0.0, 3.0, 1.0]])
    # identical: 0; half overlap: 1 - 1/3; disjoint, hull 3 x 1 with union 2: 1 - (0 - 1/3)
    np.testing.assert_allclose(loc.giou_loss(a, b).numpy(), [0, 2 / 3, 4 / 3], atol=1e-6)
    ops = pytest.importorskip("torchvision.ops", reason="torchvision (extra) absent")
    rng = torch.Generator().manual_seed(0)
    low, size = torch.rand(50, 2, generator=rng), torch.rand(50, 2, generator=rng) + 0.01
    c = torch.cat([low, low + size], 1)
    low, size = torch.rand(50, 2, generator=rng), torch.rand(50, 2, generator=rng) + 0.01
    d = torch.cat([low, low + size], 1)
    expected = ops.generalized_box_iou_loss(c, d, reduction="none")
    torch.testing.assert_close(loc.giou_loss(c, d), expected)


def test_render_scenes_from_an_offset_are_the_same_pictures_of_the_series():
    tail = loc.render_scenes(2, "val", 3, 64, progress=False, first=3)
    whole = loc.render_scenes(5, "val", 3, 64, progress=False)
    for (image, box), (expected, expected_box) in zip(tail, whole[3:], strict=True):
        np.testing.assert_array_equal(image, expected)
        np.testing.assert_array_equal(box, expected_box)
    train = loc.render_scenes(2, "train", 3, 64, progress=False)
    assert not np.array_equal(train[0][0], whole[0][0])  # other split: other drapes
