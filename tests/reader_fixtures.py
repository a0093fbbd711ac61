"""Small valid datasets in each reader's format, for the hostile-input tests and the fuzz.

Each writer makes a complete root that every reader accepts with no problem; tests then break
one thing. Images are IMAGE_WIDTH x IMAGE_HEIGHT (JPEG for DeepFashion and in-lab, PNG for
CTU, as the real datasets).
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from fashionnet.data.labels import (
    CATEGORY_INDEX,
    CATEGORY_NAMES,
    INLAB_COLUMNS,
    LANDMARK_SHORT,
    category_type,
)

IMAGE_WIDTH, IMAGE_HEIGHT = 64, 48


def write_image(path: Path, suffix: str | None = None) -> Path:
    """A smooth colour image at ``path`` (format from its suffix)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    y, x = np.mgrid[0:IMAGE_HEIGHT, 0:IMAGE_WIDTH]
    image = np.stack([x * 4, y * 5, (x + y) * 2], axis=-1).astype(np.uint8)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
    return path


def _list(path: Path, header: str, rows: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{len(rows)}\n{header}\n" + "".join(r + "\n" for r in rows))


#: image_name -> (1-based category label, clothes type, (visibility, x, y) per landmark, split)
DF_ROWS = {
    "img/Tee_A/img_00000001.jpg": (
        18, 1, [(0, 10, 5), (0, 20, 5), (1, 3, 9), (2, 0, 0), (0, 12, 40), (0, 22, 40)], "train"
    ),
    "img/Jeans_B/img_00000001.jpg": (
        26, 2, [(0, 30, 4), (0, 40, 4), (0, 31, 44), (0, 41, 44)], "val"
    ),
    "img/Dress_C/img_00000001.jpg": (41, 3, [(0, 5 + i, 5 + i) for i in range(8)], "test"),
}  # fmt: skip
DF_FILES = (
    "Anno/list_category_cloth.txt",
    "Anno/list_category_img.txt",
    "Anno/list_bbox.txt",
    "Anno/list_landmarks.txt",
    "Anno/list_attr_cloth.txt",
    "Anno/list_attr_img.txt",
    "Eval/list_eval_partition.txt",
)


def write_deepfashion(root: Path) -> Path:
    """A DeepFashion root with the three images of DF_ROWS (data rows start on line 3)."""
    for name in DF_ROWS:
        write_image(root / "Img" / name)
    kinds = [category_type(i) for i in range(len(CATEGORY_NAMES))]
    _list(root / DF_FILES[0], "category_name  category_type",
          [f"{c}  {k}" for c, k in zip(CATEGORY_NAMES, kinds, strict=True)])  # fmt: skip
    _list(root / DF_FILES[1], "image_name  category_label",
          [f"{n}  {v[0]}" for n, v in DF_ROWS.items()])  # fmt: skip
    _list(root / DF_FILES[2], "image_name  x_1  y_1  x_2  y_2",
          [f"{n}  2 3 50 40" for n in DF_ROWS])  # fmt: skip
    _list(root / DF_FILES[3], "image_name  clothes_type  variation_type  ...",
          [f"{n}  {kind}  1  " + "  ".join(f"{v} {x} {y}" for v, x, y in triples)
           for n, (_, kind, triples, _) in DF_ROWS.items()])  # fmt: skip
    _list(root / DF_FILES[4], "attribute_name  attribute_type",
          [f"attr {i}  {1 + i % 5}" for i in range(1000)])  # fmt: skip
    attrs = " ".join("1" if i % 7 == 0 else ("0" if i % 11 == 0 else "-1") for i in range(1000))
    _list(root / DF_FILES[5], "image_name  attribute_labels", [f"{n}  {attrs}" for n in DF_ROWS])
    _list(root / DF_FILES[6], "image_name  evaluation_status",
          [f"{n}  {v[3]}" for n, v in DF_ROWS.items()])  # fmt: skip
    return root


def inlab_row(name: str, category: str = "Tee", **overrides: str) -> dict[str, str]:
    """A valid info.csv row (numbers written as floats, as the real file)."""
    index = CATEGORY_INDEX[category]
    row = dict.fromkeys(INLAB_COLUMNS, "0.0")
    row.update(image_name=name, x_1="5.0", y_1="6.0", x_2="50.0", y_2="40.0",
               evaluation_status="test", category_label=f"{index}.0", category_name=category,
               category_type=f"{category_type(index) - 1}.0")  # fmt: skip
    for k, short in enumerate(LANDMARK_SHORT):
        row[f"lm_{short}_x"], row[f"lm_{short}_y"] = f"{10 + k}.0", f"{20 + k}.0"
        row[f"lm_{short}_vis"] = row[f"lm_{short}_in_pic"] = "1.0" if k != 4 else "0.0"
    row["attr_3"] = "1.0"
    row.update(overrides)
    return row


def write_inlab(root: Path, rows: list[dict[str, str]] | None = None) -> Path:
    """An in-lab root: ROOT/info.csv (header on line 1, rows from line 2) + ROOT/images/."""
    rows = rows if rows is not None else [inlab_row("a.jpg", "Tank"), inlab_row("b.jpg", "Jeans")]
    (root / "images").mkdir(parents=True, exist_ok=True)
    with (root / "info.csv").open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(INLAB_COLUMNS)
        for row in rows:
            writer.writerow([row[c] for c in INLAB_COLUMNS])
    for row in rows:
        if not (root / "images" / row["image_name"]).exists():
            write_image(root / "images" / row["image_name"])
    return root


CTU_YAML = """path_c: {image}
path_d: cloD00001.png
type: {kind}
shape: flat
poly_c:
- [10.0, 20.0]
- [30.0, 22.0]
- [20.0, 40.0]
moves: []
"""
CTU_ITEMS = {"a": "hoody", "b": "pants"}


def write_ctu(root: Path, items: dict[str, str] = CTU_ITEMS) -> Path:
    """A CTU root: one YAML (type on line 3, poly_c from line 5) + one PNG per item."""
    root.mkdir(parents=True, exist_ok=True)
    for stem, kind in items.items():
        (root / f"{stem}.yaml").write_text(CTU_YAML.format(image=f"{stem}.png", kind=kind))
        write_image(root / f"{stem}.png")
    return root
