"""Safe, atomic checkpoints.

A checkpoint is a dict of tensors and plain containers (dict, list, tuple, str, int, float,
bool, None) only, so it is read with ``torch.load(weights_only=True)``: a file from elsewhere
cannot run code while loading (a pickle that asks for any other object is refused).
Writes go through :func:`fashionnet.atomic.write_atomic` (a temporary file in the same folder,
fsync'ed, renamed over the target), so an interrupted write never leaves a corrupt checkpoint
behind.

Keys written by :mod:`fashionnet.train`: ``format`` (= FORMAT), ``version``, ``model_hparams``
(keyword arguments of ``FashionNet``), ``model`` (state dict), ``config`` (plain dict),
``stage``, ``epoch`` (epochs completed in that stage), and for ``last.pt`` also ``optimizer``,
``scheduler``, ``early_stopping``, ``rng`` (see :func:`capture_rng`) and ``history``.
"""

from __future__ import annotations

import contextlib
import pickle
import random
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet.atomic import write_atomic

FORMAT = "fashionnet-checkpoint"
VERSION = 1
REQUIRED_KEYS = ("format", "version", "model_hparams", "model", "config", "stage", "epoch")
#: What a last.pt has beyond REQUIRED_KEYS, each with the container type it must be.
RESUME_KEYS = {
    "optimizer": dict, "scheduler": dict, "scaler": dict, "early_stopping": dict,
    "rng": list, "history": list,
}  # fmt: skip
STAGES = (1, 2)
#: Bounds on a checkpoint's containers (real ones nest 5 deep and hold some 10^4 objects;
#: a crafted pickle can share one list a million times over, or nest without end).
MAX_DEPTH = 16
MAX_OBJECTS = 1_000_000
_SCALARS = (str, int, float, bool, type(None), torch.dtype, torch.device)


class CheckpointError(ValueError):
    """A file that is not a readable, compatible fashionnet checkpoint."""


def save(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` (tensors and plain containers) atomically to ``path``
    (:func:`fashionnet.atomic.write_atomic`: a full disk raises DiskFullError)."""
    if not isinstance(state, dict):
        raise TypeError(f"state must be a dict, got {type(state).__name__}")
    state = {"format": FORMAT, "version": VERSION, **state}
    return write_atomic(path, lambda stream: torch.save(state, stream))


def load(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` and check that it is a fashionnet one.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: unreadable or truncated file, a pickle asking for code or objects
            outside the safe set, or a dict lacking the fashionnet keys / of another version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise CheckpointError(
            f"{path}: refused to load: the file holds objects other than tensors and plain "
            f"containers (a checkpoint must never run code): {error}"
        ) from error
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated?): {error}") from error
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a fashionnet checkpoint (no format={FORMAT!r} key)")
    if state.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {state.get('version')!r} is not supported "
            f"(this fashionnet reads version {VERSION})"
        )
    missing = [key for key in REQUIRED_KEYS if key not in state]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks keys {missing}")
    _check_plain(state, path)
    _check_schema(state, path)
    return state


