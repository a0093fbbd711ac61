"""``fashionnet experiment ablation``: the paper's ablation ({baseline, paper} x {none, R, EW,
R+EW} x seeds) at a size that runs on a CPU (issue 6).

Every cell trains on synthetic "upright" garments (catalogue-like; validation on upright too)
and is tested on synthetic "robotic" garments (any orientation, crumpled, clutter, robot-arm
occluders; drawn with a different seed, so no garment is shared with training) and on an
in-lab-format folder (the paper's robot images). This mirrors the paper's "trained on
DeepFashion, tested on CTU / in-lab" tables.

Output folder DIR:

    settings.json            sizes of the grid (a rerun with other sizes is refused)
    runs/<model>-<aug>-s<seed>/   one training run each (fashionnet.train layout) + cell.json
    logs/<cell>.log          the training epoch lines of each cell
    ablation.json            every cell's metrics (upright test, robotic, in-lab), the
                             per-setting mean / std over seeds, settings, machine, timing
    ablation.md              the paper's tables (per-landmark NE + Avg.; per-class top-1/top-3)
    ablation.png             mean NE and top-1 per setting, error bars = std over seeds
    overlays/*.png           predictions of the first seed of each setting (paper Fig. 1 style)

A finished cell (its cell.json) is skipped on rerun; an interrupted one resumes from its
``last.pt``. Scores follow SPEC §2.4: NE in coordinates normalised by the network input;
top-k with cross-dataset masking (robotic: the synthetic classes; in-lab: the paper's six
in-lab classes plus any other class present in the folder). Evaluation images are cropped to
their bbox and resized, as in training.

Each cell is a plain ``fashionnet.train`` run: the elastic warp keeps the paper's displacement
relative to the image at the small input (``fashionnet.train.warp_parameters``), and the
landmark branch starts at the targets' background level
(``LandmarkBranch.init_for_targets``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fashionnet import config as cfg
from fashionnet.argtypes import non_negative_int, positive_int
from fashionnet.data.labels import CATEGORY_INDEX, CATEGORY_NAMES, LANDMARK_NAMES
from fashionnet.metrics import LANDMARK_TITLES

MODELS = ("baseline", "paper")
AUGS = ("none", "R", "EW", "R+EW")
#: Row order of the paper's tables: augmentation blocks none, EW, R, R & EW; Liu & Lu first.
PAPER_AUG_ORDER = ("none", "EW", "R", "R+EW")
MODEL_LABELS = {"baseline": "Liu & Lu", "paper": "Ours"}
AUG_LABELS = {"none": "", "R": "R", "EW": "EW", "R+EW": "R & EW"}
#: The paper's in-lab classes, in the column order of its Table inlab_cat.
INLAB_CLASSES = ("Hoodie", "Jacket", "Sweater", "Tank", "Tee", "Jeans")
DEFAULT_INLAB = Path("..") / "shared" / "data" / "inlab-sample"
#: The robotic test garments use data_seed + this, so none repeats a training garment.
ROBOTIC_SEED_OFFSET = 1
EVAL_BATCH = 64
TIMING_STEPS = 2
RUNS_DIR, LOGS_DIR, OVERLAYS_DIR = "runs", "logs", "overlays"
CELL_JSON, SETTINGS_JSON = "cell.json", "settings.json"
ABLATION_JSON, ABLATION_MD, ABLATION_PNG = "ablation.json", "ablation.md", "ablation.png"
SCHEMA_VERSION = 1
TEST_SETS = ("upright_test", "robotic", "inlab")
SET_TITLES = {
    "upright_test": "Synthetic upright test split (in-domain reference)",
    "robotic": "Synthetic robotic test set",
    "inlab": "In-lab images",
}


@dataclass(frozen=True, order=True)
class Cell:
    """One training run of the grid."""

    model: str
    aug: str
    seed: int

    @property
    def setting(self) -> str:
        return f"{self.model}-{self.aug}"

    @property
    def name(self) -> str:
        return f"{self.setting}-s{self.seed}"


@dataclass(frozen=True)
class Settings:
    """Sizes of an ablation grid (everything that changes what a cell computes).

    ``synthetic_n`` upright garments (split 80/10/10 into train/val/test) and ``robotic_n``
    robotic test garments, drawn as ``synthetic_size`` px squares from ``data_seed``. The
    network sees ``input_size`` px crops; ``width`` scales its channels (1 = VGG-16). Adam at
    ``lr`` (x0.8 every ``lr_step`` epochs), ``epochs1`` landmark epochs then up to ``epochs2``
    classification epochs (early stopping after ``patience``); ``heatmap_sigma`` is the target
    Gaussians' sigma in input pixels. ``overlays`` figures per test set and setting.
    """

    synthetic_n: int
    robotic_n: int
    synthetic_size: int
    data_seed: int
    input_size: int
    width: float
    batch_size: int
    lr: float
    lr_step: int
    epochs1: int
    epochs2: int
    patience: int
    heatmap_sigma: float
    overlays: int

    def __post_init__(self) -> None:
        for name in ("robotic_n", "overlays"):
            value = getattr(self, name)
            minimum = 1 if name == "robotic_n" else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
        # the training settings are checked by fashionnet.config
        self.training_config(Cell("paper", "none", 0), Path("."), "auto", 0)

    def training_config(self, cell: Cell, cache_dir: Path, device: str, workers: int):
        """The fashionnet training config of one cell (a ``fashionnet.config.Config``)."""
        return cfg.with_overrides(
            cfg.Config(),
            {
                "data.source": cfg.SYNTHETIC_SOURCE,
                "data.synthetic_n": self.synthetic_n,
                "data.synthetic_style": "upright",
                "data.synthetic_size": self.synthetic_size,
                "data.synthetic_seed": self.data_seed,
                "data.cache_dir": str(cache_dir),
                "model.kind": cell.model,
                "model.width": self.width,
                "model.input_size": self.input_size,
                "model.batch_norm": True,
                "augment.preset": cell.aug,
                "train.seed": cell.seed,
                "train.heatmap_sigma": self.heatmap_sigma,
                "train.batch_size": self.batch_size,
                "train.val_batch_size": EVAL_BATCH,
                "train.lr": self.lr,
                "train.lr_step": self.lr_step,
                "train.epochs1": self.epochs1,
                "train.epochs2": self.epochs2,
                "train.patience": self.patience,
                "train.workers": workers,
                "train.device": device,
            },
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: The default grid, calibrated so that {baseline, paper} x 4 augmentations x DEFAULT_SEEDS
#: trains in about an hour on 2 idle CPU cores with DEFAULT_JOBS (docs/results.md). The
#: heatmap sigma (12.5 % of the input, the paper's is 2.2 %) is what lets an unpretrained
#: landmark branch leave the all-zero heatmap within this budget.
DEFAULT = Settings(
    synthetic_n=4000,
    robotic_n=400,
    synthetic_size=128,
    data_seed=0,
    input_size=64,
    width=0.125,
    batch_size=16,
    lr=3e-3,
    lr_step=5,
    epochs1=10,
    epochs2=4,
    patience=3,
    heatmap_sigma=8.0,
    overlays=2,
)
DEFAULT_SEEDS = (0, 1)
#: ``--quick``: every setting once on a tiny set (a smoke run of the whole pipeline).
QUICK = dataclasses.replace(
    DEFAULT,
    synthetic_n=160,
    robotic_n=40,
    synthetic_size=64,
    input_size=32,
    epochs1=1,
    epochs2=1,
    patience=1,
    heatmap_sigma=4.0,
    overlays=1,
)
QUICK_SEEDS = (0,)
#: Cells trained at once: one per core of a 2-core machine (1 torch thread each).
DEFAULT_JOBS = 2


def setting_label(model: str, aug: str) -> str:
    """The paper's row label, e.g. "Liu & Lu R & EW", "Ours"."""
    return f"{MODEL_LABELS[model]} {AUG_LABELS[aug]}".strip()


