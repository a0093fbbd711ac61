"""Pure numpy/scipy reference of the elastic warp (SPEC §1.1-1.2): the test oracle and the
benchmark baseline.

Conventions, as in the rest of :mod:`elasticwarp`: points are ``(x, y) = (column, row)`` in
pixels, pixel centres at integer coordinates, origin top-left. A field is a pair ``(dx, dy)`` of
``(H, W)`` arrays; the warp maps backwards, ``out(p) = in(p + d(p))``, so a landmark ``L`` of the
input lands at the output point ``p`` whose source ``p + d(p)`` is ``L``.

Clarity comes before speed here; the Rust core implements the same rules fast. This module needs
scipy (``pip install elasticwarp[reference]``); :mod:`elasticwarp` itself does not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

try:
    from scipy import ndimage
    from scipy.spatial import cKDTree
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "elasticwarp.reference needs scipy; install it with `pip install elasticwarp[reference]`"
    ) from exc

__all__ = [
    "ChainPoints",
    "ChainStage",
    "ReferenceWarpResult",
    "chain_source_map",
    "chain_sources",
    "chain_stages",
    "field_from_impulses",
    "min_residual",
    "peak_displacement",
    "rotation",
    "sample",
    "source_points",
    "visibility",
    "warp",
    "warp_chain_boxes",
    "warp_chain_image",
    "warp_chain_points",
    "warp_image",
    "warp_landmarks_exact",
    "warp_landmarks_paper",
]

#: scipy.ndimage.map_coordinates mode for each border name of SPEC §1.1.4.
SCIPY_MODES = {"constant": "grid-constant", "replicate": "nearest", "reflect": "mirror"}
#: Image dtypes the warp accepts (SPEC §1).
IMAGE_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
#: A recovered point whose residual is below this (px) counts as an exact preimage.
PREIMAGE_TOLERANCE = 1e-6
#: Gauss-Newton iterations (and the step fractions tried in each) that polish a point.
NEWTON_STEPS = 8
STEP_SCALES = np.array([1.0, 0.5, 0.25])
#: Slack (in cell units) for accepting a closed-form root as inside its cell.
CELL_MARGIN = 1e-9
#: Default truncation of the reference Gaussian, in standard deviations (SPEC: >= 4).
DEFAULT_TRUNCATE = 4.0


class ReferenceWarpResult(NamedTuple):
    """Result of :func:`warp`: the warped image, moved landmarks, visibility and the field."""

    image: np.ndarray
    landmarks: np.ndarray | None
    visible: np.ndarray | None
    dx: np.ndarray
    dy: np.ndarray


def peak_displacement(alpha: float, sigma: float) -> float:
    """Largest per-axis displacement (px) one impulse can cause: alpha² / (2π sigma²)."""
    return alpha * alpha / (2.0 * math.pi * sigma * sigma)


def _check_positive_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _check_field(dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    if dx.ndim != 2 or dx.size == 0:
        raise ValueError(f"dx must be a non-empty 2-D array, got shape {dx.shape}")
    if dy.shape != dx.shape:
        raise ValueError(f"dy must have the shape of dx {dx.shape}, got {dy.shape}")
    return dx, dy


def _check_landmarks(
    landmarks: np.ndarray, visible: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.ndim != 2 or landmarks.shape[1] != 2:
        raise ValueError(f"landmarks must have shape (K, 2), got {landmarks.shape}")
    if visible is None:
        visible = np.ones(len(landmarks), dtype=bool)
    visible = np.asarray(visible, dtype=bool)
    if visible.shape != (len(landmarks),):
        raise ValueError(f"visible must have shape ({len(landmarks)},), got {visible.shape}")
    return landmarks, visible


def field_from_impulses(
    height: int,
    width: int,
    points: np.ndarray,
    values: np.ndarray,
    alpha: float,
    sigma: float,
    truncate: float = DEFAULT_TRUNCATE,
) -> tuple[np.ndarray, np.ndarray]:
    """Displacement field of impulses, as in the authors' code but without border effects.

    ``points`` (n, 2) are integer pixel positions ``s_i = (x, y)`` inside the image, ``values``
    (n, 2) the impulse weights ``(u_i, v_i)``. The impulse images are blurred with a unit-mass
    Gaussian of ``sigma`` px (zero outside the image, cut at ``truncate`` sigmas) and multiplied
    by ``alpha``: ``dx = alpha · Σ u_i g(p - s_i)``. Returns float64 ``(dx, dy)`` of shape (H, W).
    The discrete kernel matches the analytic Gaussian for sigma >= 1; raise ``truncate`` (6 is
    plenty) when comparing to 1e-2 px on fields with tens of pixels of displacement.
    """
    if int(height) < 1 or int(width) < 1:
        raise ValueError(f"height and width must be >= 1, got {height}x{width}")
    alpha = float(alpha)
    if not math.isfinite(alpha):
        raise ValueError(f"alpha must be finite, got {alpha!r}")
    sigma = _check_positive_finite("sigma", sigma)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    values = np.asarray(values, dtype=np.float64).reshape(-1, 2)
    if len(values) != len(points):
        raise ValueError(f"values must have {len(points)} rows like points, got {len(values)}")
    cols = np.rint(points[:, 0]).astype(np.intp)
    rows = np.rint(points[:, 1]).astype(np.intp)
    if not np.array_equal(np.column_stack([cols, rows]), points):
        raise ValueError(f"points must be integer pixel positions, got {points.tolist()}")
    if np.any((cols < 0) | (cols >= width) | (rows < 0) | (rows >= height)):
        raise ValueError(f"points must lie inside the {width}x{height} image: {points.tolist()}")
    impulses_u = np.zeros((height, width))
    impulses_v = np.zeros((height, width))
    np.add.at(impulses_u, (rows, cols), values[:, 0])
    np.add.at(impulses_v, (rows, cols), values[:, 1])
    blur = {"sigma": sigma, "mode": "constant", "truncate": truncate}
    dx = ndimage.gaussian_filter(impulses_u, **blur) * alpha
    dy = ndimage.gaussian_filter(impulses_v, **blur) * alpha
    return dx, dy


def warp_image(
    image: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    border: str = "constant",
    fill: float = 0,
) -> np.ndarray:
    """Backward bilinear warp ``out(p) = image(p + d(p))`` of an (H, W) or (H, W, C) image.

    ``border`` is "constant" (``fill`` blended at the edge), "replicate" or "reflect" (reflect-101);
    integer dtypes are rounded to nearest and clipped to their range. Same shape and dtype out.
    """
    image = np.asarray(image)
    if image.dtype not in IMAGE_DTYPES:
        raise TypeError(
            f"image dtype must be one of uint8/uint16/float32/float64, got {image.dtype}"
        )
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"image must be a non-empty (H, W) or (H, W, C) array, got {image.shape}")
    if border not in SCIPY_MODES:
        raise ValueError(f"border must be one of {sorted(SCIPY_MODES)}, got {border!r}")
    dx, dy = _check_field(dx, dy)
    if dx.shape != image.shape[:2]:
        raise ValueError(f"dx/dy shape {dx.shape} does not match image shape {image.shape[:2]}")
    rows, cols = np.indices(dx.shape, dtype=np.float64)
    coordinates = np.stack([rows + dy, cols + dx])
    planes = image[..., np.newaxis] if image.ndim == 2 else image
    out = np.empty(planes.shape, dtype=np.float64)
    for channel in range(planes.shape[2]):
        out[..., channel] = ndimage.map_coordinates(
            planes[..., channel].astype(np.float64),
            coordinates,
            order=1,
            mode=SCIPY_MODES[border],
            cval=float(fill),
        )
    if np.issubdtype(image.dtype, np.integer):
        info = np.iinfo(image.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    return out.astype(image.dtype).reshape(image.shape)


# ---------------------------------------------------------------------------------------------
# Sub-pixel inverse of the bilinearly interpolated map F(p) = p + d(p)


def source_points(dx: np.ndarray, dy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Sources F(p) = p + d(p) of (N, 2) points (x, y) in the domain, d bilinearly interpolated."""
    dx, dy = _check_field(dx, dy)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    height, width = dx.shape
    x, y = points[:, 0], points[:, 1]
    col = np.clip(np.floor(x).astype(np.intp), 0, max(width - 2, 0))
    row = np.clip(np.floor(y).astype(np.intp), 0, max(height - 2, 0))
    col1, row1 = np.minimum(col + 1, width - 1), np.minimum(row + 1, height - 1)
    s, t = x - col, y - row
    out = np.array(points, dtype=np.float64)
    for axis, d in enumerate((dx, dy)):
        top = (1 - s) * d[row, col] + s * d[row, col1]
        bottom = (1 - s) * d[row1, col] + s * d[row1, col1]
        out[:, axis] += (1 - t) * top + t * bottom
    return out


