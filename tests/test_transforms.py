"""Transforms: landmarks follow the content, one Warp = one resampling per sample, replayable
draws, no global RNG, batch layout.

Landmarks-follow-content: a dark image with one bright Gaussian dot (sigma 1.2 px) at one
landmark at a time; after a transform the intensity centroid of the dot must lie within 1 px
of the transformed landmark. Elastic warps use moderate parameters (alpha 150, sigma 20 at
~100 px: peak displacement 9 px, everywhere invertible) and method="exact".
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torchvision
from hypothesis import given, settings
from hypothesis import strategies as st
from refusals import assert_refusal

import elasticwarp
from fashionnet import vocab
from fashionnet.data import open_dataset
from fashionnet.inputs import warp_parameters
from fashionnet.transforms import (
    BBoxCrop,
    Compose,
    ElasticWarp,
    GeometricTransform,
    HeatmapTargets,
    Normalize,
    RandomRotation,
    Resize,
    ToTensor,
    Transform,
    current_bbox,
    preset,
)

H, W = 96, 128
BBOX = np.array([20.0, 16.0, 108.0, 80.0])
POINTS = np.array([[40, 24], [88, 26], [28, 50], [100, 52], [45, 60], [84, 62], [36, 72],
                   [96, 74]], dtype=np.float64)  # fmt: skip
DOT_SIGMA = 1.2
#: Landmarks on and near the frame's edges (a strong warp pushes some out).
EDGE_POINTS = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1], [2, H / 2],
                        [W - 3, H / 3], [W / 2, 1], [W / 3, H - 2]], dtype=np.float64)  # fmt: skip
ELASTIC = {"alpha": 150.0, "sigma": 20.0, "method": "exact"}


def make_sample(dots=range(8), image=None) -> dict:
    if image is None:
        ys, xs = np.mgrid[0:H, 0:W]
        field = np.zeros((H, W))
        for k in dots:
            x, y = POINTS[k]
            field += np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * DOT_SIGMA**2))
        image = np.repeat((np.clip(field, 0, 1) * 250)[..., None], 3, axis=2).astype(np.uint8)
    return {
        "image": image,
        "landmarks": POINTS.copy(),
        "visible": np.ones(8, bool),
        "in_picture": np.ones(8, bool),
        "bbox": BBOX.copy(),
        "clothes_type": 3,
        "category": 40,
        "category_set": np.eye(50, dtype=bool)[40],
        "attributes": np.zeros(1000, np.float32),
        "path": "dots.png",
    }


def _as_array(image) -> np.ndarray:
    if isinstance(image, torch.Tensor):
        return image.permute(1, 2, 0).numpy() * 255.0
    return np.asarray(image, dtype=np.float64)


def centroid(image, near, radius=6) -> np.ndarray | None:
    """Intensity centroid of the dot in a window around ``near`` (None if cut by the frame)."""
    gray = _as_array(image)[..., 0]
    x, y = np.round(np.asarray(near, dtype=np.float64)).astype(int)
    if not (radius <= x < gray.shape[1] - radius and radius <= y < gray.shape[0] - radius):
        return None
    window = gray[y - radius : y + radius + 1, x - radius : x + radius + 1]
    weights = np.where(window > 0.1 * window.max(), window, 0.0)
    ys, xs = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return np.array([(weights * xs).sum(), (weights * ys).sum()]) / weights.sum() + (x, y)


TRANSFORMS = {
    "BBoxCrop": lambda: BBoxCrop(margin=0.1),
    "Resize": lambda: Resize((112, 80)),
    "RandomRotation": lambda: RandomRotation(180, p=1.0),
    "ElasticWarp": lambda: ElasticWarp(p=1.0, **ELASTIC),
    "none": lambda: preset("none", 96, heatmap_sigma=None, normalize=False),
    "R": lambda: preset("R", 96, rotation_p=1.0, heatmap_sigma=None, normalize=False),
    "EW": lambda: preset("EW", 96, elastic_p=1.0, heatmap_sigma=None, normalize=False, **ELASTIC),
    "R+EW": lambda: preset(
        "R&EW", 96, rotation_p=1.0, elastic_p=1.0, heatmap_sigma=None, normalize=False, **ELASTIC
    ),  # fmt: skip
}


@pytest.mark.parametrize("name", list(TRANSFORMS))
@pytest.mark.parametrize("seed", [0, 1])
def test_landmarks_follow_content(name, seed):
    transform = TRANSFORMS[name]()
    params = transform.get_params(make_sample(), np.random.default_rng(seed))
    checked = 0
    for k in range(8):
        out = transform.apply(make_sample([k]), params)
        if not bool(out["visible"][k]):
            continue
        found = centroid(out["image"], out["landmarks"][k])
        if found is None:
            continue
        error = np.linalg.norm(found - np.asarray(out["landmarks"][k], dtype=np.float64))
        assert error <= 1.0, (name, k, found, out["landmarks"][k])
        checked += 1
    assert checked >= 6


def test_rotation_angle_sign_is_counter_clockwise():
    out = RandomRotation(180, p=1.0).apply(make_sample(), {"apply": True, "angle": 90.0})
    # +90 deg is counter-clockwise on screen (y down): offset (dx, dy) becomes (dy, -dx)
    before = POINTS[1] - (BBOX[:2] + BBOX[2:]) / 2
    after = out["landmarks"][1] - (out["bbox"][:2] + out["bbox"][2:]) / 2
    np.testing.assert_allclose(after, [before[1], -before[0]], atol=1e-6)


def _smooth_sample() -> dict:
    ys, xs = np.mgrid[0:H, 0:W]
    smooth = np.stack([xs * 2, ys * 2, 128 + 60 * np.sin(xs / 9.0) * np.cos(ys / 7.0)], -1)
    return make_sample(image=np.clip(smooth, 0, 255).astype(np.uint8))


def _pixels(tensor: torch.Tensor) -> np.ndarray:
    """ToTensor's (3, H, W) float image back to H x W x 3 uint8 (exact: k / 255 round-trips)."""
    return (tensor.permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)


