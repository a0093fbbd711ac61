"""The Rust core (elasticwarp public API) against the numpy/scipy oracle elasticwarp.reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import elasticwarp as ew

reference = pytest.importorskip("elasticwarp.reference", reason="the reference needs scipy")
if not hasattr(ew, "ElasticField"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

SETTINGS = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
#: SPEC §1.1: field agreement with the reference, px.
FIELD_TOLERANCE = 1e-2
#: SPEC §1.2: residual of the exact method where the map is locally invertible, px.
EXACT_TOLERANCE = 1e-3
#: Truncation of the reference Gaussian used here: the tail beyond it is < 2e-8 of the peak.
TRUNCATE = 6.0
#: Largest displacement one impulse may produce in the drawn fields, px.
MAX_PEAK = 100.0
BORDERS = ("constant", "replicate", "reflect")


def alpha_for_peak(peak: float, sigma: float) -> float:
    """The alpha whose single-impulse peak displacement alpha²/(2π sigma²) is ``peak`` px."""
    return math.sqrt(peak * 2.0 * math.pi * sigma * sigma)


@st.composite
def sampled_fields(draw, max_side=300, max_peak=MAX_PEAK):
    height = draw(st.integers(1, max_side))
    width = draw(st.integers(1, max_side))
    sigma = draw(st.floats(1.0, 60.0))
    alpha = alpha_for_peak(draw(st.floats(0.0, max_peak)), sigma)
    n_points = draw(st.integers(0, 5))
    seed = draw(st.integers(0, 2**63 - 1))
    field = ew.ElasticField.sample(
        height, width, n_points=n_points, alpha=alpha, sigma=sigma, seed=seed
    )
    return field, alpha, sigma


def reference_field(field, alpha, sigma):
    height, width = field.dx.shape
    return reference.field_from_impulses(
        height, width, field.points, field.values, alpha, sigma, truncate=TRUNCATE
    )


def draw_image(data, height, width):
    dtype = data.draw(st.sampled_from([np.uint8, np.uint16, np.float32]))
    channels = data.draw(st.sampled_from([None, 1, 3, 4]))
    shape = (height, width) if channels is None else (height, width, channels)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    if dtype == np.float32:
        return rng.uniform(-1.0, 1.0, shape).astype(np.float32)
    return rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype, endpoint=True)


def source_points(dx, dy, points):
    """p + d(p), d bilinearly interpolated from the float32 field (independent of the core)."""
    dx = dx.astype(np.float64)
    dy = dy.astype(np.float64)
    height, width = dx.shape
    x, y = points[:, 0], points[:, 1]
    col = np.clip(np.floor(x).astype(int), 0, max(width - 2, 0))
    row = np.clip(np.floor(y).astype(int), 0, max(height - 2, 0))
    c1, r1 = np.minimum(col + 1, width - 1), np.minimum(row + 1, height - 1)
    s, t = x - col, y - row
    out = np.array(points, dtype=np.float64)
    for axis, d in enumerate((dx, dy)):
        top = (1 - s) * d[row, col] + s * d[row, c1]
        bottom = (1 - s) * d[r1, col] + s * d[r1, c1]
        out[:, axis] += (1 - t) * top + t * bottom
    return out


def locally_invertible(dx, dy, point, margin=0.05):
    """det of the bilinear map's Jacobian > margin on the 3x3 cells around ``point``.

    In a bilinear cell the determinant is affine in (s, t), so its sign on the four corners
    decides it on the whole cell.
    """
    height, width = dx.shape
    if height < 2 or width < 2:
        return False
    col = min(int(point[0]), width - 2)
    row = min(int(point[1]), height - 2)
    rows = slice(max(row - 1, 0), min(row + 2, height - 2) + 1)
    cols = slice(max(col - 1, 0), min(col + 2, width - 2) + 1)
    fx = np.arange(width) + dx.astype(np.float64)
    fy = np.arange(height)[:, None] + dy.astype(np.float64)
    fx_x, fy_x = np.diff(fx, axis=1), np.diff(fy, axis=1)  # along x, (H, W-1)
    fx_y, fy_y = np.diff(fx, axis=0), np.diff(fy, axis=0)  # along y, (H-1, W)
    dets = []
    for t in (0, 1):
        for s in (0, 1):
            along_x = (fx_x[t : t + height - 1], fy_x[t : t + height - 1])
            along_y = (fx_y[:, s : s + width - 1], fy_y[:, s : s + width - 1])
            dets.append(along_x[0] * along_y[1] - along_y[0] * along_x[1])
    return bool(all(np.all(d[rows, cols] > margin) for d in dets))


def draw_landmarks(data, height, width, count=4):
    coordinate = st.tuples(
        st.floats(-5.0, width + 4.0, allow_nan=False), st.floats(-5.0, height + 4.0)
    )
    return np.array(data.draw(st.lists(coordinate, min_size=1, max_size=count)))


# ------------------------------------------------------------------------------------- field


@SETTINGS
@given(sampled_fields())
def test_sampled_field_matches_reference(case):
    field, alpha, sigma = case
    height, width = field.dx.shape
    assert field.dx.dtype == np.float32 and field.dy.shape == (height, width)
    assert field.points.shape == field.values.shape == (len(field.points), 2)
    assert np.all(field.points == np.rint(field.points))
    assert np.all((field.points >= 0) & (field.points <= [width - 1, height - 1]))
    assert np.all(np.abs(field.values) <= alpha)
    rx, ry = reference_field(field, alpha, sigma)
    assert np.abs(field.dx - rx).max() <= FIELD_TOLERANCE
    assert np.abs(field.dy - ry).max() <= FIELD_TOLERANCE


@SETTINGS
@given(sampled_fields(max_side=120))
def test_from_impulses_reproduces_sample(case):
    field, alpha, sigma = case
    height, width = field.dx.shape
    again = ew.ElasticField.from_impulses(
        height, width, field.points, field.values, alpha=alpha, sigma=sigma
    )
    assert np.array_equal(again.dx, field.dx) and np.array_equal(again.dy, field.dy)


def test_peak_displacement_and_single_impulse():
    assert ew.peak_displacement(500.0, 40.0) == pytest.approx(24.868, abs=1e-3)
    assert ew.peak_displacement(200.0, 10.0) == pytest.approx(63.662, abs=1e-3)
    field = ew.ElasticField.from_impulses(
        101, 101, [[50, 50]], [[500.0, -500.0]], alpha=500.0, sigma=40.0
    )
    assert field.dx.max() == pytest.approx(ew.peak_displacement(500.0, 40.0), rel=1e-5)
    assert field.dy.min() == pytest.approx(-ew.peak_displacement(500.0, 40.0), rel=1e-5)


def test_edge_impulse_is_not_reflected():
    # The authors' replicate border made edge impulses explode; here the edge is harmless.
    field = ew.ElasticField.from_impulses(50, 50, [[0, 0]], [[100.0, 100.0]], alpha=100, sigma=10)
    assert field.dx.max() == pytest.approx(ew.peak_displacement(100, 10), rel=1e-5)


# ------------------------------------------------------------------------------------- image


@SETTINGS
@given(sampled_fields(), st.data())
def test_warp_image_matches_map_coordinates(case, data):
    field, _, _ = case
    height, width = field.dx.shape
    image = draw_image(data, height, width)
    border = data.draw(st.sampled_from(BORDERS))
    fill = data.draw(st.sampled_from([0, 1, 77]))
    out = field.warp_image(image, border=border, fill=fill)
    expected = reference.warp_image(image, field.dx, field.dy, border=border, fill=fill)
    assert out.dtype == image.dtype and out.shape == image.shape
    if image.dtype == np.float32:
        np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-4 * max(1.0, fill))
    else:
        assert np.abs(out.astype(np.int64) - expected.astype(np.int64)).max() <= 1


def test_zero_field_is_identity_for_every_border():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)
    field = ew.ElasticField.from_arrays(np.zeros((17, 23), np.float32), np.zeros((17, 23), "f4"))
    for border in BORDERS:
        assert np.array_equal(field.warp_image(image, border=border), image)


def test_warp_image_fill_value_and_constant_shift():
    image = np.full((10, 40), 200, np.uint8)
    field = ew.ElasticField.from_arrays(np.full((10, 40), 30.0, "f4"), np.zeros((10, 40), "f4"))
    out = field.warp_image(image, border="constant", fill=5)
    assert np.all(out[:, :9] == 200) and np.all(out[:, 10:] == 5)
    assert np.all(field.warp_image(image, border="replicate") == 200)


# --------------------------------------------------------------------------------- landmarks


@SETTINGS
@given(sampled_fields(max_side=160), st.data())
def test_paper_method_matches_reference(case, data):
    field, _, _ = case
    height, width = field.dx.shape
    landmarks = draw_landmarks(data, height, width)
    n = data.draw(st.sampled_from([1, 7, 200, 10**6]))
    got, got_visible = field.warp_landmarks(landmarks, method="paper", n_candidates=n)
    expected, expected_visible = reference.warp_landmarks_paper(
        field.dx, field.dy, landmarks, n_candidates=n
    )
    assert got.dtype == np.float64 and got.shape == landmarks.shape
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(got_visible, expected_visible)


@SETTINGS
@given(st.integers(1, 40), st.integers(1, 40), st.integers(1, 60), st.integers(0, 2**32 - 1))
def test_paper_method_tie_breaking_on_lattice_fields(height, width, n, seed):
    rng = np.random.default_rng(seed)
    dx = (rng.integers(-12, 13, (height, width)) / 4).astype(np.float32)
    dy = (rng.integers(-12, 13, (height, width)) / 4).astype(np.float32)
    landmarks = np.column_stack(
        [rng.integers(0, width, 5) + rng.choice([0, 0.25, 0.5], 5), rng.integers(0, height, 5)]
    ).astype(np.float64)
    field = ew.ElasticField.from_arrays(dx, dy)
    got, _ = field.warp_landmarks(landmarks, method="paper", n_candidates=n)
    expected, _ = reference.warp_landmarks_paper(dx, dy, landmarks, n_candidates=n)
    np.testing.assert_array_equal(got, expected)


@SETTINGS
@given(sampled_fields(max_side=160), st.data())
def test_exact_method_residual_where_locally_invertible(case, data):
    field, _, _ = case
    height, width = field.dx.shape
    landmarks = draw_landmarks(data, height, width)
    got, visible = field.warp_landmarks(landmarks, method="exact")
    assert got.dtype == np.float64 and got.shape == landmarks.shape
    expected, expected_visible = reference.warp_landmarks_exact(field.dx, field.dy, landmarks)
    for k, landmark in enumerate(landmarks):
        best = reference.min_residual(field.dx, field.dy, landmark)
        if best <= 1e-6 and locally_invertible(field.dx, field.dy, expected[k]):
            residual = np.hypot(*(source_points(field.dx, field.dy, got[k : k + 1])[0] - landmark))
            assert residual <= EXACT_TOLERANCE, (landmark, got[k], expected[k])
        if abs(best - 1.0) > 1e-3:  # away from the max_residual threshold
            assert visible[k] == expected_visible[k], (landmark, best)


@SETTINGS
@given(sampled_fields(max_side=160, max_peak=20.0), st.data())
def test_exact_method_matches_reference_on_injective_fields(case, data):
    field, _, _ = case
    height, width = field.dx.shape
    steps = [
        np.abs(np.diff(d, axis=a)).max(initial=0) for d in (field.dx, field.dy) for a in (0, 1)
    ]
    assume(math.hypot(*steps) < 0.9)  # Lipschitz bound of d below 1: p + d(p) is injective
    landmarks = draw_landmarks(data, height, width)
    got, visible = field.warp_landmarks(landmarks)
    expected, expected_visible = reference.warp_landmarks_exact(field.dx, field.dy, landmarks)
    for k, landmark in enumerate(landmarks):
        if reference.min_residual(field.dx, field.dy, landmark) <= 1e-6:
            np.testing.assert_allclose(got[k], expected[k], atol=2 * EXACT_TOLERANCE)
            assert visible[k] and expected_visible[k]


def test_exact_constant_shift_moves_a_landmark_out_of_frame():
    dx = np.full((60, 200), 30.0, np.float32)
    dy = np.full((60, 200), -2.25, np.float32)
    field = ew.ElasticField.from_arrays(dx, dy)
    landmarks = np.array([[10.0, 20.0], [100.0, 20.0], [231.0, 5.0]])
    for method in ("exact", "paper"):
        got, visible = field.warp_landmarks(landmarks, method=method)
        assert visible.tolist() == [False, True, False], method
        np.testing.assert_allclose(got[1], [70.0, 22.25], atol=0.5 if method == "paper" else 1e-6)
        assert np.all(np.isfinite(got))


def test_nan_and_invisible_inputs():
    field = ew.ElasticField.sample(80, 90, alpha=300.0, sigma=20.0, seed=4)
    landmarks = np.array([[40.0, 40.0], [np.nan, 10.0], [30.0, 50.0], [np.nan, np.nan]])
    for method in ("exact", "paper"):
        got, visible = field.warp_landmarks(
            landmarks, visible=[True, True, False, False], method=method
        )
        assert visible.tolist() == [True, False, False, False]
        assert np.all(np.isnan(got[1])) and np.all(np.isnan(got[3]))
        alone, alone_visible = field.warp_landmarks(landmarks[2:3], method=method)
        np.testing.assert_array_equal(got[2], alone[0])  # coordinates still computed
        assert alone_visible[0]


def test_max_residual_controls_visibility():
    dx = np.full((40, 40), 20.0, np.float32)
    field = ew.ElasticField.from_arrays(dx, np.zeros_like(dx))
    landmark = np.array([[15.0, 20.0]])  # preimage x = -5: residual 5 at the left edge
    for method in ("exact", "paper"):
        assert not field.warp_landmarks(landmark, method=method, max_residual=4.9)[1][0]
    got, visible = field.warp_landmarks(landmark, method="exact", max_residual=5.1)
    assert got[0] == pytest.approx([0.0, 20.0], abs=1e-6)
    assert visible[0]


def test_empty_landmarks():
    field = ew.ElasticField.sample(20, 20, seed=1)
    for method in ("exact", "paper"):
        got, visible = field.warp_landmarks(np.zeros((0, 2)), method=method)
        assert got.shape == (0, 2) and visible.shape == (0,)


# ---------------------------------------------------------------------------------- warp()


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 200), st.integers(1, 200), st.integers(0, 2**32 - 1), st.data())
def test_warp_matches_reference_warp(height, width, seed, data):
    image = draw_image(data, height, width)
    landmarks = draw_landmarks(data, height, width)
    method = data.draw(st.sampled_from(["exact", "paper"]))
    border = data.draw(st.sampled_from(BORDERS))
    sigma = data.draw(st.floats(1.0, 40.0))
    alpha = alpha_for_peak(data.draw(st.floats(0.0, 60.0)), sigma)
    result = ew.warp(
        image, landmarks, alpha=alpha, sigma=sigma, seed=seed, border=border, method=method
    )
    field = result.field
    assert isinstance(field, ew.ElasticField)
    assert result.image.shape == image.shape and result.image.dtype == image.dtype
    same = ew.ElasticField.sample(height, width, alpha=alpha, sigma=sigma, seed=seed)
    assert np.array_equal(same.dx, field.dx)
    np.testing.assert_array_equal(result.image, field.warp_image(image, border=border))
    moved, visible = field.warp_landmarks(landmarks, method=method)
    np.testing.assert_array_equal(result.landmarks, moved)
    np.testing.assert_array_equal(result.visible, visible)
    ref = reference.warp(
        image,
        landmarks,
        points=field.points,
        values=field.values,
        alpha=alpha,
        sigma=sigma,
        border=border,
        method=method,
        truncate=TRUNCATE,
    )
    assert np.abs(ref.dx - field.dx).max() <= FIELD_TOLERANCE
    assert ref.image.shape == image.shape and ref.image.dtype == image.dtype
    assert ref.visible.shape == result.visible.shape


def test_warp_without_landmarks_and_defaults():
    image = np.zeros((30, 40, 3), np.uint8)
    result = ew.warp(image, seed=3)
    assert result.landmarks is None and result.visible is None
    assert len(result.field.points) == 3
    assert result.field.seed == 3
    drawn = ew.warp(image).field.seed
    assert isinstance(drawn, int)
    again = ew.warp(image, seed=drawn)
    assert np.array_equal(again.field.dx, ew.ElasticField.sample(30, 40, seed=drawn).dx)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 300), st.integers(1, 300), st.integers(0, 2**32 - 1), st.data())
def test_warp_without_landmarks_equals_the_warp_through_the_stored_field(height, width, seed, data):
    """Without landmarks warp() evaluates the field inside the resampling (no stored grid):
    the same image bits as through the stored field, and the same field when it is read."""
    image = draw_image(data, height, width)
    border = data.draw(st.sampled_from(BORDERS))
    sigma = data.draw(st.floats(1.0, 40.0))
    alpha = alpha_for_peak(data.draw(st.floats(0.0, 60.0)), sigma)
    n_points = data.draw(st.integers(0, 6))
    kwargs = dict(n_points=n_points, alpha=alpha, sigma=sigma, seed=seed)
    result = ew.warp(image, border=border, fill=7, **kwargs)
    stored = ew.ElasticField.sample(height, width, **kwargs)
    expected = stored.warp_image(image, border=border, fill=7)
    assert result.image.dtype == image.dtype
    np.testing.assert_array_equal(result.image, expected)
    np.testing.assert_array_equal(result.field.dx, stored.dx)
    np.testing.assert_array_equal(result.field.dy, stored.dy)
    with_landmarks = ew.warp(image, [[0.0, 0.0]], border=border, fill=7, **kwargs)
    np.testing.assert_array_equal(with_landmarks.image, result.image)


def test_visibility_uses_the_true_minimum_on_the_frame_edge():
    # No preimage: the closest source lies on the edge x = 2 with residual ~0.941 <= 1, so the
    # landmark is visible and the recovered point sits there (found by hypothesis).
    field = ew.ElasticField.sample(38, 3, n_points=2, alpha=11.209982432795858, sigma=2.0,
                                   seed=57579640157)  # fmt: skip
    landmark = np.array([[0.75, 20.5]])
    best = reference.min_residual(field.dx, field.dy, landmark[0])
    assert 0.9 < best < 0.95
    got, visible = field.warp_landmarks(landmark, method="exact")
    residual = np.hypot(*(source_points(field.dx, field.dy, got)[0] - landmark[0]))
    assert residual <= best + 1e-3
    assert visible[0]
    assert field.warp_landmarks(landmark, method="paper")[1][0]


def test_spec_defaults_are_the_ones_used():
    """SPEC §1.3 / §3.1: n_points=3, alpha=500, sigma=40, border "constant" with fill 0,
    method "exact", max_residual 1 px; a Warp's bilinear antialiased image, float32 source map,
    expanding rotation and unchanged affine canvas."""
    sampled = ew.ElasticField.sample(16, 12, seed=4)
    assert (len(sampled.points), sampled.alpha, sampled.sigma) == (3, 500.0, 40.0)
    assert np.array_equal(
        sampled.dx, ew.ElasticField.sample(16, 12, n_points=3, alpha=500.0, sigma=40.0, seed=4).dx
    )
    image = np.random.default_rng(0).integers(0, 256, (16, 12, 3), dtype=np.uint8)
    explicit = sampled.warp_image(image, border="constant", fill=0)
    assert np.array_equal(sampled.warp_image(image), explicit)
    assert not np.array_equal(explicit, sampled.warp_image(image, fill=1))
    # A constant shift of 1.25 px: the landmark at x = 0 has its nearest source 1.25 px away
    # (invisible), the one at x = 0.5 0.75 px away (visible) under the 1 px default.
    shift = ew.ElasticField.from_arrays(np.full((8, 8), 1.25), np.zeros((8, 8)))
    edge = np.array([[0.0, 3.0], [0.5, 3.0]])
    assert shift.warp_landmarks(edge)[1].tolist() == [False, True]
    assert ew.Warp(8, 8).elastic(shift).apply_points(edge)[1].tolist() == [False, True]
    assert shift.warp_landmarks(edge, max_residual=1.3)[1].tolist() == [True, True]
    gentle, inner = ew.ElasticField.sample(16, 12, alpha=30.0, sigma=4.0, seed=4), [[5.3, 7.6]]
    exact, paper = (gentle.warp_landmarks(inner, method=m)[0] for m in ("exact", "paper"))
    assert np.array_equal(gentle.warp_landmarks(inner)[0], exact)
    assert np.array_equal(ew.Warp(16, 12).elastic(gentle).apply_points(inner)[0], exact)
    assert not np.array_equal(exact, paper)
    warp = ew.Warp(16, 12).rotate(30.0)
    assert warp.shape != (16, 12)  # expanded
    assert warp.shape == ew.Warp(16, 12).rotate(30.0, expand=True).shape
    assert ew.Warp(16, 12).affine(np.eye(2, 3)).shape == (16, 12)
    assert warp.source_map().dtype == np.float32
    shrink = ew.Warp(16, 12).resize(4, 3)
    grey = image[..., 0]  # random values: a box reduction changes them
    assert np.array_equal(shrink.apply_image(grey),
                          shrink.apply_image(grey, border="constant", fill=0,
                                             interpolation="bilinear", antialias=True))  # fmt: skip
    assert not np.array_equal(shrink.apply_image(grey), shrink.apply_image(grey, antialias=False))
    assert np.array_equal(
        ew.rotate(image, angle_deg=20.0).image,
        ew.rotate(image, angle_deg=20.0, expand=True, border="replicate", fill=0).image,
    )
