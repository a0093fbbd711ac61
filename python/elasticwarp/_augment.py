"""The elastic augmentation step shared by the framework adapters and fashionnet's transform:
the settings of one transform, its Warp for one draw, and the numpy side of applying it."""

from __future__ import annotations

import numpy as np

from . import _validation as check
from ._field import MAX_POINTS
from ._warp import Warp

#: Image dtypes the kernel resamples directly; label maps of other dtypes go through float64.
KERNEL_DTYPES = check.IMAGE_DTYPES


class ElasticSettings:
    """The checked settings of an elastic augmentation (SPEC §3.3): field ``alpha`` / ``sigma``
    (pixels of the image it is applied to) / ``n_points``, probability ``p``, image ``border``
    and the landmark ``method``."""

    __slots__ = ("alpha", "border", "method", "n_points", "p", "sigma")

    def __init__(
        self,
        *,
        alpha: float,
        sigma: float,
        n_points: int,
        p: float,
        border: str,
        method: str,
    ) -> None:
        self.alpha = check.non_negative(alpha, "alpha")
        self.sigma = check.positive(sigma, "sigma")
        self.n_points = check.integer(n_points, "n_points", 0, MAX_POINTS)
        self.p = check.real(p, "p")
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {self.p}")
        self.border = check.choice(border, "border", check.BORDERS)
        self.method = check.choice(method, "method", check.METHODS)

    def warp(self, height: int, width: int, seed: int) -> Warp:
        """The Warp of one draw: an elastic stage with this field on a ``height`` x ``width``
        input (the same field as ``elasticwarp.warp(..., seed=seed)``)."""
        return Warp(height, width).elastic(
            n_points=self.n_points, alpha=self.alpha, sigma=self.sigma, seed=seed
        )


def warp_array(
    warp: Warp, image: np.ndarray, *, nearest: bool, border: str, fill: object
) -> np.ndarray:
    """``warp.apply_image`` of an (H, W) or (H, W, C) array; with ``nearest`` (label maps) any
    dtype: those the kernel lacks (bool, int8/16/32/64) go through float64 and back, exact."""
    interpolation = "nearest" if nearest else "bilinear"
    if nearest and image.dtype not in KERNEL_DTYPES:
        out = warp.apply_image(
            image.astype(np.float64), border=border, fill=fill, interpolation=interpolation
        )
        return out.astype(image.dtype)
    return warp.apply_image(image, border=border, fill=fill, interpolation=interpolation)


def move_points(warp: Warp, points: np.ndarray, method: str) -> np.ndarray:
    """Where (K, 2) input points (x, y) land: (K, 2) float64, NaN for a point whose content
    left the frame or has no preimage (so the frameworks' sanitizers drop it)."""
    moved, visible = warp.apply_points(points, method=method)
    moved[~visible] = np.nan
    return moved


def move_boxes(warp: Warp, boxes: np.ndarray) -> np.ndarray:
    """The §3.1 hull of (N, 4) x_min, y_min, x_max, y_max boxes in the frameworks' continuous
    coordinates (pixel i spans [i, i + 1), as torchvision's and albumentations' boxes): the
    box holds the pixels whose centres lie in it; the result holds every output pixel whose
    source does, (N, 4) float64, NaN where none does (the box left the frame)."""
    moved, _ = warp.apply_boxes(np.asarray(boxes, dtype=np.float64) - 0.5)
    return moved + [0.0, 0.0, 1.0, 1.0]


def move_quads(warp: Warp, quads: np.ndarray) -> np.ndarray:
    """:func:`move_boxes` of rotated boxes given as (N, 4, 2) convex corners (x, y): the
    axis-aligned hull (N, 4) of every output pixel whose source lies in the quadrilateral."""
    sources = warp.source_map(np.float64).reshape(-1, 2)
    height, width = warp.shape
    ys, xs = np.divmod(np.arange(height * width), width)
    hulls = np.full((len(quads), 4), np.nan)
    for index, quad in enumerate(np.asarray(quads, dtype=np.float64) - 0.5):
        edges = np.roll(quad, -1, axis=0) - quad
        offsets = sources[:, None, :] - quad[None, :, :]
        cross = edges[None, :, 0] * offsets[..., 1] - edges[None, :, 1] * offsets[..., 0]
        inside = (cross >= -1e-9).all(axis=1) | (cross <= 1e-9).all(axis=1)
        if inside.any():
            hulls[index] = [xs[inside].min(), ys[inside].min(), xs[inside].max() + 1.0,
                            ys[inside].max() + 1.0]  # fmt: skip
    return hulls