def test_none_image_is_the_single_resample_warp_of_crop_and_resize():
    sample = _smooth_sample()
    out = preset("none", 40, heatmap_sigma=None, normalize=False)(sample)
    x0, y0, width, height = BBoxCrop().window(BBOX)
    warp = elasticwarp.Warp(H, W).crop(x0, y0, width, height).resize(40, 40)
    np.testing.assert_array_equal(
        _pixels(out["image"]), warp.apply_image(sample["image"], border="replicate")
    )
    points, _ = warp.apply_points(POINTS)
    np.testing.assert_array_equal(out["landmarks"].numpy(), points.astype(np.float32))


class _CountingWarp:
    """Counts Warp.apply_image calls (a second interpolation would be a second call or a
    different image)."""

    def __init__(self, monkeypatch):
        self.calls = 0
        original = elasticwarp.Warp.apply_image

        def counted(warp, image, **options):
            self.calls += 1
            return original(warp, image, **options)

        monkeypatch.setattr(elasticwarp.Warp, "apply_image", counted)


@pytest.mark.parametrize("name", ["R", "EW", "R+EW"])
def test_augmented_images_come_from_one_resample(name, monkeypatch):
    sample = _smooth_sample()
    transform = preset(name, 48, rotation_p=1.0, elastic_p=1.0, heatmap_sigma=None,
                       normalize=False, **ELASTIC)  # fmt: skip
    counter = _CountingWarp(monkeypatch)
    for seed in range(3):
        params = transform.get_params(sample, np.random.default_rng(seed))
        calls = counter.calls
        out = transform.apply(sample, params)
        assert counter.calls == calls + 1
        # the same draw as ONE Warp from the decoded image, resampled once: bit-identical
        stages = dict(zip(map(type, transform.transforms), params["stages"], strict=False))
        warp = elasticwarp.Warp(H, W)
        if RandomRotation in stages:
            centre = ((BBOX[0] + BBOX[2]) / 2, (BBOX[1] + BBOX[3]) / 2)
            warp = warp.rotate(stages[RandomRotation]["angle"], center=centre, expand=True)
        x1, y1, x2, y2 = BBOX
        corners, _ = warp.apply_points(np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]]))
        hull = np.concatenate([corners.min(0), corners.max(0)])
        warp = warp.crop(*BBoxCrop().window(hull)).resize(48, 48)
        if ElasticWarp in stages:
            seed_drawn = stages[ElasticWarp]["seed"]
            warp = warp.elastic(n_points=3, alpha=ELASTIC["alpha"], sigma=ELASTIC["sigma"],
                                seed=seed_drawn)  # fmt: skip
        expected = warp.apply_image(sample["image"], border="replicate")
        np.testing.assert_array_equal(_pixels(out["image"]), expected)


def test_one_chain_matches_the_stages_one_by_one():
    """The chain's single resampling equals applying the stages one after another (three
    resamplings) within interpolation error, and moves landmarks and bbox the same. One by
    one, the crop follows the rotated bbox as ``apply_boxes`` hands it on (the hull of the
    region at pixel-centre resolution, up to 0.5 px from the corner hull the chain crops
    around), hence the 1 px tolerance."""
    sample = _smooth_sample()
    stages = [RandomRotation(180, p=1.0), BBoxCrop(0.05), Resize(64)]
    for seed in range(4):
        params = Compose(stages).get_params(sample, np.random.default_rng(seed))
        chained = Compose(stages).apply(sample, params)
        step = sample
        for t, p in zip(stages, params["stages"], strict=True):
            step = t.apply(step, p)
        np.testing.assert_allclose(chained["landmarks"], step["landmarks"], atol=1.0)
        np.testing.assert_allclose(chained["bbox"], step["bbox"], atol=3.0)
        np.testing.assert_array_equal(chained["visible"], step["visible"])
        diff = np.abs(chained["image"].astype(int) - step["image"].astype(int))
        assert chained["image"].shape == step["image"].shape == (64, 64, 3)
        assert diff.mean() < 1.5 and np.percentile(diff, 99) <= 6, (diff.mean(), diff.max())