def grid(models: Sequence[str], augs: Sequence[str], seeds: Sequence[int]) -> list[Cell]:
    """The cells in the paper's table order (augmentation block, model, seed)."""
    for name, values, known in (("models", models, MODELS), ("augs", augs, AUGS)):
        unknown = [v for v in values if v not in known]
        if not values or unknown:
            raise ValueError(f"{name} must be a non-empty subset of {known}, got {list(values)}")
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if not seeds or bad:
        raise ValueError(f"seeds must be a non-empty list of ints >= 0, got {list(seeds)}")
    return [
        Cell(model, aug, seed)
        for aug in PAPER_AUG_ORDER
        if aug in augs
        for model in MODELS
        if model in models
        for seed in sorted(set(seeds))
    ]


# -- elastic warp at a small input -------------------------------------------------------------


def warp_summary(size: int) -> dict[str, float]:
    """The warp parameters used at ``size`` px (``fashionnet.train.warp_parameters``) and
    their peak displacement (px and relative), checked against the paper's setting with
    ``elasticwarp.peak_displacement``."""
    import elasticwarp
    from fashionnet.inputs import PAPER_EW_ALPHA, PAPER_EW_SIGMA, PAPER_INPUT_SIZE, warp_parameters

    alpha, sigma = warp_parameters(size)
    peak = elasticwarp.peak_displacement(alpha, sigma)
    paper = elasticwarp.peak_displacement(PAPER_EW_ALPHA, PAPER_EW_SIGMA) / PAPER_INPUT_SIZE
    if not math.isclose(peak / size, paper, rel_tol=1e-9):
        raise ValueError(f"warp at {size} px: peak/size {peak / size} != paper's {paper}")
    return {"alpha": alpha, "sigma": sigma, "peak_px": peak, "peak_relative": peak / size}


# -- data ----------------------------------------------------------------------------------------


def default_inlab_candidates() -> list[Path]:
    """Where the default in-lab folder is looked for: ../shared/data/inlab-sample beside the
    current directory, then beside the package's checkout."""
    checkout = Path(__file__).resolve().parents[2]
    return [Path.cwd() / DEFAULT_INLAB, checkout / DEFAULT_INLAB]


