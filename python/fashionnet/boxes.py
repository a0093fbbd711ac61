"""Garment boxes on full frames: checking a given box, mapping between the network input of
a box's crop and frame pixels, and intersection over union.

Convention everywhere (dataset records, ``--bbox``, predictions.json, IoU): (x1, y1, x2, y2)
in frame pixels with pixel centres at integers, as the records' ``bbox``; the full frame of a
W x H picture is [0, 0, W-1, H-1]. The crop of a box is evaluation's (``BBoxCrop`` with no
margin, then ``Resize`` to S x S): it starts at (x1, y1) and is round(x2 - x1) + 1 px wide
(likewise high), so an input pixel x_in maps to the frame pixel
``x = x1 + (x_in + 0.5) * w / S - 0.5``.
"""

from __future__ import annotations

import numpy as np

from fashionnet.data.limits import BBOX_MARGIN
from fashionnet.transforms import BBoxCrop

#: Where the box of a prediction came from: given by the caller, predicted by a localiser,
#: or the whole frame (no box and no localiser).
GIVEN, LOCALISER, FULL_FRAME = "given", "localiser", "full-frame"
BBOX_SOURCES = (GIVEN, LOCALISER, FULL_FRAME)
_CROP = BBoxCrop(0.0)


def full_frame(width: int, height: int) -> np.ndarray:
    """The box of a whole ``width`` x ``height`` frame: [0, 0, W-1, H-1]."""
    return np.array([0.0, 0.0, width - 1.0, height - 1.0])


def check_box(name: str, box: object, width: int, height: int) -> np.ndarray:
    """``box`` as a float64 (4,) array, or a ValueError naming ``name`` and the value: it
    must hold 4 finite numbers with x1 < x2 and y1 < y2, and lie at most BBOX_MARGIN of the
    ``width`` x ``height`` frame beyond its edges (as the dataset readers require)."""
    try:
        values = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 4 numbers x1,y1,x2,y2, got {box!r}") from None
    if values.shape != (4,):
        raise ValueError(f"{name} must be 4 numbers x1,y1,x2,y2, got {box!r}")
    if not np.isfinite(values).all():
        raise ValueError(f"{name} must be finite, got {values.tolist()}")
    x1, y1, x2, y2 = values
    if not (x1 < x2 and y1 < y2):
        raise ValueError(f"{name} is empty (needs x1 < x2 and y1 < y2), got {values.tolist()}")
    low = -BBOX_MARGIN * np.array([width, height] * 2)
    high = np.array([width - 1, height - 1] * 2) + BBOX_MARGIN * np.array([width, height] * 2)
    if ((values < low) | (values > high)).any():
        raise ValueError(
            f"{name} {values.tolist()} lies outside the {width} x {height} frame (more than "
            f"{BBOX_MARGIN:.0%} of its size beyond an edge)"
        )
    return values


def crop_affine(box: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(scale (2,), offset (2,)) with frame = input * scale + offset for the S x S network
    input of ``box``'s crop (``size`` = S)."""
    x0, y0, width, height = _CROP.window(box)
    scale = np.array([width / size, height / size])
    return scale, np.array([x0, y0]) + 0.5 * scale - 0.5


def to_frame(points: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """(..., 2) network-input (x, y) of ``box``'s crop -> frame pixels."""
    scale, offset = crop_affine(box, size)
    return np.asarray(points, dtype=np.float64) * scale + offset


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise IoU of (N, 4) boxes ``a`` and ``b`` (areas (x2 - x1) * (y2 - y1), as
    torchvision.ops.box_iou)."""
    a, b = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    width = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    height = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = width * height
    return inter / (_area(a) + _area(b) - inter)


def _area(boxes: np.ndarray) -> np.ndarray:
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