def _residuals(dx: np.ndarray, dy: np.ndarray, points: np.ndarray, landmark: np.ndarray):
    return np.hypot(*(source_points(dx, dy, points) - landmark).T)


def _jacobian(dx: np.ndarray, dy: np.ndarray, point: np.ndarray) -> np.ndarray:
    """2x2 Jacobian of F at ``point``: identity plus the cell's bilinear derivative of d."""
    height, width = dx.shape
    col = min(int(math.floor(point[0])), max(width - 2, 0))
    row = min(int(math.floor(point[1])), max(height - 2, 0))
    s, t = point[0] - col, point[1] - row
    col1, row1 = min(col + 1, width - 1), min(row + 1, height - 1)
    jacobian = np.eye(2)
    for axis, d in enumerate((dx, dy)):
        d00, d10, d01, d11 = d[row, col], d[row, col1], d[row1, col], d[row1, col1]
        jacobian[axis, 0] += (1 - t) * (d10 - d00) + t * (d11 - d01)
        jacobian[axis, 1] += (1 - s) * (d01 - d00) + s * (d11 - d10)
    return jacobian


def _polish(dx: np.ndarray, dy: np.ndarray, point: np.ndarray, landmark: np.ndarray) -> np.ndarray:
    """Damped Gauss-Newton on |F(p) - L| inside the domain, never increasing the residual."""
    height, width = dx.shape
    best = np.asarray(point, dtype=np.float64)
    best_residual = _residuals(dx, dy, best[None], landmark)[0]
    for _ in range(NEWTON_STEPS):
        source = source_points(dx, dy, best[None])[0]
        step, *_ = np.linalg.lstsq(_jacobian(dx, dy, best), landmark - source, rcond=None)
        trials = np.clip(best + np.outer(STEP_SCALES, step), 0, (width - 1, height - 1))
        trial_residuals = _residuals(dx, dy, trials, landmark)
        if trial_residuals.min() >= best_residual:
            break
        best, best_residual = trials[np.argmin(trial_residuals)], trial_residuals.min()
    return best


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _cell_preimages(sx: np.ndarray, sy: np.ndarray, landmark: np.ndarray) -> np.ndarray:
    """Candidate solutions of F(p) = L in every bilinear cell of a window ((N, 2) local x, y).

    ``sx, sy`` are the sources p + d(p) at the window's pixels. Inside a cell
    F(s, t) = S00 + s·a + t·b + s·t·c, and F = L reduces to A t² + B t + C = 0, solved in the
    cancellation-free form (which also covers A = 0). Callers keep the roots whose residual
    is tiny.
    """
    s00 = np.stack([sx[:-1, :-1], sy[:-1, :-1]], axis=-1)
    a = np.stack([sx[:-1, 1:], sy[:-1, 1:]], axis=-1) - s00
    b = np.stack([sx[1:, :-1], sy[1:, :-1]], axis=-1) - s00
    c = np.stack([sx[1:, 1:], sy[1:, 1:]], axis=-1) - s00 - a - b
    q = landmark - s00
    # (q - t·b) x (a + t·c) = 0
    quad_a = -_cross(b, c)
    quad_b = _cross(q, c) - _cross(b, a)
    quad_c = _cross(q, a)
    rows, cols = np.indices(quad_a.shape)
    found = []
    # Degenerate quadratics give huge or infinite t (rejected by the cell test below).
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        discriminant = quad_b * quad_b - 4.0 * quad_a * quad_c
        half = -0.5 * (quad_b + np.copysign(np.sqrt(discriminant), quad_b))
        for t in (half / quad_a, quad_c / half):
            direction = a + t[..., None] * c
            s = np.sum((q - t[..., None] * b) * direction, axis=-1) / np.sum(
                direction * direction, axis=-1
            )
            inside = (t >= -CELL_MARGIN) & (t <= 1 + CELL_MARGIN)
            inside &= (s >= -CELL_MARGIN) & (s <= 1 + CELL_MARGIN)
            x = cols[inside] + np.clip(s[inside], 0.0, 1.0)
            y = rows[inside] + np.clip(t[inside], 0.0, 1.0)
            found.append(np.column_stack([x, y]))
    return np.concatenate(found)


