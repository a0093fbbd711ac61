"""Nearest-surface triangle rasterisation (a vectorised z-buffer in numpy).

Pixel centres at integer coordinates, (x, y) = (column, row). A pixel belongs to a triangle
when its centre lies inside it (edges included); where triangles overlap the one with the
largest depth (nearest the camera, +z toward it) wins.
"""

from __future__ import annotations

import numpy as np


def rasterize(
    points: np.ndarray, depth: np.ndarray, triangles: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """(face (H, W) int64, -1 where empty; weights (H, W, 3) float64 barycentric weights of
    the face's three vertices) for ``points`` (V, 2) px, ``depth`` (V,) and ``triangles``
    (T, 3)."""
    points = np.asarray(points, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    face = np.full(height * width, -1, dtype=np.int64)
    weights = np.zeros((height * width, 3))
    corners = points[triangles]  # (T, 3, 2)
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    x0 = np.maximum(np.ceil(corners[..., 0].min(axis=1)), 0).astype(np.int64)
    x1 = np.minimum(np.floor(corners[..., 0].max(axis=1)), width - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(corners[..., 1].min(axis=1)), 0).astype(np.int64)
    y1 = np.minimum(np.floor(corners[..., 1].max(axis=1)), height - 1).astype(np.int64)
    nx, ny = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    counts = np.where(np.abs(area) > 1e-12, nx * ny, 0)
    total = int(counts.sum())
    if total == 0:
        return face.reshape(height, width), weights.reshape(height, width, 3)
    # edge functions: weight of vertex k = (alpha_k x + beta_k y + gamma_k) / area
    coef = []
    for p, q in ((b, c), (c, a), (a, b)):
        coef.append(
            np.stack(
                [
                    (q[:, 1] - p[:, 1]),
                    -(q[:, 0] - p[:, 0]),
                    (q[:, 0] - p[:, 0]) * p[:, 1] - (q[:, 1] - p[:, 1]) * p[:, 0],
                ]
            )
        )
    coef = np.stack(coef) / np.where(area != 0, -area, 1.0)  # (3 vertices, 3, T)
    tri = np.repeat(np.arange(len(triangles), dtype=np.int32), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(total, dtype=np.int64) - start
    width_t = nx[tri]
    row = local // width_t
    px = (x0[tri] + (local - row * width_t)).astype(np.float64)
    py = (y0[tri] + row).astype(np.float64)
    wa = coef[0, 0][tri] * px + coef[0, 1][tri] * py + coef[0, 2][tri]
    wb = coef[1, 0][tri] * px + coef[1, 1][tri] * py + coef[1, 2][tri]
    wc = 1.0 - wa - wb
    eps = -1e-9
    inside = (wa >= eps) & (wb >= eps) & (wc >= eps)
    tri, px, py = tri[inside], px[inside].astype(np.int64), py[inside].astype(np.int64)
    w = np.column_stack([wa[inside], wb[inside], wc[inside]])
    z = (w * depth[triangles[tri]]).sum(axis=1)
    pixel = py * width + px
    nearest = np.full(height * width, -np.inf)
    np.maximum.at(nearest, pixel, z)
    win = z >= nearest[pixel]  # ties (shared edges): the last one written wins
    face[pixel[win]] = tri[win]
    weights[pixel[win]] = w[win]
    return face.reshape(height, width), weights.reshape(height, width, 3)


def interpolate(
    face: np.ndarray, weights: np.ndarray, triangles: np.ndarray, values: np.ndarray
) -> np.ndarray:
    """(H, W, C) per-pixel interpolation of per-vertex ``values`` (V, C); 0 where empty."""
    values = np.asarray(values, dtype=np.float64)
    values = values.reshape(len(values), -1)
    out = np.zeros((*face.shape, values.shape[1]))
    hit = face >= 0
    corners = values[triangles[face[hit]]]  # (N, 3, C)
    out[hit] = (weights[hit][..., None] * corners).sum(axis=1)
    return out