def resolve_inlab(inlab: str | Path | None, use_default: bool = True) -> tuple[Path | None, str]:
    """(folder, note): an explicit folder (must exist), else the first default candidate that
    exists, else None and the reason the in-lab test is skipped."""
    if inlab is not None:
        folder = Path(inlab).expanduser()
        if not (folder / "info.csv").is_file():
            raise FileNotFoundError(f"--inlab {str(inlab)!r}: no info.csv in that folder")
        return folder.resolve(), f"in-lab images: {folder.resolve()}"
    if not use_default:
        return None, "in-lab test skipped: disabled (--no-inlab)"
    for folder in default_inlab_candidates():
        if (folder / "info.csv").is_file():
            return folder.resolve(), f"in-lab images: {folder.resolve()}"
    tried = ", ".join(str(p) for p in default_inlab_candidates())
    return None, f"in-lab test skipped: no in-lab folder found (looked for info.csv in {tried})"


def class_mask(names: Sequence[str], records: Sequence[dict]):
    """(50,) bool tensor: the named classes plus every class in the records' category sets."""
    import torch

    mask = np.zeros(len(CATEGORY_NAMES), dtype=bool)
    mask[[CATEGORY_INDEX[n] for n in names]] = True
    for record in records:
        mask |= record["category_set"]
    return torch.from_numpy(mask)


@dataclass
class TestSet:
    """A scored dataset: name, transformed samples, allowed classes (top-k masking)."""

    name: str
    root: Path
    dataset: Any
    allowed: Any


def load_test_sets(
    settings: Settings, cache_dir: Path, inlab: Path | None, echo: Callable[[str], None]
) -> dict[str, TestSet]:
    """Generate (once, cached) the synthetic data and open the robotic and in-lab test sets.
    A malformed default-located in-lab folder is skipped with a printed reason."""
    from fashionnet.data import DataFormatError, open_dataset
    from fashionnet.data.synthetic import CATEGORIES, ensure_synthetic
    from fashionnet.transforms import preset

    transform = preset("none", settings.input_size, heatmap_sigma=None)
    ensure_synthetic(
        cache_dir, settings.synthetic_n, "upright", settings.data_seed, settings.synthetic_size
    )
    robotic_root = ensure_synthetic(
        cache_dir,
        settings.robotic_n,
        "robotic",
        settings.data_seed + ROBOTIC_SEED_OFFSET,
        settings.synthetic_size,
    )
    robotic = open_dataset(robotic_root, "deepfashion", None, transform)
    sets = {"robotic": TestSet("robotic", robotic_root, robotic, class_mask(CATEGORIES, []))}
    if inlab is not None:
        try:
            dataset = open_dataset(inlab, "inlab", None, transform)
        except DataFormatError as error:
            echo(f"in-lab test skipped: {error}")
        else:
            allowed = class_mask(INLAB_CLASSES, dataset.records)
            sets["inlab"] = TestSet("inlab", inlab, dataset, allowed)
    return sets


# -- one cell ------------------------------------------------------------------------------------


def score(model, test_set: TestSet, device) -> dict[str, Any]:
    """Metrics of ``model`` on a test set (SPEC §2.4, masked top-k)."""
    from fashionnet.evaluate import run_evaluation
    from fashionnet.loader import make_loader

    loader = make_loader(test_set.dataset, batch_size=EVAL_BATCH, shuffle=False, seed=0)
    return run_evaluation(model, loader, device, allowed=test_set.allowed)


def write_overlays(model, test_set: TestSet, cell: Cell, out_dir: Path, count: int, device):
    """Prediction overlays on the first ``count`` images of a test set (faint crosses: heatmap
    maximum below fashionnet.predict's visibility threshold); returns the paths."""
    from fashionnet import figures
    from fashionnet.predict import VISIBLE_THRESHOLD

    paths = []
    for index in range(min(count, len(test_set.dataset))):
        sample = test_set.dataset[index]
        prediction = model.predict(sample["image"].unsqueeze(0).to(device))
        probs = prediction["category_probs"][0].cpu()
        probs = probs.masked_fill(~test_set.allowed, 0.0)
        title = (
            f"{setting_label(cell.model, cell.aug)} s{cell.seed}: "
            f"{CATEGORY_NAMES[int(probs.argmax())]} (truth {CATEGORY_NAMES[sample['category']]})"
        )
        path = out_dir / f"{cell.name}-{test_set.name}-{index}.png"
        paths.append(
            figures.prediction_overlay(
                figures.denormalize(sample["image"]),
                prediction["heatmaps"][0].cpu().numpy(),
                prediction["landmarks"][0].cpu().numpy(),
                path,
                visible=(prediction["landmark_scores"][0] > VISIBLE_THRESHOLD).cpu().numpy(),
                title=title,
            )
        )
    return paths


def _file_logger(path: Path) -> Callable[[str], None]:
    path.parent.mkdir(parents=True, exist_ok=True)

    def log(line: str) -> None:
        with path.open("a", encoding="utf-8") as handle:
            handle.write(line + "\n")

    return log


