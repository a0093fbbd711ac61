"""elasticwarp.rotate against cv2.warpAffine and exact geometry (SPEC §1.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import elasticwarp as ew

if not hasattr(ew, "rotate"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)
cv2 = pytest.importorskip("cv2", reason="the rotation is compared with opencv")

#: cv2.warpAffine's INTER_LINEAR quantises source coordinates to 1/32 px and its weights to
#: fixed point, so on a smooth picture (a few levels per pixel) it differs by 1-2 levels.
CV2_LEVELS = 2
#: Pixels next to the canvas edge are compared loosely (replicated content, same quantisation).
EDGE = 2


def smooth_image(height, width, channels=3, seed=0):
    rng = np.random.default_rng(seed)
    rows, cols = np.indices((height, width), dtype=np.float64)
    planes = []
    for _ in range(channels):
        fx, fy = rng.uniform(0.02, 0.06, 2)
        phase = rng.uniform(0, 6)
        planes.append(127.5 + 120 * np.sin(fx * cols + phase) * np.cos(fy * rows))
    return np.rint(np.stack(planes, axis=-1)).astype(np.uint8)


def box_corners(bbox):
    x1, y1, x2, y2 = bbox
    return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=np.float64)


def affine(matrix, points):
    return np.column_stack([points, np.ones(len(points))]) @ np.asarray(matrix).T


@settings(max_examples=30, deadline=None)
@given(
    st.integers(8, 120),
    st.integers(8, 120),
    st.floats(-180.0, 180.0),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_rotate_matches_warp_affine_and_moves_points(height, width, angle, with_bbox, seed):
    rng = np.random.default_rng(seed)
    image = smooth_image(height, width, seed=seed)
    landmarks = rng.uniform([0, 0], [width - 1, height - 1], (5, 2))
    bbox = None
    if with_bbox:
        x1, x2 = np.sort(rng.uniform(0, width - 1, 2))
        y1, y2 = np.sort(rng.uniform(0, height - 1, 2))
        bbox = np.array([x1, y1, x2, y2])
    result = ew.rotate(image, landmarks, bbox, angle_deg=angle)
    matrix = np.asarray(result.matrix, dtype=np.float64)
    assert matrix.shape == (2, 3)
    linear = matrix[:, :2]
    expected_linear = np.array(
        [
            [math.cos(math.radians(angle)), math.sin(math.radians(angle))],
            [-math.sin(math.radians(angle)), math.cos(math.radians(angle))],
        ]
    )
    np.testing.assert_allclose(linear, expected_linear, atol=1e-9)  # cv2.getRotationMatrix2D sign

    out_h, out_w = result.image.shape[:2]
    assert result.image.dtype == image.dtype and result.image.shape[2] == 3
    # expand=True: every input corner lands inside the enlarged canvas
    corners = affine(matrix, box_corners([0, 0, width - 1, height - 1]))
    assert np.all(corners >= -0.5 - 1e-6) and np.all(corners <= [out_w - 0.5, out_h - 0.5])

    expected = cv2.warpAffine(
        image, matrix, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    diff = np.abs(result.image.astype(int) - expected.astype(int))
    assert diff[EDGE:-EDGE, EDGE:-EDGE].max(initial=0) <= CV2_LEVELS
    assert diff.max() <= 4 * CV2_LEVELS

    np.testing.assert_allclose(result.landmarks, affine(matrix, landmarks), atol=1e-9)
    if bbox is not None:
        moved = affine(matrix, box_corners(bbox))
        hull = np.concatenate([moved.min(axis=0), moved.max(axis=0)])
        hull = np.clip(hull, 0, [out_w - 1, out_h - 1, out_w - 1, out_h - 1])
        np.testing.assert_allclose(result.bbox, hull, atol=1e-9)
    else:
        assert result.bbox is None


def test_zero_degrees_is_identity():
    image = np.random.default_rng(0).integers(0, 256, (31, 47, 3), dtype=np.uint8)
    landmarks = np.array([[3.25, 4.5], [40.0, 30.0]])
    bbox = np.array([2.0, 3.0, 40.0, 29.0])
    result = ew.rotate(image, landmarks, bbox, angle_deg=0.0)
    np.testing.assert_array_equal(result.image, image)
    np.testing.assert_allclose(result.landmarks, landmarks, atol=1e-12)
    np.testing.assert_allclose(result.bbox, bbox, atol=1e-12)
    np.testing.assert_allclose(result.matrix, [[1, 0, 0], [0, 1, 0]], atol=1e-12)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("shape", [(40, 40), (40, 40, 3), (41, 41, 4)])
def test_ninety_degrees_on_a_square_is_rot90(dtype, shape):
    rng = np.random.default_rng(1)
    image = (rng.uniform(0, 1, shape) * (255 if dtype != np.float32 else 1)).astype(dtype)
    size = shape[0]
    landmarks = np.array([[0.0, 0.0], [size - 1.0, 2.0], [5.5, 7.25]])
    result = ew.rotate(image, landmarks, angle_deg=90.0)
    expected = np.rot90(image)  # counter-clockwise on screen
    assert result.image.shape == expected.shape
    np.testing.assert_allclose(result.image, expected, atol=1e-5 if dtype == np.float32 else 0)
    # counter-clockwise on screen: (x, y) -> (y, size - 1 - x)
    np.testing.assert_allclose(
        result.landmarks, np.column_stack([landmarks[:, 1], size - 1 - landmarks[:, 0]]), atol=1e-9
    )


def test_rotate_about_a_given_centre_and_without_expansion():
    image = smooth_image(50, 70)
    result = ew.rotate(image, angle_deg=25.0, center=(10.0, 20.0), expand=False)
    assert result.image.shape == image.shape
    matrix = cv2.getRotationMatrix2D((10.0, 20.0), 25.0, 1.0)
    np.testing.assert_allclose(result.matrix, matrix, atol=1e-9)
    expected = cv2.warpAffine(
        image, matrix, (70, 50), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    assert np.abs(result.image.astype(int) - expected.astype(int))[2:-2, 2:-2].max() <= CV2_LEVELS


def test_constant_border_fill():
    image = np.full((20, 20), 100, np.uint8)
    result = ew.rotate(image, angle_deg=45.0, border="constant", fill=7)
    out = result.image
    assert out.shape[0] > 20 and out[0, 0] == 7 and out[out.shape[0] // 2, out.shape[1] // 2] == 100


@pytest.mark.parametrize("angle", [-1e-14, -1.5e-235, 1e-300, 360.0, -360.0, 720.0, -0.0])
def test_angles_equivalent_to_zero_are_the_identity(angle):
    # regression: a tiny negative angle reduced modulo 360 once gave a -90 degree rotation
    image = np.random.default_rng(4).integers(0, 256, (9, 13), dtype=np.uint8)
    result = ew.rotate(image, angle_deg=angle)
    np.testing.assert_allclose(result.matrix, [[1, 0, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_array_equal(result.image, image)


def test_constant_border_fills_zero_by_default():
    """A white picture rotated 45 degrees onto the expanded canvas: the corners lie outside
    the picture and get the default fill 0, as an explicit fill=0 gives."""
    white = np.full((20, 30, 3), 255, np.uint8)
    out = ew.rotate(white, angle_deg=45.0, border="constant").image
    np.testing.assert_array_equal(out, ew.rotate(white, angle_deg=45.0, border="constant",
                                                 fill=0).image)  # fmt: skip
    assert (out[0, 0] == 0).all() and (out[-1, -1] == 0).all()
    assert (out[out.shape[0] // 2, out.shape[1] // 2] == 255).all()
