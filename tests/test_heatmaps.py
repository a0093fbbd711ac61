"""Gaussian heatmap targets and argmax decoding (fashionnet.heatmaps)."""

import numpy as np
import pytest
import torch
from refusals import assert_refusal

from fashionnet.heatmaps import gaussian_heatmaps, gaussian_heatmaps_torch, heatmap_argmax


def test_peak_is_one_at_the_landmark_pixel_centre():
    maps = gaussian_heatmaps(np.array([[5.0, 3.0]]), np.array([True]), 8, 10, sigma=1.5)
    assert maps.shape == (1, 8, 10)
    assert maps.dtype == np.float32
    assert maps[0, 3, 5] == pytest.approx(1.0)
    assert np.unravel_index(maps[0].argmax(), maps[0].shape) == (3, 5)  # (row y, column x)
    # exp(-d^2 / (2 sigma^2)) one pixel to the right
    assert maps[0, 3, 6] == pytest.approx(np.exp(-1 / (2 * 1.5**2)), rel=1e-6)


def test_invisible_and_nan_landmarks_give_zero_maps():
    points = np.array([[2.0, 2.0], [np.nan, 1.0], [1.0, 1.0]])
    maps = gaussian_heatmaps(points, np.array([True, True, False]), 6, 6, sigma=1.0)
    assert maps[0].max() == pytest.approx(1.0)
    assert not maps[1].any()
    assert not maps[2].any()


def test_subpixel_landmark_keeps_symmetry():
    maps = gaussian_heatmaps(np.array([[2.5, 1.0]]), np.array([True]), 3, 6, sigma=1.0)
    assert maps[0, 1, 2] == pytest.approx(maps[0, 1, 3])
    assert maps[0].max() < 1.0


@pytest.mark.parametrize("sigma", [0.7, 5.0, 40.0])
def test_windowed_rendering_equals_the_full_float64_product_bit_for_bit(sigma):
    # Reference: the whole (K, H, W) product in float64, rounded once to float32.
    rng = np.random.default_rng(int(sigma * 10))
    for _ in range(20):
        points = rng.uniform(-60, 260, size=(8, 2))
        visible = rng.uniform(size=8) > 0.2
        height, width = rng.integers(1, 230, size=2)
        xs, ys = np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
        gx = np.exp(-((xs[None, :] - points[:, 0:1]) ** 2) / (2.0 * sigma**2))
        gy = np.exp(-((ys[None, :] - points[:, 1:2]) ** 2) / (2.0 * sigma**2))
        expected = (gy[:, :, None] * gx[:, None, :]).astype(np.float32)
        expected[~visible] = 0.0
        maps = gaussian_heatmaps(points, visible, int(height), int(width), sigma)
        assert maps.tobytes() == expected.tobytes()


def test_torch_twin_matches_numpy():
    rng = np.random.default_rng(0)
    points = rng.uniform(-2, 20, size=(3, 4, 2))
    visible = rng.uniform(size=(3, 4)) > 0.3
    batch = gaussian_heatmaps_torch(
        torch.from_numpy(points), torch.from_numpy(visible), 16, 18, sigma=2.0
    )
    assert batch.shape == (3, 4, 16, 18)
    for b in range(3):
        expected = gaussian_heatmaps(points[b], visible[b], 16, 18, sigma=2.0)
        np.testing.assert_allclose(batch[b].numpy(), expected, atol=1e-6)