def _segment_closest(sx: np.ndarray, sy: np.ndarray, landmark: np.ndarray) -> np.ndarray:
    """Per pixel and per grid segment (F is linear there) the point with source closest to L."""
    rows, cols = np.indices(sx.shape)
    found = [np.column_stack([cols.ravel(), rows.ravel()])]
    for axis in (0, 1):  # 0: horizontal segments, 1: vertical ones
        if sx.shape[1 - axis] < 2:
            continue
        head = (slice(None), slice(None, -1)) if axis == 0 else (slice(None, -1), slice(None))
        tail = (slice(None), slice(1, None)) if axis == 0 else (slice(1, None), slice(None))
        start = np.stack([sx[head], sy[head]], axis=-1)
        direction = np.stack([sx[tail], sy[tail]], axis=-1) - start
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.sum((landmark - start) * direction, axis=-1) / np.sum(
                direction * direction, axis=-1
            )
        u = np.clip(np.nan_to_num(u), 0.0, 1.0)
        x = cols[head] + (u if axis == 0 else 0.0)
        y = rows[head] + (u if axis == 1 else 0.0)
        found.append(np.column_stack([x.ravel(), y.ravel()]))
    return np.concatenate(found)


def _solve_exact(dx: np.ndarray, dy: np.ndarray, landmark: np.ndarray) -> tuple[np.ndarray, float]:
    """The point of the domain [0, W-1]x[0, H-1] whose source is closest to L, and its residual.

    Among exact preimages (a fold gives several) the one nearest to L wins. Any p with residual
    r satisfies |p - L| <= |d(p)| + r, so the window L ± (max|d| + best pixel residual) holds
    the optimum; inside it every cell is solved in closed form, and if L has no preimage the
    point closest on the pixels and grid segments is polished by Gauss-Newton.
    """
    height, width = dx.shape
    rows, cols = np.indices(dx.shape, dtype=np.float64)
    sources_x, sources_y = cols + dx, rows + dy
    pixel_residual = np.hypot(sources_x - landmark[0], sources_y - landmark[1])
    reach = float(np.max(np.hypot(dx, dy))) + float(pixel_residual.min()) + 1.0
    col0 = int(np.clip(math.floor(landmark[0] - reach), 0, width - 1))
    col1 = int(np.clip(math.ceil(landmark[0] + reach), 0, width - 1))
    row0 = int(np.clip(math.floor(landmark[1] - reach), 0, height - 1))
    row1 = int(np.clip(math.ceil(landmark[1] + reach), 0, height - 1))
    window = (slice(row0, row1 + 1), slice(col0, col1 + 1))
    sx, sy = sources_x[window], sources_y[window]
    offset = np.array([col0, row0], dtype=np.float64)

    if sx.shape[0] >= 2 and sx.shape[1] >= 2:
        roots = _cell_preimages(sx, sy, landmark) + offset
        roots = roots[_residuals(dx, dy, roots, landmark) <= PREIMAGE_TOLERANCE]
        if len(roots):
            best = roots[np.argmin(np.hypot(*(roots - landmark).T))]
            return best, float(_residuals(dx, dy, best[None], landmark)[0])
    closest = _segment_closest(sx, sy, landmark) + offset
    start = closest[np.argmin(_residuals(dx, dy, closest, landmark))]
    best = _polish(dx, dy, start, landmark)
    return best, float(_residuals(dx, dy, best[None], landmark)[0])


