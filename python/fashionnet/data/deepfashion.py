"""Reader for the DeepFashion Category and Attribute Prediction Benchmark (SPEC §2.3).

Layout under ROOT: Anno/list_category_cloth.txt, list_category_img.txt, list_bbox.txt,
list_landmarks.txt, list_attr_cloth.txt, list_attr_img.txt; Eval/list_eval_partition.txt;
images at ROOT/Img/<image_name> (image_name is "img/..."), or ROOT/<image_name>. Every list
file has the row count on line 1, column names on line 2, then whitespace-separated rows.
The attribute files are optional (attributes are then all -1).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import DataFormatError, Problems, duplicate, quoted, report
from .files import RootGuard, lines_of, open_checked
from .labels import (
    CATEGORY_NAMES,
    NUM_ATTRIBUTES,
    NUM_LANDMARKS,
    SLOTS_BY_TYPE,
    SPLITS,
    VIS_CUT_OFF,
    VIS_OCCLUDED,
    VIS_VISIBLE,
    category_set_mask,
    category_type,
)
from .limits import MAX_ANNOTATION_BYTES
from .sample import make_record, parse_int, parse_number

ANNO, EVAL, IMG = "Anno", "Eval", "Img"
CATEGORY_CLOTH = f"{ANNO}/list_category_cloth.txt"
CATEGORY_IMG = f"{ANNO}/list_category_img.txt"
BBOX = f"{ANNO}/list_bbox.txt"
LANDMARKS = f"{ANNO}/list_landmarks.txt"
ATTR_CLOTH = f"{ANNO}/list_attr_cloth.txt"
ATTR_IMG = f"{ANNO}/list_attr_img.txt"
PARTITION = f"{EVAL}/list_eval_partition.txt"
HEADER_LINES = 2
LANDMARK_FIXED_FIELDS = 3  # image_name clothes_type variation_type
VISIBILITY_CODES = (VIS_VISIBLE, VIS_OCCLUDED, VIS_CUT_OFF)
ATTRIBUTE_CODES = {"1": 1, "-1": 0, "0": 0}  # text -> stored value (1 = has the attribute)


def iter_list_file(path: Path, problems: Problems | None) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of each data row of a DeepFashion list file (1-based lines).

    Streams the file (bounded by MAX_ANNOTATION_BYTES / MAX_LINE_BYTES); the declared row
    count (line 1) is checked once every row has been read.
    """
    try:
        handle = open_checked(path, MAX_ANNOTATION_BYTES)
    except DataFormatError as error:
        report(error, problems)
        return
    declared, last, n_rows = None, 0, 0
    with handle:
        for number, text in lines_of(handle, path, problems):
            last = number
            if number == 1:
                try:
                    declared = int(text.strip())
                except ValueError:
                    msg = f"row count is not an integer: {quoted(text)}"
                    report(DataFormatError(path, 1, msg), problems)
            elif number > HEADER_LINES and text.split():
                n_rows += 1
                yield number, text.split()
    if last < HEADER_LINES:
        report(DataFormatError(path, None, "expected a count line and a header line"), problems)
    elif declared is not None and declared != n_rows:
        msg = f"line 1 declares {declared} rows, file has {n_rows}"
        report(DataFormatError(path, 1, msg), problems)


def read_list_file(path: Path, problems: Problems | None) -> list[tuple[int, list[str]]]:
    """``iter_list_file`` as a list."""
    return list(iter_list_file(path, problems))


def _by_name(path, rows, n_fields, problems) -> dict[str, tuple[int, list[str]]]:
    """image_name -> (line, fields) for rows with exactly n_fields fields (None: any number);
    duplicates reported."""
    out: dict[str, tuple[int, list[str]]] = {}
    for line, fields in rows:
        if n_fields is not None and len(fields) != n_fields:
            msg = f"expected {n_fields} columns, got {len(fields)}"
            report(DataFormatError(path, line, msg), problems)
            continue
        if fields[0] in out:
            report(duplicate(path, line, fields[0], out[fields[0]][0]), problems)
            continue
        out[fields[0]] = (line, fields)
    return out


