"""The ablation's test sets (synthetic robotic garments, synthetic held scenes, the in-lab
images) and scoring a model on one of them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet.baselines import MeanLayout, MeanLayoutPredictor
from fashionnet.data import DataFormatError, open_dataset
from fashionnet.data.labels import CATEGORY_INDEX, CATEGORY_NAMES
from fashionnet.data.synthetic import CATEGORIES, ensure_synthetic
from fashionnet.evaluate import run_evaluation
from fashionnet.experiment.grid import INLAB_CLASSES
from fashionnet.experiment.settings import EVAL_BATCH, Settings
from fashionnet.inputs import evaluation_set, open_split
from fashionnet.loader import make_loader

DEFAULT_INLAB = Path("..") / "shared" / "data" / "inlab-sample"
#: The robotic test garments use data_seed + this, so none repeats a training garment.
ROBOTIC_SEED_OFFSET = 1
#: The held test scenes use data_seed + this (their garments and cloth drapes are their own).
HELD_SEED_OFFSET = 2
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


def upright_root(settings: Settings, cache_dir: Path) -> Path:
    """The cells' training data: the synthetic upright garments (generated once, cached)."""
    return ensure_synthetic(
        cache_dir, settings.synthetic_n, "upright", settings.data_seed, settings.synthetic_size
    )


def load_test_sets(
    settings: Settings, cache_dir: Path, inlab: Path | None, echo: Callable[[str], None]
) -> dict[str, TestSet]:
    """Generate (once, cached) the synthetic data and open the robotic, held and in-lab test
    sets. A malformed default-located in-lab folder is skipped with a printed reason."""
    upright_root(settings, cache_dir)
    robotic_root = ensure_synthetic(
        cache_dir,
        settings.robotic_n,
        "robotic",
        settings.data_seed + ROBOTIC_SEED_OFFSET,
        settings.synthetic_size,
    )
    held_root = ensure_synthetic(
        cache_dir,
        settings.held_n,
        "held",
        settings.data_seed + HELD_SEED_OFFSET,
        settings.synthetic_size,
    )
    sets = {}
    for name, root in (("robotic", robotic_root), ("held", held_root)):
        dataset = evaluation_set(open_dataset(root, "deepfashion"), settings.input_size)
        sets[name] = TestSet(name, root, dataset, class_mask(CATEGORIES, []))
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


def layout_scores(
    settings: Settings, cache_dir: Path, test_sets: dict[str, TestSet], device
) -> dict[str, dict[str, Any]]:
    """Metrics of the training split's mean layout (``fashionnet.baselines``, the same for
    every cell) on the upright test split and on every test set, each with ``n_train``: the
    row a cell must beat."""
    root = upright_root(settings, cache_dir)
    layout = MeanLayout.from_records(open_split(root, "deepfashion", "train").records)
    predictor = MeanLayoutPredictor(layout, settings.input_size)
    test = evaluation_set(open_split(root, "deepfashion", "test"), settings.input_size)
    upright = TestSet("upright_test", root, test, None)
    scores = {s.name: score(predictor, s, device) for s in (upright, *test_sets.values())}
    return {name: {**metrics, "n_train": layout.n_train} for name, metrics in scores.items()}
