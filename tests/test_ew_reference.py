"""Self-checks of the numpy/scipy oracle elasticwarp.reference (no Rust core needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

reference = pytest.importorskip("elasticwarp.reference", reason="the reference needs scipy")

SETTINGS = settings(max_examples=30, deadline=None)


def analytic_field(height, width, points, values, alpha, sigma):
    """dx, dy = alpha * sum_i (u_i, v_i) g(p - s_i) with the normalised 2-D Gaussian g."""
    rows, cols = np.indices((height, width), dtype=np.float64)
    dx = np.zeros((height, width))
    dy = np.zeros((height, width))
    for (x, y), (u, v) in zip(points, values, strict=True):
        g = np.exp(-((cols - x) ** 2 + (rows - y) ** 2) / (2 * sigma**2)) / (2 * math.pi * sigma**2)
        dx += alpha * u * g
        dy += alpha * v * g
    return dx, dy


def bilinear_source(dx, dy, points):
    """p + d(p) with d bilinearly interpolated (written independently of the reference)."""
    height, width = dx.shape
    out = []
    for x, y in points:
        col, row = min(int(x), max(width - 2, 0)), min(int(y), max(height - 2, 0))
        s, t = x - col, y - row
        c1, r1 = min(col + 1, width - 1), min(row + 1, height - 1)
        weights = ((1 - s) * (1 - t), s * (1 - t), (1 - s) * t, s * t)
        cells = ((row, col), (row, c1), (r1, col), (r1, c1))
        ddx = sum(w * dx[c] for w, c in zip(weights, cells, strict=True))
        ddy = sum(w * dy[c] for w, c in zip(weights, cells, strict=True))
        out.append((x + ddx, y + ddy))
    return np.array(out)


@st.composite
def impulse_fields(draw, max_side=120):
    height = draw(st.integers(1, max_side))
    width = draw(st.integers(1, max_side))
    sigma = draw(st.floats(1.0, 40.0))
    peak = draw(st.floats(0.0, 60.0))
    alpha = math.sqrt(peak * 2 * math.pi * sigma**2)
    n = draw(st.integers(0, 4))
    cols = draw(st.lists(st.integers(0, width - 1), min_size=n, max_size=n))
    rows = draw(st.lists(st.integers(0, height - 1), min_size=n, max_size=n))
    values = draw(
        st.lists(
            st.tuples(st.floats(-alpha, alpha), st.floats(-alpha, alpha)), min_size=n, max_size=n
        )
    )
    points = np.column_stack([cols, rows]).reshape(-1, 2).astype(np.float64)
    return height, width, points, np.array(values, dtype=np.float64).reshape(-1, 2), alpha, sigma


@pytest.mark.parametrize(
    ("alpha", "sigma", "expected"),
    [(500, 40, 24.87), (100, 10, 15.92), (150, 10, 35.81), (200, 10, 63.66)],
)
def test_peak_displacement_matches_spec_examples(alpha, sigma, expected):
    assert reference.peak_displacement(alpha, sigma) == pytest.approx(expected, abs=0.01)


@SETTINGS
@given(impulse_fields())
def test_field_is_the_analytic_sum_of_gaussians(case):
    height, width, points, values, alpha, sigma = case
    dx, dy = reference.field_from_impulses(height, width, points, values, alpha, sigma, truncate=6)
    ex, ey = analytic_field(height, width, points, values, alpha, sigma)
    assert dx.dtype == np.float64 and dx.shape == (height, width)
    np.testing.assert_allclose(dx, ex, rtol=0, atol=1e-4)
    np.testing.assert_allclose(dy, ey, rtol=0, atol=1e-4)


def test_field_with_default_truncation_meets_spec_for_paper_parameters():
    points, values = np.array([[10, 200], [150, 20]]), np.array([[500.0, -500.0], [-480, 333]])
    dx, dy = reference.field_from_impulses(240, 200, points, values, 500.0, 40.0)
    ex, ey = analytic_field(240, 200, points, values, 500.0, 40.0)
    assert np.abs(dx).max() == pytest.approx(24.87, abs=0.5)
    assert max(np.abs(dx - ex).max(), np.abs(dy - ey).max()) <= 1e-2


def test_field_rejects_off_grid_or_outside_points():
    with pytest.raises(ValueError, match="integer"):
        reference.field_from_impulses(10, 10, [[1.5, 2]], [[1, 1]], 1.0, 2.0)
    with pytest.raises(ValueError, match="inside"):
        reference.field_from_impulses(10, 10, [[10, 2]], [[1, 1]], 1.0, 2.0)
    with pytest.raises(ValueError, match="sigma"):
        reference.field_from_impulses(10, 10, [[1, 2]], [[1, 1]], 1.0, 0.0)


def smooth_image(height, width, channels, dtype, seed=0):
    """A smooth picture (a few levels per pixel) so fixed-point interpolators stay close."""
    rng = np.random.default_rng(seed)
    rows, cols = np.indices((height, width), dtype=np.float64)
    planes = []
    for _ in range(channels):
        fx, fy, phase = rng.uniform(0.02, 0.08, 2).tolist() + [rng.uniform(0, 6)]
        planes.append(0.5 + 0.45 * np.sin(fx * cols + phase) * np.cos(fy * rows))
    image = np.stack(planes, axis=-1)
    if np.issubdtype(dtype, np.integer):
        image = np.rint(image * np.iinfo(dtype).max)
    return image.astype(dtype)


@pytest.mark.parametrize("border", ["constant", "replicate", "reflect"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_warp_image_agrees_with_cv2_remap(border, dtype):
    cv2 = pytest.importorskip("cv2")
    cv2_border = {
        "constant": cv2.BORDER_CONSTANT,
        "replicate": cv2.BORDER_REPLICATE,
        "reflect": cv2.BORDER_REFLECT_101,
    }[border]
    height, width = 64, 80
    image = smooth_image(height, width, 3, dtype)
    points, values = np.array([[5, 5], [70, 60]]), np.array([[300.0, -200], [-250, 280]])
    dx, dy = reference.field_from_impulses(height, width, points, values, 300.0, 12.0)
    fill = 7
    out = reference.warp_image(image, dx, dy, border=border, fill=fill)
    rows, cols = np.indices((height, width), dtype=np.float32)
    expected = cv2.remap(
        image,
        cols + dx.astype(np.float32),
        rows + dy.astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2_border,
        borderValue=(fill,) * 4,
    )
    assert out.dtype == image.dtype and out.shape == image.shape
    # cv2 quantises coordinates to 1/32 px and weights to fixed point: a few levels on 16 bit.
    scale = 1.0 if dtype == np.float32 else np.iinfo(dtype).max / 255.0
    diff = np.abs(out.astype(np.float64) - expected.astype(np.float64)) / scale
    assert diff.max() <= (2.0 if dtype != np.float32 else 2.0 / 255.0)


def test_warp_image_identity_and_integer_shift():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (20, 30), dtype=np.uint8)
    zero = np.zeros((20, 30))
    assert np.array_equal(reference.warp_image(image, zero, zero), image)
    shifted = reference.warp_image(image, zero + 2, zero - 3, border="constant", fill=9)
    assert np.array_equal(shifted[3:, :-2], image[:-3, 2:])
    assert np.all(shifted[:, -2:] == 9) and np.all(shifted[:3] == 9)


@SETTINGS
@given(impulse_fields(max_side=60), st.data())
def test_exact_recovery_has_zero_residual_where_a_preimage_exists(case, data):
    height, width, points, values, alpha, sigma = case
    dx, dy = reference.field_from_impulses(height, width, points, values, alpha, sigma)
    inner = st.tuples(st.floats(0, width - 1), st.floats(0, height - 1))
    preimages = np.array(data.draw(st.lists(inner, min_size=1, max_size=4)))
    landmarks = bilinear_source(dx, dy, preimages)  # every landmark has a preimage
    moved, visible = reference.warp_landmarks_exact(dx, dy, landmarks)
    residual = np.hypot(*(bilinear_source(dx, dy, moved) - landmarks).T)
    assert np.all(residual <= 1e-6)
    assert np.all(visible)


def test_exact_constant_shift_and_out_of_frame():
    dx = np.full((50, 80), 30.0)
    dy = np.full((50, 80), -4.5)
    landmarks = np.array([[40.0, 20.0], [10.0, 20.0], [np.nan, 3.0], [60.0, 10.0]])
    for recover in (reference.warp_landmarks_exact, reference.warp_landmarks_paper):
        moved, visible = recover(dx, dy, landmarks, visible=[True, True, True, False])
        np.testing.assert_allclose(moved[0], [10.0, 24.5], atol=0.5 + 1e-9)
        assert visible.tolist() == [True, False, False, False]
        assert np.all(np.isnan(moved[2]))
        assert np.all(np.isfinite(moved[3]))


def test_exact_fold_returns_the_preimage_nearest_to_the_landmark():
    # 1-D fold along x: F(x) = x + d(x) is not monotone, so L = 30 has three preimages.
    width = 61
    x = np.arange(width, dtype=np.float64)
    dx = np.tile(25.0 * np.sin(x / 6.0), (3, 1))
    dy = np.zeros_like(dx)
    target = 30.0
    fine = np.linspace(0, width - 1, 600001)
    source = fine + np.interp(fine, x, dx[0])
    crossings = fine[np.flatnonzero(np.diff(np.sign(source - target)))]
    assert len(crossings) >= 2
    nearest = crossings[np.argmin(np.abs(crossings - target))]
    moved, visible = reference.warp_landmarks_exact(dx, dy, [[target, 1.0]])
    assert visible[0]
    assert moved[0, 0] == pytest.approx(nearest, abs=1e-3)
    assert moved[0, 1] == pytest.approx(1.0, abs=1e-9)


def brute_force_paper(dx, dy, landmark, n):
    """The paper's rule by full sorting and exhaustive nearest search."""
    height, width = dx.shape
    rows, cols = np.indices(dx.shape)
    ex = ((cols + dx.astype(np.float64)) - landmark[0]).ravel()
    ey = ((rows + dy.astype(np.float64)) - landmark[1]).ravel()
    index = np.arange(height * width)
    n = min(n, height * width)
    set_x = np.lexsort((index, np.abs(ex)))[:n]
    set_y = np.lexsort((index, np.abs(ey)))[:n]
    common = sorted(set(set_x.tolist()) & set(set_y.tolist()))
    if common:
        best = min(common, key=lambda i: (ex[i] ** 2 + ey[i] ** 2, i))
    else:
        yx = np.column_stack([set_y % width, set_y // width])

        def nearest(i):
            return np.min(np.hypot(yx[:, 0] - i % width, yx[:, 1] - i // width))

        best = min(set_x.tolist(), key=lambda i: (nearest(i), i))
    return np.array([best % width, best // width], dtype=np.float64)


@SETTINGS
@given(
    st.integers(1, 40),
    st.integers(1, 40),
    st.integers(1, 60),
    st.integers(0, 2**32 - 1),
)
def test_paper_matches_brute_force_including_ties(height, width, n, seed):
    rng = np.random.default_rng(seed)
    # quarter-pixel lattice values: many exact ties in |x + dx - Lx|
    dx = (rng.integers(-12, 13, (height, width)) / 4).astype(np.float32)
    dy = (rng.integers(-12, 13, (height, width)) / 4).astype(np.float32)
    landmarks = np.column_stack(
        [rng.integers(0, width, 4) + rng.choice([0, 0.25, 0.5], 4), rng.integers(0, height, 4)]
    ).astype(np.float64)
    moved, _ = reference.warp_landmarks_paper(dx, dy, landmarks, n_candidates=n)
    for landmark, got in zip(landmarks, moved, strict=True):
        assert np.array_equal(got, brute_force_paper(dx, dy, landmark, n))


def test_paper_uses_the_kd_tree_branch_when_sets_are_disjoint():
    # x and y candidates far apart: the answer is the X pixel nearest any Y pixel.
    dx = np.zeros((30, 30))
    dy = np.zeros((30, 30))
    dx[:, :] = 100.0
    dx[5, 20] = -15.0  # only this pixel sources x = 5
    dy[:, :] = 100.0
    dy[25, 2] = -22.0  # only this pixel sources y = 3
    moved, _ = reference.warp_landmarks_paper(dx, dy, [[5.0, 3.0]], n_candidates=1)
    assert moved[0].tolist() == [20.0, 5.0]
    assert np.array_equal(moved[0], brute_force_paper(dx, dy, (5.0, 3.0), 1))


def test_visibility_rule():
    landmarks = np.array([[1.0, 1.0], [np.nan, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, 4.0]])
    recovered = np.array([[1.0, 1.0], [np.nan, np.nan], [2.0, 2.0], [3.0, 3.0], [10.0, 4.0]])
    residuals = np.array([0.0, np.inf, 1.5, 0.2, 0.0])
    flags = reference.visibility(
        landmarks, np.array([True, True, True, False, True]), recovered, residuals, 8, 8, 1.0
    )
    assert flags.tolist() == [True, False, False, False, False]