def min_residual(dx: np.ndarray, dy: np.ndarray, landmark: np.ndarray) -> float:
    """Smallest |p + d(p) - L| (px) over the domain, d bilinearly interpolated."""
    dx, dy = _check_field(dx, dy)
    return _solve_exact(dx, dy, np.asarray(landmark, dtype=np.float64))[1]


def visibility(
    landmarks: np.ndarray,
    visible: np.ndarray,
    recovered: np.ndarray,
    residuals: np.ndarray,
    height: int,
    width: int,
    max_residual: float = 1.0,
) -> np.ndarray:
    """The visibility rule of SPEC §1.2, shared by both methods.

    A landmark stays visible when it was visible and finite, when some point of the domain has
    a residual <= ``max_residual`` px (``residuals`` holds that minimum per landmark), and when
    the recovered point lies inside [0, W-1]x[0, H-1].
    """
    recovered = np.asarray(recovered, dtype=np.float64)
    finite = np.all(np.isfinite(landmarks), axis=1)
    with np.errstate(invalid="ignore"):
        inside = (
            (recovered[:, 0] >= 0)
            & (recovered[:, 0] <= width - 1)
            & (recovered[:, 1] >= 0)
            & (recovered[:, 1] <= height - 1)
        )
        reached = np.asarray(residuals) <= max_residual
    return np.asarray(visible, dtype=bool) & finite & reached & inside


