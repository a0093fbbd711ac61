"""The common sample type, its validation against the image, and the Dataset of samples.

A sample is a plain dict (docs/design.md): image (H, W, 3) uint8 RGB; landmarks (8, 2) float64
(x, y) pixels with pixel centres at integer coordinates; visible / in_picture (8,) bool;
bbox (4,) float64 x1, y1, x2, y2; clothes_type int (1 upper, 2 lower, 3 full); category int
(0-based, -1 when unknown); category_set (50,) bool; attributes (1000,) float32 (1 / 0, all -1
when the dataset has none); path str. Readers produce *records*: the same dict without "image"
(attributes stored as int8) and "sources": {"bbox" / "landmarks": (annotation file, line)},
which names the annotation behind each field in errors (samples do not carry it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from .errors import DataFormatError, quoted
from .images import read_image
from .labels import CLOTHES_TYPES, NUM_ATTRIBUTES, NUM_CATEGORIES, NUM_LANDMARKS
from .limits import BBOX_MARGIN, LANDMARK_MARGIN

NO_ATTRIBUTES = -1.0


def make_record(
    *,
    path: str,
    bbox,
    landmarks,
    visible,
    in_picture,
    clothes_type: int,
    category: int,
    category_set,
    attributes=None,
    sources: dict[str, tuple[str, int | None]] | None = None,
) -> dict:
    """Build a validated record (a sample without its image); arrays get their canonical dtypes."""
    landmarks = np.asarray(landmarks, dtype=np.float64).reshape(NUM_LANDMARKS, 2)
    visible = np.asarray(visible, dtype=bool).reshape(NUM_LANDMARKS)
    in_picture = np.asarray(in_picture, dtype=bool).reshape(NUM_LANDMARKS) | visible
    bbox = np.asarray(bbox, dtype=np.float64).reshape(4)
    if not (bbox[2] >= bbox[0] and bbox[3] >= bbox[1]):
        raise ValueError(f"bbox must satisfy x2 >= x1 and y2 >= y1, got {bbox.tolist()}")
    if clothes_type not in CLOTHES_TYPES:
        raise ValueError(f"clothes_type must be one of {CLOTHES_TYPES}, got {clothes_type!r}")
    if not -1 <= category < NUM_CATEGORIES:
        raise ValueError(f"category must be in [-1, {NUM_CATEGORIES}), got {category!r}")
    category_set = np.asarray(category_set, dtype=bool).reshape(NUM_CATEGORIES)
    if attributes is None:
        attributes = np.full(NUM_ATTRIBUTES, NO_ATTRIBUTES, dtype=np.int8)
    # int8 keeps a 289k-image DeepFashion index small; load() hands out float32.
    attributes = np.asarray(attributes, dtype=np.int8).reshape(NUM_ATTRIBUTES)
    return {
        "landmarks": landmarks,
        "visible": visible,
        "in_picture": in_picture,
        "bbox": bbox,
        "clothes_type": int(clothes_type),
        "category": int(category),
        "category_set": category_set,
        "attributes": attributes,
        "path": str(path),
        "sources": dict(sources or {}),
    }


def _outside(points: np.ndarray, width: int, height: int, margin: float) -> bool:
    """Whether any (x, y) lies more than ``margin`` x the image size beyond its edges."""
    low = -margin * np.array([width, height])
    high = np.array([width - 1, height - 1]) + margin * np.array([width, height])
    return bool(((points < low) | (points > high)).any())


def check_geometry(record: dict, width: int, height: int) -> None:
    """DataFormatError (naming the annotation's file and line) when the record's bbox lies
    more than BBOX_MARGIN, or a landmark more than LANDMARK_MARGIN, of the ``width`` x
    ``height`` image beyond its edges (crops of such boxes would allocate without bound)."""
    sources = record.get("sources", {})
    checks = (
        ("bbox", record["bbox"].reshape(2, 2), BBOX_MARGIN),
        ("landmarks", record["landmarks"], LANDMARK_MARGIN),
    )
    for key, points, margin in checks:
        if _outside(points, width, height, margin):
            path, line = sources.get(key, (record["path"], None))
            values = np.round(points.reshape(-1), 1).tolist()
            msg = (f"{key} {values} lies outside the {width} x {height} image {record['path']} "
                   f"(more than {margin:.0%} of its size beyond an edge)")  # fmt: skip
            raise DataFormatError(path, line, msg)


def parse_number(text: str, path: Path, line: int, column: str) -> float:
    """Float of a text field, or DataFormatError naming file, line and column."""
    try:
        value = float(text)
    except ValueError:
        msg = f"column {column}: not a number: {quoted(text)}"
        raise DataFormatError(path, line, msg) from None
    if not np.isfinite(value):
        raise DataFormatError(path, line, f"column {column}: not finite: {quoted(text)}")
    return value


def parse_int(text: str, path: Path, line: int, column: str) -> int:
    """Integer of a text field (``"15.0"`` accepted), or DataFormatError."""
    value = parse_number(text, path, line, column)
    if value != int(value):
        raise DataFormatError(path, line, f"column {column}: not an integer: {quoted(text)}")
    return int(value)


@dataclass
class SampleDataset(Dataset):
    """A map-style dataset of samples: records decoded lazily, then ``transform`` applied.

    ``transform`` is any callable taking and returning a sample dict (e.g. a
    ``fashionnet.transforms.Compose``). Works as a ``torch.utils.data.Dataset`` (it has
    ``__len__`` and ``__getitem__``).
    """

    records: Sequence[dict]
    transform: Callable[[dict], dict] | None = None

    def __len__(self) -> int:
        return len(self.records)

    def load(self, index: int) -> dict:
        """The untransformed sample ``index`` (record + decoded image; arrays copied).

        DataFormatError when the image cannot be decoded or the record's geometry does not
        fit it (``check_geometry``)."""
        record = self.records[index]
        image = read_image(record["path"])
        check_geometry(record, image.shape[1], image.shape[0])
        sample = {
            k: (v.copy() if isinstance(v, np.ndarray) else v)
            for k, v in record.items()
            if k != "sources"
        }
        sample["attributes"] = record["attributes"].astype(np.float32)
        sample["image"] = image
        return sample

    def __getitem__(self, index: int) -> dict:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        sample = self.load(index)
        return self.transform(sample) if self.transform is not None else sample
