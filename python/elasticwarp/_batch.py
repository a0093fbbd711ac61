"""warp_batch(): the elastic warp of many samples in one call (SPEC §3.2)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import _core
from . import _validation as check
from ._field import (
    DEFAULT_ALPHA,
    DEFAULT_MAX_RESIDUAL,
    DEFAULT_N_CANDIDATES,
    DEFAULT_N_POINTS,
    DEFAULT_SIGMA,
    MAX_POINTS,
    ElasticField,
    WarpResult,
    check_work,
)


def _per_sample(value: object, name: str, count: int) -> list:
    """None (every entry None), or a sequence / array with one entry per sample."""
    if value is None:
        return [None] * count
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise TypeError(f"{name} must be a sequence with one entry per image, got {value!r:.80}")
    if len(value) != count:
        raise ValueError(f"{name} must have one entry per image ({count}), got {len(value)}")
    return list(value)


def _images(images: object) -> list[np.ndarray]:
    if isinstance(images, np.ndarray):
        if images.ndim not in (3, 4):
            raise ValueError(
                f"images must be a (B, H, W) or (B, H, W, C) array or a list of images, "
                f"got shape {images.shape}"
            )
        images = list(images)
    elif isinstance(images, (str, bytes)) or not isinstance(images, Sequence):
        raise TypeError(f"images must be an array or a list of arrays, got {type(images).__name__}")
    return [check.image(image, f"images[{b}]") for b, image in enumerate(images)]


def warp_batch(
    images: object,
    landmarks: object = None,
    visible: object = None,
    *,
    seeds: object,
    n_points: int = DEFAULT_N_POINTS,
    alpha: float = DEFAULT_ALPHA,
    sigma: float = DEFAULT_SIGMA,
    border: str = "constant",
    fill: object = 0,
    method: str = "exact",
    n_candidates: int = DEFAULT_N_CANDIDATES,
    max_residual: float = DEFAULT_MAX_RESIDUAL,
) -> list[WarpResult]:
    """:func:`elasticwarp.warp` of every sample in one call: result b is bit-identical to
    ``warp(images[b], landmarks[b], visible[b], seed=seeds[b], ...)`` (same keywords).

    ``images``: a (B, H, W) or (B, H, W, C) array or a list of B images of any shapes and
    dtypes; ``landmarks``: None, a (B, K, 2) array or a list of B (K_b, 2) arrays (or None
    entries); ``visible`` likewise (B, K) / (K_b,) or None; ``seeds``: B ints in [0, 2**64).
    The samples run in parallel inside Rust with the GIL released (serially when the batch is
    small: see :func:`set_num_threads`); results never depend on the thread count.
    """
    images = _images(images)
    count = len(images)
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, (Sequence, np.ndarray)):
        raise TypeError(f"seeds must be a sequence of {count} ints, got {seeds!r:.80}")
    if len(seeds) != count:
        raise ValueError(f"seeds must have one seed per image ({count}), got {len(seeds)}")
    seeds = [check.integer(s, f"seeds[{b}]", 0, check.MAX_SEED) for b, s in enumerate(seeds)]
    if landmarks is None and visible is not None:
        raise ValueError("visible was given without landmarks")
    marks = _per_sample(landmarks, "landmarks", count)
    flags = _per_sample(visible, "visible", count)
    for b in range(count):
        if marks[b] is None:
            if flags[b] is not None:
                raise ValueError(f"visible[{b}] was given without landmarks[{b}]")
            continue
        marks[b] = check.points(marks[b], f"landmarks[{b}]", finite=False)
        flags[b] = check.visibility(flags[b], len(marks[b]), f"visible[{b}]")
    n_points = check.integer(n_points, "n_points", 0, MAX_POINTS)
    for image in images:
        check_work(n_points, image.shape[0], image.shape[1])
    alpha = check.non_negative(alpha, "alpha")
    sigma = check.positive(sigma, "sigma")
    border = check.choice(border, "border", check.BORDERS)
    method = check.choice(method, "method", check.METHODS)
    n_candidates = check.integer(n_candidates, "n_candidates", 1, check.MAX_CANDIDATES)
    max_residual = check.positive(max_residual, "max_residual")
    fills = [check.fill(fill, image.shape[2] if image.ndim == 3 else 1) for image in images]
    done = _core.warp_batch(
        images, marks, flags, seeds, fills, n_points, alpha, sigma, border, method,
        n_candidates, max_residual,
    )  # fmt: skip
    return [
        WarpResult(image, moved, shown, ElasticField(core, alpha=alpha, sigma=sigma, seed=seed))
        for (image, moved, shown, core), seed in zip(done, seeds, strict=True)
    ]
