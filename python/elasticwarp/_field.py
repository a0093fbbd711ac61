"""ElasticField and warp(): the elastic warp of SPEC §1.1-1.3 over the Rust core."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _core
from . import _validation as check

DEFAULT_N_POINTS = 3
DEFAULT_ALPHA = 500.0
DEFAULT_SIGMA = 40.0
DEFAULT_N_CANDIDATES = 200
DEFAULT_MAX_RESIDUAL = 1.0
#: Largest accepted impulse count.
MAX_POINTS = 2**20
#: Largest accepted work of one field: impulses x pixels (about 2 s of one core; the
#: evaluation cannot be interrupted, so it is bounded).
MAX_IMPULSE_WORK: int = _core.MAX_IMPULSE_WORK


def peak_displacement(alpha: float, sigma: float) -> float:
    """Largest per-axis displacement one impulse can cause, in pixels: alpha² / (2π sigma²).

    An impulse with |u| = alpha moves its own pixel by this much (24.9 px for the paper's
    alpha = 500, sigma = 40); the field of n impulses is bounded by n times it.
    """
    alpha = check.non_negative(alpha, "alpha")
    sigma = check.positive(sigma, "sigma")
    ratio = alpha / sigma  # squared after the division: no overflow of alpha² or sigma²
    peak = ratio * ratio / (2.0 * math.pi) if math.isfinite(ratio) else math.inf
    if not math.isfinite(peak):
        raise ValueError(
            f"alpha/sigma: alpha={check.compact(alpha)}, sigma={check.compact(sigma)} give a "
            "peak displacement beyond float64"
        )
    return peak


def check_work(n_points: int, height: int, width: int, name: str = "n_points") -> None:
    """ValueError naming ``name`` when n_points impulses on height x width pixels exceed
    :data:`MAX_IMPULSE_WORK`."""
    work = n_points * height * width
    if work > MAX_IMPULSE_WORK:
        raise ValueError(
            f"{name}: {n_points} impulses on {height} x {width} pixels are {check.compact(work)} "
            f"impulse-pixel terms, over the limit MAX_IMPULSE_WORK = {MAX_IMPULSE_WORK}"
        )


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


class ElasticField:
    """A backward displacement field on an H x W grid: output pixel p samples the input at
    p + (dx, dy)(p). Coordinates are (x, y) = (column, row) pixels, pixel centres at integers.

    Build one with :meth:`sample`, :meth:`from_impulses` or :meth:`from_arrays`. Fields are
    immutable; ``dx``/``dy``/``points``/``values`` are read-only arrays.
    """

    __slots__ = ("_core", "_alpha", "_sigma", "_seed", "_arrays")

    def __init__(
        self,
        core: _core.Field,
        *,
        alpha: float | None,
        sigma: float | None,
        seed: int | None,
        arrays: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Internal: wraps a core field; use the class methods to build one."""
        if not isinstance(core, _core.Field):
            raise TypeError(
                "ElasticField is built with ElasticField.sample / from_impulses / from_arrays"
            )
        self._core = core
        self._alpha = alpha
        self._sigma = sigma
        self._seed = seed
        self._arrays = arrays

    @classmethod
    def sample(
        cls,
        height: int,
        width: int,
        *,
        n_points: int = DEFAULT_N_POINTS,
        alpha: float = DEFAULT_ALPHA,
        sigma: float = DEFAULT_SIGMA,
        seed: int | None = None,
    ) -> ElasticField:
        """The paper's random field: ``n_points`` integer impulse positions uniform in the
        image, values u, v ~ U(-alpha, alpha), dx = alpha · Σ u_i g(p - s_i) with the
        normalised Gaussian g of ``sigma`` px. Same seed ⇒ bit-identical field everywhere;
        ``seed=None`` draws a fresh one from OS entropy (kept in :attr:`seed`).
        """
        height = check.side(height, "height")
        width = check.side(width, "width")
        n_points = check.integer(n_points, "n_points", 0, MAX_POINTS)
        alpha = check.non_negative(alpha, "alpha")
        sigma = check.positive(sigma, "sigma")
        seed = check.seed(seed)
        check_work(n_points, height, width)
        core = _core.Field.sample(height, width, n_points, alpha, sigma, seed)
        return cls(core, alpha=alpha, sigma=sigma, seed=seed)

    @classmethod
    def from_impulses(
        cls,
        height: int,
        width: int,
        points: object,
        values: object,
        *,
        alpha: float,
        sigma: float,
    ) -> ElasticField:
        """The field of given impulses: ``points`` (n, 2) positions (x, y) in pixels (any real
        position), ``values`` (n, 2) as (u, v)."""
        height = check.side(height, "height")
        width = check.side(width, "width")
        points = check.points(points, "points", finite=True)
        values = check.points(values, "values", finite=True)
        if len(values) != len(points):
            raise ValueError(
                f"values must have one row per point ({len(points)}), got {len(values)}"
            )
        if len(points) > MAX_POINTS:
            raise ValueError(f"points: at most {MAX_POINTS} impulses, got {len(points)}")
        check_work(len(points), height, width, "points")
        alpha = check.non_negative(alpha, "alpha")
        sigma = check.positive(sigma, "sigma")
        core = _core.Field.from_impulses(height, width, points, values, alpha, sigma)
        return cls(core, alpha=alpha, sigma=sigma, seed=None)

    @classmethod
    def from_arrays(cls, dx: object, dy: object) -> ElasticField:
        """Any user-supplied field: (H, W) real arrays dx, dy in pixels, copied as float32.
        ``points``/``values`` are then empty and ``alpha``/``sigma``/``seed`` are None."""
        dx = check.plane(dx, "dx")
        dy = check.plane(dy, "dy")
        if dy.shape != dx.shape:
            raise ValueError(f"dy must have the shape of dx {dx.shape}, got {dy.shape}")
        core = _core.Field.from_arrays(dx, dy)
        return cls(core, alpha=None, sigma=None, seed=None, arrays=(_readonly(dx), _readonly(dy)))

    # ------------------------------------------------------------------------------ data

    def _planes(self) -> tuple[np.ndarray, np.ndarray]:
        if self._arrays is None:
            self._arrays = (_readonly(self._core.dx()), _readonly(self._core.dy()))
        return self._arrays

    @property
    def dx(self) -> np.ndarray:
        """Horizontal displacement (H, W) float32, pixels (read-only)."""
        return self._planes()[0]

    @property
    def dy(self) -> np.ndarray:
        """Vertical displacement (H, W) float32, pixels (read-only)."""
        return self._planes()[1]

    @property
    def points(self) -> np.ndarray:
        """Impulse positions s_i (n, 2) float64 as (x, y); (0, 2) for a field from arrays."""
        return _readonly(self._core.points())

    @property
    def values(self) -> np.ndarray:
        """Impulse values (n, 2) float64 as (u_i, v_i); (0, 2) for a field from arrays."""
        return _readonly(self._core.values())

    @property
    def alpha(self) -> float | None:
        """alpha of the field (None for a field from arrays)."""
        return self._alpha

    @property
    def sigma(self) -> float | None:
        """sigma in pixels (None for a field from arrays)."""
        return self._sigma

    @property
    def seed(self) -> int | None:
        """Seed of a sampled field (None otherwise): ``sample(..., seed=field.seed)`` replays it."""
        return self._seed

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (self._core.height, self._core.width)

    def __repr__(self) -> str:
        height, width = self.shape
        return (
            f"ElasticField(height={height}, width={width}, n_points={len(self.points)}, "
            f"alpha={self._alpha}, sigma={self._sigma}, seed={self._seed})"
        )

    def __reduce__(self):
        return (
            _rebuild,
            (self.dx, self.dy, self.points, self.values, self._alpha, self._sigma, self._seed),
        )

    # ---------------------------------------------------------------------------- warps

    def warp_image(
        self, image: np.ndarray, *, border: str = "constant", fill: object = 0
    ) -> np.ndarray:
        """Backward bilinear warp ``out(p) = image(p + d(p))`` of an (H, W) or (H, W, C) array
        (uint8, uint16, float32, float64); a new array of the same shape and dtype.

        ``border``: "constant" (``fill``, one number or one per channel, blended at the edge
        like scipy's "grid-constant"), "replicate" (clamp) or "reflect" (reflect-101).
        Integer outputs are rounded to nearest and clamped.
        """
        image = check.image(image)
        if image.shape[:2] != self.shape:
            raise ValueError(
                f"image shape {image.shape} does not match the field's (H, W) = {self.shape}"
            )
        border = check.choice(border, "border", check.BORDERS)
        return self._warp_checked_image(image, border, fill)

    def _warp_checked_image(
        self, image: np.ndarray, border: str, fill: object, *, store: bool = True
    ) -> np.ndarray:
        """warp_image for an image and border already checked against this field; with
        ``store=False`` a field not yet evaluated is evaluated inside the resampling and not
        kept (reading it later evaluates it, bit-identical)."""
        channels = image.shape[2] if image.ndim == 3 else 1
        core = self._core.warp_image if store else self._core.warp_image_unstored
        return core(image, border, check.fill(fill, channels))

    def warp_landmarks(
        self,
        landmarks: object,
        visible: object = None,
        *,
        method: str = "exact",
        n_candidates: int = DEFAULT_N_CANDIDATES,
        max_residual: float = DEFAULT_MAX_RESIDUAL,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where input landmarks (K, 2) as (x, y) land in the warped image: the output point p
        with p + d(p) = L. Returns (landmarks (K, 2) float64, visible (K,) bool).

        ``method="exact"``: sub-pixel preimage of the bilinear map (residual <= 1e-3 px where
        it is locally invertible; where it folds, the preimage nearest to L). ``"paper"``: the
        paper's integer search with ``n_candidates`` pixels per axis. A landmark is invisible
        when it is NaN or ``visible`` is False for it, when no point has residual
        |p + d(p) - L| <= ``max_residual`` px, or when it lands outside the image. NaN in ⇒ NaN
        out; other invisible landmarks still get coordinates.
        """
        landmarks = check.points(landmarks, "landmarks", finite=False)
        visible = check.visibility(visible, len(landmarks))
        method = check.choice(method, "method", check.METHODS)
        n_candidates = check.integer(n_candidates, "n_candidates", 1, check.MAX_CANDIDATES)
        max_residual = check.positive(max_residual, "max_residual")
        return self._core.warp_landmarks(landmarks, visible, method, n_candidates, max_residual)


def _rebuild(dx, dy, points, values, alpha, sigma, seed) -> ElasticField:
    """Unpickling: impulse fields are re-evaluated (bit-identical), others copied."""
    if seed is not None:
        seed = check.integer(seed, "seed", 0, check.MAX_SEED)
    if alpha is not None and sigma is not None:
        height, width = dx.shape
        field = ElasticField.from_impulses(height, width, points, values, alpha=alpha, sigma=sigma)
        field._seed = seed
        return field
    return ElasticField.from_arrays(dx, dy)


class WarpResult(NamedTuple):
    """Result of :func:`warp`: warped image, moved landmarks and visibility (None when no
    landmarks were given) and the field used."""

    image: np.ndarray
    landmarks: np.ndarray | None
    visible: np.ndarray | None
    field: ElasticField


def warp(
    image: np.ndarray,
    landmarks: object = None,
    visible: object = None,
    *,
    n_points: int = DEFAULT_N_POINTS,
    alpha: float = DEFAULT_ALPHA,
    sigma: float = DEFAULT_SIGMA,
    seed: int | None = None,
    border: str = "constant",
    fill: object = 0,
    method: str = "exact",
    n_candidates: int = DEFAULT_N_CANDIDATES,
    max_residual: float = DEFAULT_MAX_RESIDUAL,
) -> WarpResult:
    """Samples a field for ``image`` (:meth:`ElasticField.sample`), warps the image
    (:meth:`ElasticField.warp_image`) and the landmarks (:meth:`ElasticField.warp_landmarks`).
    """
    image = check.image(image)
    if landmarks is None and visible is not None:
        raise ValueError("visible was given without landmarks")
    border = check.choice(border, "border", check.BORDERS)
    method = check.choice(method, "method", check.METHODS)
    field = ElasticField.sample(
        image.shape[0], image.shape[1], n_points=n_points, alpha=alpha, sigma=sigma, seed=seed
    )
    # Without landmarks nothing else reads the field: it is not stored.
    warped = field._warp_checked_image(image, border, fill, store=landmarks is not None)
    if landmarks is None:
        return WarpResult(warped, None, None, field)
    moved, flags = field.warp_landmarks(
        landmarks,
        visible,
        method=method,
        n_candidates=n_candidates,
        max_residual=max_residual,
    )
    return WarpResult(warped, moved, flags, field)
