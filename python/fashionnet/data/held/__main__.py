"""A sample sheet of the held style: ``python -m fashionnet.data.held --out sheet.png``.

Draws a grid of held pictures (one drape each, all eight categories) with their landmarks:
a filled dot = visible, a ring = occluded (by the cloth or an arm), in one colour per slot,
and the bbox in magenta. docs/figures/synthetic-held.png is ``--n 12 --size 256 --seed 0``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from ..garments import CATEGORIES
from ..labels import LANDMARK_SHORT, VIS_OCCLUDED, VIS_VISIBLE
from . import compose, make_drape, sprite_scale

SLOT_COLOURS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
                (145, 30, 180), (70, 240, 240), (240, 50, 230))  # fmt: skip
COLUMNS = 4


def sample_sheet(n: int = 12, size: int = 256, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 RGB grid of ``n`` annotated held pictures."""
    names = [CATEGORIES[i % len(CATEGORIES)] for i in range(n)]
    tiles = []
    for i in range(n):  # every picture its own drape
        drape = make_drape(np.random.default_rng([seed, i, 1]), names[i],
                           sprite_scale(names[i], size))  # fmt: skip
        picture = compose(np.random.default_rng([seed, i]), drape, size)
        image = np.ascontiguousarray(picture.image)
        x1, y1, x2, y2 = (int(v) for v in picture.bbox)
        cv2.rectangle(image, (x1, y1), (x2, y2), (255, 0, 255), 1)
        r = max(2, size // 64)
        for slot, (x, y) in enumerate(picture.landmarks):
            code = picture.codes[slot]
            if code not in (VIS_VISIBLE, VIS_OCCLUDED):
                continue
            centre = (int(round(x)), int(round(y)))
            if code == VIS_VISIBLE:
                cv2.circle(image, centre, r + 1, (0, 0, 0), -1, cv2.LINE_AA)
                cv2.circle(image, centre, r, SLOT_COLOURS[slot], -1, cv2.LINE_AA)
            else:
                cv2.circle(image, centre, r + 1, SLOT_COLOURS[slot], 2, cv2.LINE_AA)
        cv2.putText(image, names[i], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 2,
                    cv2.LINE_AA)  # fmt: skip
        cv2.putText(image, names[i], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255),
                    1, cv2.LINE_AA)  # fmt: skip
        tiles.append(image)
    while len(tiles) % COLUMNS:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[k : k + COLUMNS]) for k in range(0, len(tiles), COLUMNS)]
    sheet = np.vstack(rows)
    legend = np.full((24, sheet.shape[1], 3), 255, np.uint8)
    x = 6
    for slot, short in enumerate(LANDMARK_SHORT):
        cv2.circle(legend, (x + 5, 12), 5, SLOT_COLOURS[slot], -1, cv2.LINE_AA)
        cv2.putText(legend, short, (x + 14, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
        x += 48
    cv2.putText(legend, "dot: visible, ring: occluded, magenta: bbox", (x + 10, 17),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    return np.vstack([sheet, legend])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fashionnet.data.held",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--n", type=int, default=12)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet = sample_sheet(args.n, args.size, args.seed)
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}")
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