@pytest.mark.parametrize(
    "bbox",
    [BBOX, [-30.0, -0.0, 200.0, 90.0], [-0.0, -0.0, 0.0, 0.0], [np.nan, 16.0, 108.0, 80.0]],
)
def test_current_bbox_is_the_clipped_hull_of_the_moved_corners(bbox):
    """Bit for bit the numpy definition: min/max of the corners ``apply_points`` moves,
    clipped to the frame (a signed zero comes out +0.0, an axis with a NaN corner is NaN)."""
    bbox = np.asarray(bbox)
    for warp in (
        elasticwarp.Warp(H, W).rotate(33.0, center=(60.5, 41.0)),
        elasticwarp.Warp(H, W).rotate(-120.0).crop(10.25, 5.5, 70, 60),
        elasticwarp.Warp(H, W).crop(30.0, 20.0, 40, 30).resize(64, 64),
        elasticwarp.Warp(H, W).crop(0.0, 0.0, 50, 40),  # -0.0 corners stay -0.0
    ):
        x1, y1, x2, y2 = bbox
        corners, _ = warp.apply_points(np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]]))
        height, width = warp.shape
        hull = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
        expected = np.clip(hull, 0, [width - 1, height - 1, width - 1, height - 1])
        got = current_bbox(warp, bbox)
        assert got.dtype == np.float64 and got.shape == (4,)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
        finite = ~np.isnan(expected)
        assert got[finite].tobytes() == expected[finite].tobytes(), (warp, got, expected)
    identity = elasticwarp.Warp(H, W)
    np.testing.assert_array_equal(current_bbox(identity, bbox), bbox)


def test_landmarks_leaving_the_frame_become_invisible():
    sample = make_sample()
    sample["landmarks"][3] = [5.0, 5.0]  # outside the bbox
    out = BBoxCrop().apply(sample, {})
    assert not out["visible"][3] and not out["in_picture"][3]
    assert out["visible"][[0, 1, 2, 4, 5, 6, 7]].all()
    occluded = make_sample()
    occluded["visible"][0] = False  # occluded: in the picture, not visible
    out = Resize(64).apply(occluded, {})
    assert out["in_picture"][0] and not out["visible"][0]


def test_elastic_warp_out_of_frame_and_invisible_stay_invisible():
    sample = make_sample()
    sample["visible"][2] = False
    sample["in_picture"][2] = False
    sample["landmarks"][5] = [W - 1.0, H / 2]  # at the border: the warp pushes it out or not
    warp = ElasticWarp(p=1.0, alpha=400.0, sigma=20.0)
    lost = 0
    for seed in range(12):
        out = warp(sample, np.random.default_rng(seed))
        assert not out["visible"][2] and not out["in_picture"][2]
        inside = (out["landmarks"] >= 0).all(1) & (out["landmarks"] <= [W - 1, H - 1]).all(1)
        assert (inside | ~out["in_picture"]).all()
        lost += int(not out["in_picture"][5])
    assert lost > 0


def test_elastic_warp_is_the_adapters_elastic_step():
    """fashionnet's ElasticWarp, elasticwarp.warp and the albumentations adapter give the same
    image and landmarks for one seed (one implementation of the elastic step)."""
    import elasticwarp
    from elasticwarp.albumentations import ElasticWarp as AlbumentationsWarp

    sample = make_sample()
    transform = ElasticWarp(p=1.0, **ELASTIC)
    params = transform.get_params(sample, np.random.default_rng(3))
    out = transform.apply(sample, params)
    reference = elasticwarp.warp(
        sample["image"], sample["landmarks"], seed=params["seed"], **ELASTIC
    )
    np.testing.assert_array_equal(out["image"], reference.image)
    np.testing.assert_array_equal(out["landmarks"][reference.visible],
                                  reference.landmarks[reference.visible])  # fmt: skip
    adapter = AlbumentationsWarp(p=1.0, **ELASTIC)
    warp = adapter._settings.warp(H, W, params["seed"])
    np.testing.assert_array_equal(adapter.apply(sample["image"], warp), out["image"])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    in_picture=st.lists(st.booleans(), min_size=8, max_size=8),
    occluded=st.lists(st.booleans(), min_size=8, max_size=8),
)
def test_elastic_warp_visible_is_input_visible_and_still_in_picture(seed, in_picture, occluded):
    # Strong warps of landmarks on and near the frame's edges, some occluded (in the picture,
    # not visible), some out of it: whatever the field, visible = input visible & in_picture,
    # and in_picture = input in_picture & the landmark found a preimage in the frame.
    sample = make_sample(dots=())
    sample["landmarks"] = EDGE_POINTS.copy()
    sample["in_picture"] = np.array(in_picture)
    sample["visible"] = sample["in_picture"] & ~np.array(occluded)
    warp = ElasticWarp(p=1.0, alpha=400.0, sigma=20.0, method="exact")
    out = warp.apply(sample, {"apply": True, "seed": seed})
    field = elasticwarp.ElasticField.sample(H, W, n_points=warp.n_points, alpha=400.0,
                                            sigma=20.0, seed=seed)  # fmt: skip
    _, found = field.warp_landmarks(sample["landmarks"], sample["in_picture"], method="exact")
    np.testing.assert_array_equal(out["in_picture"], found & sample["in_picture"])
    np.testing.assert_array_equal(out["visible"], sample["visible"] & out["in_picture"])
    inside = (out["landmarks"] >= 0).all(1) & (out["landmarks"] <= [W - 1, H - 1]).all(1)
    assert inside[out["in_picture"]].all()


