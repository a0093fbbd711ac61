"""Reader for the CTU Color and Depth Image Dataset of Spread Garments (SPEC §2.3).

One YAML file per image (read with a safe loader that also refuses aliases and nesting deeper
than MAX_YAML_DEPTH; files over MAX_YAML_BYTES are refused unread): ``path_c`` (colour image,
relative to the YAML's folder, inside ROOT, one YAML per image), ``type`` (bluse, hoody,
pants, polo, polo-long, skirt, tshirt, tshirt-long, towel) and ``poly_c`` (the garment
outline as [x, y] pairs). The bbox is the polygon's extent grown by CTU_BBOX_MARGIN of its
width/height on each side, clipped to the 1280 x 1024 frame. CTU has no DeepFashion
category: ``category`` is -1 and ``category_set`` holds the classes of SPEC §2.4 that count
as correct; towels get an all-False set (not scored, as in the paper) and
``drop_towels=True`` removes them. Landmarks come from an optional CSV in the in-lab layout
(``landmarks.csv`` beside the YAML files; rows matched by image_name = path_c); without it
every landmark is absent. CTU has no partition: all images form the "test" split.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import yaml

from .errors import DataFormatError, Problems, duplicate, quoted, report
from .files import RootGuard, decode_text, read_bytes
from .inlab import parse_landmark_columns, read_csv_rows
from .labels import (
    CTU_CATEGORY_SETS,
    CTU_CLOTHES_TYPE,
    NUM_LANDMARKS,
    SPLITS,
    category_set_mask,
)
from .limits import MAX_YAML_BYTES, MAX_YAML_DEPTH
from .sample import make_record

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


class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses aliases (an 852-byte file of nested aliases expands to
    billions of nodes) and nesting deeper than ``max_depth`` (Python's recursion limit)."""

    def __init__(self, stream: str, max_depth: int):
        super().__init__(stream)
        self.max_depth, self.depth = max_depth, 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed", mark)
        if self.depth >= self.max_depth:
            mark = self.peek_event().start_mark
            msg = f"nested deeper than {self.max_depth} levels (set {MAX_YAML_DEPTH.env})"
            raise yaml.composer.ComposerError(None, None, msg, mark)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def load_yaml(path: Path) -> tuple[object, str]:
    """(data, text) of a CTU YAML file read within MAX_YAML_BYTES / MAX_YAML_DEPTH."""
    text = decode_text(read_bytes(path, MAX_YAML_BYTES, "YAML file"), path)
    loader = None
    try:
        loader = _Loader(text, MAX_YAML_DEPTH.value())
        return loader.get_single_data(), text
    except yaml.reader.ReaderError as error:  # a character YAML does not allow
        line = text.count("\n", 0, error.position) + 1
        msg = f"invalid YAML: character #x{error.character:04x} is not allowed"
        raise DataFormatError(path, line, msg) from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(error, "problem", None) or str(error)
        raise DataFormatError(path, line, f"invalid YAML: {problem}") from None
    except (ValueError, OverflowError, RecursionError) as error:  # e.g. a 5000-digit integer
        raise DataFormatError(path, None, f"invalid YAML: {error}") from None
    finally:
        if loader is not None:
            loader.dispose()


def _coordinate(value, path: Path, line: int | None, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DataFormatError(path, line, f"{where} must be a number, got {quoted(str(value))}")
    try:
        number = float(value)
    except OverflowError:
        number = float("inf")
    if not np.isfinite(number):
        raise DataFormatError(path, line, f"{where} is not finite: {quoted(str(value))}")
    return number


def _parse_yaml(path: Path) -> dict:
    data, text = load_yaml(path)
    if not isinstance(data, dict):
        raise DataFormatError(path, 1, "expected a mapping of keys")
    for key in REQUIRED_KEYS:
        if key not in data:
            raise DataFormatError(path, None, f"missing key {key!r}")
    image = data["path_c"]
    if not isinstance(image, str) or not image:
        msg = f"path_c must be a file name, got {quoted(str(image))}"
        raise DataFormatError(path, _key_line(text, "path_c"), msg)
    kind = data["type"]
    if not isinstance(kind, str) or kind not in CTU_CATEGORY_SETS:
        msg = (
            f"unknown category {quoted(str(kind))} (type must be one of {list(CTU_CATEGORY_SETS)})"
        )
        raise DataFormatError(path, _key_line(text, "type"), msg)
    line = _key_line(text, "poly_c")
    poly = data["poly_c"]
    if not isinstance(poly, list) or not poly:
        raise DataFormatError(path, line, "poly_c must be a non-empty list of [x, y]")
    points = []
    for i, point in enumerate(poly):
        if not isinstance(point, list) or len(point) != 2:
            raise DataFormatError(
                path, line, f"poly_c[{i}] must be [x, y], got {quoted(str(point))}"
            )
        points.append([_coordinate(v, path, line, f"poly_c[{i}]") for v in point])
    return {
        "path_c": image,
        "type": kind,
        "points": np.array(points),
        "lines": {"path_c": _key_line(text, "path_c"), "poly_c": line},
    }


def _landmark_table(root: Path, problems) -> dict[str, tuple]:
    """image_name -> (landmarks, visible, in_picture, line) of ROOT/landmarks.csv."""
    path = root / LANDMARK_CSV
    if not os.path.lexists(path):
        return {}
    table, first = {}, {}
    for line, row in read_csv_rows(path, problems):
        try:
            name = row["image_name"]
            if name in first:
                raise duplicate(path, line, name, first[name])
            first[name] = line
            table[name] = (*parse_landmark_columns(row, path, line), line)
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
    guard, images = RootGuard(root), {}
    records = []
    for path in sorted(root.glob("*.yaml")):
        try:
            info = _parse_yaml(path)
            image = path.parent / info["path_c"]
            line = info["lines"]["path_c"]
            outside = guard.problem(image)
            if outside is not None:
                raise DataFormatError(path, line, f"image {quoted(info['path_c'])} {outside}")
            if not image.is_file():
                raise DataFormatError(path, line, f"image missing: {image}")
            if str(image) in images:
                raise DataFormatError(
                    path, line, f"image {image} is also that of {images[str(image)]}"
                )
            images[str(image)] = path.name
        except DataFormatError as error:
            report(error, problems)
            continue
        if drop_towels and info["type"] == "towel":
            continue
        absent = (np.zeros((NUM_LANDMARKS, 2)), np.zeros(NUM_LANDMARKS, bool))
        points, visible, in_picture, lm_line = landmarks.get(
            info["path_c"], (*absent, absent[1], None)
        )
        sources = {"bbox": (str(path), info["lines"]["poly_c"])}
        if lm_line is not None:
            sources["landmarks"] = (str(root / LANDMARK_CSV), lm_line)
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
                sources=sources,
            )
        )
    return records