def test_torch_twin_dtype_and_argument_checks():
    points = torch.tensor([[[3, 7], [11, 0]]])
    visible = torch.ones(1, 2, dtype=torch.bool)
    maps = gaussian_heatmaps_torch(points, visible, 16, 12, sigma=1.5)
    assert maps.dtype == torch.float32
    torch.testing.assert_close(maps, gaussian_heatmaps_torch(points.double(), visible, 16, 12,
                                                             sigma=1.5).float())  # fmt: skip
    assert gaussian_heatmaps_torch(points.double(), visible, 4, 4, 1.0).dtype == torch.float64
    default = torch.get_default_dtype()
    try:  # integer input is rendered in float32 whatever torch's default float type
        torch.set_default_dtype(torch.float64)
        assert gaussian_heatmaps_torch(points, visible, 16, 12, sigma=1.5).dtype == torch.float32
    finally:
        torch.set_default_dtype(default)
    for name, value, kind in (("sigma", 0.0, ValueError), ("sigma", "1", TypeError),
                              ("height", 0, ValueError), ("width", 1.5, ValueError)):  # fmt: skip
        args = {"height": 4, "width": 4, "sigma": 1.0, name: value}
        with pytest.raises(kind, match=rf"^{name} must be"):
            gaussian_heatmaps_torch(points, visible, **args)


def test_argmax_recovers_rendered_landmarks():
    points = torch.tensor([[[3.0, 7.0], [11.0, 0.0]], [[0.0, 15.0], [8.0, 8.0]]])
    visible = torch.ones(2, 2, dtype=torch.bool)
    maps = gaussian_heatmaps_torch(points, visible, 16, 12, sigma=1.0)
    coords, scores = heatmap_argmax(maps)
    torch.testing.assert_close(coords, points)
    torch.testing.assert_close(scores, torch.ones(2, 2))


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"height": 0}, ValueError),
        ({"width": 2.5}, ValueError),
        ({"sigma": 0.0}, ValueError),
        ({"sigma": "1"}, TypeError),
        ({"landmarks": np.zeros((3,))}, ValueError),
        ({"visible": np.ones(2, bool)}, ValueError),
    ],
)
def test_bad_arguments_are_rejected(kwargs, error):
    args = {
        "landmarks": np.zeros((3, 2)),
        "visible": np.ones(3, bool),
        "height": 4,
        "width": 4,
        "sigma": 1.0,
    }
    args.update(kwargs)
    with pytest.raises(error, match=next(iter(kwargs))):
        gaussian_heatmaps(**args)


@pytest.mark.parametrize("name", ["height", "width"])
def test_map_size_is_checked_by_name_from_one_pixel(name):
    args = {"landmarks": np.zeros((3, 2)), "visible": np.ones(3, bool), "height": 4, "width": 4,
            "sigma": 1.0}  # fmt: skip
    with pytest.raises(ValueError, match=rf"^{name} must be an int >= 1, got 0$"):
        gaussian_heatmaps(**{**args, name: 0})
    maps = gaussian_heatmaps(**{**args, name: 1})
    assert maps.shape == ((3, 1, 4) if name == "height" else (3, 4, 1))


def test_argmax_rejects_wrong_rank():
    with pytest.raises(ValueError, match="heatmaps"):
        heatmap_argmax(torch.zeros(4, 4))


