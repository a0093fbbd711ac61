"""Training and scoring the cells of the grid: one cell (train or resume, score its best
checkpoint on every test set, overlays, ``cell.json``), several cells in worker processes,
and a timed estimate of how long cells take."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import distributed as dist
from fashionnet import figures, rundir
from fashionnet.data.labels import CATEGORY_NAMES
from fashionnet.experiment.grid import SCORED_SETS, Cell, setting_label
from fashionnet.experiment.settings import Settings
from fashionnet.experiment.testsets import TestSet, load_test_sets, score
from fashionnet.predict import VISIBLE_THRESHOLD
from fashionnet.runtime import build_model, model_from_checkpoint
from fashionnet.train import train

RUNS_DIR, LOGS_DIR, OVERLAYS_DIR = "runs", "logs", "overlays"
CELL_JSON = "cell.json"
#: Training steps timed per model kind by :func:`estimate_seconds` (after one warm-up step).
TIMING_STEPS = 2


def write_overlays(model, test_set: TestSet, cell: Cell, out_dir: Path, count: int, device):
    """Prediction overlays on the first ``count`` images of a test set (faint crosses: heatmap
    maximum below fashionnet.predict's visibility threshold); returns the paths."""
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
    run_dir = out_dir / RUNS_DIR / cell.name
    config = settings.training_config(cell, cache_dir, device, workers)
    resume = (run_dir / rundir.LAST_NAME).is_file()
    if not resume and run_dir.exists():
        shutil.rmtree(run_dir)  # an attempt that stopped before its first checkpoint
    began = time.perf_counter()
    result = train(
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
    for name in SCORED_SETS:
        record[name] = score(model, test_sets[name], torch_device) if name in test_sets else None
    record["inlab_root"] = str(test_sets["inlab"].root) if "inlab" in test_sets else None
    record["train_seconds"] = round(trained - began, 2)
    record["eval_seconds"] = round(time.perf_counter() - trained, 2)
    if overlays:
        for test_set in test_sets.values():
            write_overlays(
                model, test_set, cell, out_dir / OVERLAYS_DIR, settings.overlays, torch_device
            )
    rundir.write_json_atomic(run_dir / CELL_JSON, record)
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
    torch.set_num_threads(threads)
    test_sets = load_test_sets(job.settings, job.cache_dir, job.inlab_root, lambda line: None)
    return job.run(test_sets)


def run_jobs(
    jobs_list: list[CellJob], jobs: int, test_sets: dict[str, TestSet]
) -> Iterator[dict[str, Any]]:
    """Records of the cells as they finish: in this process (jobs = 1) or in ``jobs``
    spawned processes sharing the CPU cores."""
    if jobs == 1 or len(jobs_list) <= 1:
        for job in jobs_list:
            yield job.run(test_sets)
        return
    threads = max(1, (os.cpu_count() or 1) // jobs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = [pool.submit(_run_in_worker, job, threads) for job in jobs_list]
        for future in as_completed(futures):
            yield future.result()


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
