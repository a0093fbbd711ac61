"""The "held" synthetic style: garments held by two robot arms in a robot lab, draped by a
cloth simulation (``cloth``), rendered into sprites (``drapes``), textured (``fabric``) and
placed in the lab scene (``scene``, ``compose``).

Draping costs far more than a picture, so a dataset reuses each drape for
IMAGES_PER_DRAPE pictures (different look, scene, light, camera, mirror). Drapes belong to
one split: the test pictures never show a drape the training pictures show.
"""

from __future__ import annotations

import numpy as np

from ..labels import CATEGORY_INDEX, SPLITS
from .compose import HeldPicture, compose, frame_shape, sprite_scale
from .drapes import Drape, make_drape

VERSION = 1  # bump when the pictures change (part of the cache folder name)
IMAGES_PER_DRAPE = 8
DRAPE_STREAM = 0x0D4A9E  # seeds drapes apart from pictures: rng([seed, DRAPE_STREAM, ...])


def draw_held(rng: np.random.Generator, name: str, size: int = 256):
    """One picture of a freshly draped ``name``: (image (H, W, 3) uint8 RGB, landmarks (8, 2),
    codes (8,), bbox (4,), attribute names), H = size, W = round(4 size / 3)."""
    picture = compose(rng, make_drape(rng, name, sprite_scale(name, size)), size)
    return picture.image, picture.landmarks, picture.codes, picture.bbox, picture.attributes


class HeldSeries:
    """Pictures of a held dataset: picture i (category ``names[i]``, split ``splits[i]``)
    is drawn from ``np.random.default_rng([seed, i])``; the k-th picture of its (split,
    category) group shows drape k // IMAGES_PER_DRAPE of that group, seeded by
    (seed, DRAPE_STREAM, split, category, drape index). Only the latest drape of each group
    is kept in memory (pictures of a group come in order)."""

    def __init__(self, seed: int, size: int, names, splits):
        if len(names) != len(splits):
            raise ValueError(f"names and splits must match, got {len(names)} and {len(splits)}")
        self.seed, self.size = int(seed), int(size)
        self.names, self.splits = list(names), list(splits)
        counts: dict[tuple[str, str], int] = {}
        self.drape_index = []
        for name, split in zip(self.names, self.splits, strict=True):
            k = counts.get((split, name), 0)
            counts[(split, name)] = k + 1
            self.drape_index.append(k // IMAGES_PER_DRAPE)
        self._latest: dict[tuple[str, str], tuple[int, Drape]] = {}

    def drape(self, split: str, name: str, index: int) -> Drape:
        key = (split, name)
        latest = self._latest.get(key)
        if latest is None or latest[0] != index:
            rng = np.random.default_rng([self.seed, DRAPE_STREAM, SPLITS.index(split),
                                         CATEGORY_INDEX[name], index])  # fmt: skip
            latest = (index, make_drape(rng, name, sprite_scale(name, self.size)))
            self._latest[key] = latest
        return latest[1]

    def picture(self, i: int) -> HeldPicture:
        drape = self.drape(self.splits[i], self.names[i], self.drape_index[i])
        return compose(np.random.default_rng([self.seed, i]), drape, self.size)

    def draw(self, i: int):
        """Picture i as draw_held returns it."""
        p = self.picture(i)
        return p.image, p.landmarks, p.codes, p.bbox, p.attributes


__all__ = [
    "IMAGES_PER_DRAPE",
    "VERSION",
    "HeldPicture",
    "HeldSeries",
    "compose",
    "draw_held",
    "frame_shape",
    "make_drape",
    "sprite_scale",
]