def warp_landmarks_exact(
    dx: np.ndarray,
    dy: np.ndarray,
    landmarks: np.ndarray,
    visible: np.ndarray | None = None,
    max_residual: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel landmark recovery (``method="exact"``): (K, 2) float64 points and (K,) bool.

    Each point minimises |p + d(p) - L| over the domain with d bilinearly interpolated; where
    the map folds, the exact preimage nearest to L. NaN landmarks give NaN and invisible.
    """
    dx, dy = _check_field(dx, dy)
    landmarks, visible = _check_landmarks(landmarks, visible)
    recovered = np.full(landmarks.shape, np.nan)
    residuals = np.full(len(landmarks), np.inf)
    for k, landmark in enumerate(landmarks):
        if np.all(np.isfinite(landmark)):
            recovered[k], residuals[k] = _solve_exact(dx, dy, landmark)
    flags = visibility(landmarks, visible, recovered, residuals, *dx.shape, max_residual)
    return recovered, flags


# ---------------------------------------------------------------------------------------------
# The paper's hash-set + kd-tree recovery


def _smallest(errors: np.ndarray, count: int) -> np.ndarray:
    """Linear indices of the ``count`` smallest errors, ties broken by the lower index."""
    chosen = np.argpartition(errors, count - 1)[:count]
    threshold = errors[chosen].max()
    tied = np.flatnonzero(errors <= threshold)
    order = np.lexsort((tied, errors[tied]))
    return tied[order[:count]]


def _paper_pixel(
    dx: np.ndarray, dy: np.ndarray, landmark: np.ndarray, n_candidates: int
) -> np.ndarray:
    height, width = dx.shape
    rows, cols = np.indices(dx.shape)
    error_x = ((cols + dx) - landmark[0]).ravel()
    error_y = ((rows + dy) - landmark[1]).ravel()
    count = min(n_candidates, height * width)
    set_x = _smallest(np.abs(error_x), count)
    set_y = _smallest(np.abs(error_y), count)
    common = np.array(sorted(set(set_x.tolist()) & set(set_y.tolist())), dtype=np.intp)
    if len(common):
        distance2 = error_x[common] ** 2 + error_y[common] ** 2
        chosen = common[np.lexsort((common, distance2))[0]]
    else:
        set_x = np.sort(set_x)
        tree = cKDTree(np.column_stack([set_y % width, set_y // width]))
        nearest, _ = tree.query(np.column_stack([set_x % width, set_x // width]))
        chosen = set_x[np.lexsort((set_x, nearest))[0]]
    return np.array([chosen % width, chosen // width], dtype=np.float64)


def warp_landmarks_paper(
    dx: np.ndarray,
    dy: np.ndarray,
    landmarks: np.ndarray,
    visible: np.ndarray | None = None,
    n_candidates: int = 200,
    max_residual: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's recovery (``method="paper"``): integer pixels as (K, 2) float64, and (K,) bool.

    X / Y are the ``n_candidates`` pixels whose source x / y is closest to the landmark's (ties:
    lower row-major index). If they intersect, the common pixel with the smallest 2-D residual
    wins; otherwise the X pixel nearest (kd-tree over Y) to any Y pixel. Distances are float64
    computed from the given dx/dy. Visibility follows :func:`visibility`.
    """
    n_candidates = int(n_candidates)
    if n_candidates < 1:
        raise ValueError(f"n_candidates must be >= 1, got {n_candidates}")
    dx, dy = _check_field(dx, dy)
    landmarks, visible = _check_landmarks(landmarks, visible)
    recovered = np.full(landmarks.shape, np.nan)
    residuals = np.full(len(landmarks), np.inf)
    for k, landmark in enumerate(landmarks):
        if np.all(np.isfinite(landmark)):
            recovered[k] = _paper_pixel(dx, dy, landmark, n_candidates)
            residuals[k] = _solve_exact(dx, dy, landmark)[1]
    flags = visibility(landmarks, visible, recovered, residuals, *dx.shape, max_residual)
    return recovered, flags


def warp(
    image: np.ndarray,
    landmarks: np.ndarray | None = None,
    visible: np.ndarray | None = None,
    *,
    points: np.ndarray,
    values: np.ndarray,
    alpha: float,
    sigma: float,
    border: str = "constant",
    fill: float = 0,
    method: str = "exact",
    n_candidates: int = 200,
    max_residual: float = 1.0,
    truncate: float = DEFAULT_TRUNCATE,
) -> ReferenceWarpResult:
    """:func:`elasticwarp.warp` with explicit impulses: field, warped image and landmarks."""
    if method not in ("exact", "paper"):
        raise ValueError(f"method must be 'exact' or 'paper', got {method!r}")
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise ValueError(f"image must be an (H, W) or (H, W, C) array, got {image.shape}")
    dx, dy = field_from_impulses(*image.shape[:2], points, values, alpha, sigma, truncate)
    warped = warp_image(image, dx, dy, border=border, fill=fill)
    if landmarks is None:
        return ReferenceWarpResult(warped, None, None, dx, dy)
    if method == "paper":
        moved, flags = warp_landmarks_paper(dx, dy, landmarks, visible, n_candidates, max_residual)
    else:
        moved, flags = warp_landmarks_exact(dx, dy, landmarks, visible, max_residual)
    return ReferenceWarpResult(warped, moved, flags, dx, dy)


# ---------------------------------------------------------------------------------------------
# Chains of stages (SPEC §3.1): composed backward map, one map_coordinates call


class ChainStage(NamedTuple):
    """One stage of a reference chain: ``kind`` "affine" (``forward`` the 2x3 map of its input
    (x, y, 1) to its output) or "elastic" (``dx``/``dy`` on the current grid); ``shape`` is the
    stage's output (H, W)."""

    kind: str
    shape: tuple[int, int]
    forward: np.ndarray | None = None
    dx: np.ndarray | None = None
    dy: np.ndarray | None = None


def rotation(
    height: int, width: int, angle_deg: float, center=None, expand: bool = True
) -> tuple[np.ndarray, tuple[int, int]]:
    """The forward 2x3 matrix and output (H, W) of a rotation by ``angle_deg`` counter-clockwise
    on screen (cv2.getRotationMatrix2D's sign) about ``center`` (default the image centre);
    ``expand`` grows the canvas to the rotated pixel centres' hull, content centred (SPEC §1.4)."""
    if center is None:
        center = ((width - 1) / 2.0, (height - 1) / 2.0)
    theta = math.radians(angle_deg)
    c, s = math.cos(theta), math.sin(theta)
    cx, cy = center
    forward = np.array([[c, s, (1 - c) * cx - s * cy], [-s, c, s * cx + (1 - c) * cy]])
    if not expand:
        return forward, (height, width)
    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], float)
    moved = corners @ forward[:, :2].T + forward[:, 2]
    low, high = moved.min(axis=0), moved.max(axis=0)
    sides = np.maximum(np.ceil(high - low + 1 - 1e-6), 1).astype(int)
    forward[:, 2] += (sides - 1 - (high - low)) / 2 - low
    return forward, (int(sides[1]), int(sides[0]))