def test_params_replay_and_probability():
    sample = make_sample()
    for transform in (RandomRotation(p=0.5), ElasticWarp(p=0.5, **ELASTIC), preset("R+EW", 64)):
        params = transform.get_params(sample, np.random.default_rng(5))
        a, b = transform.apply(sample, params), transform.apply(sample, params)
        np.testing.assert_array_equal(np.asarray(a["image"]), np.asarray(b["image"]))
        c = transform(sample, np.random.default_rng(5))
        np.testing.assert_array_equal(np.asarray(a["image"]), np.asarray(c["image"]))
    skipped = RandomRotation(p=0.0)(sample, np.random.default_rng(0))
    np.testing.assert_array_equal(skipped["image"], sample["image"])
    draws = [RandomRotation(p=0.9).get_params(sample, np.random.default_rng(s))["apply"]
             for s in range(400)]  # fmt: skip
    assert 0.85 < np.mean(draws) < 0.95


def test_input_sample_is_not_mutated():
    sample = make_sample()
    before = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in sample.items()}
    preset("R+EW", 64, rotation_p=1.0, elastic_p=1.0)(sample, np.random.default_rng(0))
    for key, value in before.items():
        np.testing.assert_array_equal(sample[key], value)


def test_preset_batch_layout_and_heatmaps():
    out = preset("R+EW", 64)(make_sample(), np.random.default_rng(2))
    assert out["image"].shape == (3, 64, 64) and out["image"].dtype == torch.float32
    assert out["heatmaps"].shape == (8, 64, 64) and out["heatmaps"].dtype == torch.float32
    assert out["landmarks"].dtype == torch.float32 and out["visible"].dtype == torch.bool
    assert out["category"].dtype == torch.int64 and out["category_set"].shape == (50,)
    for k in np.flatnonzero(out["visible"].numpy()):
        peak = np.unravel_index(int(out["heatmaps"][k].argmax()), (64, 64))
        assert np.abs(np.array(peak[::-1]) - out["landmarks"][k].numpy()).max() <= 1
    for k in np.flatnonzero(~out["visible"].numpy()):
        assert out["heatmaps"][k].abs().sum() == 0
    batch = torch.utils.data.default_collate([out, out])
    assert batch["image"].shape == (2, 3, 64, 64) and batch["path"] == ["dots.png"] * 2
    plain = ToTensor()(make_sample())["image"]
    normalized = Normalize()(ToTensor()(make_sample()))["image"]
    expected = (plain[0] - 0.485) / 0.229
    torch.testing.assert_close(normalized[0], expected)


def test_works_in_a_torchvision_compose_and_never_draws_from_the_global_rng():
    pipeline = torchvision.transforms.Compose(
        [BBoxCrop(), Resize(32), HeatmapTargets(2.0), ToTensor()]
    )
    out = pipeline(make_sample())
    assert out["image"].shape == (3, 32, 32) and out["heatmaps"].shape == (8, 32, 32)
    for drawing in (RandomRotation(p=1.0), ElasticWarp(p=1.0), preset("R", 32), Resize(8)):
        if drawing.draws:
            with pytest.raises(TypeError, match="rng"):
                drawing(make_sample())
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        Resize(8)(make_sample(), rng=3)
    assert not preset("none", 32).draws and preset("EW", 32).draws


