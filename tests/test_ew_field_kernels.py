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


def test_reflect_border_mirrors_about_the_edge_pixel():
    # One row [10, 20, 30, 40]; uniform shifts read x + shift, mirrored without repeating the
    # edge pixel (reflect-101): -1 -> 1, -2 -> 2, 4 -> 2, 5 -> 1.
    row = np.array([[10.0, 20.0, 30.0, 40.0]], dtype=np.float32)
    cases = {-1.0: [20, 10, 20, 30], -2.0: [30, 20, 10, 20], 2.0: [30, 40, 30, 20],
             -1.5: [25, 15, 15, 25], 1.5: [25, 35, 35, 25]}  # fmt: skip
    for shift, expected in cases.items():
        field = ew.ElasticField.from_arrays(np.full((1, 4), shift), np.zeros((1, 4)))
        out = field.warp_image(row, border="reflect")
        np.testing.assert_allclose(out[0], expected, atol=1e-5, err_msg=f"shift {shift}")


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