_POINTS, _VISIBLE = torch.zeros(1, 2, 2), torch.ones(1, 2, dtype=torch.bool)
MESSAGE_CASES = [
    (
        lambda: gaussian_heatmaps(np.zeros((2, 3)), np.ones(2), 4, 4, 1.0),
        ValueError,
        "landmarks must have shape (K, 2), got (2, 3)",
    ),
    (
        lambda: gaussian_heatmaps(np.zeros((2, 2)), np.ones(3), 4, 4, 1.0),
        ValueError,
        "visible must have shape (2,), got (3,)",
    ),
    (
        lambda: gaussian_heatmaps(np.zeros((2, 2)), np.ones(2), 4, 4, -1),
        ValueError,
        "sigma must be finite and > 0, got -1",
    ),
    (
        lambda: gaussian_heatmaps(np.zeros((2, 2)), np.ones(2), 4, True, 1.0),
        ValueError,
        "width must be an int >= 1, got True",
    ),
    (
        lambda: gaussian_heatmaps_torch(np.zeros((1, 2, 2)), _VISIBLE, 4, 4, 1.0),
        TypeError,
        "landmarks and visible must be torch tensors, got ndarray and Tensor",
    ),
    (
        lambda: gaussian_heatmaps_torch(_POINTS, [[True, True]], 4, 4, 1.0),
        TypeError,
        "landmarks and visible must be torch tensors, got Tensor and list",
    ),
    (
        lambda: gaussian_heatmaps_torch(torch.zeros(2, 2), _VISIBLE, 4, 4, 1.0),
        ValueError,
        "landmarks must have shape (B, K, 2), got (2, 2)",
    ),
    (
        lambda: gaussian_heatmaps_torch(torch.zeros(1, 2, 3), _VISIBLE, 4, 4, 1.0),
        ValueError,
        "landmarks must have shape (B, K, 2), got (1, 2, 3)",
    ),
    (
        lambda: gaussian_heatmaps_torch(_POINTS, torch.ones(2, 1), 4, 4, 1.0),
        ValueError,
        "visible must have shape (1, 2), got (2, 1)",
    ),
    (
        lambda: gaussian_heatmaps_torch(_POINTS, _VISIBLE, 4, 4, float("inf")),
        ValueError,
        "sigma must be finite, got inf",
    ),
    (
        lambda: gaussian_heatmaps_torch(_POINTS, _VISIBLE, 4, 0, 1.0),
        ValueError,
        "width must be an int >= 1, got 0",
    ),
    (
        lambda: gaussian_heatmaps_torch(_POINTS, _VISIBLE, 0, 4, 1.0),
        ValueError,
        "height must be an int >= 1, got 0",
    ),
    (
        lambda: heatmap_argmax(np.zeros((1, 1, 2, 2))),
        TypeError,
        "heatmaps must be a torch tensor, got ndarray",
    ),
    (
        lambda: heatmap_argmax(torch.zeros(1, 2, 3)),
        ValueError,
        "heatmaps must have shape (B, K, H, W), got (1, 2, 3)",
    ),
]


@pytest.mark.parametrize(("call", "kind", "message"), MESSAGE_CASES)
def test_every_refusal_names_the_argument_and_what_it_got(call, kind, message):
    assert_refusal(call, kind, message)


def test_argmax_takes_the_row_from_the_flat_index_of_a_wide_map():
    maps = torch.zeros(1, 2, 3, 5)
    maps[0, 0, 2, 4] = 1.0  # x = 4, y = 2: the last pixel of a 3 x 5 map
    maps[0, 1, 1, 0] = 0.5
    coords, scores = heatmap_argmax(maps)
    assert coords.dtype == torch.float32 and coords.tolist() == [[[4.0, 2.0], [0.0, 1.0]]]
    assert scores.tolist() == [[1.0, 0.5]]


def test_the_torch_twin_accepts_a_one_pixel_map():
    maps = gaussian_heatmaps_torch(torch.zeros(1, 1, 2), torch.ones(1, 1), 1, 1, 1e-9)
    assert maps.shape == (1, 1, 1, 1) and float(maps) == 1.0


@pytest.mark.parametrize("sigma", [0.7, 3.0])
def test_torch_twin_matches_numpy_for_any_sigma_and_a_nan_zeroes_only_its_own_map(sigma):
    points = torch.tensor([[[3.2, 7.5], [np.nan, 4.0], [11.0, 2.5]],
                           [[0.0, 15.0], [8.0, 8.0], [5.5, 5.5]]])  # fmt: skip
    visible = torch.ones(2, 3, dtype=torch.bool)
    batch = gaussian_heatmaps_torch(points, visible, 16, 13, sigma)
    for b in range(2):
        expected = gaussian_heatmaps(points[b].numpy(), visible[b].numpy(), 16, 13, sigma)
        np.testing.assert_allclose(batch[b].numpy(), expected, atol=1e-6)
    assert float(batch[0, 1].abs().max()) == 0.0 and float(batch[0, 0].max()) > 0.5
