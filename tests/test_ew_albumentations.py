"""elasticwarp.albumentations.ElasticWarp in albumentations pipelines (SPEC §3.3)."""

from __future__ import annotations

import albumentations as A
import numpy as np
import pytest
from warp_fixtures import ELASTIC, POINTS, SIZE, centroid, dots

from elasticwarp.albumentations import ElasticWarp

FORMATS = ("xy", "yx", "xya", "xys", "xyas", "xysa", "xyz")


def pipeline(**kwargs) -> A.Compose:
    return A.Compose(
        [A.Rotate(limit=30, p=1.0), ElasticWarp(p=1, **ELASTIC)],
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        bbox_params=A.BboxParams(format="pascal_voc", label_fields=["labels"]),
        **kwargs,
    )


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_keypoints_follow_the_content_inside_a_compose(dtype):
    plane = dots(POINTS)
    image = (plane * 255).round().astype(np.uint8) if dtype == np.uint8 else plane.astype(dtype)
    image = np.repeat(image[..., None], 3, axis=2)
    checked = 0
    for seed in range(6):
        out = pipeline(seed=seed)(image=image, keypoints=POINTS, bboxes=np.zeros((0, 4)), labels=[])
        assert out["image"].dtype == dtype and out["image"].shape == image.shape
        warped = out["image"][..., 0].astype(np.float64)
        for point in out["keypoints"]:
            if (
                np.isfinite(point).all()
                and (point >= 8).all()
                and (point < np.array(SIZE[::-1]) - 8).all()
            ):
                found = centroid(warped, point)
                assert np.hypot(*(found - point)) <= 1.0, (seed, point, found)
                checked += 1
    assert checked >= 15


def test_masks_hold_input_labels_and_agree_with_the_image():
    labels = np.zeros(SIZE, dtype=np.uint8)
    labels[30:90, 40:120] = 1
    labels[70:140, 100:170] = 2
    image = labels * 100
    masks = [labels, (labels == 2).astype(np.uint8)]
    out = A.Compose([ElasticWarp(p=1, fill_mask=0, **ELASTIC)], seed=2)(
        image=image, mask=labels, masks=masks
    )
    assert out["mask"].dtype == np.uint8 and set(np.unique(out["mask"])) <= {0, 1, 2}
    assert not np.array_equal(out["mask"], labels)
    agree = (np.round(out["image"] / 100) == out["mask"]).mean()
    assert agree > 0.98, agree
    np.testing.assert_array_equal(out["masks"][0], out["mask"])
    np.testing.assert_array_equal(out["masks"][1], out["mask"] == 2)


def test_bboxes_contain_the_warped_object_in_every_format():
    x1, y1, x2, y2 = 50, 40, 120, 110  # object pixels, inclusive
    image = np.zeros(SIZE, dtype=np.float32)
    image[y1 : y2 + 1, x1 : x2 + 1] = 1.0
    height, width = SIZE
    voc = np.array([[x1, y1, x2 + 1, y2 + 1]], dtype=np.float64)  # continuous coordinates
    boxes = {
        "pascal_voc": voc,
        "coco": np.c_[voc[:, :2], voc[:, 2:] - voc[:, :2]],
        "albumentations": voc / [width, height, width, height],
        "yolo": np.c_[
            (voc[:, :2] + voc[:, 2:]) / 2 / [width, height],
            (voc[:, 2:] - voc[:, :2]) / [width, height],
        ],
    }
    identity = A.Compose(
        [ElasticWarp(p=1, alpha=0.0)],
        bbox_params=A.BboxParams(format="pascal_voc", label_fields=[]),
    )
    np.testing.assert_allclose(identity(image=image, bboxes=voc)["bboxes"], voc, atol=1e-4)
    for seed in range(4):
        hulls = []
        for fmt, box in boxes.items():
            transform = A.Compose(
                [ElasticWarp(p=1, **ELASTIC)],
                bbox_params=A.BboxParams(format=fmt, label_fields=[]),
                seed=seed,
            )
            out = transform(image=image, bboxes=box)
            moved = np.asarray(out["bboxes"], dtype=np.float64)
            if fmt != "albumentations":
                shape = {"height": height, "width": width}
                moved = A.core.bbox_utils.convert_bboxes_to_albumentations(moved, fmt, shape)
            hulls.append(moved[0] * [width, height, width, height])
        for hull in hulls[1:]:
            np.testing.assert_allclose(hull, hulls[0], atol=1e-3)
        ys, xs = np.nonzero(out["image"] > 0.5)
        hull = hulls[0]
        assert xs.min() >= hull[0] - 1 and xs.max() + 1 <= hull[2] + 1
        assert ys.min() >= hull[1] - 1 and ys.max() + 1 <= hull[3] + 1
        assert hull[2] - hull[0] <= xs.max() + 1 - xs.min() + 3


