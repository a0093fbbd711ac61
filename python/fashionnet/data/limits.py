"""Bounds on what a dataset file may make the readers do (README "Reliability").

Each limit has a default and an environment variable that overrides it (read at every use, so
it also reaches DataLoader workers and subprocesses): e.g. ``FASHIONNET_MAX_IMAGE_PIXELS=
300000000 fashionnet predict ...``. Functions that take a limit also accept it as an argument.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class Limit:
    """A positive integer bound named ``env`` in the environment (see the module docstring)."""

    env: str
    default: int
    doc: str  # what is bounded, in what unit

    def value(self, override: int | None = None) -> int:
        """``override`` if given, else the environment's value, else the default."""
        if override is not None:
            return _positive(f"the {self.env} override", override)
        text = os.environ.get(self.env)
        if text is None or not text.strip():
            return self.default
        try:
            value = int(text.strip().replace("_", ""))
        except ValueError:
            raise ValueError(f"{self.env} must be a positive integer, got {text!r}") from None
        return _positive(self.env, value)


def _positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


MAX_IMAGE_PIXELS = Limit(
    "FASHIONNET_MAX_IMAGE_PIXELS", 2**26,
    "pixels (width x height) an image header may declare; checked before decoding",
)  # fmt: skip
MAX_IMAGE_BYTES = Limit(
    "FASHIONNET_MAX_IMAGE_BYTES", 2**30, "bytes of an image file; checked before reading"
)
MAX_ANNOTATION_BYTES = Limit(
    "FASHIONNET_MAX_ANNOTATION_BYTES", 2**32,
    "bytes of a DeepFashion list file or a CSV (DeepFashion's list_attr_img.txt has ~0.9 GB)",
)  # fmt: skip
MAX_LINE_BYTES = Limit(
    "FASHIONNET_MAX_LINE_BYTES", 2**20, "bytes of one line of an annotation file"
)
MAX_YAML_BYTES = Limit("FASHIONNET_MAX_YAML_BYTES", 2**20, "bytes of one CTU YAML file")
MAX_YAML_DEPTH = Limit(
    "FASHIONNET_MAX_YAML_DEPTH", 32, "levels of nested lists / mappings in a CTU YAML file"
)
MAX_PROBLEMS = Limit(
    "FASHIONNET_MAX_PROBLEMS", 10_000, "problems check-data keeps and prints (it counts all)"
)
LIMITS = (
    MAX_IMAGE_PIXELS, MAX_IMAGE_BYTES, MAX_ANNOTATION_BYTES, MAX_LINE_BYTES, MAX_YAML_BYTES,
    MAX_YAML_DEPTH, MAX_PROBLEMS,
)  # fmt: skip

#: Boxes may extend this fraction of the image's width / height beyond its edges, landmarks
#: (which may be cut off, i.e. outside the picture) LANDMARK_MARGIN; anything farther is an
#: annotation error (and would make crops allocate without bound).
BBOX_MARGIN = 0.25
LANDMARK_MARGIN = 1.0