@pytest.mark.parametrize(
    ("factory", "message"),
    [
        (lambda: RandomRotation(p=1.5), "p must be"),
        (lambda: ElasticWarp(sigma=0), "sigma must be"),
        (lambda: ElasticWarp(method="magic"), "method must be"),
        (lambda: BBoxCrop(margin=-1), "margin must be"),
        (lambda: Resize(0), "size must be"),
        (lambda: preset("RR"), "name must be one of"),
        (lambda: HeatmapTargets(sigma=0), "^sigma must be"),
    ],
)
def test_bad_arguments(factory, message):
    with pytest.raises(ValueError, match=message):
        factory()


def test_elastic_warp_is_elasticwarp_warp_with_the_drawn_seed():
    sample = _smooth_sample()
    transform = ElasticWarp(p=1.0, **ELASTIC)
    params = transform.get_params(sample, np.random.default_rng(4))
    out = transform.apply(sample, params)
    warp = elasticwarp.Warp(H, W).elastic(
        n_points=transform.n_points, alpha=transform.alpha, sigma=transform.sigma,
        seed=params["seed"],
    )  # fmt: skip
    np.testing.assert_array_equal(
        out["image"], warp.apply_image(sample["image"], border="replicate")
    )
    field = elasticwarp.ElasticField.sample(
        H, W, n_points=3, alpha=ELASTIC["alpha"], sigma=ELASTIC["sigma"], seed=params["seed"]
    )
    expected = elasticwarp.warp(sample["image"], sample["landmarks"], seed=params["seed"],
                                border="replicate", n_points=3, alpha=ELASTIC["alpha"],
                                sigma=ELASTIC["sigma"])  # fmt: skip
    np.testing.assert_array_equal(
        out["image"], field.warp_image(sample["image"], border="replicate")
    )
    np.testing.assert_allclose(out["landmarks"][expected.visible],
                               expected.landmarks[expected.visible], atol=1e-9)  # fmt: skip
    assert not np.array_equal(out["image"], sample["image"])


INLAB_DOT_SIGMA = 2.5  # px of the 960 x 720 photo (about 1 px at 224)
INLAB_DOT_GAIN = 120.0


def _dotted(image: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(background, with dot): the photo with its green channel capped at 255 - gain, and the
    same plus a Gaussian dot at ``point`` in green (no clipping, so the difference of the two
    pipelines' outputs is the warped dot itself)."""
    background = image.copy()
    background[..., 1] = np.minimum(background[..., 1], 255 - INLAB_DOT_GAIN)
    reach = int(4 * INLAB_DOT_SIGMA) + 1
    x0, y0 = (max(0, int(v) - reach) for v in point)
    patch = background[y0 : y0 + 2 * reach + 1, x0 : x0 + 2 * reach + 1, 1]
    ys, xs = np.mgrid[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]]
    dot = np.exp(-((xs - point[0]) ** 2 + (ys - point[1]) ** 2) / (2 * INLAB_DOT_SIGMA**2))
    dotted = background.copy()
    dotted[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1], 1] = np.round(
        patch + INLAB_DOT_GAIN * dot
    ).astype(np.uint8)
    return background, dotted


@pytest.mark.parametrize("name", ["none", "R", "EW", "R+EW"])
def test_dots_at_inlab_landmarks_end_at_the_transformed_landmarks(name, inlab_sample):
    """Whole pipeline at 224 px with the paper's parameters (R and EW forced on), on the real
    in-lab photographs (a TEST set: only looked at here, never trained on): a dot drawn at
    a visible landmark ends within 1 px of where the pipeline puts the landmark."""
    alpha, sigma = warp_parameters(224)
    transform = preset(name, 224, rotation_p=1.0, elastic_p=1.0, alpha=alpha, sigma=sigma,
                       heatmap_sigma=None, normalize=False)  # fmt: skip
    dataset = open_dataset(inlab_sample, "inlab")
    checked = 0
    for index in range(len(dataset)):
        sample = dataset.load(index)
        params = transform.get_params(sample, np.random.default_rng([index, 7]))
        for k in np.flatnonzero(sample["visible"]):
            background, dotted = _dotted(sample["image"], sample["landmarks"][k])
            plain = transform.apply({**sample, "image": background}, params)
            out = transform.apply({**sample, "image": dotted}, params)
            if not out["visible"][k]:
                continue
            diff = (out["image"] - plain["image"]).abs().sum(0).numpy()
            target = out["landmarks"][k].numpy().astype(np.float64)
            x, y = np.round(target).astype(int)
            radius = 5
            if not (radius <= x < 224 - radius and radius <= y < 224 - radius):
                continue
            window = diff[y - radius : y + radius + 1, x - radius : x + radius + 1]
            weights = np.where(window > 0.1 * window.max(), window, 0.0)
            offsets = np.mgrid[-radius : radius + 1, -radius : radius + 1]
            found = np.array([(weights * offsets[1]).sum(), (weights * offsets[0]).sum()])
            found = found / weights.sum() + (x, y)
            assert np.linalg.norm(found - target) <= 1.0, (name, index, k, found, target)
            checked += 1
    assert checked >= 20


