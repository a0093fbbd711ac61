"""Synthetic garments: DeepFashion layout, determinism, landmarks and meaningful attributes."""

from __future__ import annotations

import numpy as np
import pytest

from fashionnet.data import open_dataset, read_deepfashion
from fashionnet.data.commands import main
from fashionnet.data.labels import CATEGORY_INDEX, SLOTS_BY_TYPE
from fashionnet.data.synthetic import (
    ATTRIBUTE_INDEX,
    CATEGORIES,
    COLOURS,
    PATTERNS,
    draw_garment,
    ensure_synthetic,
    generate,
)

N, SIZE = 24, 96


@pytest.fixture(scope="module")
def upright(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("upright"), N, "upright", seed=3, size=SIZE)


@pytest.fixture(scope="module")
def robotic(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("robotic"), N, "robotic", seed=3, size=SIZE)


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_reader_loads_all_categories_and_partition(upright):
    records = read_deepfashion(upright)
    assert len(records) == N
    assert {r["category"] for r in records} == {CATEGORY_INDEX[c] for c in CATEGORIES}
    sizes = [len(read_deepfashion(upright, s)) for s in ("train", "val", "test")]
    assert sizes == [round(N * 0.8), round(N * 0.1), N - round(N * 0.8) - round(N * 0.1)]
    sample = open_dataset(upright, "deepfashion", "train")[0]
    assert sample["image"].shape == (SIZE, SIZE, 3)


def test_same_seed_same_dataset_other_seed_differs(upright, tmp_path):
    again = generate(tmp_path / "again", N, "upright", seed=3, size=SIZE)
    assert _files(again) == _files(upright)
    other = generate(tmp_path / "other", N, "upright", seed=4, size=SIZE)
    assert _files(other) != _files(upright)


def test_landmarks_sit_on_the_garment(upright):
    for record in read_deepfashion(upright):
        slots = list(SLOTS_BY_TYPE[record["clothes_type"]])
        assert record["visible"][slots].all()  # upright: nothing occluded or cut off
        others = [s for s in range(8) if s not in slots]
        assert not record["in_picture"][others].any()
        x1, y1, x2, y2 = record["bbox"]
        points = record["landmarks"][slots]
        assert (points[:, 0] >= x1 - 2).all() and (points[:, 0] <= x2 + 2).all()
        assert (points[:, 1] >= y1 - 2).all() and (points[:, 1] <= y2 + 2).all()
        # the wearer's left (slot 0/4) is on the image right for an upright front view
        left = 0 if record["clothes_type"] != 2 else 4
        assert points[slots.index(left), 0] > record["landmarks"][left + 1, 0]


def test_attributes_follow_the_drawing(upright):
    for record in read_deepfashion(upright):
        a = record["attributes"]
        colours = [ATTRIBUTE_INDEX[f"{c} colour"] for c in COLOURS]
        assert a[colours].sum() == 1
        assert a[[ATTRIBUTE_INDEX[p] for p in PATTERNS]].sum() == 1
        name = next(c for c in CATEGORIES if CATEGORY_INDEX[c] == record["category"])
        assert a[ATTRIBUTE_INDEX["hood"]] == (name == "Hoodie")
        if name in ("Sweater", "Hoodie", "Jacket"):
            assert a[ATTRIBUTE_INDEX["long sleeve"]] == 1
        if name == "Tank":
            assert a[ATTRIBUTE_INDEX["sleeveless"]] == 1
        assert a[len(ATTRIBUTE_INDEX) :].sum() == 0  # unused_NNN are always -1


def test_drawn_colour_is_the_dominant_colour():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(24):
        image, landmarks, codes, bbox, attributes = draw_garment(rng, "Sweater", SIZE)
        colour = next(a.removesuffix(" colour") for a in attributes if a.endswith(" colour"))
        if "solid" not in attributes:
            continue
        x, y = landmarks[[0, 1, 6, 7]].mean(axis=0).round().astype(int)  # chest centre
        patch = image[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3).mean(axis=0)
        assert np.abs(np.array(COLOURS[colour]) - patch).max() < 40, (colour, patch)
        checked += 1
    assert checked >= 3


def test_robotic_style_has_occlusion_and_any_orientation(robotic):
    records = read_deepfashion(robotic)
    occluded = sum(int((r["in_picture"] & ~r["visible"]).sum()) for r in records)
    assert occluded > 0
    angles = []
    for r in records:
        if r["clothes_type"] == 1 and r["visible"][[0, 1]].all():
            dx, dy = r["landmarks"][0] - r["landmarks"][1]
            angles.append(np.degrees(np.arctan2(dy, dx)))
    assert np.ptp(angles) > 90  # collar line points every which way


def test_robotic_is_deterministic(robotic, tmp_path):
    again = generate(tmp_path / "again", N, "robotic", seed=3, size=SIZE)
    assert _files(again) == _files(robotic)


def test_cli_synth_and_cache(tmp_path):
    assert main(["synth", "--out", str(tmp_path / "cli"), "--n", "10", "--style", "robotic",
                 "--seed", "1", "--size", "64"]) == 0  # fmt: skip
    assert len(read_deepfashion(tmp_path / "cli")) == 10
    root = ensure_synthetic(tmp_path / "cache", 10, "upright", 1, 64)
    stamp = (root / "Eval/list_eval_partition.txt").stat().st_mtime_ns
    assert ensure_synthetic(tmp_path / "cache", 10, "upright", 1, 64) == root
    assert (root / "Eval/list_eval_partition.txt").stat().st_mtime_ns == stamp
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [root.name]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"n": 0}, "n must be"), ({"style": "cubist"}, "style must be"), ({"seed": -1}, "seed")],
)
def test_generate_rejects_bad_arguments(tmp_path, kwargs, message):
    args = {"n": 2, "style": "upright", "seed": 0} | kwargs
    with pytest.raises(ValueError, match=message):
        generate(tmp_path, **args)
