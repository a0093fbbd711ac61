"""rotate(): rotation of an image with its landmarks and bounding box (SPEC §1.4)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _core
from . import _validation as check


class RotateResult(NamedTuple):
    """Result of :func:`rotate`. ``matrix`` is the 2 x 3 forward affine map (input (x, y, 1)
    -> output (x, y)); ``landmarks``/``bbox`` are None when not given."""

    image: np.ndarray
    landmarks: np.ndarray | None
    bbox: np.ndarray | None
    matrix: np.ndarray


def rotate(
    image: np.ndarray,
    landmarks: object = None,
    bbox: object = None,
    *,
    angle_deg: float,
    center: object = None,
    expand: bool = True,
    border: str = "replicate",
    fill: object = 0,
) -> RotateResult:
    """Rotates ``image`` counter-clockwise on screen by ``angle_deg`` (the sign of
    cv2.getRotationMatrix2D) about ``center`` (x, y) — default: the bbox centre, or the image
    centre ((W-1)/2, (H-1)/2) without a bbox — with bilinear sampling.

    ``expand=True`` enlarges the canvas to hold the whole rotated image (content centred),
    else the output keeps H x W. ``landmarks`` (K, 2) as (x, y) move exactly with the matrix
    (NaN stays NaN); ``bbox`` (x1, y1, x2, y2) becomes the axis-aligned hull of its rotated
    corners, clipped to the canvas [0, W'-1] x [0, H'-1]. ``border``/``fill`` as in
    :meth:`ElasticField.warp_image` (default "replicate", as the paper's authors).
    """
    image = check.image(image)
    angle_deg = check.real(angle_deg, "angle_deg")
    if center is not None:
        center = check.pair(center, "center")
    if not isinstance(expand, (bool, np.bool_)):
        raise TypeError(f"expand must be a bool, got {expand!r}")
    border = check.choice(border, "border", check.BORDERS)
    channels = image.shape[2] if image.ndim == 3 else 1
    fill = check.fill(fill, channels)
    if landmarks is not None:
        landmarks = check.points(landmarks, "landmarks", finite=False)
    if bbox is not None:
        bbox = check.bbox(bbox)
    out, moved, box, matrix = _core.rotate_image(
        image, landmarks, bbox, angle_deg, center, bool(expand), border, fill
    )
    return RotateResult(out, moved, box, matrix)