def _write_json(path: Path, data: Any) -> None:
    temp = path.with_name(f".{path.name}.tmp")
    temp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(temp, path)


def _plain_json(metrics: dict[str, Any]) -> dict[str, Any]:
    """A copy made of plain JSON types (NaN refused)."""
    return json.loads(json.dumps(metrics, allow_nan=False))


def run_cell(
    cell: Cell,
    settings: Settings,
    out_dir: Path,
    cache_dir: Path,
    test_sets: dict[str, TestSet],
    *,
    device: str,
    workers: int,
    overlays: bool,
) -> dict[str, Any]:
    """Train (or resume) one cell, score its best checkpoint on every test set, write
    ``cell.json`` and, with ``overlays``, its overlay figures; returns the cell record."""
    from fashionnet import checkpoint as ckpt
    from fashionnet import distributed as dist
    from fashionnet import rundir
    from fashionnet import train as train_module
    from fashionnet.runtime import model_from_checkpoint

    run_dir = out_dir / RUNS_DIR / cell.name
    config = settings.training_config(cell, cache_dir, device, workers)
    resume = (run_dir / rundir.LAST_NAME).is_file()
    if not resume and run_dir.exists():
        shutil.rmtree(run_dir)  # an attempt that stopped before its first checkpoint
    began = time.perf_counter()
    result = train_module.train(
        config,
        run_dir,
        resume=resume,
        progress=False,
        log=_file_logger(out_dir / LOGS_DIR / f"{cell.name}.log"),
        figures=False,
    )
    trained = time.perf_counter()
    best_path = run_dir / rundir.BEST_NAME
    best = ckpt.load(best_path)
    torch_device = dist.resolve_device(device)
    model = model_from_checkpoint(best, best_path).to(torch_device)
    record: dict[str, Any] = {
        "name": cell.name,
        "model": cell.model,
        "aug": cell.aug,
        "seed": cell.seed,
        "resumed": resume,
        "best_stage": int(best["stage"]),
        "best_epoch": int(best["epoch"]),
        "upright_test": _plain_json(result.test_metrics),
    }
    for name in ("robotic", "inlab"):
        record[name] = score(model, test_sets[name], torch_device) if name in test_sets else None
    record["inlab_root"] = str(test_sets["inlab"].root) if "inlab" in test_sets else None
    record["train_seconds"] = round(trained - began, 2)
    record["eval_seconds"] = round(time.perf_counter() - trained, 2)
    if overlays:
        for test_set in test_sets.values():
            write_overlays(
                model, test_set, cell, out_dir / OVERLAYS_DIR, settings.overlays, torch_device
            )
    _write_json(run_dir / CELL_JSON, record)
    return record


def finished_record(cell: Cell, out_dir: Path, inlab_root: Path | None) -> dict | None:
    """The saved record of a finished cell, or None when it must (re)run: missing, unreadable,
    or scored on another in-lab folder."""
    path = out_dir / RUNS_DIR / cell.name / CELL_JSON
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if record.get("inlab_root") != (str(inlab_root) if inlab_root else None):
        return None
    return record


# -- aggregation ---------------------------------------------------------------------------------


def statistic(values: Sequence[float | None]) -> dict[str, Any]:
    """{"mean", "std", "values"} over seeds; None entries are left out; std is the sample
    standard deviation (ddof 1), None with fewer than two values."""
    finite = [float(v) for v in values if v is not None]
    mean = float(np.mean(finite)) if finite else None
    std = float(np.std(finite, ddof=1)) if len(finite) > 1 else None
    return {"mean": mean, "std": std, "values": [None if v is None else float(v) for v in values]}


