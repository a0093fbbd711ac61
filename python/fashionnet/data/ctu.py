"""Reader for the CTU Color and Depth Image Dataset of Spread Garments (SPEC §2.3).

One YAML file per image (read with ``yaml.safe_load``): ``path_c`` (colour image, relative to
the YAML's folder), ``type`` (bluse, hoody, pants, polo, polo-long, skirt, tshirt, tshirt-long,
towel) and ``poly_c`` (the garment outline as [x, y] pairs). The bbox is the polygon's extent
grown by CTU_BBOX_MARGIN of its width/height on each side, clipped to the 1280 x 1024 frame.
CTU has no DeepFashion category: ``category`` is -1 and ``category_set`` holds the classes of
SPEC §2.4 that count as correct; towels get an all-False set (not scored, as in the paper) and
``drop_towels=True`` removes them. Landmarks come from an optional CSV in the in-lab layout
(``landmarks.csv`` beside the YAML files; rows matched by image_name = path_c); without it
every landmark is absent. CTU has no partition: all images form the "test" split.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import yaml

from .errors import DataFormatError, Problems, report
from .inlab import parse_landmark_columns, read_csv_rows
from .labels import (
    CTU_CATEGORY_SETS,
    CTU_CLOTHES_TYPE,
    NUM_LANDMARKS,
    SPLITS,
    category_set_mask,
)
from .sample import make_record, parse_number

CTU_BBOX_MARGIN = 0.05  # fraction of the polygon's width / height added on each side
CTU_IMAGE_WIDTH, CTU_IMAGE_HEIGHT = 1280, 1024
LANDMARK_CSV = "landmarks.csv"
TEST_SPLIT = "test"
REQUIRED_KEYS = ("path_c", "type", "poly_c")


def _key_line(text: str, key: str) -> int | None:
    """1-based line on which a top-level YAML key starts (None if absent)."""
    match = re.search(rf"^{re.escape(key)}\s*:", text, flags=re.MULTILINE)
    return text.count("\n", 0, match.start()) + 1 if match else None


def _polygon_bbox(points: np.ndarray) -> np.ndarray:
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = (hi - lo) * CTU_BBOX_MARGIN
    lo, hi = lo - pad, hi + pad
    limit = np.array([CTU_IMAGE_WIDTH - 1, CTU_IMAGE_HEIGHT - 1], dtype=np.float64)
    lo, hi = np.clip(lo, 0, limit), np.clip(hi, 0, limit)
    return np.concatenate([lo, hi])


def _parse_yaml(path: Path) -> dict:
    text = path.read_text(encoding="utf-8")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(error, "problem", None) or str(error)
        raise DataFormatError(path, line, f"invalid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise DataFormatError(path, 1, "expected a mapping of keys")
    for key in REQUIRED_KEYS:
        if key not in data:
            raise DataFormatError(path, None, f"missing key {key!r}")
    kind = data["type"]
    if kind not in CTU_CATEGORY_SETS:
        raise DataFormatError(path, _key_line(text, "type"), f"unknown category {kind!r}")
    line = _key_line(text, "poly_c")
    poly = data["poly_c"]
    if not isinstance(poly, list) or not poly:
        raise DataFormatError(path, line, "poly_c must be a non-empty list of [x, y]")
    points = []
    for i, point in enumerate(poly):
        if not isinstance(point, list) or len(point) != 2:
            raise DataFormatError(path, line, f"poly_c[{i}] must be [x, y], got {point!r}")
        points.append([parse_number(str(v), path, line, f"poly_c[{i}]") for v in point])
    return {"path_c": str(data["path_c"]), "type": kind, "points": np.array(points)}


def _landmark_table(root: Path, problems) -> dict[str, tuple]:
    path = root / LANDMARK_CSV
    if not path.is_file():
        return {}
    table = {}
    for line, row in read_csv_rows(path, problems):
        try:
            table[row["image_name"]] = parse_landmark_columns(row, path, line)
        except DataFormatError as error:
            report(error, problems)
    return table


def read_ctu(
    root: str | Path,
    split: str | None = None,
    *,
    drop_towels: bool = False,
    problems: Problems | None = None,
) -> list[dict]:
    """Records of every ``*.yaml`` under ``root`` (sorted by name); see the module docstring."""
    root = Path(root)
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}")
    if split not in (None, TEST_SPLIT):
        raise ValueError(f"CTU has no {split!r} split: all its images are split 'test'")
    if not root.is_dir():
        raise ValueError(f"root must be a directory, got {str(root)!r}")
    landmarks = _landmark_table(root, problems)
    records = []
    for path in sorted(root.glob("*.yaml")):
        try:
            info = _parse_yaml(path)
            image = path.parent / info["path_c"]
            if not image.is_file():
                line = _key_line(path.read_text(encoding="utf-8"), "path_c")
                raise DataFormatError(path, line, f"image missing: {image}")
        except DataFormatError as error:
            report(error, problems)
            continue
        if drop_towels and info["type"] == "towel":
            continue
        absent = (np.zeros((NUM_LANDMARKS, 2)), np.zeros(NUM_LANDMARKS, bool))
        points, visible, in_picture = landmarks.get(info["path_c"], (*absent, absent[1]))
        records.append(
            make_record(
                path=str(image),
                bbox=_polygon_bbox(info["points"]),
                landmarks=points,
                visible=visible,
                in_picture=in_picture,
                clothes_type=CTU_CLOTHES_TYPE[info["type"]],
                category=-1,
                category_set=category_set_mask(CTU_CATEGORY_SETS[info["type"]]),
            )
        )
    return records