def test_preset_normalizes_by_default():
    sample = make_sample()
    out = preset("none", 32, heatmap_sigma=None)(sample)["image"]
    plain = preset("none", 32, heatmap_sigma=None, normalize=False)(sample)
    torch.testing.assert_close(out, Normalize()(plain)["image"])


def test_bbox_crop_window_is_the_documented_formula():
    # x0 = x1 - m (x2 - x1), y0 = y1 - m (y2 - y1), size round(extent (1 + 2 m)) + 1
    assert BBoxCrop(0.25).window(np.array([10.0, 20.0, 50.0, 36.0])) == (0.0, 16.0, 61, 25)
    assert BBoxCrop(0.0).window(np.array([3.5, 7.0, 3.5, 9.0])) == (3.5, 7.0, 1, 3)


def test_compose_calls_plain_callables_and_applies_transforms_with_their_params():
    tagged = Compose([Resize(32), lambda sample: {**sample, "tag": 1}, HeatmapTargets(2.0)])
    params = tagged.get_params(make_sample(), None)
    assert params["stages"][1] is None
    out = tagged.apply(make_sample(), params)
    assert out["tag"] == 1 and out["image"].shape == (32, 32, 3)
    assert out["heatmaps"].shape == (8, 32, 32)


def test_elastic_warp_seeds_span_the_seed_range():
    """Seeds are drawn from [0, 2**63): 200 draws reach the top half of the range."""
    rng = np.random.default_rng(8)
    seeds = [ElasticWarp().get_params(make_sample(), rng)["seed"] for _ in range(200)]
    assert len(set(seeds)) == 200 and max(seeds) >= 2**62 and min(seeds) >= 0


def test_rotation_angles_are_uniform_over_plus_minus_degrees():
    """U(-degrees, degrees): 400 draws fill both halves of the range, none beyond it."""
    rng = np.random.default_rng(9)
    angles = np.array([RandomRotation(30.0).get_params(make_sample(), rng)["angle"]
                       for _ in range(400)])  # fmt: skip
    assert np.abs(angles).max() <= 30.0 and len(set(angles.tolist())) == 400
    assert (angles < -15).mean() > 0.15 and (angles > 15).mean() > 0.15
    assert abs(angles.mean()) < 3.0


def test_rotation_draws_the_values_of_random_then_uniform():
    """Replayable draws: the apply flag and angle are exactly rng.random() < p and
    rng.uniform(-degrees, degrees), in that order, for any bit generator."""
    for seed in range(300):
        for bit_generator in (np.random.PCG64, np.random.MT19937, np.random.Philox):
            degrees, p = (180.0, 0.9) if seed % 2 else (12.5, 0.3)
            rng = np.random.Generator(bit_generator(seed))
            params = RandomRotation(degrees, p=p).get_params(make_sample(), rng)
            ref = np.random.Generator(bit_generator(seed))
            assert params["apply"] == bool(ref.random() < p)
            assert params["angle"] == ref.uniform(-degrees, degrees)
            assert rng.random() == ref.random()  # the streams stay aligned


def test_elastic_warp_paper_method_recovers_landmarks_by_the_paper_method():
    sample = make_sample()
    transform = ElasticWarp(p=1.0, alpha=150.0, sigma=20.0, method="paper")
    params = transform.get_params(sample, np.random.default_rng(6))
    out = transform.apply(sample, params)
    warp = elasticwarp.Warp(H, W).elastic(
        n_points=transform.n_points, alpha=150.0, sigma=20.0, seed=params["seed"]
    )
    paper, _ = warp.apply_points(POINTS, method="paper")
    exact, _ = warp.apply_points(POINTS, method="exact")
    shown = out["visible"]
    assert shown.sum() >= 6
    np.testing.assert_array_equal(out["landmarks"][shown], paper[shown])
    assert np.abs(paper[shown] - exact[shown]).max() > 1e-3


def test_to_tensor_gives_every_array_its_batch_dtype():
    sample = make_sample()
    sample["heatmaps"] = np.zeros((8, H, W), np.float64)
    out = ToTensor()(sample)
    dtypes = {"landmarks": torch.float32, "bbox": torch.float32, "visible": torch.bool,
              "in_picture": torch.bool, "category_set": torch.bool,
              "attributes": torch.float32, "heatmaps": torch.float32,
              "category": torch.int64, "clothes_type": torch.int64}  # fmt: skip
    for key, dtype in dtypes.items():
        assert isinstance(out[key], torch.Tensor) and out[key].dtype == dtype, key
        np.testing.assert_array_equal(out[key].numpy(), np.asarray(sample[key]))
    assert out["path"] == "dots.png"