def _attribute_table(path: Path, problems) -> dict[str, tuple[int, np.ndarray | None]]:
    """image_name -> (line, (1000,) int8 attributes, None when the row was bad and reported).

    Parsed while streaming: the real file is ~0.9 GB, its rows as strings would be ~15 GB."""
    table: dict[str, tuple[int, np.ndarray | None]] = {}
    for line, fields in iter_list_file(path, problems):
        try:
            if len(fields) != 1 + NUM_ATTRIBUTES:
                msg = f"expected {1 + NUM_ATTRIBUTES} columns, got {len(fields)}"
                raise DataFormatError(path, line, msg)
            if fields[0] in table:
                raise duplicate(path, line, fields[0], table[fields[0]][0])
            table[fields[0]] = (line, _parse_attributes(path, line, fields))
        except DataFormatError as error:
            report(error, problems)
            table.setdefault(fields[0], (line, None))
    return table


def _check_categories(root: Path, problems) -> None:
    """list_category_cloth.txt must list DeepFashion's 50 names in order with their types."""
    path = root / CATEGORY_CLOTH
    rows = read_list_file(path, problems)
    for index, (line, fields) in enumerate(rows):
        if len(fields) < 2:
            report(DataFormatError(path, line, f"expected 2 columns, got {len(fields)}"), problems)
            continue
        name = " ".join(fields[:-1])
        if index >= len(CATEGORY_NAMES) or name != CATEGORY_NAMES[index]:
            report(DataFormatError(path, line, f"unknown category {quoted(name)}"), problems)
            continue
        try:
            kind = parse_int(fields[-1], path, line, "category_type")
            if kind != category_type(index):
                msg = f"category {quoted(name)} has type {kind}, expected {category_type(index)}"
                raise DataFormatError(path, line, msg)
        except DataFormatError as error:
            report(error, problems)


def _parse_landmarks(path, line, fields):
    """(landmarks, visible, in_picture, clothes_type) of a list_landmarks.txt row."""
    kind = parse_int(fields[1], path, line, "clothes_type")
    if kind not in SLOTS_BY_TYPE:
        raise DataFormatError(
            path, line, f"clothes_type must be 1, 2 or 3, got {quoted(fields[1])}"
        )
    slots = SLOTS_BY_TYPE[kind]
    n_fields = LANDMARK_FIXED_FIELDS + 3 * len(slots)
    if len(fields) != n_fields:
        msg = f"expected {n_fields} columns for clothes_type {kind}, got {len(fields)}"
        raise DataFormatError(path, line, msg)
    landmarks = np.zeros((NUM_LANDMARKS, 2))
    visible = np.zeros(NUM_LANDMARKS, dtype=bool)
    in_picture = np.zeros(NUM_LANDMARKS, dtype=bool)
    for j, slot in enumerate(slots):
        base = LANDMARK_FIXED_FIELDS + 3 * j
        code = parse_int(fields[base], path, line, f"landmark_visibility_{j + 1}")
        if code not in VISIBILITY_CODES:
            msg = f"landmark_visibility_{j + 1} must be 0, 1 or 2, got {quoted(fields[base])}"
            raise DataFormatError(path, line, msg)
        landmarks[slot, 0] = parse_number(fields[base + 1], path, line, f"x_{j + 1}")
        landmarks[slot, 1] = parse_number(fields[base + 2], path, line, f"y_{j + 1}")
        visible[slot] = code == VIS_VISIBLE
        in_picture[slot] = code != VIS_CUT_OFF
    return landmarks, visible, in_picture, kind


def _parse_bbox(path, line, fields) -> np.ndarray:
    names = ("x_1", "y_1", "x_2", "y_2")
    box = np.array(
        [parse_number(v, path, line, c) for v, c in zip(fields[1:5], names, strict=True)]
    )
    if box[2] < box[0] or box[3] < box[1]:
        raise DataFormatError(path, line, f"bbox has x_2 < x_1 or y_2 < y_1: {fields[1:5]}")
    return box


def _parse_attributes(path, line, fields) -> np.ndarray:
    """(1000,) int8 of an attribute row: 1 where the text is "1", 0 for "-1" and "0"."""
    try:
        return np.array([ATTRIBUTE_CODES[v] for v in fields[1:]], dtype=np.int8)
    except KeyError as error:
        column = fields.index(error.args[0])
        msg = f"attribute {column}: value must be 1, -1 or 0, got {quoted(error.args[0])}"
        raise DataFormatError(path, line, msg) from None


