"""fashionnet.boxes on its own: check_box's float64 result and its margin bounds exactly at
the limit on every side, to_frame's documented mapping, box_iou of integer-typed boxes."""

from __future__ import annotations

import numpy as np
import pytest

from fashionnet import boxes
from fashionnet.data.limits import BBOX_MARGIN


@pytest.mark.parametrize("box", [[1, 2, 30, 40], ["1", "2", "30", "40"], np.array([1, 2, 30, 40])])
def test_check_box_returns_float64_for_any_numeric_input(box):
    values = boxes.check_box("bbox", box, 64, 48)
    assert values.dtype == np.float64 and values.shape == (4,)
    np.testing.assert_array_equal(values, [1.0, 2.0, 30.0, 40.0])


@pytest.mark.parametrize("side", range(4))
def test_check_box_accepts_the_margin_exactly_and_rejects_beyond_it(side):
    width, height = 80, 60
    size = (width, height)[side % 2]
    # The limit on this side: BBOX_MARGIN of the frame's size before 0 or after W-1 / H-1.
    limit = -BBOX_MARGIN * size if side < 2 else size - 1 + BBOX_MARGIN * size
    box = np.array([10.0, 10.0, 50.0, 40.0])
    box[side] = limit
    np.testing.assert_array_equal(boxes.check_box("bbox", box, width, height), box)
    box[side] = np.nextafter(limit, -np.inf if side < 2 else np.inf)
    with pytest.raises(ValueError, match=r"bbox .* lies outside the 80 x 60 frame"):
        boxes.check_box("bbox", box, width, height)


def test_to_frame_is_the_documented_crop_mapping():
    rng = np.random.default_rng(3)
    box = np.array([12.0, 30.5, 140.0, 96.0])
    points = rng.uniform(-5, 40, (7, 2))
    width, height = round(140.0 - 12.0) + 1, round(96.0 - 30.5) + 1
    expected = np.column_stack(
        [
            12.0 + (points[:, 0] + 0.5) * width / 32 - 0.5,
            30.5 + (points[:, 1] + 0.5) * height / 32 - 0.5,
        ]
    )
    np.testing.assert_allclose(boxes.to_frame(points, box, 32), expected, rtol=0, atol=1e-12)
    # A list of input pixels maps like the array.
    np.testing.assert_allclose(boxes.to_frame(points.tolist(), box, 32), expected, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.int64])
def test_box_iou_of_integer_boxes_equals_that_of_float_boxes(dtype):
    # Areas above 255 and non-overlapping pairs (negative widths before the clip).
    a = np.array([[0, 0, 20, 20], [0, 0, 10, 10], [5, 5, 100, 90]])
    b = np.array([[10, 10, 30, 30], [50, 50, 60, 70], [0, 0, 60, 60]])
    expected = boxes.box_iou(a.astype(np.float64), b.astype(np.float64))
    np.testing.assert_allclose(expected, [100 / 700, 0.0, 3025 / (8075 + 3600 - 3025)])
    np.testing.assert_allclose(boxes.box_iou(a.astype(dtype), b), expected)
    np.testing.assert_allclose(boxes.box_iou(a, b.astype(dtype)), expected)
