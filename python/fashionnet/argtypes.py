"""argparse ``type=`` converters shared by the fashionnet subcommands."""

from __future__ import annotations

import argparse

from fashionnet.vocab import MAX_SEED


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse reports anything else with the text given)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (argparse reports anything else with the text given)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def seed(text: str) -> int:
    """An integer in [0, MAX_SEED] (argparse reports anything else with the text given)."""
    value = int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {MAX_SEED}], got {text!r}")
    return value
