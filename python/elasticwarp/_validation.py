"""Argument checks shared by the public API: each failure names the argument and the value."""

from __future__ import annotations

import math
import numbers
import secrets
from collections.abc import Sequence

import numpy as np

IMAGE_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))
BORDERS = ("constant", "replicate", "reflect")
METHODS = ("exact", "paper")
INTERPOLATIONS = ("bilinear", "nearest")
SEED_BITS = 63
MAX_SEED = 2**64 - 1
MAX_CANDIDATES = 2**24
#: Largest accepted image side (pixels); images also have at most MAX_PIXELS pixels.
MAX_SIDE = 2**31


def compact(value: float | int) -> str:
    """A number for a message: ints up to 20 digits as they are, others like %g (``1e+300``)."""
    if isinstance(value, int) and abs(value) < 10**20:
        return str(value)
    return f"{value:.6g}"


def _describe(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def image(value: object, name: str = "image") -> np.ndarray:
    """An H x W or H x W x C array of a supported dtype (native byte order on return)."""
    if not isinstance(value, np.ndarray):
        raise TypeError(f"{name} must be a numpy.ndarray, got {type(value).__name__}")
    dtype = value.dtype
    native = dtype.newbyteorder("=") if dtype.byteorder not in ("=", "|") else dtype
    if native not in IMAGE_DTYPES:
        allowed = ", ".join(str(d) for d in IMAGE_DTYPES)
        raise TypeError(f"{name} dtype must be one of {allowed}, got {dtype}")
    if value.ndim not in (2, 3):
        raise ValueError(f"{name} must be 2-D (H, W) or 3-D (H, W, C), got shape {value.shape}")
    if 0 in value.shape:
        raise ValueError(f"{name} must not be empty, got shape {value.shape}")
    if native is not dtype and not dtype.isnative:
        value = value.astype(native)
    return value


def real(value: object, name: str) -> float:
    """A finite real number (bool is refused)."""
    kind = type(value)
    if kind is not float and kind is not int:  # exact types skip the slower ABC checks
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise TypeError(f"{name} must be a real number, got {_describe(value)}")
    result = float(value)
    if not math.isfinite(result):
        raise ValueError(f"{name} must be finite, got {result}")
    return result


def positive(value: object, name: str) -> float:
    """A finite real number > 0."""
    result = real(value, name)
    if result <= 0:
        raise ValueError(f"{name} must be > 0, got {compact(result)}")
    return result


def non_negative(value: object, name: str) -> float:
    """A finite real number >= 0."""
    result = real(value, name)
    if result < 0:
        raise ValueError(f"{name} must be >= 0, got {compact(result)}")
    return result


def integer(value: object, name: str, minimum: int, maximum: int | None = None) -> int:
    """An integer in [minimum, maximum] (bool is refused)."""
    if type(value) is not int:  # the exact type skips the slower ABC checks
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name} must be an int, got {_describe(value)}")
    result = int(value)
    if result < minimum or (maximum is not None and result > maximum):
        bounds = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name} must be {bounds}, got {compact(result)}")
    return result


def side(value: object, name: str) -> int:
    """An image side: an int in [1, MAX_SIDE]."""
    return integer(value, name, 1, MAX_SIDE)


def choice(value: object, name: str, allowed: Sequence[str]) -> str:
    """One of the allowed strings (TypeError for a non-string)."""
    if isinstance(value, str) and value in allowed:
        return value
    options = ", ".join(repr(a) for a in allowed)
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a str, one of {options}, got {_describe(value)}")
    raise ValueError(f"{name} must be one of {options}, got {_describe(value)}")


def seed(value: object) -> int:
    """A seed in [0, 2**64); None draws a fresh 63-bit seed from OS entropy."""
    if value is None:
        return secrets.randbits(SEED_BITS)
    return integer(value, "seed", 0, MAX_SEED)


def fill(value: object, channels: int) -> list[float]:
    """One fill value, or one per channel."""
    if type(value) is int or type(value) is float:
        return [real(value, "fill")]
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return [real(value.item(), "fill")]
        if value.ndim != 1:
            raise ValueError(f"fill must be a number or a 1-D sequence, got {_describe(value)}")
        items = value.tolist()
    elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        items = list(value)
    else:
        return [real(value, "fill")]
    values = [real(v, "fill") for v in items]
    if len(values) not in (1, channels):
        raise ValueError(
            f"fill must be one number or {channels} (one per channel), got {_describe(value)}"
        )
    return values