def resolve_image(root: Path, image_name: str) -> Path:
    """ROOT/Img/<image_name> when it exists, else ROOT/<image_name>."""
    under_img = root / IMG / image_name
    return under_img if under_img.is_file() else root / image_name


class _Reported(Exception):
    """A record's row was bad and has been reported already: skip the record quietly."""


def read_deepfashion(
    root: str | Path, split: str | None = None, *, problems: Problems | None = None
) -> list[dict]:
    """Records of the split ("train", "val", "test"; None = all) of a DeepFashion root.

    Raises DataFormatError (file:line: message) at the first malformed row unless
    ``problems`` is given, in which case every problem is recorded and bad rows are skipped.
    """
    root = Path(root)
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}")
    if not root.is_dir():
        raise ValueError(f"root must be a directory, got {str(root)!r}")
    _check_categories(root, problems)
    tables = {
        relative: _by_name(root / relative, iter_list_file(root / relative, problems), n, problems)
        for relative, n in ((PARTITION, 2), (CATEGORY_IMG, 2), (BBOX, 5), (LANDMARKS, None))
    }
    has_attributes = os.path.lexists(root / ATTR_IMG)
    if has_attributes:
        n_attr = sum(1 for _ in iter_list_file(root / ATTR_CLOTH, problems))
        if n_attr != NUM_ATTRIBUTES:
            msg = f"expected {NUM_ATTRIBUTES} attributes, got {n_attr}"
            report(DataFormatError(root / ATTR_CLOTH, None, msg), problems)
        tables[ATTR_IMG] = _attribute_table(root / ATTR_IMG, problems)
    guard = RootGuard(root)
    records = []
    for name, (p_line, p_fields) in tables[PARTITION].items():
        status = p_fields[1]
        if status not in SPLITS:
            msg = f"evaluation_status must be one of {SPLITS}, got {quoted(status)}"
            report(DataFormatError(root / PARTITION, p_line, msg), problems)
            continue
        if split is not None and status != split:
            continue
        try:
            records.append(_record(root, name, tables, guard))
        except DataFormatError as error:
            report(error, problems)
        except _Reported:
            continue
    return records


def _lookup(tables, root, relative, name):
    if name not in tables[relative]:
        raise DataFormatError(root / relative, None, f"no row for image {quoted(name)}")
    return tables[relative][name]


def _record(root: Path, name: str, tables: dict, guard: RootGuard) -> dict:
    c_line, c_fields = _lookup(tables, root, CATEGORY_IMG, name)
    label = parse_int(c_fields[1], root / CATEGORY_IMG, c_line, "category_label")
    if not 1 <= label <= len(CATEGORY_NAMES):
        msg = f"unknown category_label {quoted(c_fields[1])} (expected 1..{len(CATEGORY_NAMES)})"
        raise DataFormatError(root / CATEGORY_IMG, c_line, msg)
    category = label - 1
    b_line, b_fields = _lookup(tables, root, BBOX, name)
    bbox = _parse_bbox(root / BBOX, b_line, b_fields)
    l_line, l_fields = _lookup(tables, root, LANDMARKS, name)
    landmarks, visible, in_picture, kind = _parse_landmarks(root / LANDMARKS, l_line, l_fields)
    attributes = None
    if ATTR_IMG in tables:
        _, attributes = _lookup(tables, root, ATTR_IMG, name)
        if attributes is None:
            raise _Reported
    path = resolve_image(root, name)
    outside = guard.problem(path)
    if outside is not None:
        raise DataFormatError(root / CATEGORY_IMG, c_line, f"image {quoted(name)} {outside}")
    if not path.is_file():
        raise DataFormatError(root / CATEGORY_IMG, c_line, f"image missing: {path}")
    return make_record(
        path=str(path),
        bbox=bbox,
        landmarks=landmarks,
        visible=visible,
        in_picture=in_picture,
        clothes_type=kind,
        category=category,
        category_set=category_set_mask([category]),
        attributes=attributes,
        sources={"bbox": (str(root / BBOX), b_line), "landmarks": (str(root / LANDMARKS), l_line)},
    )
