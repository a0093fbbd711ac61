"""Reader for the DeepFashion Category and Attribute Prediction Benchmark (SPEC §2.3).

Layout under ROOT: Anno/list_category_cloth.txt, list_category_img.txt, list_bbox.txt,
list_landmarks.txt, list_attr_cloth.txt, list_attr_img.txt; Eval/list_eval_partition.txt;
images at ROOT/Img/<image_name> (image_name is "img/..."), or ROOT/<image_name>. Every list
file has the row count on line 1, column names on line 2, then whitespace-separated rows.
The attribute files are optional (attributes are then all -1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import DataFormatError, Problems, report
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


def read_list_file(path: Path, problems: Problems | None) -> list[tuple[int, list[str]]]:
    """(line number, fields) of each data row of a DeepFashion list file (1-based lines)."""
    if not path.is_file():
        report(DataFormatError(path, None, "file missing"), problems)
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    if len(lines) < HEADER_LINES:
        report(DataFormatError(path, None, "expected a count line and a header line"), problems)
        return []
    rows = [(i + 1, line.split()) for i, line in enumerate(lines) if i >= HEADER_LINES]
    rows = [(n, f) for n, f in rows if f]
    try:
        declared = int(lines[0].strip())
    except ValueError:
        report(DataFormatError(path, 1, f"row count is not an integer: {lines[0]!r}"), problems)
    else:
        if declared != len(rows):
            msg = f"line 1 declares {declared} rows, file has {len(rows)}"
            report(DataFormatError(path, 1, msg), problems)
    return rows


def _by_name(path, rows, n_fields, problems) -> dict[str, tuple[int, list[str]]]:
    """image_name -> (line, fields) for rows with exactly n_fields fields (duplicates reported)."""
    out: dict[str, tuple[int, list[str]]] = {}
    for line, fields in rows:
        if len(fields) != n_fields:
            msg = f"expected {n_fields} columns, got {len(fields)}"
            report(DataFormatError(path, line, msg), problems)
            continue
        if fields[0] in out:
            msg = f"duplicate image_name {fields[0]!r} (first on line {out[fields[0]][0]})"
            report(DataFormatError(path, line, msg), problems)
            continue
        out[fields[0]] = (line, fields)
    return out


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
            report(DataFormatError(path, line, f"unknown category {name!r}"), problems)
            continue
        try:
            kind = parse_int(fields[-1], path, line, "category_type")
            if kind != category_type(index):
                msg = f"category {name!r} has type {kind}, expected {category_type(index)}"
                raise DataFormatError(path, line, msg)
        except DataFormatError as error:
            report(error, problems)


def _parse_landmarks(path, line, fields):
    """(landmarks, visible, in_picture, clothes_type) of a list_landmarks.txt row."""
    kind = parse_int(fields[1], path, line, "clothes_type")
    if kind not in SLOTS_BY_TYPE:
        raise DataFormatError(path, line, f"clothes_type must be 1, 2 or 3, got {fields[1]!r}")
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
            msg = f"landmark_visibility_{j + 1} must be 0, 1 or 2, got {fields[base]!r}"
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
    try:
        values = np.array(fields[1:], dtype=np.int64)
    except ValueError:
        bad = next(v for v in fields[1:] if not v.lstrip("-").isdigit())
        raise DataFormatError(path, line, f"attribute value not an integer: {bad!r}") from None
    if not np.isin(values, (-1, 0, 1)).all():
        bad = values[~np.isin(values, (-1, 0, 1))][0]
        raise DataFormatError(path, line, f"attribute values must be 1, -1 or 0, got {bad}")
    return (values == 1).astype(np.int8)


def resolve_image(root: Path, image_name: str) -> Path:
    """ROOT/Img/<image_name> when it exists, else ROOT/<image_name>."""
    under_img = root / IMG / image_name
    return under_img if under_img.is_file() else root / image_name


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
    partition = _by_name(root / PARTITION, read_list_file(root / PARTITION, problems), 2, problems)
    categories = _by_name(
        root / CATEGORY_IMG, read_list_file(root / CATEGORY_IMG, problems), 2, problems
    )
    boxes = _by_name(root / BBOX, read_list_file(root / BBOX, problems), 5, problems)
    landmark_rows: dict[str, tuple[int, list[str]]] = {}
    for line, fields in read_list_file(root / LANDMARKS, problems):
        if fields and fields[0] in landmark_rows:
            msg = f"duplicate image_name {fields[0]!r}"
            report(DataFormatError(root / LANDMARKS, line, msg), problems)
        elif fields:
            landmark_rows[fields[0]] = (line, fields)
    has_attributes = (root / ATTR_IMG).is_file()
    attributes = {}
    if has_attributes:
        n_attr = len(read_list_file(root / ATTR_CLOTH, problems))
        if n_attr != NUM_ATTRIBUTES:
            msg = f"expected {NUM_ATTRIBUTES} attributes, got {n_attr}"
            report(DataFormatError(root / ATTR_CLOTH, None, msg), problems)
        rows = read_list_file(root / ATTR_IMG, problems)
        attributes = _by_name(root / ATTR_IMG, rows, 1 + NUM_ATTRIBUTES, problems)

    records = []
    for name, (p_line, p_fields) in partition.items():
        status = p_fields[1]
        if status not in SPLITS:
            msg = f"evaluation_status must be one of {SPLITS}, got {status!r}"
            report(DataFormatError(root / PARTITION, p_line, msg), problems)
            continue
        if split is not None and status != split:
            continue
        try:
            records.append(
                _record(root, name, categories, boxes, landmark_rows, attributes, has_attributes)
            )
        except DataFormatError as error:
            report(error, problems)
    return records


def _lookup(table, root, relative, name):
    if name not in table:
        raise DataFormatError(root / relative, None, f"no row for image {name!r}")
    return table[name]


def _record(root, name, categories, boxes, landmark_rows, attributes, has_attributes) -> dict:
    c_line, c_fields = _lookup(categories, root, CATEGORY_IMG, name)
    label = parse_int(c_fields[1], root / CATEGORY_IMG, c_line, "category_label")
    if not 1 <= label <= len(CATEGORY_NAMES):
        msg = f"unknown category_label {c_fields[1]!r} (expected 1..{len(CATEGORY_NAMES)})"
        raise DataFormatError(root / CATEGORY_IMG, c_line, msg)
    category = label - 1
    b_line, b_fields = _lookup(boxes, root, BBOX, name)
    bbox = _parse_bbox(root / BBOX, b_line, b_fields)
    l_line, l_fields = _lookup(landmark_rows, root, LANDMARKS, name)
    landmarks, visible, in_picture, kind = _parse_landmarks(root / LANDMARKS, l_line, l_fields)
    attr = None
    if has_attributes:
        a_line, a_fields = _lookup(attributes, root, ATTR_IMG, name)
        attr = _parse_attributes(root / ATTR_IMG, a_line, a_fields)
    path = resolve_image(root, name)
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
        attributes=attr,
    )
