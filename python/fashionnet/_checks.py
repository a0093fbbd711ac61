"""Argument checks shared by fashionnet's modules. Each names the argument and the value it
saw; bools are refused where numbers are expected (``True`` is an int to Python, never a
count or a size here). Integers of any kind (numpy's included) pass as ints, reals as floats.

Conventions: a value that is not an integer where one is needed, or out of range, is a
ValueError; a non-number where a number is needed is a TypeError.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_int(name: str, value: Any, minimum: int = 0) -> int:
    """``value`` as an int >= ``minimum``."""
    if not _is_int(value) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def check_int_list(name: str, values: Any, minimum: int = 0) -> tuple[int, ...]:
    """``values``, a non-empty list (or tuple) of ints >= ``minimum``, as a tuple."""
    items = list(values) if isinstance(values, Sequence) and not isinstance(values, str) else []
    if not items or not all(_is_int(v) and v >= minimum for v in items):
        raise ValueError(f"{name} must be a non-empty list of ints >= {minimum}, got {values!r}")
    return tuple(int(v) for v in items)


def check_number(name: str, value: Any) -> float:
    """``value``, a finite real number, as a float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def check_positive(name: str, value: Any) -> float:
    """``value``, a finite number > 0, as a float."""
    number = check_number(name, value)
    if number <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return number


def check_non_negative(name: str, value: Any) -> float:
    """``value``, a finite number >= 0, as a float."""
    number = check_number(name, value)
    if number < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return number


def check_probability(name: str, value: Any) -> float:
    """``value``, a number in [0, 1], as a float."""
    number = check_number(name, value)
    if not 0.0 <= number <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return number


def check_choice(name: str, value: Any, choices: Collection) -> Any:
    """``value``, one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_frame(name: str, frame: object) -> np.ndarray:
    """``frame`` if it is an H x W x 3 uint8 array, else a TypeError / ValueError naming it."""
    if not isinstance(frame, np.ndarray):
        raise TypeError(
            f"{name} must be an H x W x 3 uint8 numpy array, got {type(frame).__name__}"
        )
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or 0 in frame.shape:
        raise ValueError(f"{name} must be H x W x 3 uint8 RGB, got {frame.dtype} {frame.shape}")
    return frame
