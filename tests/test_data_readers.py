"""Readers on fixture files in the official formats (incl. malformed rows) and on real samples."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from fashionnet.data import DataFormatError, open_dataset, read_ctu, read_deepfashion, read_inlab
from fashionnet.data.check import check_dataset
from fashionnet.data.commands import main
from fashionnet.data.labels import (
    CATEGORY_INDEX,
    CATEGORY_NAMES,
    CTU_CATEGORY_SETS,
    INLAB_COLUMNS,
    category_type,
)

IMAGE_SIZE = (48, 64)  # h, w


def _image(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((*IMAGE_SIZE, 3), 128, np.uint8))


def _list(path: Path, header: str, rows: list[str], count: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(rows) if count is None else count
    path.write_text(f"{n}\n{header}\n" + "".join(r + "\n" for r in rows))


DF_ROWS = {
    # name: (category label 1-based, clothes_type, triples, status)
    "img/Tee_A/img_00000001.jpg": (
        18,
        1,
        [(0, 10, 5), (0, 20, 5), (1, 3, 9), (2, 0, 0), (0, 12, 40), (0, 22, 40)],
        "train",
    ),  # fmt: skip
    "img/Jeans_B/img_00000001.jpg": (
        26,
        2,
        [(0, 30, 4), (0, 40, 4), (0, 31, 44), (0, 41, 44)],
        "val",
    ),  # fmt: skip
    "img/Dress_C/img_00000001.jpg": (41, 3, [(0, i, i) for i in range(8)], "test"),
}


def write_deepfashion(root: Path, *, landmarks_extra: dict | None = None) -> Path:
    """A tiny DeepFashion root in the official layout; landmarks_extra overrides rows."""
    for name in DF_ROWS:
        _image(root / "Img" / name)
    kinds = [category_type(i) for i in range(len(CATEGORY_NAMES))]
    _list(root / "Anno/list_category_cloth.txt", "category_name  category_type",
          [f"{c}  {k}" for c, k in zip(CATEGORY_NAMES, kinds, strict=True)])  # fmt: skip
    _list(root / "Anno/list_category_img.txt", "image_name  category_label",
          [f"{n}  {v[0]}" for n, v in DF_ROWS.items()])  # fmt: skip
    _list(root / "Anno/list_bbox.txt", "image_name  x_1  y_1  x_2  y_2",
          [f"{n}  2 3 50 40" for n in DF_ROWS])  # fmt: skip
    lm_rows = {}
    for n, (_, kind, triples, _) in DF_ROWS.items():
        lm_rows[n] = f"{n}  {kind}  1  " + "  ".join(f"{v} {x} {y}" for v, x, y in triples)
    lm_rows.update(landmarks_extra or {})
    _list(root / "Anno/list_landmarks.txt", "image_name  clothes_type  variation_type  ...",
          list(lm_rows.values()))  # fmt: skip
    _list(root / "Anno/list_attr_cloth.txt", "attribute_name  attribute_type",
          [f"attr with spaces {i}  {1 + i % 5}" for i in range(1000)])  # fmt: skip
    attrs = ["1" if i % 7 == 0 else ("0" if i % 11 == 0 else "-1") for i in range(1000)]
    _list(root / "Anno/list_attr_img.txt", "image_name  attribute_labels",
          [f"{n}  " + " ".join(attrs) for n in DF_ROWS])  # fmt: skip
    _list(root / "Eval/list_eval_partition.txt", "image_name  evaluation_status",
          [f"{n}  {v[3]}" for n, v in DF_ROWS.items()])  # fmt: skip
    return root


def test_deepfashion_reader_slots_visibility_partition(tmp_path):
    root = write_deepfashion(tmp_path)
    train = read_deepfashion(root, "train")
    assert [r["category"] for r in train] == [CATEGORY_INDEX["Tee"]]
    tee = train[0]
    assert tee["clothes_type"] == 1
    np.testing.assert_array_equal(tee["landmarks"][[0, 1, 2, 6, 7]],
                                  [[10, 5], [20, 5], [3, 9], [12, 40], [22, 40]])  # fmt: skip
    # slots 0,1,2,3,6,7 hold codes 0,0,1,2,0,0; waistline slots 4,5 absent
    np.testing.assert_array_equal(tee["visible"], [1, 1, 0, 0, 0, 0, 1, 1])
    np.testing.assert_array_equal(tee["in_picture"], [1, 1, 1, 0, 0, 0, 1, 1])
    np.testing.assert_array_equal(tee["bbox"], [2, 3, 50, 40])
    assert tee["category_set"].sum() == 1 and tee["category_set"][CATEGORY_INDEX["Tee"]]
    jeans = read_deepfashion(root, "val")[0]
    np.testing.assert_array_equal(jeans["visible"], [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(jeans["landmarks"][4:], [[30, 4], [40, 4], [31, 44], [41, 44]])
    dress = read_deepfashion(root, "test")[0]
    np.testing.assert_array_equal(dress["landmarks"][:, 0], np.arange(8))
    assert len(read_deepfashion(root)) == 3


def test_deepfashion_attributes_and_image(tmp_path):
    sample = open_dataset(write_deepfashion(tmp_path), "deepfashion", "train")[0]
    expected = [1.0 if i % 7 == 0 else 0.0 for i in range(1000)]
    np.testing.assert_array_equal(sample["attributes"], expected)
    assert sample["attributes"].dtype == np.float32
    assert sample["image"].shape == (*IMAGE_SIZE, 3) and sample["image"].dtype == np.uint8


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("img/Tee_A/img_00000001.jpg  1  1  0 10 5", "expected 21 columns"),
        ("img/Tee_A/img_00000001.jpg  1  1  0 10 5 0 20 5 0 3 x 2 0 0 0 12 40 0 22 40",
         "not a number: 'x'"),
        ("img/Tee_A/img_00000001.jpg  4  1  0 10 5", "clothes_type must be 1, 2 or 3"),
        ("img/Tee_A/img_00000001.jpg  1  1  5 10 5 0 20 5 0 3 9 2 0 0 0 12 40 0 22 40",
         "landmark_visibility_1 must be 0, 1 or 2"),
    ],
)  # fmt: skip
def test_deepfashion_malformed_landmark_row_names_file_and_line(tmp_path, row, message):
    root = write_deepfashion(tmp_path, landmarks_extra={"img/Tee_A/img_00000001.jpg": row})
    with pytest.raises(DataFormatError, match=message) as info:
        read_deepfashion(root)
    assert info.value.path.endswith("list_landmarks.txt")
    assert info.value.line == 3  # first data row
    assert "list_landmarks.txt:3:" in str(info.value)


def test_deepfashion_unknown_category_and_missing_image(tmp_path):
    root = write_deepfashion(tmp_path)
    path = root / "Anno/list_category_img.txt"
    path.write_text(path.read_text().replace("img_00000001.jpg  26", "img_00000001.jpg  77"))
    with pytest.raises(DataFormatError, match=r"list_category_img.txt:4: unknown category_label"):
        read_deepfashion(root)
    root2 = write_deepfashion(tmp_path / "b")
    (root2 / "Img/img/Dress_C/img_00000001.jpg").unlink()
    with pytest.raises(DataFormatError, match="image missing"):
        read_deepfashion(root2)


def test_deepfashion_bad_count_line(tmp_path):
    root = write_deepfashion(tmp_path)
    _list(root / "Anno/list_bbox.txt", "image_name  x_1  y_1  x_2  y_2",
          [f"{n}  2 3 50 40" for n in DF_ROWS], count=7)  # fmt: skip
    with pytest.raises(DataFormatError, match=r"list_bbox.txt:1: line 1 declares 7 rows"):
        read_deepfashion(root)


def test_check_data_reports_every_problem(tmp_path, capsys):
    root = write_deepfashion(tmp_path)
    bad_lm = "img/Tee_A/img_00000001.jpg  1  1  0 10 5"
    root = write_deepfashion(tmp_path, landmarks_extra={"img/Tee_A/img_00000001.jpg": bad_lm})
    bbox = root / "Anno/list_bbox.txt"
    bbox.write_text(
        bbox.read_text().replace(
            "Jeans_B/img_00000001.jpg  2 3 50 40", "Jeans_B/img_00000001.jpg  2 three 50 40"
        )
    )
    (root / "Img/img/Dress_C/img_00000001.jpg").unlink()
    good, problems = check_dataset(root, "deepfashion")
    text = [str(p) for p in problems]
    assert good == 0 and len(text) == 3, text
    assert any("list_landmarks.txt:3:" in t for t in text)
    assert any("list_bbox.txt:4:" in t and "'three'" in t for t in text)
    assert any("image missing" in t for t in text)
    assert main(["check-data", str(root), "--format", "deepfashion"]) == 1
    out = capsys.readouterr().out
    assert "3 problem(s)" in out and "list_bbox.txt:4:" in out
    assert main(["check-data", str(write_deepfashion(tmp_path / "ok")), "--format",
                 "deepfashion"]) == 0  # fmt: skip


# ---------------------------------------------------------------- in-lab


def _inlab_row(name: str, category: str, **overrides) -> dict:
    index = CATEGORY_INDEX[category]
    row = {c: "0.0" for c in INLAB_COLUMNS}
    row.update(image_name=name, x_1="5.0", y_1="6.0", x_2="50.0", y_2="40.0",
               evaluation_status="test", category_label=f"{index}.0", category_name=category,
               category_type=f"{category_type(index) - 1}.0")  # fmt: skip
    for k, s in enumerate(("lc", "rc", "ls", "rs", "lw", "rw", "lh", "rh")):
        row[f"lm_{s}_x"], row[f"lm_{s}_y"] = f"{10 + k}.0", f"{20 + k}.0"
        row[f"lm_{s}_vis"] = row[f"lm_{s}_in_pic"] = "1.0" if k != 4 else "0.0"
    row["attr_3"] = "1.0"
    row.update(overrides)
    return row


def write_inlab(root: Path, rows: list[dict], raw_lines: list[str] = ()) -> Path:
    (root / "images").mkdir(parents=True, exist_ok=True)
    with (root / "info.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(INLAB_COLUMNS)
        for row in rows:
            writer.writerow([row[c] for c in INLAB_COLUMNS])
    with (root / "info.csv").open("a") as handle:
        for line in raw_lines:
            handle.write(line + "\n")
    for row in rows:
        _image(root / "images" / row["image_name"])
    return root


def test_inlab_reader(tmp_path):
    root = write_inlab(tmp_path, [_inlab_row("a.jpg", "Tank"), _inlab_row("b.jpg", "Jeans")])
    records = read_inlab(root)
    assert [r["category"] for r in records] == [16, 25]
    assert [r["clothes_type"] for r in records] == [1, 2]
    np.testing.assert_array_equal(records[0]["visible"], [1, 1, 1, 1, 0, 1, 1, 1])
    np.testing.assert_array_equal(records[0]["landmarks"][2], [12, 22])
    assert records[0]["attributes"][3] == 1 and records[0]["attributes"].sum() == 1
    assert read_inlab(root, "train") == []


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"x_1": "abc"}, "column x_1: not a number: 'abc'"),
        ({"category_name": "Spacesuit"}, "unknown category_name 'Spacesuit'"),
        ({"category_label": "3.0"}, "does not match category_name"),
        ({"lm_lc_vis": "2.0"}, "lm_lc_vis: expected 0 or 1"),
        ({"evaluation_status": "dev"}, "evaluation_status must be one of"),
    ],
)
def test_inlab_malformed_rows(tmp_path, override, message):
    root = write_inlab(tmp_path, [_inlab_row("a.jpg", "Tee"), _inlab_row("b.jpg", "Tee",
                                                                         **override)])  # fmt: skip
    with pytest.raises(DataFormatError, match=message) as info:
        read_inlab(root)
    assert info.value.line == 3 and info.value.path.endswith("info.csv")


def test_inlab_wrong_column_count_and_missing_image(tmp_path):
    root = write_inlab(tmp_path, [_inlab_row("a.jpg", "Tee")], raw_lines=["x.jpg,1,2"])
    with pytest.raises(DataFormatError, match=r"info.csv:3: expected 1041 columns, got 3"):
        read_inlab(root)
    (root / "images" / "a.jpg").unlink()
    good, problems = check_dataset(root, "inlab")
    assert good == 0 and len(problems) == 2


# ---------------------------------------------------------------- CTU

CTU_YAML = """path_c: {image}
path_d: cloD00001.png
type: {kind}
shape: flat
poly_c:
- [100.0, 200.0]
- [300.0, 220.0]
- [200.0, 400.0]
moves: []
"""


def write_ctu(root: Path, items: dict[str, str]) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for stem, kind in items.items():
        (root / f"{stem}.yaml").write_text(CTU_YAML.format(image=f"{stem}.png", kind=kind))
        cv2.imwrite(str(root / f"{stem}.png"), np.zeros((16, 16, 3), np.uint8))
    return root


def test_ctu_reader_mapping_bbox_towels(tmp_path):
    root = write_ctu(tmp_path, {"a": "hoody", "b": "towel", "c": "pants"})
    records = read_ctu(root)
    assert len(records) == 3
    hoody = records[0]
    assert hoody["category"] == -1 and hoody["clothes_type"] == 1
    assert set(np.flatnonzero(hoody["category_set"])) == set(CTU_CATEGORY_SETS["hoody"])
    assert set(CTU_CATEGORY_SETS["hoody"]) == {CATEGORY_INDEX["Hoodie"], CATEGORY_INDEX["Sweater"]}
    np.testing.assert_allclose(hoody["bbox"], [90, 190, 310, 410])  # extent + 5 % margin
    assert not records[1]["category_set"].any()
    assert [r["path"].endswith(".png") for r in read_ctu(root, drop_towels=True)] == [True] * 2
    assert records[2]["clothes_type"] == 2
    with pytest.raises(ValueError, match="no 'train' split"):
        read_ctu(root, "train")


def test_ctu_landmark_csv(tmp_path):
    root = write_ctu(tmp_path, {"a": "tshirt"})
    write_inlab(tmp_path / "tmp", [_inlab_row("a.png", "Tee")])
    (tmp_path / "tmp" / "info.csv").rename(root / "landmarks.csv")
    record = read_ctu(root)[0]
    np.testing.assert_array_equal(record["landmarks"][0], [10, 20])
    assert record["visible"].sum() == 7


def test_ctu_malformed(tmp_path):
    root = write_ctu(tmp_path, {"a": "spacesuit", "b": "polo", "c": "skirt"})
    (root / "b.yaml").write_text("path_c: b.png\ntype: polo\npoly_c: [[1, 2], [3\n")
    (root / "c.png").unlink()
    with pytest.raises(DataFormatError, match=r"a.yaml:3: unknown category 'spacesuit'"):
        read_ctu(root)
    good, problems = check_dataset(root, "ctu")
    text = [str(p) for p in problems]
    assert good == 0 and len(text) == 3
    assert any("b.yaml" in t and "invalid YAML" in t for t in text)
    assert any("c.yaml:1: image missing" in t for t in text)


def test_ctu_yaml_is_read_safely(tmp_path):
    root = write_ctu(tmp_path, {"a": "polo"})
    (root / "a.yaml").write_text("path_c: !!python/object/apply:os.system ['true']\ntype: polo\n"
                                 "poly_c: [[1, 2], [3, 4]]\n")  # fmt: skip
    with pytest.raises(DataFormatError, match="invalid YAML"):
        read_ctu(root)


# ---------------------------------------------------------------- real samples


def test_real_inlab_sample(inlab_sample):
    dataset = open_dataset(inlab_sample, "inlab")
    assert len(dataset) == 10
    names = {CATEGORY_NAMES[r["category"]] for r in dataset.records}
    assert names == {"Tank", "Tee", "Jeans", "Jacket", "Sweater"}
    sample = dataset[0]
    assert sample["image"].shape == (720, 960, 3)
    for record in dataset.records:
        # absent landmarks are exactly the waistline of upper / collar+sleeve of lower garments
        expected = {1: [1, 1, 1, 1, 0, 0, 1, 1], 2: [0, 0, 0, 0, 1, 1, 1, 1]}
        np.testing.assert_array_equal(record["visible"], expected[record["clothes_type"]])
        assert (record["landmarks"][record["visible"]] >= record["bbox"][:2] - 60).all()
    good, problems = check_dataset(inlab_sample, "inlab", decode=True)
    assert (good, len(problems)) == (10, 0)


def test_real_ctu_sample(ctu_sample):
    dataset = open_dataset(ctu_sample, "ctu")
    assert len(dataset) == 3
    kinds = [Path(r["path"]).name for r in dataset.records]
    assert kinds == ["cloC00023.png", "cloC01158.png", "cloC02321.png"]
    sample = dataset[1]
    assert sample["image"].shape == (1024, 1280, 3)
    polo = CTU_CATEGORY_SETS["polo"]
    assert set(np.flatnonzero(sample["category_set"])) == set(polo)
    x1, y1, x2, y2 = sample["bbox"]
    assert 0 <= x1 < 526 and x2 > 1210 and y1 < 133 and 875 < y2 <= 1023
