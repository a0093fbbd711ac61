"""The ablation's test sets (synthetic robotic garments, the in-lab images) and scoring a
model on one of them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet.data import DataFormatError, open_dataset
from fashionnet.data.labels import CATEGORY_INDEX, CATEGORY_NAMES
from fashionnet.data.synthetic import CATEGORIES, ensure_synthetic
from fashionnet.evaluate import run_evaluation
from fashionnet.experiment.grid import INLAB_CLASSES
from fashionnet.experiment.settings import EVAL_BATCH, Settings
from fashionnet.inputs import evaluation_set
from fashionnet.loader import make_loader

DEFAULT_INLAB = Path("..") / "shared" / "data" / "inlab-sample"
#: The robotic test garments use data_seed + this, so none repeats a training garment.
ROBOTIC_SEED_OFFSET = 1
#: python/fashionnet/experiment/testsets.py -> the checkout holding python/.
CHECKOUT = Path(__file__).resolve().parents[3]


def default_inlab_candidates() -> list[Path]:
    """Where the default in-lab folder is looked for: ../shared/data/inlab-sample beside the
    current directory, then beside the package's checkout."""
    return [Path.cwd() / DEFAULT_INLAB, CHECKOUT / DEFAULT_INLAB]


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


def class_mask(names: Sequence[str], records: Sequence[dict]) -> torch.Tensor:
    """(50,) bool tensor: the named classes plus every class in the records' category sets."""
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
    robotic = evaluation_set(open_dataset(robotic_root, "deepfashion"), settings.input_size)
    sets = {"robotic": TestSet("robotic", robotic_root, robotic, class_mask(CATEGORIES, []))}
    if inlab is not None:
        try:
            samples = open_dataset(inlab, "inlab")
        except DataFormatError as error:
            echo(f"in-lab test skipped: {error}")
        else:
            allowed = class_mask(INLAB_CLASSES, samples.records)
            dataset = evaluation_set(samples, settings.input_size)
            sets["inlab"] = TestSet("inlab", inlab, dataset, allowed)
    return sets


def score(model, test_set: TestSet, device) -> dict[str, Any]:
    """Metrics of ``model`` on a test set (SPEC §2.4, masked top-k)."""
    loader = make_loader(test_set.dataset, batch_size=EVAL_BATCH, shuffle=False, seed=0)
    return run_evaluation(model, loader, device, allowed=test_set.allowed)