def test_geometric_transform_without_geometry_and_repr_name_the_class():
    class NoGeometry(GeometricTransform):
        pass

    with pytest.raises(TypeError, match="^NoGeometry must define extend"):
        NoGeometry().apply(make_sample(), {})
    assert repr(Resize((32, 24))) == "Resize(size=(32, 24))"
    assert repr(BBoxCrop(0.1)) == "BBoxCrop(margin=0.1)"


@pytest.mark.parametrize(
    ("name", "geometry"),
    [("none", [BBoxCrop, Resize]), ("R", [RandomRotation, BBoxCrop, Resize]),
     ("EW", [BBoxCrop, Resize, ElasticWarp]),
     ("R+EW", [RandomRotation, BBoxCrop, Resize, ElasticWarp]),
     ("R&EW", [RandomRotation, BBoxCrop, Resize, ElasticWarp])],
)  # fmt: skip
def test_preset_stages(name, geometry):
    stages = [type(t) for t in preset(name, 32).transforms]
    assert stages == [*geometry, HeatmapTargets, ToTensor, Normalize]
    assert [type(t) for t in preset(name, 32, heatmap_sigma=None, normalize=False).transforms] == [
        *geometry,
        ToTensor,
    ]


class _Draws(Transform):
    p = 0.5


MESSAGE_CASES = [
    (lambda: RandomRotation(degrees=0), ValueError, "degrees must be finite and > 0, got 0"),
    (lambda: RandomRotation(p=-0.1), ValueError, "p must be a probability in [0, 1], got -0.1"),
    (lambda: BBoxCrop(margin=-0.5), ValueError, "margin must be finite and >= 0, got -0.5"),
    (
        lambda: Resize((32, 24, 3)),
        ValueError,
        "size must be an int or (width, height), got (32, 24, 3)",
    ),
    (lambda: Resize([32, 0]), ValueError, "size must be an int >= 1, got 0"),
    (lambda: ElasticWarp(p=2), ValueError, "p must be a probability in [0, 1], got 2"),
    (lambda: ElasticWarp(n_points=-1), ValueError, "n_points must be an int >= 0, got -1"),
    (lambda: ElasticWarp(alpha="a"), TypeError, "alpha must be a number, got str 'a'"),
    (lambda: ElasticWarp(sigma=-3), ValueError, "sigma must be finite and > 0, got -3"),
    (
        lambda: ElasticWarp(method="Exact"),
        ValueError,
        "method must be one of ('exact', 'paper'), got 'Exact'",
    ),
    (lambda: HeatmapTargets(sigma=-1), ValueError, "sigma must be finite and > 0, got -1"),
    (lambda: Normalize(std=(1.0, 0.0, 1.0)), ValueError, "std must be finite and > 0, got 0.0"),
    (
        lambda: Normalize(mean=(0.5, 0.5), std=(1.0, 1.0, 1.0)),
        ValueError,
        "mean and std must have equal lengths, got (0.5, 0.5), (1.0, 1.0, 1.0)",
    ),
    (lambda: Compose([Resize(8), "crop"]), TypeError, "transforms must be callables, got 'crop'"),
    (
        lambda: Compose([ElasticWarp(method="paper"), ElasticWarp()]),
        ValueError,
        "elastic warps of one chain need one method, got ['exact', 'paper']",
    ),
    (
        lambda: preset("R+"),
        ValueError,
        "name must be one of ('none', 'R', 'EW', 'R+EW') or 'R&EW', got 'R+'",
    ),
    (
        lambda: ToTensor()({**make_sample(), "image": np.zeros((4, 4), np.uint8)}),
        TypeError,
        "image must be H x W x C uint8, got uint8 (4, 4)",
    ),
    (
        lambda: ToTensor()({**make_sample(), "image": np.zeros((4, 4, 3), np.float32)}),
        TypeError,
        "image must be H x W x C uint8, got float32 (4, 4, 3)",
    ),
    (
        lambda: Normalize()(make_sample()),
        TypeError,
        "Normalize needs a tensor image (run ToTensor), got <class 'numpy.ndarray'>",
    ),
    (lambda: Resize(8)([make_sample()]), TypeError, "sample must be a dict, got list"),
    (
        lambda: Resize(8).apply("sample", {"apply": True}),
        TypeError,
        "sample must be a dict, got str",
    ),
    (
        lambda: Transform().apply(make_sample(), {"apply": True}),
        TypeError,
        "Transform must define _apply(sample, params)",
    ),
    (
        lambda: _Draws()(make_sample()),
        TypeError,
        "_Draws draws random parameters: pass rng, a seeded numpy.random.Generator "
        "(fashionnet.loader.AugmentedDataset gives each sample its own); fashionnet never draws "
        "from numpy's global RNG",
    ),
    (
        lambda: Resize(8)(make_sample(), 7),
        TypeError,
        "rng must be a numpy.random.Generator, got int",
    ),
    (
        lambda: Compose([Resize(8), ToTensor()]).apply(make_sample(), {"stages": [None]}),
        ValueError,
        "params has 1 stages, the Compose 2",
    ),
]


