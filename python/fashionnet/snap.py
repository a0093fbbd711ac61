"""Snapping a garment box to the garment's outline in the frame (the localiser's last step).

The localiser's boxes come from a head trained on synthetic scenes only; on real frames they
are placed roughly but their edges miss (docs/design.md, "Garment localiser"). Snapping needs
no training, so it does not inherit that gap: OpenCV's GrabCut (Rother et al. 2004) fits
colour models of garment and background to the frame itself, starting from the box grown
by ``margin`` of its width / height on each side (everything outside is background), and the
box becomes the extent of the largest 8-connected foreground region, unless that extent
overlaps the given box by less than ``agreement`` IoU (GrabCut then took a part of the
garment, or the garment and some background; the given box stays). It runs on the frame
downscaled (INTER_AREA) so that its longer side is at most ``side`` px.

The constants were chosen on synthetic held scenes only (the localiser's 200 validation
scenes; confirmed on 300 fresh test scenes): docs/design.md, "Garment localiser".

Boxes are (x1, y1, x2, y2) frame pixels, pixel centres at integers (fashionnet.boxes).
"""

from __future__ import annotations

import cv2
import numpy as np

from fashionnet._checks import check_frame, check_int, check_non_negative, check_probability
from fashionnet.boxes import box_iou, check_box

#: Growth of the box on each side (fraction of its width / height) before GrabCut.
SNAP_MARGIN = 0.2
#: GrabCut iterations.
SNAP_ITERATIONS = 3
#: Longer side (px) of the frame GrabCut works on.
SNAP_SIDE = 320
#: Least IoU of the snapped box with the given one for the snap to be kept.
SNAP_AGREEMENT = 0.7
#: Smallest side (px, working frame) of a grown box GrabCut is run on; smaller boxes stay.
MIN_RECT = 8
#: Smallest share of the working frame outside the grown box (GrabCut's background
#: samples); a box that leaves less stays.
MIN_BACKGROUND = 0.02


def snap_box(
    frame: np.ndarray,
    box: np.ndarray,
    margin: float = SNAP_MARGIN,
    iterations: int = SNAP_ITERATIONS,
    side: int = SNAP_SIDE,
    agreement: float = SNAP_AGREEMENT,
) -> np.ndarray:
    """The (4,) float64 box of the garment GrabCut finds in ``frame`` (H x W x 3 uint8 RGB)
    around ``box``; ``box`` itself (a float64 copy) when the grown box is under MIN_RECT px
    or leaves less than MIN_BACKGROUND of the frame outside it, GrabCut finds no foreground
    or its box overlaps ``box`` by less than ``agreement`` IoU.
    Deterministic: it resets OpenCV's global RNG (``cv2.setRNGSeed(0)``), which GrabCut's
    k-means draws from."""
    margin = check_non_negative("margin", margin)
    agreement = check_probability("agreement", agreement)
    iterations = check_int("iterations", iterations, 1)
    side = check_int("side", side, 2)
    frame = check_frame("frame", frame)
    height, width = frame.shape[:2]
    box = check_box("box", box, width, height)
    scale = min(1.0, side / max(height, width))
    small_w, small_h = max(2, round(width * scale)), max(2, round(height * scale))
    small = frame if scale == 1.0 else cv2.resize(frame, (small_w, small_h), cv2.INTER_AREA)
    # Frame px -> working px, pixel centres kept: the full frames map onto each other.
    to_small = np.array([(small_w - 1) / max(width - 1, 1), (small_h - 1) / max(height - 1, 1)])
    grown = box + margin * np.array([-1, -1, 1, 1]) * np.tile(box[2:] - box[:2], 2)
    x1, y1, x2, y2 = np.clip(
        np.round(grown * np.tile(to_small, 2)), 0, [small_w - 1, small_h - 1] * 2
    ).astype(int)
    inside = (x2 - x1 + 1) * (y2 - y1 + 1)
    if x2 - x1 < MIN_RECT or y2 - y1 < MIN_RECT or inside > (1 - MIN_BACKGROUND) * small.size / 3:
        return box.copy()
    mask = np.zeros((small_h, small_w), np.uint8)
    models = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(
        np.ascontiguousarray(small[..., ::-1]),  # BGR, as OpenCV's colour models expect
        mask,
        (int(x1), int(y1), int(x2 - x1 + 1), int(y2 - y1 + 1)),
        *models,
        iterations,
        cv2.GC_INIT_WITH_RECT,
    )
    foreground = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(foreground, connectivity=8)
    if count <= 1:
        return box.copy()
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    left, top, w, h = stats[largest, :4]
    if w < 2 or h < 2:
        return box.copy()
    snapped = np.array([left, top, left + w - 1, top + h - 1], np.float64) / np.tile(to_small, 2)
    if box_iou(snapped[None], box[None])[0] < agreement:
        return box.copy()
    return snapped
