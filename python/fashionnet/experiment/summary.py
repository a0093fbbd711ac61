"""Mean and sample standard deviation over seeds of every setting's metrics, per test set."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fashionnet import baselines
from fashionnet.data.labels import LANDMARK_NAMES
from fashionnet.experiment.grid import MODELS, PAPER_AUG_ORDER, TEST_SETS, setting_label

#: The summary key of the mean-layout baseline row.
LAYOUT_SETTING = "mean-layout"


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


def layout_entry(metrics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The summary entry of the mean-layout baseline from its metrics per test set (one
    value: it is not trained, so it has no seeds)."""
    entry: dict[str, Any] = {"model": None, "aug": None, "label": baselines.LABEL, "seeds": []}
    for name in TEST_SETS:
        entry[name] = summarize_set([metrics[name]]) if name in metrics else None
    return entry