@pytest.mark.parametrize(("call", "kind", "message"), MESSAGE_CASES)
def test_every_refusal_names_the_argument_and_what_it_got(call, kind, message):
    assert_refusal(call, kind, message)


def test_defaults_are_the_papers_settings():
    rotation, elastic = RandomRotation(), ElasticWarp()
    assert (rotation.degrees, rotation.p) == (vocab.PAPER_ROTATION_DEGREES, vocab.PAPER_ROTATION_P)
    assert (elastic.p, elastic.n_points, elastic.alpha, elastic.sigma, elastic.method) == (
        vocab.PAPER_EW_P, vocab.PAPER_EW_POINTS, vocab.PAPER_EW_ALPHA, vocab.PAPER_EW_SIGMA,
        "exact",
    )  # fmt: skip
    assert BBoxCrop().margin == 0.0 and Resize().size == (vocab.PAPER_INPUT_SIZE,) * 2
    assert HeatmapTargets().sigma == vocab.DEFAULT_HEATMAP_SIGMA
    assert (Normalize().mean, Normalize().std) == (vocab.IMAGENET_MEAN, vocab.IMAGENET_STD)
    stages = preset("R+EW").transforms
    assert [vars(t) for t in stages[:4]] == [vars(rotation), vars(BBoxCrop()), vars(Resize()),
                                             vars(elastic)]  # fmt: skip
    assert stages[4].sigma == vocab.DEFAULT_HEATMAP_SIGMA


def test_preset_hands_every_setting_to_its_stage():
    rotation, crop, resize, elastic, heatmaps, _, _ = preset(
        "R+EW", 48, margin=0.2, degrees=12.0, rotation_p=0.3, elastic_p=0.4, n_points=5,
        alpha=7.0, sigma=9.0, method="paper", heatmap_sigma=2.5,
    ).transforms  # fmt: skip
    assert (rotation.degrees, rotation.p, crop.margin, resize.size) == (12.0, 0.3, 0.2, (48, 48))
    assert (elastic.p, elastic.n_points, elastic.alpha, elastic.sigma, elastic.method) == (
        0.4, 5, 7.0, 9.0, "paper",
    )  # fmt: skip
    assert heatmaps.sigma == 2.5


def test_a_plain_transform_that_does_not_apply_returns_a_copy():
    sample = make_sample()
    out = HeatmapTargets().apply(sample, {"apply": False})
    assert out is not sample and out.keys() == sample.keys() and "heatmaps" not in out
    assert len(Compose([Resize(8), ToTensor()])) == 2
    rng = np.random.default_rng(0)
    unrotated = Compose([RandomRotation(p=0.0)])(sample, rng)
    assert unrotated is not sample and all(unrotated[k] is sample[k] for k in sample)


def test_to_tensor_leaves_values_that_are_not_arrays_as_they_are():
    heatmaps = torch.zeros(8, 4, 4, dtype=torch.float64)
    out = ToTensor()({**make_sample(), "heatmaps": heatmaps, "bbox": [1.0, 2.0, 3.0, 4.0]})
    assert out["heatmaps"] is heatmaps and out["bbox"] == [1.0, 2.0, 3.0, 4.0]


def test_values_at_each_documented_limit_are_accepted():
    assert Resize(1).size == (1, 1) and Resize((1, 2)).size == (1, 2)
    assert BBoxCrop(margin=0).margin == 0.0
    for p in (0, 1):
        assert RandomRotation(degrees=1e-9, p=p).p == p
        assert ElasticWarp(p=p, n_points=0, alpha=0, sigma=1e-9).p == p
    assert HeatmapTargets(sigma=1e-9).sigma == 1e-9
    assert Normalize(mean=(0.0,), std=(1e-9,)).std == (1e-9,)


def test_compose_applies_stages_whose_params_lack_apply_as_transform_apply_does():
    """A stage's params without "apply" apply it, in a Compose as in Transform.apply."""
    chain = Compose([BBoxCrop(margin=0.1), Resize(16)])
    sample = make_sample()
    expected = chain(sample)
    replayed = chain.apply(sample, {"stages": [{}, {}]})
    np.testing.assert_array_equal(replayed["image"], expected["image"])
    np.testing.assert_array_equal(replayed["landmarks"], expected["landmarks"])
    assert Resize(16).apply(sample, {})["image"].shape == (16, 16, 3)


def test_repr_lists_the_public_settings_only():
    assert repr(ElasticWarp(p=0.5, n_points=2, alpha=3.0, sigma=4.0)) == (
        "ElasticWarp(p=0.5, n_points=2, alpha=3.0, sigma=4.0, method='exact')"
    )
    assert repr(Normalize((0.5, 0.25), (1.0, 2.0))) == "Normalize(mean=(0.5, 0.25), std=(1.0, 2.0))"
