"""Elastic warping with landmark recovery (SPEC §1), over a Rust core.

Coordinates are (x, y) = (column, row) in pixels, pixel centres at integer coordinates,
origin top-left. Images are H x W or H x W x C numpy arrays (uint8, uint16, float32, float64).

* :class:`ElasticField` — the paper's random field, its image warp and landmark recovery;
  :func:`warp` does all three at once; :func:`peak_displacement` bounds one impulse.
* :func:`rotate` — rotation with landmarks and bounding box.
* :class:`Warp` — any chain of affine / rotate / crop / resize / elastic stages applied to
  images, masks, points and boxes with ONE resampling (antialiased when it shrinks).
* :func:`warp_batch` — :func:`warp` of many samples in one parallel call.
* :data:`BORDERS` / :data:`METHODS` / :data:`INTERPOLATIONS` — the accepted ``border``,
  landmark ``method`` and ``interpolation`` names.
* :func:`set_num_threads` / :func:`get_num_threads` — worker threads of the kernels
  (1 = serial; jobs under :data:`MIN_PARALLEL_NS` of work run serially anyway); results never
  depend on it. Forked children (DataLoader workers) get a fresh
  pool of their own.
* :mod:`elasticwarp.reference` — the numpy/scipy oracle (needs scipy; not imported here).
"""

from __future__ import annotations

import os
from importlib import metadata

from . import _core
from . import _validation as _check
from ._batch import warp_batch
from ._field import ElasticField, WarpResult, peak_displacement, warp
from ._rotate import RotateResult, rotate
from ._validation import BORDERS, INTERPOLATIONS, METHODS
from ._warp import ANTIALIAS_SHRINK, Warp

#: Largest accepted thread count.
MAX_THREADS = 1024
#: Estimated single-thread work (ns) below which a kernel runs in the calling thread even with
#: several threads configured (the hand-off to the pool would cost more than it saves).
MIN_PARALLEL_NS: float = _core.MIN_PARALLEL_NS

try:
    __version__ = metadata.version("elasticwarp")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0.0.0"


def set_num_threads(n: int) -> None:
    """Sets the number of worker threads of the kernels (1 = serial in the calling thread)."""
    _core.set_num_threads(_check.integer(n, "n", 1, MAX_THREADS))


def get_num_threads() -> int:
    """The number of worker threads of the kernels (default: the available CPUs)."""
    return _core.get_num_threads()


if hasattr(os, "register_at_fork"):
    # A forked child has none of the parent's pool threads: drop the inherited pool.
    os.register_at_fork(after_in_child=_core._reset_after_fork)

__all__ = [
    "ANTIALIAS_SHRINK",
    "BORDERS",
    "INTERPOLATIONS",
    "METHODS",
    "MIN_PARALLEL_NS",
    "ElasticField",
    "RotateResult",
    "Warp",
    "WarpResult",
    "__version__",
    "get_num_threads",
    "peak_displacement",
    "rotate",
    "set_num_threads",
    "warp",
    "warp_batch",
]
