"""The cells of the ablation grid, its test sets, and their order in the paper's tables."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fashionnet._checks import check_int_list
from fashionnet.vocab import MODEL_LABELS, PRESET_LABELS, PRESETS

#: The model kinds in the paper's row order (Liu & Lu first) and the augmentation presets.
MODELS = ("baseline", "paper")
AUGS = PRESETS
#: Row order of the paper's tables: augmentation blocks none, EW, R, R & EW.
PAPER_AUG_ORDER = ("none", "EW", "R", "R+EW")
#: The test sets of a cell, in report order.
TEST_SETS = ("upright_test", "robotic", "held", "inlab")
#: The sets a cell's best checkpoint is scored on after training (training scores upright_test).
SCORED_SETS = TEST_SETS[1:]
SET_TITLES = {
    "upright_test": "Synthetic upright test split (in-domain reference)",
    "robotic": "Synthetic robotic test set",
    "held": "Synthetic held test set (robot-lab scenes)",
    "inlab": "In-lab images",
}
#: The paper's in-lab classes, in the column order of its Table inlab_cat.
INLAB_CLASSES = ("Hoodie", "Jacket", "Sweater", "Tank", "Tee", "Jeans")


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


def setting_label(model: str, aug: str) -> str:
    """The paper's row label, e.g. "Liu & Lu R & EW", "Ours"."""
    return f"{MODEL_LABELS[model]} {PRESET_LABELS[aug]}".strip()


def grid(models: Sequence[str], augs: Sequence[str], seeds: Sequence[int]) -> list[Cell]:
    """The cells in the paper's table order (augmentation block, model, seed)."""
    for name, values, known in (("models", models, MODELS), ("augs", augs, AUGS)):
        unknown = [v for v in values if v not in known]
        if not values or unknown:
            raise ValueError(f"{name} must be a non-empty subset of {known}, got {list(values)}")
    seeds = check_int_list("seeds", list(seeds), 0)
    return [
        Cell(model, aug, seed)
        for aug in PAPER_AUG_ORDER
        if aug in augs
        for model in MODELS
        if model in models
        for seed in sorted(set(seeds))
    ]
