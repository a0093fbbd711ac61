"""The ablation grid end to end on tiny settings (fashionnet.experiment.ablation): outputs,
their schema, resuming, the settings guard of the output folder, the warp summary."""

from __future__ import annotations

import dataclasses
import json

import cv2
import pytest

import elasticwarp
from fashionnet.data.labels import LANDMARK_NAMES
from fashionnet.experiment import ablation as ex
from fashionnet.experiment.cells import CELL_JSON, OVERLAYS_DIR
from fashionnet.experiment.grid import INLAB_CLASSES
from fashionnet.experiment.settings import QUICK
from fashionnet.experiment.summary import LAYOUT_SETTING
from fashionnet.metrics import LANDMARK_TITLES

TINY = dataclasses.replace(
    QUICK,
    synthetic_n=16,
    robotic_n=8,
    held_n=8,
    synthetic_size=64,
    input_size=32,
    width=0.125,
    batch_size=8,
    epochs1=1,
    epochs2=1,
    overlays=1,
)
CELLS = ["baseline-R+EW-s0", "paper-R+EW-s0"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def ablation(tmp_path_factory, shared_data):
    """One tiny grid (2 settings x 1 seed, the cells in 2 processes) and its rerun, tested on
    the in-lab sample too when it is there."""
    root = tmp_path_factory.mktemp("ablation")
    inlab = shared_data / "inlab-sample"
    inlab = inlab if (inlab / "info.csv").is_file() else None
    kwargs = dict(
        models=["baseline", "paper"],
        augs=["R+EW"],
        seeds=[0],
        inlab=inlab,
        use_default_inlab=False,
        cache_dir=root / "cache",
        device="cpu",
        progress=False,
        echo=lambda line: None,
    )
    first = ex.run_ablation(root / "out", TINY, jobs=2, **kwargs)
    stamps = {name: (root / "out" / "runs" / name / CELL_JSON).stat().st_mtime_ns for name in CELLS}
    second = ex.run_ablation(root / "out", TINY, jobs=1, **kwargs)
    return first, second, stamps, inlab


def test_grid_trains_every_cell_then_rerun_skips_them(ablation):
    first, second, stamps, _ = ablation
    assert sorted(first.trained) == CELLS and first.skipped == []
    assert second.trained == [] and second.skipped == CELLS
    for name, stamp in stamps.items():
        assert (first.out_dir / "runs" / name / CELL_JSON).stat().st_mtime_ns == stamp
    assert second.report["cells"] == first.report["cells"]


def test_json_schema(ablation):
    first, _, _, inlab = ablation
    report = json.loads((first.out_dir / ex.ABLATION_JSON).read_text(encoding="utf-8"))
    assert report["schema_version"] == ex.SCHEMA_VERSION
    assert report["settings"] == TINY.to_dict()
    assert report["grid"] == CELLS and report["seeds"] == [0]
    assert report["warp"]["peak_relative"] == pytest.approx(24.867959858 / 224, rel=1e-6)
    assert {"cpu", "cpus", "torch", "device"} <= set(report["machine"])
    assert report["timing"]["wall_seconds"] > 0
    assert [c["name"] for c in report["cells"]] == CELLS
    for cell in report["cells"]:
        for name in ("upright_test", "robotic", "held"):
            metrics = cell[name]
            assert set(metrics["ne"]) == {*LANDMARK_NAMES, "mean"}
            assert 0 <= metrics["top1"] <= metrics["top3"] <= 1
        assert cell["robotic"]["n_images"] == TINY.robotic_n
        assert cell["held"]["n_images"] == TINY.held_n
        if inlab is None:
            assert cell["inlab"] is None
        else:
            assert cell["inlab"]["n_images"] == 10
            assert set(cell["inlab"]["masked_classes"]) >= set(INLAB_CLASSES)
    assert list(report["summary"]) == ["baseline-R+EW", "paper-R+EW", LAYOUT_SETTING]
    cells = report["summary"].values()
    for entry, cell in zip(list(cells)[:-1], report["cells"], strict=True):
        stat = entry["robotic"]["ne"]["mean"]
        assert stat == {"mean": cell["robotic"]["ne"]["mean"], "std": None,
                        "values": [cell["robotic"]["ne"]["mean"]]}  # fmt: skip
        assert entry["robotic"]["top1"]["mean"] == cell["robotic"]["top1"]


def test_mean_layout_row(ablation):
    """The ablation's own layout row equals the one each cell's training run scored on its
    upright test split (two code paths: testsets.layout_scores and train's evaluation), and it
    is scored on every test set."""
    first, _, _, inlab = ablation
    layout = first.report["mean_layout"]
    assert set(layout) == {"upright_test", "robotic", "held"} | ({"inlab"} if inlab else set())
    n_train = round(TINY.synthetic_n * 0.8)
    for cell in first.report["cells"]:
        trained = cell["upright_test"]["mean_layout"]
        assert layout["upright_test"]["ne"] == trained["ne"]
        assert layout["upright_test"]["top1"] == trained["top1"]
        assert trained["n_train"] == layout["upright_test"]["n_train"] == n_train
    entry = first.report["summary"][LAYOUT_SETTING]
    assert entry["label"] == "Mean layout (train)" and entry["seeds"] == []
    assert entry["held"]["ne"]["mean"]["mean"] == layout["held"]["ne"]["mean"]
    assert entry["held"]["n_images"] == TINY.held_n


def _table_rows(text: str, header_start: str) -> list[list[str]]:
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def test_markdown_tables_in_the_papers_layout(ablation):
    first, _, _, inlab = ablation
    text = (first.out_dir / ex.ABLATION_MD).read_text(encoding="utf-8")
    assert "## Synthetic robotic test set (8 images)" in text
    header = "| Method (trained on synthetic upright) |"
    rows = _table_rows(text.split("## Synthetic robotic test set")[1], header)
    assert rows[0][1:] == [*LANDMARK_TITLES, "Avg."]
    assert [r[0] for r in rows[2:]] == ["Liu & Lu R & EW", "Ours R & EW", "Mean layout (train)"]
    robotic = {c["name"]: c["robotic"] for c in first.report["cells"]}
    assert rows[2][-1] == f"{robotic['baseline-R+EW-s0']['ne']['mean']:.4f}"
    assert rows[3][-1] == f"{robotic['paper-R+EW-s0']['ne']['mean']:.4f}"
    assert rows[4][-1] == f"{first.report['mean_layout']['robotic']['ne']['mean']:.4f}"
    assert "## Synthetic held test set (robot-lab scenes) (8 images)" in text
    assert "A network number is only worth reading where it beats this row" in text
    if inlab is None:
        assert "## In-lab images" not in text
        assert "in-lab test skipped" in text
    else:
        section = text.split("## In-lab images")[1]
        per_class = _table_rows(section, "| Method | Hoodie top-1 | Jacket top-1 |")
        assert per_class[0] == ["Method", *(f"{c} top-1" for c in INLAB_CLASSES),
                                "Overall top-1"]  # fmt: skip
        assert per_class[2][1] == "n/a"  # the sample has no hoodie
        assert len(per_class) == 5


def test_figures_are_written(ablation):
    first, _, _, inlab = ablation
    chart = first.out_dir / ex.ABLATION_PNG
    assert chart.read_bytes()[:8] == PNG_SIGNATURE
    height, width = cv2.imread(str(chart)).shape[:2]
    assert width > 500 and height > 200
    overlays = sorted(p.name for p in (first.out_dir / OVERLAYS_DIR).glob("*.png"))
    sets = ["held", "inlab", "robotic"] if inlab is not None else ["held", "robotic"]
    assert overlays == sorted(f"{cell}-{s}-0.png" for cell in CELLS for s in sets)


def test_other_settings_in_the_same_folder_are_refused(ablation):
    first, _, _, _ = ablation
    other = dataclasses.replace(TINY, epochs1=2)
    with pytest.raises(ValueError, match="epochs1: 1 != 2"):
        ex.run_ablation(first.out_dir, other, models=["paper"], augs=["none"], seeds=[0])


def test_settings_file_guards_the_output_folder(tmp_path):
    ex.check_settings(tmp_path, QUICK)
    ex.check_settings(tmp_path, QUICK)  # same settings: accepted
    with pytest.raises(ValueError, match="lr: 0.003 != 0.01"):
        ex.check_settings(tmp_path, dataclasses.replace(QUICK, lr=0.01))


@pytest.mark.parametrize("size", [32, 64, 224])
def test_warp_summary_keeps_the_papers_relative_displacement(size):
    paper = elasticwarp.peak_displacement(500.0, 40.0) / 224
    summary = ex.warp_summary(size)
    assert summary["peak_relative"] == pytest.approx(paper)
    assert summary["peak_px"] == pytest.approx(paper * size)
