"""Reader for the paper's in-lab robot dataset (SPEC §2.3): ROOT/info.csv + ROOT/images/.

Columns: image_name, x_1, y_1, x_2, y_2, evaluation_status, category_label (0-based
DeepFashion index), category_name, category_type (0 upper, 1 lower, 2 full),
lm_{lc,rc,ls,rs,lw,rw,lh,rh}_{x,y}, lm_*_vis, lm_*_in_pic, attr_0..attr_999 (0 or 1). Numbers
are written as floats ("15.0"); image names are unique and stay inside ROOT. Unlike
DeepFashion's codes, lm_*_vis is 1 = visible, 0 = not; absent landmarks are written at the
bbox corner (x_1, y_1). The same layout is used for the optional CTU landmark CSV.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import DataFormatError, Problems, duplicate, quoted, report
from .files import RootGuard, lines_of, open_checked
from .labels import (
    CATEGORY_INDEX,
    CATEGORY_NAMES,
    INLAB_ATTR_COLUMNS,
    INLAB_BBOX_COLUMNS,
    INLAB_COLUMNS,
    INLAB_IN_PIC_COLUMNS,
    INLAB_LANDMARK_X,
    INLAB_LANDMARK_Y,
    INLAB_TYPE_OFFSET,
    INLAB_VIS_COLUMNS,
    SPLITS,
    category_set_mask,
)
from .limits import MAX_ANNOTATION_BYTES
from .sample import make_record, parse_int, parse_number

INFO_CSV = "info.csv"
IMAGES = "images"
FLAG_VALUES = (0, 1)


def read_csv_rows(path: Path, problems: Problems | None) -> list[tuple[int, dict[str, str]]]:
    """(line number, column -> text) of each row of an in-lab-format CSV; header checked.

    Read within MAX_ANNOTATION_BYTES / MAX_LINE_BYTES (files.py); a line that is not UTF-8,
    a field over the csv module's limit or a wrong number of columns is reported for its line.
    """
    try:
        handle = open_checked(path, MAX_ANNOTATION_BYTES)
    except DataFormatError as error:
        report(error, problems)
        return []
    with handle:
        current = [0]

        def lines():
            for number, text in lines_of(handle, path, problems):
                current[0] = number
                yield text

        reader = csv.reader(lines())
        rows, header = [], None
        while True:
            try:
                fields = next(reader)
            except StopIteration:
                break
            except csv.Error as error:
                report(DataFormatError(path, current[0], f"malformed CSV: {error}"), problems)
                continue
            line = current[0]
            if header is None:
                if line != 1:  # line 1 was unreadable (already reported)
                    return []
                header = fields
                missing = [c for c in INLAB_COLUMNS if c not in header]
                if missing:
                    more = " ..." if len(missing) > 5 else ""
                    report(DataFormatError(path, 1, f"header lacks columns {missing[:5]}{more}"),
                           problems)  # fmt: skip
                    return []
                continue
            if not fields:
                continue
            if len(fields) != len(header):
                msg = f"expected {len(header)} columns, got {len(fields)}"
                report(DataFormatError(path, line, msg), problems)
                continue
            rows.append((line, dict(zip(header, fields, strict=True))))
    if header is None:
        report(DataFormatError(path, 1, "empty file (no header)"), problems)
    return rows


def _flags(row, columns, path, line) -> np.ndarray:
    values = [parse_int(row[c], path, line, c) for c in columns]
    for value, column in zip(values, columns, strict=True):
        if value not in FLAG_VALUES:
            msg = f"column {column}: expected 0 or 1, got {quoted(row[column])}"
            raise DataFormatError(path, line, msg)
    return np.array(values, dtype=bool)


def parse_landmark_columns(row, path: Path, line: int):
    """(landmarks (8, 2), visible (8,), in_picture (8,)) of an in-lab-format row."""
    xs = [parse_number(row[c], path, line, c) for c in INLAB_LANDMARK_X]
    ys = [parse_number(row[c], path, line, c) for c in INLAB_LANDMARK_Y]
    visible = _flags(row, INLAB_VIS_COLUMNS, path, line)
    in_picture = _flags(row, INLAB_IN_PIC_COLUMNS, path, line)
    return np.stack([xs, ys], axis=1), visible, in_picture


def parse_category(row, path: Path, line: int) -> int:
    """0-based category of a row; the label must agree with category_name."""
    label = parse_int(row["category_label"], path, line, "category_label")
    name = row["category_name"]
    if name not in CATEGORY_INDEX:
        raise DataFormatError(path, line, f"unknown category_name {quoted(name)}")
    if not 0 <= label < len(CATEGORY_NAMES) or CATEGORY_INDEX[name] != label:
        msg = (f"category_label {quoted(row['category_label'])} does not match category_name "
               f"{quoted(name)}")  # fmt: skip
        raise DataFormatError(path, line, msg)
    return label


def read_inlab(
    root: str | Path, split: str | None = None, *, problems: Problems | None = None
) -> list[dict]:
    """Records of the split ("train", "val", "test"; None = all) of an in-lab root.

    Raises DataFormatError (file:line: message) at the first problem unless ``problems`` is
    given (then every problem is recorded and bad rows skipped).
    """
    root = Path(root)
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}")
    if not root.is_dir():
        raise ValueError(f"root must be a directory, got {str(root)!r}")
    path = root / INFO_CSV
    records, first, guard = [], {}, RootGuard(root)
    for line, row in read_csv_rows(path, problems):
        try:
            name = row["image_name"]
            if name in first:
                raise duplicate(path, line, name, first[name])
            first[name] = line
            record = _record(root, path, line, row, guard)
        except DataFormatError as error:
            report(error, problems)
            continue
        if split is None or row["evaluation_status"] == split:
            records.append(record)
    return records


def _record(root: Path, path: Path, line: int, row: dict[str, str], guard: RootGuard) -> dict:
    status = row["evaluation_status"]
    if status not in SPLITS:
        msg = f"evaluation_status must be one of {SPLITS}, got {quoted(status)}"
        raise DataFormatError(path, line, msg)
    category = parse_category(row, path, line)
    kind = parse_int(row["category_type"], path, line, "category_type") + INLAB_TYPE_OFFSET
    if kind not in (1, 2, 3):
        raise DataFormatError(path, line, f"category_type must be 0, 1 or 2, got {kind - 1}")
    bbox = np.array([parse_number(row[c], path, line, c) for c in INLAB_BBOX_COLUMNS])
    if bbox[2] < bbox[0] or bbox[3] < bbox[1]:
        raise DataFormatError(path, line, f"bbox has x_2 < x_1 or y_2 < y_1: {bbox.tolist()}")
    landmarks, visible, in_picture = parse_landmark_columns(row, path, line)
    attributes = _flags(row, INLAB_ATTR_COLUMNS, path, line)
    image = root / IMAGES / row["image_name"]
    outside = guard.problem(image)
    if outside is not None:
        raise DataFormatError(path, line, f"image {quoted(row['image_name'])} {outside}")
    if not image.is_file():
        raise DataFormatError(path, line, f"image missing: {image}")
    return make_record(
        path=str(image),
        bbox=bbox,
        landmarks=landmarks,
        visible=visible,
        in_picture=in_picture,
        clothes_type=kind,
        category=category,
        category_set=category_set_mask([category]),
        attributes=attributes.astype(np.int8),
        sources={"bbox": (str(path), line), "landmarks": (str(path), line)},
    )