def _real_array(value: object, name: str) -> np.ndarray:
    try:
        array = np.asarray(value)
    except ValueError as error:  # a ragged nested sequence
        raise ValueError(f"{name} must be a rectangular array of numbers: {error}") from None
    if array.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}")
    return array


def points(value: object, name: str, *, finite: bool) -> np.ndarray:
    """A (K, 2) real array as float64 C-contiguous."""
    array = _real_array(value, name)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must have shape (K, 2), got {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float64)
    if finite and not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return array


def visibility(value: object, count: int, name: str = "visible") -> np.ndarray | None:
    """A (K,) bool array; None (all visible) is passed through."""
    if value is None:
        return None
    array = _real_or_bool_array(value, name)
    if array.dtype != np.bool_:
        if array.dtype.kind not in "iu" or not np.isin(array, (0, 1)).all():
            raise TypeError(f"{name} must be bool (or 0/1 integers), got dtype {array.dtype}")
        array = array.astype(bool)
    if array.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},) like its points, got {array.shape}")
    return np.ascontiguousarray(array)


def _real_or_bool_array(value: object, name: str) -> np.ndarray:
    try:
        return np.asarray(value)
    except ValueError as error:  # a ragged nested sequence
        raise ValueError(f"{name} must be a rectangular array: {error}") from None


def plane(value: object, name: str) -> np.ndarray:
    """A non-empty finite 2-D real array, copied to float32 C-contiguous."""
    array = _real_array(value, name)
    if array.ndim != 2 or 0 in array.shape:
        raise ValueError(f"{name} must be a non-empty 2-D (H, W) array, got shape {array.shape}")
    with np.errstate(over="ignore"):
        copy = np.array(array, dtype=np.float32, order="C", copy=True)
    if not np.isfinite(copy).all():
        raise ValueError(f"{name} must be finite (in float32)")
    return copy


def boolean(value: object, name: str) -> bool:
    """A bool (numpy bools too)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {_describe(value)}")
    return bool(value)


def shape(value: object, name: str) -> tuple[int, int]:
    """A pair (height, width) of ints >= 1 (a sequence or a 1-D array)."""
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise TypeError(f"{name} must be a pair (height, width) of ints, got {_describe(value)}")
    return (side(value[0], f"{name}[0]"), side(value[1], f"{name}[1]"))


def pair(value: object, name: str) -> tuple[float, float]:
    """A pair (x, y) of finite reals."""
    if type(value) is tuple and len(value) == 2:  # the common case skips np.ndim's conversion
        x, y = value
        if type(x) in (float, int) and type(y) in (float, int):
            return (real(x, name), real(y, name))
    if isinstance(value, (str, bytes)) or _ndim(value) != 1 or len(value) != 2:
        raise ValueError(f"{name} must be a pair (x, y), got {_describe(value)}")
    return (real(value[0], name), real(value[1], name))


def _ndim(value: object) -> int:
    """np.ndim, with -1 for a ragged nested sequence."""
    try:
        return np.ndim(value)
    except ValueError:
        return -1


def bbox(value: object, name: str = "bbox") -> np.ndarray:
    """4 finite real numbers (x1, y1, x2, y2) as float64."""
    array = _real_array(value, name)
    if array.shape != (4,) or not np.isfinite(array).all():
        raise ValueError(
            f"{name} must be 4 finite numbers (x1, y1, x2, y2), got {_describe(value)}"
        )
    return np.ascontiguousarray(array, dtype=np.float64)


def matrix(value: object, name: str = "matrix") -> np.ndarray:
    """A finite 2 x 3 real matrix as float64."""
    array = _real_array(value, name)
    if array.shape != (2, 3):
        raise ValueError(f"{name} must have shape (2, 3) (a forward affine map), got {array.shape}")
    array = np.array(array, dtype=np.float64)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array


def boxes(value: object, name: str = "boxes") -> np.ndarray:
    """An (N, 4) real array as float64 C-contiguous (x1, y1, x2, y2 per row)."""
    array = _real_array(value, name)
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4) as (x1, y1, x2, y2), got {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float64)