def summarize_set(metrics: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean / std over seeds of one setting's metrics on one test set."""
    classes = list(dict.fromkeys(name for m in metrics for name in m["per_class"]))
    per_class = {}
    for name in classes:
        rows = [m["per_class"].get(name) for m in metrics]
        per_class[name] = {
            "n": max(r["n"] for r in rows if r),
            "top1": statistic([r["top1"] if r else None for r in rows]),
            "top3": statistic([r["top3"] if r else None for r in rows]),
        }
    return {
        "n_seeds": len(metrics),
        "n_images": metrics[0]["n_images"],
        "ne": {k: statistic([m["ne"][k] for m in metrics]) for k in (*LANDMARK_NAMES, "mean")},
        "top1": statistic([m["top1"] for m in metrics]),
        "top3": statistic([m["top3"] for m in metrics]),
        "per_class": per_class,
    }


def summarize(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{setting: {"model", "aug", "label", "seeds", test set: summary | None}} in table order."""
    summary: dict[str, dict[str, Any]] = {}
    for aug in PAPER_AUG_ORDER:
        for model in MODELS:
            rows = [r for r in records if r["model"] == model and r["aug"] == aug]
            if not rows:
                continue
            entry: dict[str, Any] = {
                "model": model,
                "aug": aug,
                "label": setting_label(model, aug),
                "seeds": [r["seed"] for r in rows],
            }
            for name in TEST_SETS:
                scored = [r[name] for r in rows if r.get(name)]
                entry[name] = summarize_set(scored) if scored else None
            summary[f"{model}-{aug}"] = entry
    return summary


# -- report --------------------------------------------------------------------------------------


def _cell(stat: dict[str, Any] | None, scale: float = 1.0, digits: int = 4) -> str:
    if not stat or stat["mean"] is None:
        return "n/a"
    text = f"{stat['mean'] * scale:.{digits}f}"
    if stat["std"] is not None:
        text += f" ± {stat['std'] * scale:.{digits}f}"
    return text


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def landmark_rows(summary: dict, name: str) -> tuple[list[str], list[list[str]]]:
    """The paper's NE table: one row per setting, 8 landmarks + Avg."""
    header = ["Method (trained on synthetic upright)", *LANDMARK_TITLES, "Avg."]
    rows = []
    for entry in summary.values():
        stats = entry[name]
        if stats:
            ne = stats["ne"]
            rows.append([entry["label"], *(_cell(ne[k]) for k in (*LANDMARK_NAMES, "mean"))])
    return header, rows


def category_rows(
    summary: dict, name: str, classes: Sequence[str], top3: bool
) -> tuple[list[str], list[list[str]]]:
    """Per-class accuracy (%) rows: top-1 (and top-3) per class, then Overall."""
    kinds = ("top1", "top3") if top3 else ("top1",)
    titles = {"top1": "top-1", "top3": "top-3"}
    header = ["Method"]
    for cls in (*classes, "Overall"):
        header += [f"{cls} {titles[k]}" for k in kinds]
    rows = []
    for entry in summary.values():
        stats = entry[name]
        if not stats:
            continue
        row = [entry["label"]]
        for cls in classes:
            values = stats["per_class"].get(cls)
            row += [_cell(values[k] if values else None, 100, 2) for k in kinds]
        row += [_cell(stats[k], 100, 2) for k in kinds]
        rows.append(row)
    return header, rows


def summary_rows(summary: dict) -> tuple[list[str], list[list[str]]]:
    """Mean NE and top-1 / top-3 per setting on every test set."""
    header = ["Method"]
    present = [n for n in TEST_SETS if any(e[n] for e in summary.values())]
    for name in present:
        header += [f"{name} NE", f"{name} top-1 %", f"{name} top-3 %"]
    rows = []
    for entry in summary.values():
        row = [entry["label"]]
        for name in present:
            stats = entry[name]
            row += [
                _cell(stats["ne"]["mean"]) if stats else "n/a",
                _cell(stats["top1"], 100, 2) if stats else "n/a",
                _cell(stats["top3"], 100, 2) if stats else "n/a",
            ]
        rows.append(row)
    return header, rows


def _set_classes(summary: dict, name: str) -> list[str]:
    if name == "inlab":
        present = {c for e in summary.values() if e[name] for c in e[name]["per_class"]}
        extra = sorted(present - set(INLAB_CLASSES), key=CATEGORY_INDEX.get)
        return [*INLAB_CLASSES, *extra]
    seen: dict[str, None] = {}
    for entry in summary.values():
        if entry[name]:
            seen.update(dict.fromkeys(entry[name]["per_class"]))
    return list(seen)


def markdown_report(report: dict[str, Any]) -> str:
    """ablation.md: settings, then per test set the NE table and the category table."""
    summary = report["summary"]
    settings = report["settings"]
    seeds = sorted({s for e in summary.values() for s in e["seeds"]})
    lines = [
        "# Ablation: augmentation and rotation invariance, trained on synthetic upright garments",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Cells: {len(report['cells'])} finished of {len(report['grid'])} "
        f"(seeds {', '.join(map(str, seeds))}); values are mean ± sample std over seeds. "
        f"Wall time of this invocation {report['timing']['wall_seconds'] / 60:.1f} min; "
        f"training time of all finished cells {report['timing']['cell_seconds'] / 60:.1f} min.",
        "",
        f"Sizes: {settings['synthetic_n']} upright garments (80/10/10 train/val/test), "
        f"{settings['robotic_n']} robotic test garments, {settings['synthetic_size']} px "
        f"pictures; input {settings['input_size']} px, width {settings['width']}, "
        "BatchNorm, no pretraining (landmark branch: LandmarkBranch.init_for_targets); "
        f"Adam lr {settings['lr']}, batch {settings['batch_size']}, "
        f"{settings['epochs1']} landmark + up to {settings['epochs2']} category epochs "
        f"(patience {settings['patience']}); heatmap sigma {settings['heatmap_sigma']} px; "
        f"elastic warp alpha {report['warp']['alpha']:.1f}, sigma {report['warp']['sigma']:.2f} "
        f"(peak {report['warp']['peak_relative'] * 100:.1f} % of the input, as the paper's "
        "500 / 40 at 224 px).",
        "",
        f"Machine: {report['machine']['cpu']}, {report['machine']['cpus']} CPUs, torch "
        f"{report['machine']['torch']}, device {report['machine']['device']}.",
        "",
        report["inlab_note"],
        "",
    ]
    missing = [c for c in report["grid"] if c not in {r["name"] for r in report["cells"]}]
    if missing:
        lines += [f"Missing cells (not finished yet): {', '.join(missing)}", ""]
    for name in TEST_SETS:
        if not any(e[name] for e in summary.values()):
            continue
        images = next(e[name]["n_images"] for e in summary.values() if e[name])
        lines += [f"## {SET_TITLES[name]} ({images} images)", ""]
        lines += ["Landmarks, normalised error (lower is better):", ""]
        lines += [_table(*landmark_rows(summary, name)), ""]
        classes = _set_classes(summary, name)
        if name == "inlab":
            lines += ["Category top-1 accuracy % per class (as the paper's Table inlab_cat):", ""]
            lines += [_table(*category_rows(summary, name, classes, top3=False)), ""]
        lines += ["Category accuracy % per class, top-1 and top-3:", ""]
        lines += [_table(*category_rows(summary, name, classes, top3=True)), ""]
    lines += ["## Summary", "", _table(*summary_rows(summary)), ""]
    return "\n".join(lines)


def bar_chart(summary: dict[str, Any], path: Path) -> Path:
    """ablation.png: mean NE and top-1 per setting for each test set (rows); bars = mean over
    seeds, error bars = sample std, dots = single seeds."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    names = [n for n in ("robotic", "inlab") if any(e[n] for e in summary.values())]
    augs = [a for a in PAPER_AUG_ORDER if any(e["aug"] == a for e in summary.values())]
    models = [m for m in MODELS if any(e["model"] == m for e in summary.values())]
    figure, axes = plt.subplots(len(names), 2, figsize=(10, 3.6 * len(names)), squeeze=False)
    width = 0.8 / len(models)
    for row, name in zip(axes, names, strict=True):
        for axis, (key, title, scale) in zip(
            row, (("ne", "mean NE (lower is better)", 1.0), ("top1", "top-1 %", 100.0)), strict=True
        ):
            for m_index, model in enumerate(models):
                offsets = np.arange(len(augs)) + (m_index - (len(models) - 1) / 2) * width
                means, stds = [], []
                for x, aug in zip(offsets, augs, strict=True):
                    stats = (summary.get(f"{model}-{aug}") or {}).get(name)
                    stat = (stats["ne"]["mean"] if key == "ne" else stats[key]) if stats else None
                    mean = stat["mean"] if stat and stat["mean"] is not None else math.nan
                    means.append(mean * scale)
                    stds.append((stat["std"] or 0.0) * scale if stat else 0.0)
                    points = [v * scale for v in (stat["values"] if stat else []) if v is not None]
                    axis.scatter([x] * len(points), points, color="black", s=10, zorder=3)
                axis.bar(offsets, means, width, yerr=stds, capsize=3, label=MODEL_LABELS[model])
            axis.set_xticks(np.arange(len(augs)), [AUG_LABELS[a] or "none" for a in augs])
            axis.set_title(f"{SET_TITLES[name]}: {title}", fontsize=10)
            axis.legend(fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def machine_info(device: str) -> dict[str, Any]:
    """CPU model, CPU count, torch version and threads, the device used."""
    import torch

    from fashionnet import distributed as dist

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "device": str(dist.resolve_device(device)),
    }


# -- the grid ------------------------------------------------------------------------------------


def estimate_seconds(
    settings: Settings,
    cells: Sequence[Cell],
    test_sets: dict[str, TestSet],
    device: str,
    jobs: int = 1,
) -> float:
    """Rough wall time of ``cells`` on this machine: a few timed training steps of each model
    kind at the grid's batch and input size (with the threads one of ``jobs`` processes gets),
    times the steps and images the cells will see. Stage-2 steps are counted as full steps and
    forward passes as a third of one, so the estimate errs long; early stopping shortens it."""
    import torch

    from fashionnet import distributed as dist
    from fashionnet.runtime import build_model

    if not cells:
        return 0.0
    torch_device = dist.resolve_device(device)
    n_train = round(settings.synthetic_n * 0.8)
    n_val = round(settings.synthetic_n * 0.1)
    n_eval = sum(len(s.dataset) for s in test_sets.values()) + settings.synthetic_n - n_train
    epochs = settings.epochs1 + settings.epochs2
    threads = torch.get_num_threads()
    if jobs > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // jobs))
    step_seconds = {}
    try:
        for model_kind in sorted({c.model for c in cells}):
            config = settings.training_config(Cell(model_kind, "none", 0), Path("."), device, 0)
            model = build_model(config.model, settings.heatmap_sigma).to(torch_device)
            optimizer = torch.optim.Adam(model.parameters(), lr=settings.lr)
            size = settings.input_size
            x = torch.randn(settings.batch_size, 3, size, size, device=torch_device)
            timings = []
            for _ in range(TIMING_STEPS + 1):
                began = time.perf_counter()
                outputs = model(x)
                loss = outputs["heatmaps"].mean() + outputs["category"].logsumexp(1).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                timings.append(time.perf_counter() - began)
            step_seconds[model_kind] = float(np.median(timings[1:]))  # the first warms up
    finally:
        torch.set_num_threads(threads)
    total = 0.0
    for cell in cells:
        per_image = step_seconds[cell.model] / settings.batch_size
        total += per_image * (n_train * epochs + (n_val * epochs + n_eval) / 3)
    return total / min(jobs, len(cells))


def _command_line(argv: Sequence[str] | None) -> str:
    args = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["fashionnet", *args]) if args else "fashionnet experiment ablation"


def check_settings(out_dir: Path, settings: Settings) -> None:
    """Record the grid's settings in DIR/settings.json; refuse a folder made with others."""
    path = out_dir / SETTINGS_JSON
    wanted = settings.to_dict()
    if path.is_file():
        saved = json.loads(path.read_text(encoding="utf-8"))
        diff = [f"{k}: {saved.get(k)!r} != {v!r}" for k, v in wanted.items() if saved.get(k) != v]
        if diff:
            raise ValueError(
                f"{str(out_dir)!r} holds an ablation with other settings ({'; '.join(diff)}); "
                "choose another --out"
            )
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(path, wanted)


@dataclass(frozen=True)
class CellJob:
    """Everything a (possibly separate) process needs to run one cell."""

    cell: Cell
    settings: Settings
    out_dir: Path
    cache_dir: Path
    inlab_root: Path | None
    device: str
    workers: int
    overlays: bool

    def run(self, test_sets: dict[str, TestSet]) -> dict[str, Any]:
        return run_cell(
            self.cell,
            self.settings,
            self.out_dir,
            self.cache_dir,
            test_sets,
            device=self.device,
            workers=self.workers,
            overlays=self.overlays,
        )


def _run_in_worker(job: CellJob, threads: int) -> dict[str, Any]:
    """A cell in a worker process: its own torch threads and test sets."""
    import torch

    torch.set_num_threads(threads)
    test_sets = load_test_sets(job.settings, job.cache_dir, job.inlab_root, lambda line: None)
    return job.run(test_sets)


def _run_jobs(
    jobs_list: list[CellJob], jobs: int, test_sets: dict[str, TestSet]
) -> Iterator[dict[str, Any]]:
    """Records of the cells as they finish: in this process (jobs = 1) or in ``jobs``
    spawned processes sharing the CPU cores."""
    if jobs == 1 or len(jobs_list) <= 1:
        for job in jobs_list:
            yield job.run(test_sets)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    threads = max(1, (os.cpu_count() or 1) // jobs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = [pool.submit(_run_in_worker, job, threads) for job in jobs_list]
        for future in as_completed(futures):
            yield future.result()


def _cell_line(record: dict[str, Any]) -> str:
    line = f"{record['name']}: robotic NE {record['robotic']['ne']['mean']:.4f}"
    line += f" top-1 {record['robotic']['top1'] * 100:.1f} %"
    if record["inlab"]:
        line += f"; in-lab NE {record['inlab']['ne']['mean']:.4f}"
        line += f" top-1 {record['inlab']['top1'] * 100:.1f} %"
    return line + f" ({record['train_seconds']:.0f} s)"


@dataclass
class AblationResult:
    """What :func:`run_ablation` wrote and did."""

    out_dir: Path
    report: dict[str, Any]
    trained: list[str]
    skipped: list[str]
    files: list[Path]


def run_ablation(
    out_dir: str | Path,
    settings: Settings = DEFAULT,
    *,
    models: Sequence[str] = MODELS,
    augs: Sequence[str] = AUGS,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    inlab: str | Path | None = None,
    use_default_inlab: bool = True,
    cache_dir: str | Path | None = None,
    device: str = "auto",
    workers: int = 0,
    jobs: int = 1,
    progress: bool = True,
    echo: Callable[[str], None] = print,
    command: str = "fashionnet experiment ablation",
) -> AblationResult:
    """Run (or continue) the grid in ``out_dir`` and write ablation.json / .md / .png.

    ``inlab`` is an in-lab-format folder (must exist); without it the default sample folder
    is used when found (``use_default_inlab``), else the in-lab test is skipped with a printed
    reason. ``cache_dir`` holds the generated synthetic data (default: fashionnet.train's
    cache). Finished cells are skipped; an interrupted cell resumes.
    """
    from tqdm import tqdm

    from fashionnet.inputs import default_cache_dir

    started = time.perf_counter()
    out_dir = Path(out_dir)
    cells = grid(models, augs, seeds)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an int >= 1, got {jobs!r}")
    if device not in cfg.DEVICES:
        raise ValueError(f"device must be one of {cfg.DEVICES}, got {device!r}")
    cache = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()
    check_settings(out_dir, settings)
    inlab_root, inlab_note = resolve_inlab(inlab, use_default_inlab)
    echo(inlab_note)
    test_sets = load_test_sets(settings, cache, inlab_root, echo)
    if inlab_root is not None and "inlab" not in test_sets:
        inlab_root, inlab_note = None, "in-lab test skipped: the folder could not be read"
    records: dict[str, dict[str, Any]] = {}
    for cell in cells:
        record = finished_record(cell, out_dir, inlab_root)
        if record is not None:
            records[cell.name] = record
    pending = [c for c in cells if c.name not in records]
    estimate = estimate_seconds(settings, pending, test_sets, device, jobs)
    echo(
        f"{len(cells)} cells: {len(records)} finished, {len(pending)} to train; "
        f"estimated {estimate / 60:.1f} min on this machine (from timed training steps)"
    )
    first_seed = min(c.seed for c in cells)
    jobs_list = [
        CellJob(cell, settings, out_dir, cache, inlab_root, device, workers,
                overlays=cell.seed == first_seed and settings.overlays > 0)
        for cell in pending
    ]  # fmt: skip
    trained = []
    bar = tqdm(total=len(pending), desc="ablation", unit="cell", disable=not progress)
    for record in _run_jobs(jobs_list, jobs, test_sets):
        records[record["name"]] = record
        trained.append(record["name"])
        bar.update(1)
        if progress:
            bar.write(_cell_line(record))
        else:
            echo(_cell_line(record))
    bar.close()
    finished = [records[c.name] for c in cells if c.name in records]
    report = {
        "schema_version": SCHEMA_VERSION,
        "command": command,
        "settings": settings.to_dict(),
        "warp": warp_summary(settings.input_size),
        "grid": [c.name for c in cells],
        "seeds": sorted({c.seed for c in cells}),
        "machine": machine_info(device),
        "data": {
            "cache_dir": str(cache),
            "robotic_root": str(test_sets["robotic"].root),
            "robotic_images": len(test_sets["robotic"].dataset),
            "inlab_root": str(inlab_root) if inlab_root else None,
            "inlab_images": len(test_sets["inlab"].dataset) if "inlab" in test_sets else 0,
        },
        "inlab_note": inlab_note,
        "timing": {
            "wall_seconds": time.perf_counter() - started,  # a rerun of finished cells: ms
            "estimate_seconds": round(estimate, 2),
            "cell_seconds": round(sum(r["train_seconds"] + r["eval_seconds"] for r in finished), 2),
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
        "cells": finished,
        "summary": summarize(finished),
    }
    _write_json(out_dir / ABLATION_JSON, report)
    (out_dir / ABLATION_MD).write_text(markdown_report(report), encoding="utf-8")
    files = [out_dir / ABLATION_JSON, out_dir / ABLATION_MD]
    files.append(bar_chart(report["summary"], out_dir / ABLATION_PNG))
    skipped = [c.name for c in cells if c.name not in trained]
    return AblationResult(out_dir, report, trained, skipped, files)


# -- command line --------------------------------------------------------------------------------


def _ablation(args: argparse.Namespace) -> int:
    settings = QUICK if args.quick else DEFAULT
    seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    out = args.out or str(Path("runs") / ("ablation-quick" if args.quick else "ablation"))
    result = run_ablation(
        out,
        settings,
        models=args.models,
        augs=args.augs,
        seeds=seeds,
        inlab=args.inlab,
        use_default_inlab=not args.no_inlab,
        cache_dir=args.cache_dir,
        device=args.device,
        workers=args.workers,
        jobs=args.jobs,
        progress=args.progress if args.progress is not None else sys.stderr.isatty(),
        command=_command_line(None),
    )
    print((result.out_dir / ABLATION_MD).read_text(encoding="utf-8"))
    for path in result.files:
        print(f"wrote {path}")
    print(f"overlays: {result.out_dir / OVERLAYS_DIR}")
    return 0


def register(subparsers) -> None:
    """Add ``experiment ablation`` to the fashionnet command line (fashionnet.cli plugin)."""
    experiment = subparsers.add_parser(
        "experiment",
        help="experiments of the paper (ablation)",
        description="Experiments of the paper at a CPU-friendly size.",
    )
    commands = experiment.add_subparsers(dest="experiment", required=True)
    parser = commands.add_parser(
        "ablation",
        help="{baseline, paper} x {none, R, EW, R+EW}: train upright, test robotic + in-lab",
        description="Train on synthetic upright garments, test on synthetic robotic garments "
        "and in-lab images; writes ablation.json, ablation.md, ablation.png and overlays. "
        "Finished cells are skipped on rerun.",
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes, 1 seed (minutes)")
    parser.add_argument("--out", help="output folder (default runs/ablation[-quick])")
    parser.add_argument(
        "--inlab", help="in-lab-format folder (default ../shared/data/inlab-sample)"
    )
    parser.add_argument("--no-inlab", action="store_true", help="skip the in-lab test")
    parser.add_argument(
        "--seeds", type=non_negative_int, nargs="+", help="training seeds (default 0 1; quick 0)"
    )
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument("--augs", nargs="+", choices=AUGS, default=list(AUGS))
    parser.add_argument("--device", choices=cfg.DEVICES, default="auto")
    parser.add_argument("--workers", type=non_negative_int, default=0, help="loader workers")
    parser.add_argument(
        "--jobs", type=positive_int, default=DEFAULT_JOBS, help="cells trained at once"
    )
    parser.add_argument("--cache-dir", help="folder for the generated synthetic data")
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, help="tqdm bar (default: on a tty)"
    )
    parser.set_defaults(func=_ablation)