def _check_plain(state: dict[str, Any], path: Path) -> None:
    """Every object in ``state`` is a tensor, a scalar or a dict / list / tuple of them, at
    most MAX_DEPTH deep and MAX_OBJECTS in all (shared objects counted each time they are
    reached, as anything that walks the state, e.g. json.dumps, reaches them)."""
    stack = [(value, 1, key) for key, value in state.items()]
    count = 0
    while stack:
        value, depth, key = stack.pop()
        count += 1
        if count > MAX_OBJECTS:
            raise CheckpointError(f"{path}: {key!r} holds more than {MAX_OBJECTS} objects")
        if isinstance(value, (torch.Tensor, *_SCALARS)):
            continue
        if depth > MAX_DEPTH:
            raise CheckpointError(f"{path}: {key!r} nests deeper than {MAX_DEPTH} levels")
        if isinstance(value, dict):
            if not all(isinstance(k, str | int) for k in value):
                raise CheckpointError(f"{path}: {key!r} has a dict key other than str / int")
            stack.extend((v, depth + 1, key) for v in value.values())
        elif isinstance(value, list | tuple):
            stack.extend((v, depth + 1, key) for v in value)
        else:
            raise CheckpointError(f"{path}: {key!r} holds a {type(value).__name__}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_schema(state: dict[str, Any], path: Path) -> None:
    """The types of the keys every checkpoint has, and of RESUME_KEYS where present."""

    def fail(key: str, expected: str) -> None:
        shown = repr(state[key]) if isinstance(state[key], _SCALARS) else type(state[key]).__name__
        raise CheckpointError(f"{path}: {key} must be {expected}, got {shown[:80]}")

    model = state["model"]
    if not isinstance(model, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in model.items()
    ):
        fail("model", "a dict of parameter names to tensors")
    hparams = state["model_hparams"]
    if not isinstance(hparams, dict) or not all(
        isinstance(k, str) and isinstance(v, _SCALARS) for k, v in hparams.items()
    ):
        fail("model_hparams", "a dict of FashionNet keyword arguments")
    if not isinstance(state["config"], dict):
        fail("config", "a dict of config sections")
    if not _is_int(state["stage"]) or state["stage"] not in STAGES:
        fail("stage", f"one of {STAGES}")
    if not _is_int(state["epoch"]) or state["epoch"] < 0:
        fail("epoch", "an integer >= 0")
    for key, kind in RESUME_KEYS.items():
        if key in state and not isinstance(state[key], kind):
            fail(key, f"a {kind.__name__}")
    if "world_size" in state and not (_is_int(state["world_size"]) and state["world_size"] >= 1):
        fail("world_size", "an integer >= 1")
    for row in state.get("history", ()):
        if not isinstance(row, dict) or not all(
            isinstance(k, str) and isinstance(v, _SCALARS) for k, v in row.items()
        ):
            fail("history", "a list of flat dicts (one per epoch)")


@contextlib.contextmanager
def restoring(path: str | Path, what: str) -> Iterator[None]:
    """Turn the errors of restoring ``what`` from a malformed checkpoint (KeyError,
    TypeError, ...) into CheckpointError naming ``path``."""
    try:
        yield
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as error:
        if isinstance(error, CheckpointError):
            raise
        raise CheckpointError(f"{path}: cannot restore {what}: {error!r}"[:500]) from error


def check_resumable(state: dict[str, Any], path: str | Path) -> None:
    """CheckpointError unless ``state`` (from :func:`load`) has every RESUME_KEYS key."""
    missing = [key for key in RESUME_KEYS if key not in state]
    if missing:
        raise CheckpointError(f"{path}: not a resumable checkpoint (it lacks {missing})")


def load_model_state(model: torch.nn.Module, state: dict[str, Any], path: str | Path) -> None:
    """Load ``state["model"]`` into ``model`` strictly; a shape or key mismatch, or weights
    holding NaN / infinity, raise CheckpointError naming ``path``."""
    try:
        model.load_state_dict(state["model"], strict=True)
    except (RuntimeError, KeyError) as error:
        raise CheckpointError(f"{path}: weights do not fit this model: {error}") from error
    broken = [
        name
        for name, tensor in state["model"].items()
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())
    ]
    if broken:
        raise CheckpointError(
            f"{path}: weights hold NaN or infinite values ({', '.join(broken[:3])}"
            f"{', ...' if len(broken) > 3 else ''}): the run that wrote it diverged"
        )


def capture_rng() -> dict[str, Any]:
    """Python, numpy and torch (CPU and, when present, CUDA) random states as tensors, ints
    and lists, i.e. loadable with ``weights_only=True``."""
    version, internal, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 (the global stream)
    state: dict[str, Any] = {
        "python": {"version": version, "state": list(internal), "gauss": gauss},
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    npy = state["numpy"]
    keys = npy["keys"].numpy().astype(np.uint32)
    legacy = (npy["kind"], keys, npy["pos"], npy["has_gauss"], npy["cached"])
    np.random.set_state(legacy)  # noqa: NPY002 (the global stream)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
