"""Kernel-level checks of ElasticField that the tolerance-based oracle tests cannot see.

The oracle tests allow one grey level, so a uint8 kernel that rounds down instead of to
nearest, or a multi-channel kernel that disagrees with the single-channel one, would pass them;
and the fold test of the reference does not run the Rust solver. These tests pin both.
"""

from __future__ import annotations

import numpy as np
import pytest

import elasticwarp as ew

reference = pytest.importorskip("elasticwarp.reference", reason="the reference needs scipy")

BORDERS = ("constant", "replicate", "reflect")
#: Mean signed error of the uint8 kernel against exact bilinear, grey levels: round to nearest
#: has none (the fixed-point error is < 0.13 levels either way); rounding down would give -0.5.
MAX_MEAN_BIAS = 0.05


def random_image(shape, seed):
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


@pytest.mark.parametrize("channels", [3, 4])
@pytest.mark.parametrize("border", BORDERS)
def test_multichannel_uint8_warp_equals_each_channel_warped_alone(channels, border):
    # Three-channel uint8 images take the AVX2 kernel where the CPU has it; single channels
    # always take the portable one. Both compute the same fixed-point formula bit for bit.
    image = random_image((97, 131, channels), seed=channels)
    field = ew.ElasticField.sample(97, 131, n_points=5, alpha=300.0, sigma=12.0, seed=11)
    fill = [7, 200, 33, 90][:channels]
    whole = field.warp_image(image, border=border, fill=fill)
    for c in range(channels):
        alone = field.warp_image(np.ascontiguousarray(image[..., c]), border=border, fill=fill[c])
        np.testing.assert_array_equal(whole[..., c], alone, err_msg=f"channel {c}")


@pytest.mark.parametrize("border", BORDERS)
def test_uint8_warp_is_unbiased_against_the_float_reference(border):
    image = random_image((120, 160, 3), seed=5)
    field = ew.ElasticField.sample(120, 160, n_points=4, alpha=400.0, sigma=15.0, seed=3)
    out = field.warp_image(image, border=border, fill=0).astype(np.float64)
    exact = reference.warp_image(
        image.astype(np.float64), field.dx.astype(np.float64), field.dy.astype(np.float64),
        border, 0.0,
    )  # fmt: skip
    error = out - exact
    assert np.abs(error).max() <= 1.0
    assert abs(error.mean()) <= MAX_MEAN_BIAS, f"mean signed error {error.mean():+.3f} levels"


#: Uniform shifts of the row [10, 20, 30, 40] under the reflect border: output x reads x + shift,
#: mirrored without repeating the edge pixel (reflect-101, period 6): -1 -> 1, -2 -> 2, 4 -> 2,
#: 5 -> 1, and more than a period away -7 -> 1, 9 -> 3, 12 -> 0.
REFLECTED_ROWS = {-1.0: [20, 10, 20, 30], -2.0: [30, 20, 10, 20], 2.0: [30, 40, 30, 20],
                  -1.5: [25, 15, 15, 25], 1.5: [25, 35, 35, 25], -7.0: [20, 10, 20, 30],
                  9.0: [40, 30, 20, 10], 15.5: [35, 25, 15, 15]}  # fmt: skip


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("dtype", [np.float32, np.uint8])
@pytest.mark.parametrize("channels", [None, 3])
def test_reflect_border_mirrors_about_the_edge_pixel(axis, dtype, channels):
    row = np.array([10, 20, 30, 40], dtype=dtype)
    image = row[None, :] if axis == "x" else row[:, None]
    if channels:
        image = np.repeat(image[..., None], channels, axis=-1)
    for shift, expected in REFLECTED_ROWS.items():
        along, across = np.full(image.shape[:2], shift), np.zeros(image.shape[:2])
        field = ew.ElasticField.from_arrays(*((along, across) if axis == "x" else (across, along)))
        out = field.warp_image(image, border="reflect").astype(np.float64)
        line = out[0] if axis == "x" else out[:, 0]
        want = np.array(expected, dtype=np.float64)
        want = want if not channels else np.repeat(want[:, None], channels, axis=-1)
        np.testing.assert_allclose(line, want, atol=1e-5, err_msg=f"shift {shift}")


def test_reflect_border_of_a_one_pixel_wide_image_repeats_that_pixel():
    column = np.array([[10.0], [20.0], [30.0]], dtype=np.float32)
    for shift in (-3.0, -1.0, 2.5, 7.0):
        field = ew.ElasticField.from_arrays(np.full((3, 1), shift), np.zeros((3, 1)))
        out = field.warp_image(column, border="reflect")
        np.testing.assert_allclose(out, column, atol=1e-5, err_msg=f"shift {shift}")


def test_exact_solver_returns_the_fold_preimage_nearest_to_the_landmark():
    # 1-D fold along x: P(x) = x + 25 sin(x / 6) is not monotone, so L = 30 has several
    # preimages; the Rust solver (not only the reference) must return the nearest one.
    width = 61
    x = np.arange(width, dtype=np.float64)
    dx = np.tile(25.0 * np.sin(x / 6.0), (3, 1)).astype(np.float32)
    field = ew.ElasticField.from_arrays(dx, np.zeros_like(dx))
    target = 30.0
    source = x + dx[1].astype(np.float64) - target
    cells = np.flatnonzero(np.sign(source[:-1]) != np.sign(source[1:]))
    crossings = cells + source[cells] / (source[cells] - source[cells + 1])
    assert len(crossings) >= 3
    nearest = crossings[np.argmin(np.abs(crossings - target))]
    assert np.abs(crossings - nearest).max() > 1.0  # the other preimages are far away
    moved, visible = field.warp_landmarks([[target, 1.0]], method="exact")
    assert visible[0]
    assert moved[0, 0] == pytest.approx(nearest, abs=1e-3)
    assert moved[0, 1] == pytest.approx(1.0, abs=1e-9)
