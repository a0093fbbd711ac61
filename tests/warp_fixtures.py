"""Shared by the adapter tests: a canvas, keypoints, field settings, and the dots drawn at the
keypoints whose centroids show where the content went."""

from __future__ import annotations

import numpy as np

SIZE = (160, 192)  # (H, W)
#: Keypoints (x, y) far enough apart that their dots never merge.
POINTS = np.array([[40.0, 40.0], [150.0, 36.0], [96.0, 80.0], [36.0, 124.0], [156.0, 120.0]])
DOT_RADIUS = 2.5
ELASTIC = {"alpha": 300.0, "sigma": 20.0}  # strong for the size: up to ~36 px shifts


def dots(points: np.ndarray, size=SIZE, radius=DOT_RADIUS) -> np.ndarray:
    """(H, W) float image: soft discs of value 1 at the points."""
    ys, xs = np.mgrid[: size[0], : size[1]]
    image = np.zeros(size)
    for x, y in points:
        distance = np.hypot(xs - x, ys - y)
        image = np.maximum(image, np.clip(radius + 0.5 - distance, 0.0, 1.0))
    return image


def centroid(image: np.ndarray, point: np.ndarray, window: int = 7) -> np.ndarray:
    """Intensity centroid (x, y) of ``image`` (H, W) within ``window`` px of ``point``."""
    x0, y0 = np.round(point).astype(int)
    ys, xs = np.mgrid[y0 - window : y0 + window + 1, x0 - window : x0 + window + 1]
    weights = image[ys.clip(0, image.shape[0] - 1), xs.clip(0, image.shape[1] - 1)]
    weights = np.where((ys >= 0) & (xs >= 0), weights, 0.0)
    return np.array([(weights * xs).sum(), (weights * ys).sum()]) / weights.sum()