def test_every_keypoint_format_moves_the_same_points_and_turns_angles():
    image = np.zeros((*SIZE, 3), np.uint8)
    angles = np.array([0.0, 30.0, 90.0, 200.0, 300.0])
    scales = np.array([1.0, 2.0, 0.5, 1.5, 3.0])
    columns = {
        "xy": POINTS, "yx": POINTS[:, ::-1], "xya": np.c_[POINTS, angles],
        "xys": np.c_[POINTS, scales], "xyas": np.c_[POINTS, angles, scales],
        "xysa": np.c_[POINTS, scales, angles], "xyz": np.c_[POINTS, np.arange(5.0)],
    }  # fmt: skip
    results = {}
    for fmt in FORMATS:
        transform = A.Compose(
            [ElasticWarp(p=1, **ELASTIC)],
            keypoint_params=A.KeypointParams(format=fmt, remove_invisible=False),
            seed=7,
        )
        results[fmt] = np.asarray(transform(image=image, keypoints=columns[fmt])["keypoints"])
    xy = results["xy"]
    for fmt in FORMATS:
        got = results[fmt][:, ::-1] if fmt == "yx" else results[fmt][:, :2]
        np.testing.assert_allclose(got, xy, atol=1e-4)
    np.testing.assert_array_equal(results["xyz"][:, 2], np.arange(5.0))
    # the moved direction agrees with the image of a point 2 px along the angle
    along = POINTS + 2.0 * np.c_[np.cos(np.radians(angles)), np.sin(np.radians(angles))]
    transform = A.Compose(
        [ElasticWarp(p=1, **ELASTIC)],
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        seed=7,
    )
    tips = np.asarray(transform(image=image, keypoints=along)["keypoints"])
    direction = np.degrees(np.arctan2(*(tips - xy)[:, ::-1].T)) % 360
    turn = (results["xyas"][:, 2] - direction + 180) % 360 - 180
    assert np.abs(turn).max() < 3.0, turn
    np.testing.assert_allclose(results["xyas"][:, 2], results["xysa"][:, 3], atol=1e-3)
    stretch = np.hypot(*(tips - xy).T) / 2.0
    assert (results["xys"][:, 2] / scales > 0.5).all() and (results["xys"][:, 2] / scales < 2).all()
    assert stretch.min() > 0.3


def test_images_batch_shares_the_draw_and_seeds_replay():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    images = np.stack([image, image[::-1].copy(), image])
    transform = A.Compose([ElasticWarp(p=1, **ELASTIC)], seed=5)
    out = transform(images=images)["images"]
    assert out.shape == images.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0], out[2])
    assert not np.array_equal(out[0], image)
    again = A.Compose([ElasticWarp(p=1, **ELASTIC)], seed=5)(images=images)["images"]
    np.testing.assert_array_equal(again, out)


def test_p_zero_is_the_identity():
    image = np.random.default_rng(1).integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    out = A.Compose([ElasticWarp(p=0.0)])(image=image, mask=image[..., 0])
    np.testing.assert_array_equal(out["image"], image)
    np.testing.assert_array_equal(out["mask"], image[..., 0])


def test_replay_compose_replays_exactly():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    mask = (image[..., 0] > 128).astype(np.uint8)
    transform = A.ReplayCompose(
        [A.HorizontalFlip(p=0.5), ElasticWarp(p=0.5, **ELASTIC)],
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
    )
    transform.set_random_seed(3)
    applied = 0
    for _ in range(6):
        first = transform(image=image, mask=mask, keypoints=POINTS)
        replayed = A.ReplayCompose.replay(first["replay"], image=image, mask=mask, keypoints=POINTS)
        np.testing.assert_array_equal(replayed["image"], first["image"])
        np.testing.assert_array_equal(replayed["mask"], first["mask"])
        np.testing.assert_array_equal(
            np.asarray(replayed["keypoints"]), np.asarray(first["keypoints"])
        )
        applied += first["replay"]["transforms"][1]["applied"]
    assert 0 < applied < 6


def test_to_dict_and_from_dict_round_trip():
    transform = A.Compose(
        [
            ElasticWarp(
                alpha=250.0, sigma=15.0, n_points=4, p=0.7, border="reflect", fill=(1, 2, 3),
                fill_mask=9, method="paper",
            )
        ],
        seed=4,
    )  # fmt: skip
    data = A.to_dict(transform)
    rebuilt = A.from_dict(data)
    assert A.to_dict(rebuilt) == data
    warp = rebuilt.transforms[0]
    assert isinstance(warp, ElasticWarp)
    assert (warp.alpha, warp.sigma, warp.n_points, warp.p, warp.border, warp.method) == (
        250.0, 15.0, 4, 0.7, "reflect", "paper",
    )  # fmt: skip
    image = np.random.default_rng(3).integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    rebuilt.set_random_seed(4)
    np.testing.assert_array_equal(rebuilt(image=image)["image"], transform(image=image)["image"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": -1.0}, "alpha"),
        ({"sigma": 0.0}, "sigma"),
        ({"n_points": -1}, "n_points"),
        ({"border": "wrap"}, "border"),
        ({"method": "guess"}, "method"),
        ({"p": 2.0}, "p"),
    ],
)
def test_bad_settings_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ElasticWarp(**kwargs)


def test_bad_images_raise_clear_errors():
    transform = A.Compose([ElasticWarp(p=1)])
    with pytest.raises(TypeError, match="image dtype"):
        transform(image=np.zeros((8, 8, 3), np.int32))
