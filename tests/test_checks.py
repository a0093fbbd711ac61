"""The shared argument checks (fashionnet._checks): bools are never numbers, numpy scalars
are, and every message names the argument and the value seen."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fashionnet._checks import (
    check_choice,
    check_int,
    check_int_list,
    check_non_negative,
    check_number,
    check_positive,
    check_probability,
)


def test_ints():
    assert check_int("n", 3) == 3 and check_int("n", np.int64(4), 1) == 4
    assert type(check_int("n", np.int32(4))) is int
    for bad, minimum in ((True, 0), (False, 0), (2.0, 0), ("2", 0), (0, 1), (-1, 0), (None, 0)):
        with pytest.raises(ValueError, match=rf"^count must be an int >= {minimum}, got {bad!r}$"):
            check_int("count", bad, minimum)


def test_int_lists():
    assert check_int_list("seeds", [1, 0]) == (1, 0)
    assert check_int_list("seeds", (np.int64(2),)) == (2,)
    for bad in ([], [True], [-1], [0.5], "01", 3, None):
        with pytest.raises(ValueError, match="seeds must be a non-empty list of ints >= 0, got"):
            check_int_list("seeds", bad)


def test_numbers():
    assert check_number("x", 2) == 2.0 and check_number("x", np.float32(0.5)) == 0.5
    assert check_positive("sigma", np.int64(3)) == 3.0
    assert check_non_negative("margin", 0) == 0.0
    assert check_probability("p", 1) == 1.0
    for bad in (True, "1", None, [1.0]):
        with pytest.raises(TypeError, match=r"^x must be a number, got"):
            check_number("x", bad)
    with pytest.raises(ValueError, match="x must be finite, got nan"):
        check_number("x", math.nan)
    with pytest.raises(ValueError, match=r"sigma must be finite and > 0, got 0"):
        check_positive("sigma", 0)
    with pytest.raises(ValueError, match="sigma must be finite, got inf"):
        check_positive("sigma", math.inf)
    with pytest.raises(ValueError, match=r"margin must be finite and >= 0, got -0.5"):
        check_non_negative("margin", -0.5)
    with pytest.raises(ValueError, match=r"p must be a probability in \[0, 1\], got 1.5"):
        check_probability("p", 1.5)
    with pytest.raises(TypeError, match="p must be a number"):
        check_probability("p", False)


def test_choices():
    assert check_choice("mask", "auto", ("auto", "none")) == "auto"
    with pytest.raises(ValueError, match=r"^mask must be one of \('auto', 'none'\), got 'x'$"):
        check_choice("mask", "x", ["auto", "none"])