def chain_stages(height: int, width: int, operations) -> list[ChainStage]:
    """Reference stages of a chain written as operations on an H x W input, each one of
    ("affine", matrix 2x3, out_shape or None), ("rotate", angle_deg, center or None, expand),
    ("crop", x, y, width, height), ("resize", height, width), ("elastic", dx, dy)."""
    stages, shape = [], (height, width)
    for kind, *args in operations:
        if kind == "affine":
            matrix, out_shape = args
            forward, shape = np.asarray(matrix, float), tuple(out_shape or shape)
        elif kind == "rotate":
            forward, shape = rotation(*shape, *args)
        elif kind == "crop":
            x, y, crop_width, crop_height = args
            forward, shape = np.array([[1.0, 0, -x], [0, 1.0, -y]]), (crop_height, crop_width)
        elif kind == "resize":
            out_height, out_width = args
            sx, sy = out_width / shape[1], out_height / shape[0]
            forward = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5]])
            shape = (out_height, out_width)
        elif kind == "elastic":
            dx, dy = (np.asarray(a, np.float64) for a in args)
            if dx.shape != shape or dy.shape != shape:
                raise ValueError(f"elastic field {dx.shape} does not match the shape {shape}")
            stages.append(ChainStage("elastic", shape, dx=dx, dy=dy))
            continue
        else:
            raise ValueError(f"unknown operation {kind!r}")
        stages.append(ChainStage("affine", tuple(shape), forward=forward))
    return stages


