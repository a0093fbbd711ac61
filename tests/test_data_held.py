"""The held synthetic style: DeepFashion layout, determinism, landmarks that move with the
cloth, visibility that follows occlusion, exact bboxes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fashionnet.data import open_dataset, read_deepfashion
from fashionnet.data.commands import main
from fashionnet.data.held import HeldSeries, compose, draw_held, frame_shape, make_drape
from fashionnet.data.held.compose import sprite_scale
from fashionnet.data.labels import (
    CATEGORY_INDEX,
    LEFT_RIGHT_PAIRS,
    SLOTS_BY_TYPE,
    VIS_CUT_OFF,
    VIS_OCCLUDED,
    VIS_VISIBLE,
)
from fashionnet.data.synthetic import CATEGORIES, ensure_synthetic, generate

N, SIZE = 16, 96
SWAP = {a: b for a, b in LEFT_RIGHT_PAIRS} | {b: a for a, b in LEFT_RIGHT_PAIRS}


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("held"), N, "held", seed=3, size=SIZE)


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_reader_loads_held_scenes_in_the_deepfashion_layout(held):
    records = read_deepfashion(held)
    assert len(records) == N
    assert {r["category"] for r in records} == {CATEGORY_INDEX[c] for c in CATEGORIES}
    height, width = frame_shape(SIZE)
    assert (height, width) == (96, 128)  # 4:3 like a robot camera frame
    for sample in open_dataset(held, "deepfashion"):
        assert sample["image"].shape == (height, width, 3)
        x1, y1, x2, y2 = sample["bbox"]
        assert 0 <= x1 < x2 <= width - 1 and 0 <= y1 < y2 <= height - 1
        slots = list(SLOTS_BY_TYPE[sample["clothes_type"]])
        seen = sample["visible"][slots]
        points = sample["landmarks"][slots][seen]
        assert ((points >= [x1 - 2, y1 - 2]) & (points <= [x2 + 2, y2 + 2])).all()


def test_held_style_passes_check_data(held, capsys):
    assert main(["check-data", str(held), "--format", "deepfashion", "--decode"]) == 0
    assert f"{N} good sample(s), OK" in capsys.readouterr().out


def test_same_seed_same_dataset_other_seed_differs(held, tmp_path):
    again = generate(tmp_path / "again", N, "held", seed=3, size=SIZE)
    assert _files(again) == _files(held)
    other = generate(tmp_path / "other", N, "held", seed=4, size=SIZE)
    assert _files(other) != _files(held)


def test_cli_and_cache_know_the_held_style(tmp_path):
    assert main(["synth", "--out", str(tmp_path / "cli"), "--n", "8", "--style", "held",
                 "--seed", "1", "--size", "64"]) == 0  # fmt: skip
    assert len(read_deepfashion(tmp_path / "cli")) == 8
    root = ensure_synthetic(tmp_path / "cache", 8, "held", 1, 64)
    assert "-held-" in root.name and ensure_synthetic(tmp_path / "cache", 8, "held", 1, 64) == root
    assert _files(root) == _files(tmp_path / "cli")


def test_splits_never_share_a_drape():
    names = ["Tee"] * 6
    series = HeldSeries(5, 64, names, ["train", "train", "val", "val", "test", "test"])
    bodies = [series.drape(s, "Tee", series.drape_index[i]).garment.body
              for i, s in enumerate(series.splits)]  # fmt: skip
    assert np.array_equal(bodies[0], bodies[1])  # one drape, two pictures
    assert not np.array_equal(bodies[0], bodies[2]) and not np.array_equal(bodies[0], bodies[4])
    assert not np.array_equal(bodies[2], bodies[4])


def _flat_texture(drape, mark, radius=2.5):
    """A plain grey flat garment with one green dot of ``radius`` texture px at ``mark``."""
    px = drape.scale
    outline = np.concatenate([drape.garment.body, *drape.garment.behind])
    origin = outline.min(axis=0) - 4 / px
    width, height = (int(np.ceil(e * px)) + 1 for e in outline.max(axis=0) + 4 / px - origin)
    texture = np.zeros((height, width, 4), np.float32)
    texture[...] = (0.5, 0.5, 0.5, 1.0)
    centre = np.round((np.asarray(mark) - origin) * px * 16).astype(int)
    cv2.circle(texture, (int(centre[0]), int(centre[1])), int(radius * 16), (0, 1.0, 0, 1.0),
               -1, cv2.LINE_8, 4)  # fmt: skip
    return texture, origin, set()


@pytest.fixture(scope="module")
def dotted():
    """For 24 drapes and each landmark slot: (code, landmark, masks of where a green dot of
    radius 2.5 and 1.5 texture px at the landmark shows, arm alpha). Green against grey
    cloth, light wall, white arms and wood: the ratio does not depend on the lighting."""
    size, out = 160, []
    for k in range(24):
        name = CATEGORIES[k % len(CATEGORIES)]
        drape = make_drape(np.random.default_rng([11, k]), name, sprite_scale(name, size))
        for slot in drape.slots:
            dots = []  # dot masks
            for radius in (2.5, 1.5):
                texture = _flat_texture(drape, drape.garment.landmarks[slot], radius)
                picture = compose(np.random.default_rng([12, k]), drape, size, texture,
                                  effects=False)  # fmt: skip
                image = picture.image.astype(int)
                others = np.maximum(image[..., 0], image[..., 2])
                dots.append((image[..., 1] > 1.25 * others) & (image[..., 1] - others > 8))
            shown = SWAP[slot] if picture.mirrored else slot
            out.append((picture.codes[shown], picture.landmarks[shown], dots, picture.arm_alpha))
    return out


def test_landmarks_follow_the_cloth(dotted):
    """A dot drawn at a landmark on the flat garment ends at the rendered landmark."""
    errors, gaps, missing = [], [], 0
    for code, (x, y), (dot, _), _ in dotted:
        if code != VIS_VISIBLE:
            continue
        ys, xs = np.nonzero(dot)
        distance = np.hypot(xs - x, ys - y)
        near = distance < 3.5
        if not near.any():  # only a sliver of the dot shows at an edge
            missing += 1
            continue
        gaps.append(distance.min())
        errors.append(np.hypot(xs[near].mean() - x, ys[near].mean() - y))
    # measured (24 drapes, 108 visible landmarks): 15 % show too little of their dot, the
    # nearest dot pixel is 0.4 px (median) / 1.0 px (90 %) / 2.9 px (max) from the landmark,
    # the dot's centroid 1.4 / 1.8 / 3.0 px
    assert len(errors) >= 60
    assert missing <= 0.2 * (len(errors) + missing)
    # the landmark lies on its dot (a few px off only where the cloth at the silhouette is
    # seen edge-on, which squeezes the dot) ...
    assert np.median(gaps) <= 0.75 and np.quantile(gaps, 0.9) <= 1.25 and max(gaps) <= 3.5
    # ... near its centre: the dot is cut by the garment's outline (landmarks lie on it), so
    # the centroid of its visible part sits up to ~0.4 radii (~1 px) inside
    assert np.median(errors) < 1.75 and max(errors) < 3.5


def test_visibility_follows_occlusion(dotted):
    self_hidden, shows = 0, 0
    for code, (x, y), (_, dot), arm in dotted:
        h, w = dot.shape
        inside = 0 <= x <= w - 1 and 0 <= y <= h - 1
        assert (code == VIS_CUT_OFF) == (not inside)
        if not inside:
            continue
        covered = arm[int(round(y)), int(round(x))] > 0.5
        if covered:
            assert code == VIS_OCCLUDED
        elif code == VIS_OCCLUDED:  # hidden by the cloth: its dot does not show there
            self_hidden += 1
            ys, xs = np.nonzero(dot)
            shows += bool((np.hypot(xs - x, ys - y) <= 1.0).any())
    assert self_hidden >= 4
    assert shows <= 0.25 * self_hidden


def test_bbox_is_the_extent_of_the_rendered_garment():
    for k in range(8):
        name = CATEGORIES[k]
        drape = make_drape(np.random.default_rng([21, k]), name, sprite_scale(name, 128))
        texture = _flat_texture(drape, drape.garment.landmarks[drape.slots[0]], radius=0)
        texture[0][..., :3] = (1.0, 0.0, 1.0)  # magenta garment
        picture = compose(np.random.default_rng([22, k]), drape, 128, texture, effects=False)
        image = picture.image.astype(int)
        strength = np.minimum(image[..., 0], image[..., 2]) - image[..., 1]
        strength[picture.arm_alpha > 0.5] = 0
        x1, y1, x2, y2 = picture.bbox
        # the box holds every pixel that is clearly garment ...
        ys, xs = np.nonzero(strength > 0.6 * np.quantile(strength[strength > 20], 0.95))
        assert x1 <= xs.min() and xs.max() <= x2 and y1 <= ys.min() and ys.max() <= y2
        # ... and its sides touch the garment (the top may lie under a gripper)
        ys, xs = np.nonzero(strength > 20)
        assert abs(xs.min() - x1) <= 1 and abs(x2 - xs.max()) <= 1 and abs(y2 - ys.max()) <= 1


def test_draw_held_makes_one_picture():
    image, landmarks, codes, bbox, attributes = draw_held(np.random.default_rng(0), "Jeans", 64)
    assert image.shape == (64, 85, 3) and image.dtype == np.uint8
    assert (codes[[0, 1, 2, 3]] == VIS_CUT_OFF).all()  # lower body: no collar or sleeves
    assert any(a.endswith(" colour") for a in attributes)
