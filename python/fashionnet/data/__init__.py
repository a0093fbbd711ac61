"""Datasets: DeepFashion, CTU spread garments, the paper's in-lab set, synthetic garments.

``open_dataset(root, fmt, split)`` returns a torch Dataset of sample dicts (docs/design.md).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fashionnet._checks import check_choice
from fashionnet.vocab import DATA_FORMATS

from .ctu import read_ctu
from .deepfashion import read_deepfashion
from .errors import DataFormatError, Problems
from .images import read_image
from .inlab import read_inlab
from .sample import SampleDataset

#: Reader of each format of fashionnet.vocab.DATA_FORMATS.
READERS = {"deepfashion": read_deepfashion, "ctu": read_ctu, "inlab": read_inlab}
FORMATS = DATA_FORMATS


def read_records(root: str | Path, fmt: str, split: str | None = None, **options) -> list[dict]:
    """Records (samples without images) of ``root`` in format ``fmt`` (see READERS)."""
    return READERS[check_choice("fmt", fmt, FORMATS)](root, split, **options)


def open_dataset(
    root: str | Path,
    fmt: str,
    split: str | None = None,
    transform: Callable[[dict], dict] | None = None,
    **options,
) -> SampleDataset:
    """A Dataset of the samples of ``split`` (None = all) with ``transform`` applied.

    ``options`` go to the reader (e.g. ``drop_towels=True`` for CTU). Malformed input raises
    DataFormatError naming the file and line.
    """
    return SampleDataset(read_records(root, fmt, split, **options), transform)


__all__ = [
    "FORMATS",
    "DataFormatError",
    "Problems",
    "SampleDataset",
    "open_dataset",
    "read_ctu",
    "read_deepfashion",
    "read_image",
    "read_inlab",
    "read_records",
]