def _inverse(forward: np.ndarray) -> np.ndarray:
    return np.linalg.inv(np.vstack([forward, [0.0, 0.0, 1.0]]))[:2]


def _displaced(stage: ChainStage, points: np.ndarray) -> np.ndarray:
    """q + d(q) with d bilinear in the stage's grid, replicated beyond its edge."""
    coordinates = [points[..., 1], points[..., 0]]
    shift = [
        ndimage.map_coordinates(d, coordinates, order=1, mode="nearest")
        for d in (stage.dx, stage.dy)
    ]
    return points + np.stack(shift, axis=-1)


def chain_source_map(stages: list[ChainStage], input_shape: tuple[int, int]) -> np.ndarray:
    """S(p) = B_1(B_2(...B_n(p))) as an (H, W, 2) float64 array of (x, y), for every pixel of
    the last stage's output (the input's shape for no stage)."""
    height, width = stages[-1].shape if stages else input_shape
    rows, cols = np.indices((height, width), dtype=np.float64)
    return chain_sources(stages, np.stack([cols, rows], axis=-1))


def chain_sources(stages: list[ChainStage], points: np.ndarray) -> np.ndarray:
    """S at any output points (..., 2) as (x, y): every stage's backward map, the last first."""
    points = np.asarray(points, dtype=np.float64)
    for stage in reversed(stages):
        if stage.kind == "affine":
            inverse = _inverse(stage.forward)
            points = points @ inverse[:, :2].T + inverse[:, 2]
        else:
            points = _displaced(stage, points)
    return points


