"""Gaussian landmark heatmaps (targets) and their argmax decoding.

Conventions: landmarks are (x, y) in pixels of the heatmap, pixel centres at integer
coordinates (pixel (row i, column j) has centre x = j, y = i). A heatmap is
``exp(-((x - lx)^2 + (y - ly)^2) / (2 sigma^2))``, so its value at the landmark is 1; an
invisible landmark, or one with a NaN coordinate, gets an all-zero map.
"""

from __future__ import annotations

import numpy as np
import torch

from fashionnet._checks import check_int, check_positive

#: Products below this round to +0 in float32 (half the smallest subnormal).
FLOAT32_ZERO_BELOW = float(np.finfo(np.float32).smallest_subnormal) / 2


def gaussian_heatmaps(
    landmarks: np.ndarray, visible: np.ndarray, height: int, width: int, sigma: float
) -> np.ndarray:
    """Render one Gaussian map per landmark.

    Args:
        landmarks: (K, 2) (x, y) in heatmap pixels.
        visible: (K,) bool; False (or a NaN coordinate) gives a zero map.
        height, width: map size in pixels.
        sigma: Gaussian standard deviation in pixels.

    Returns:
        (K, height, width) float32 in [0, 1].
    """
    height = check_int("height", height, 1)
    width = check_int("width", width, 1)
    sigma = check_positive("sigma", sigma)
    points = np.asarray(landmarks, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"landmarks must have shape (K, 2), got {points.shape}")
    mask = np.asarray(visible)
    if mask.shape != (points.shape[0],):
        raise ValueError(f"visible must have shape ({points.shape[0]},), got {mask.shape}")
    mask = mask.astype(bool) & np.isfinite(points).all(axis=1)
    safe = np.where(mask[:, None], points, 0.0)
    xs = np.arange(width, dtype=np.float64)
    ys = np.arange(height, dtype=np.float64)
    # The 2-D Gaussian is separable: outer product of a row profile and a column profile.
    gx = np.exp(-((xs[None, :] - safe[:, 0:1]) ** 2) / (2.0 * sigma**2))  # (K, W)
    gy = np.exp(-((ys[None, :] - safe[:, 1:2]) ** 2) / (2.0 * sigma**2))  # (K, H)
    # The product is formed in float64 and rounded once to float32 straight into the output.
    # Rows / columns whose factor is below half the smallest float32 subnormal give products
    # that round to +0 (the other factor is <= 1), so only the window around each landmark
    # is computed; the result equals rounding the full float64 product. Invisible maps are 0.
    maps = np.zeros((len(points), height, width), dtype=np.float32)
    for k in np.flatnonzero(mask):
        rows, cols = _support(gy[k]), _support(gx[k])
        np.multiply(gy[k, rows, None], gx[k, None, cols], out=maps[k, rows, cols],
                    casting="same_kind")  # fmt: skip
    return maps


def _support(profile: np.ndarray) -> slice:
    """The index range where a unimodal Gaussian profile can give a nonzero float32 product."""
    kept = np.flatnonzero(profile >= FLOAT32_ZERO_BELOW)
    return slice(int(kept[0]), int(kept[-1]) + 1) if len(kept) else slice(0, 0)


def gaussian_heatmaps_torch(
    landmarks: torch.Tensor, visible: torch.Tensor, height: int, width: int, sigma: float
) -> torch.Tensor:
    """Batched torch twin of :func:`gaussian_heatmaps`.

    Args:
        landmarks: (B, K, 2) (x, y) in heatmap pixels.
        visible: (B, K) bool; False (or a NaN coordinate) gives a zero map.
        height, width: map size in pixels.
        sigma: Gaussian standard deviation in pixels.

    Returns:
        (B, K, height, width) in the floating dtype of ``landmarks`` (float32 for integer
        input), on its device.
    """
    height = check_int("height", height, 1)
    width = check_int("width", width, 1)
    sigma = check_positive("sigma", sigma)
    if not isinstance(landmarks, torch.Tensor) or not isinstance(visible, torch.Tensor):
        raise TypeError(
            "landmarks and visible must be torch tensors, got "
            f"{type(landmarks).__name__} and {type(visible).__name__}"
        )
    if landmarks.ndim != 3 or landmarks.shape[2] != 2:
        raise ValueError(f"landmarks must have shape (B, K, 2), got {tuple(landmarks.shape)}")
    if visible.shape != landmarks.shape[:2]:
        raise ValueError(
            f"visible must have shape {tuple(landmarks.shape[:2])}, got {tuple(visible.shape)}"
        )
    dtype = landmarks.dtype if landmarks.is_floating_point() else torch.float32
    points = landmarks.to(dtype)
    mask = visible.to(torch.bool) & torch.isfinite(points).all(dim=-1)
    safe = torch.where(mask[..., None], points, torch.zeros_like(points))
    xs = torch.arange(width, dtype=dtype, device=points.device)
    ys = torch.arange(height, dtype=dtype, device=points.device)
    gx = torch.exp(-((xs - safe[..., 0:1]) ** 2) / (2.0 * sigma**2))  # (B, K, W)
    gy = torch.exp(-((ys - safe[..., 1:2]) ** 2) / (2.0 * sigma**2))  # (B, K, H)
    maps = gy[..., :, None] * gx[..., None, :]
    return maps * mask[..., None, None].to(dtype)


def heatmap_argmax(heatmaps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Decode each heatmap to the pixel of its maximum.

    Ties go to the first maximum in row-major order (deterministic, where the paper picks at
    random).

    Args:
        heatmaps: (B, K, H, W).

    Returns:
        coords (B, K, 2) float32 (x, y) in heatmap pixels (integer values: pixel centres),
        scores (B, K): the maximum values, in the dtype of ``heatmaps``.
    """
    if not isinstance(heatmaps, torch.Tensor):
        raise TypeError(f"heatmaps must be a torch tensor, got {type(heatmaps).__name__}")
    if heatmaps.ndim != 4:
        raise ValueError(f"heatmaps must have shape (B, K, H, W), got {tuple(heatmaps.shape)}")
    batch, count, _, width = heatmaps.shape
    scores, flat_index = heatmaps.reshape(batch, count, -1).max(dim=-1)
    xs = (flat_index % width).to(torch.float32)
    ys = torch.div(flat_index, width, rounding_mode="floor").to(torch.float32)
    return torch.stack([xs, ys], dim=-1), scores
