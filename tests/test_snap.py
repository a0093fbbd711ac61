"""Snapping a garment box to the garment by GrabCut (fashionnet.snap) on hand-made frames:
a rough box around a garment-coloured region on a light wall becomes that region's box,
in frame pixels at any working scale; degenerate boxes stay; bad arguments are named."""

from __future__ import annotations

import numpy as np
import pytest

from fashionnet.boxes import box_iou
from fashionnet.snap import MIN_BACKGROUND, MIN_RECT, snap_box


def _scene(height=240, width=320, box=(90, 50, 229, 199), seed=0):
    """A light, slightly noisy wall with a darker textured 'garment' rectangle at ``box``
    (x1, y1, x2, y2 inclusive px) held by two white 'arms' that reach into it from the top
    edge (as in the robot lab: the arms lie mostly outside the grown box)."""
    rng = np.random.default_rng(seed)
    frame = np.clip(rng.normal(215, 6, (height, width, 3)), 0, 255).astype(np.uint8)
    x1, y1, x2, y2 = box
    garment = rng.normal((40, 60, 120), 12, (y2 - y1 + 1, x2 - x1 + 1, 3))
    frame[y1 : y2 + 1, x1 : x2 + 1] = np.clip(garment, 0, 255).astype(np.uint8)
    arm = (x2 - x1) // 7  # the arms overlap the garment's top by 10 px
    for left in (x1 + arm, x2 - 2 * arm):
        frame[: y1 + 10, left : left + arm] = 245
    return frame, np.array(box, np.float64)


@pytest.mark.parametrize("error", [(-12, -10, 15, 12), (8, 9, -10, -7), (0, 0, 0, 0)])
def test_a_rough_box_snaps_to_the_garment(error):
    frame, truth = _scene()
    rough = truth + np.array(error, np.float64)
    snapped = snap_box(frame, rough)
    assert box_iou(snapped[None], truth[None])[0] > 0.97, snapped
    assert box_iou(snapped[None], truth[None])[0] > box_iou(rough[None], truth[None])[0] - 1e-9
    np.testing.assert_array_equal(snap_box(frame, rough), snapped)  # deterministic


def test_large_frames_snap_at_the_working_scale_in_frame_pixels():
    frame, truth = _scene(720, 960, (270, 150, 689, 599))
    snapped = snap_box(frame, truth + (20, -25, -30, 15))
    assert snapped.dtype == np.float64 and snapped.shape == (4,)
    # 960 px -> 320 px: one working pixel is 3 frame pixels
    np.testing.assert_allclose(snapped, truth, atol=4.0)


def test_a_snap_that_disagrees_with_the_box_is_not_taken():
    frame, truth = _scene()
    # a box in the top-left corner of the wall: GrabCut's foreground there is an arm
    off = np.array([0.0, 0.0, 120.0, 120.0])
    found = snap_box(frame, off, agreement=0.0)
    assert box_iou(found[None], off[None])[0] < 0.1
    np.testing.assert_array_equal(snap_box(frame, off), off)


def test_boxes_too_small_to_cut_or_without_background_are_returned_unchanged():
    frame, _ = _scene()
    tiny = np.array([10.0, 10.0, 10.0 + MIN_RECT / 2, 14.0])
    out = snap_box(frame, tiny, margin=0.0)
    np.testing.assert_array_equal(out, tiny)
    assert out is not tiny
    # grown boxes over (almost) the whole frame leave GrabCut no background to learn from
    for large in ([0.0, 0.0, 319.0, 239.0], [10.0, 10.0, 309.0, 229.0], [0.0, 0.0, 319.0, 200.0]):
        np.testing.assert_array_equal(snap_box(frame, np.array(large)), large)
    edge = np.array([0.0, 0.0, 319.0, 239.0 * (1 - MIN_BACKGROUND) - 2])
    assert snap_box(frame, edge, margin=0.0).shape == (4,)  # a thin band of wall is enough


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"frame": np.zeros((10, 10), np.uint8)}, "frame must be H x W x 3 uint8"),
        ({"frame": np.zeros((10, 10, 3), np.float32)}, "frame must be H x W x 3 uint8"),
        ({"box": [1.0, 2.0, 3.0]}, "box must be 4 numbers"),
        ({"box": [1.0, 2.0, np.nan, 9.0]}, "box must be finite"),
        ({"box": [30.0, 2.0, 20.0, 9.0]}, "box is empty"),
        ({"margin": -0.1}, "margin"),
        ({"iterations": 0}, "iterations"),
        ({"side": True}, "side"),
        ({"agreement": 1.5}, "agreement"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    frame, truth = _scene(60, 80, (20, 15, 59, 44))
    args = {"frame": frame, "box": truth, **kwargs}
    with pytest.raises(ValueError, match=match):
        snap_box(**args)