def sample(
    image: np.ndarray,
    sources: np.ndarray,
    border: str = "constant",
    fill: float = 0,
    interpolation: str = "bilinear",
) -> np.ndarray:
    """``image`` read at (H', W', 2) sources (x, y) with ONE map_coordinates call per channel:
    order 1 ("bilinear") or 0 ("nearest"), the border of SPEC §1.1; integers rounded."""
    order = {"bilinear": 1, "nearest": 0}[interpolation]
    planes = image[..., np.newaxis] if image.ndim == 2 else image
    coordinates = [sources[..., 1], sources[..., 0]]
    out = np.stack(
        [
            ndimage.map_coordinates(
                planes[..., c].astype(np.float64), coordinates, order=order,
                mode=SCIPY_MODES[border], cval=float(fill),
            )
            for c in range(planes.shape[2])
        ],
        axis=-1,
    )  # fmt: skip
    if np.issubdtype(image.dtype, np.integer):
        info = np.iinfo(image.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    out = out.astype(image.dtype)
    return out[..., 0] if image.ndim == 2 else out


def warp_chain_image(image, stages, border="constant", fill=0, interpolation="bilinear"):
    """The chain's image: out(p) = image(S(p)), resampled once (no antialiasing)."""
    image = np.asarray(image)
    return sample(image, chain_source_map(stages, image.shape[:2]), border, fill, interpolation)


class ChainPoints(NamedTuple):
    """Result of :func:`warp_chain_points`: output points (K, 2), visibility (K,), the worst
    residual over the elastic stages (0 without any) and the smallest distance to a stage's
    frame edge (how close visibility came to flipping), both (K,) in pixels."""

    points: np.ndarray
    visible: np.ndarray
    residual: np.ndarray
    edge: np.ndarray


def warp_chain_points(
    stages: list[ChainStage],
    points: np.ndarray,
    visible: np.ndarray | None = None,
    input_shape: tuple[int, int] | None = None,
    max_residual: float = 1.0,
) -> ChainPoints:
    """Points forward through the stages: affine ones exactly, elastic ones by the exact inverse
    (the solver of :func:`warp_landmarks_exact`); visibility follows SPEC §1.2 at every stage
    (NaN, no preimage within ``max_residual``, outside that stage's frame)."""
    points = np.array(points, dtype=np.float64).reshape(-1, 2)
    if visible is None:
        visible = np.ones(len(points), dtype=bool)
    visible = np.asarray(visible, dtype=bool) & np.all(np.isfinite(points), axis=1)
    residuals = np.zeros(len(points))
    edge = np.full(len(points), np.inf)
    for stage in stages:
        height, width = stage.shape
        if stage.kind == "affine":
            points = points @ stage.forward[:, :2].T + stage.forward[:, 2]
        else:
            moved = np.full(points.shape, np.nan)
            for k, point in enumerate(points):
                if np.all(np.isfinite(point)):
                    moved[k], residual = _solve_exact(stage.dx, stage.dy, point)
                    residuals[k] = max(residuals[k], residual)
                    visible[k] &= residual <= max_residual
            points = moved
        with np.errstate(invalid="ignore"):
            inside = (points[:, 0] >= 0) & (points[:, 0] <= width - 1)
            inside &= (points[:, 1] >= 0) & (points[:, 1] <= height - 1)
            distances = np.abs([points[:, 0], points[:, 0] - (width - 1)] + [
                points[:, 1], points[:, 1] - (height - 1)
            ])  # fmt: skip
        edge = np.fmin(edge, np.nanmin(np.where(np.isnan(distances), np.inf, distances), axis=0))
        visible &= inside
    if not stages and input_shape is not None:
        height, width = input_shape
        with np.errstate(invalid="ignore"):
            visible &= (points[:, 0] >= 0) & (points[:, 0] <= width - 1)
            visible &= (points[:, 1] >= 0) & (points[:, 1] <= height - 1)
    return ChainPoints(points, visible, residuals, edge)


def warp_chain_boxes(
    stages: list[ChainStage], boxes: np.ndarray, input_shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Each box's image: the hull of the output pixel centres p whose S(p) lies in the closed box
    (x1, y1, x2, y2); (boxes (N, 4) with NaN where invalid, valid (N,))."""
    sources = chain_source_map(stages, input_shape)
    rows, cols = np.indices(sources.shape[:2])
    out, valid = [], []
    for x1, y1, x2, y2 in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        sx, sy = sources[..., 0], sources[..., 1]
        inside = (sx >= x1) & (sx <= x2) & (sy >= y1) & (sy <= y2)
        valid.append(bool(inside.any()))
        if inside.any():
            xs, ys = cols[inside], rows[inside]
            out.append([xs.min(), ys.min(), xs.max(), ys.max()])
        else:
            out.append([np.nan] * 4)
    return np.array(out, dtype=np.float64).reshape(-1, 4), np.array(valid, dtype=bool)
