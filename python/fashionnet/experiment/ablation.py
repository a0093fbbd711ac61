"""The whole ablation run: the grid's cells (finished ones skipped, interrupted ones resumed),
then ``ablation.json``, ``ablation.md`` and ``ablation.png`` (see the package docstring)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

import elasticwarp
from fashionnet import distributed as dist
from fashionnet._checks import check_choice, check_int
from fashionnet.experiment.cells import CellJob, estimate_seconds, finished_record, run_jobs
from fashionnet.experiment.grid import AUGS, MODELS, grid
from fashionnet.experiment.report import bar_chart, markdown_report
from fashionnet.experiment.settings import DEFAULT, DEFAULT_SEEDS, Settings
from fashionnet.experiment.summary import LAYOUT_SETTING, layout_entry, summarize
from fashionnet.experiment.testsets import layout_scores, load_test_sets, resolve_inlab
from fashionnet.inputs import default_cache_dir, warp_parameters
from fashionnet.rundir import write_json_atomic, write_text_atomic
from fashionnet.vocab import DEVICES, PAPER_EW_ALPHA, PAPER_EW_SIGMA, PAPER_INPUT_SIZE

SETTINGS_JSON = "settings.json"
ABLATION_JSON, ABLATION_MD, ABLATION_PNG = "ablation.json", "ablation.md", "ablation.png"
SCHEMA_VERSION = 1


def warp_summary(size: int) -> dict[str, float]:
    """The warp parameters used at ``size`` px (``fashionnet.inputs.warp_parameters``) and
    their peak displacement (px and relative), checked against the paper's setting with
    ``elasticwarp.peak_displacement``."""
    alpha, sigma = warp_parameters(size)
    peak = elasticwarp.peak_displacement(alpha, sigma)
    paper = elasticwarp.peak_displacement(PAPER_EW_ALPHA, PAPER_EW_SIGMA) / PAPER_INPUT_SIZE
    if not math.isclose(peak / size, paper, rel_tol=1e-9):
        raise ValueError(f"warp at {size} px: peak/size {peak / size} != paper's {paper}")
    return {"alpha": alpha, "sigma": sigma, "peak_px": peak, "peak_relative": peak / size}


def machine_info(device: str) -> dict[str, Any]:
    """CPU model, CPU count, torch version and threads, the device used."""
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
    write_json_atomic(path, wanted)


def _cell_line(record: dict[str, Any]) -> str:
    line = f"{record['name']}: robotic NE {record['robotic']['ne']['mean']:.4f}"
    line += f" top-1 {record['robotic']['top1'] * 100:.1f} %"
    line += f"; held NE {record['held']['ne']['mean']:.4f}"
    line += f" top-1 {record['held']['top1'] * 100:.1f} %"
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
    reason. ``cache_dir`` holds the generated synthetic data (default:
    ``fashionnet.inputs.default_cache_dir()``). Finished cells are skipped; an interrupted
    cell resumes.
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    cells = grid(models, augs, seeds)
    check_int("jobs", jobs, 1)
    check_choice("device", device, DEVICES)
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
    for record in run_jobs(jobs_list, jobs, test_sets):
        records[record["name"]] = record
        trained.append(record["name"])
        bar.update(1)
        if progress:
            bar.write(_cell_line(record))
        else:
            echo(_cell_line(record))
    bar.close()
    finished = [records[c.name] for c in cells if c.name in records]
    layout = layout_scores(settings, cache, test_sets, dist.resolve_device(device))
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
            "held_root": str(test_sets["held"].root),
            "held_images": len(test_sets["held"].dataset),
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
        "mean_layout": layout,
        "summary": {**summarize(finished), LAYOUT_SETTING: layout_entry(layout)},
    }
    write_json_atomic(out_dir / ABLATION_JSON, report)
    write_text_atomic(out_dir / ABLATION_MD, markdown_report(report))
    files = [out_dir / ABLATION_JSON, out_dir / ABLATION_MD]
    files.append(bar_chart(report["summary"], out_dir / ABLATION_PNG))
    skipped = [c.name for c in cells if c.name not in trained]
    return AblationResult(out_dir, report, trained, skipped, files)
