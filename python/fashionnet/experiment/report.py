"""The ablation's report: the paper's tables (per-landmark NE, per-class accuracy, summary) in
``ablation.md`` and the bar chart ``ablation.png``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fashionnet import baselines
from fashionnet.data.labels import CATEGORY_INDEX, LANDMARK_NAMES
from fashionnet.experiment.grid import (
    INLAB_CLASSES,
    MODELS,
    PAPER_AUG_ORDER,
    SCORED_SETS,
    SET_TITLES,
    TEST_SETS,
)
from fashionnet.experiment.summary import LAYOUT_SETTING
from fashionnet.metrics import LANDMARK_TITLES
from fashionnet.vocab import MODEL_LABELS, PRESET_LABELS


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
        f"{settings['robotic_n']} robotic test garments, {settings['held_n']} held test "
        f"scenes, {settings['synthetic_size']} px pictures; input {settings['input_size']} px, "
        f"width {settings['width']}, "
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
    layout = report.get("mean_layout")
    if layout:
        n_train = next(iter(layout.values()))["n_train"]
        lines += [baselines.NOTE.format(n_train=n_train), ""]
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

    names = [n for n in SCORED_SETS if any(e[n] for e in summary.values())]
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
            layout = (summary.get(LAYOUT_SETTING) or {}).get(name)
            if layout:
                value = layout["ne"]["mean"]["mean"] if key == "ne" else layout[key]["mean"]
                axis.axhline(value * scale, color="grey", linestyle="--", label=baselines.LABEL)
            axis.set_xticks(np.arange(len(augs)), [PRESET_LABELS[a] or "none" for a in augs])
            axis.set_title(f"{SET_TITLES[name]}: {title}", fontsize=10)
            axis.legend(fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
