"""Sizes of an ablation grid and the bundled presets (``configs/ablation.toml``: [default],
[quick] and the number of cells trained at once)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fashionnet import config as cfg
from fashionnet._checks import check_int, check_int_list
from fashionnet.experiment.grid import Cell
from fashionnet.vocab import SYNTHETIC_SOURCE

CONFIG_NAME = "ablation"
#: Batch size of every evaluation pass (validation, test sets).
EVAL_BATCH = 64


@dataclass(frozen=True)
class Settings:
    """Sizes of an ablation grid (everything that changes what a cell computes).

    ``synthetic_n`` upright garments (split 80/10/10 into train/val/test), ``robotic_n``
    robotic test garments and ``held_n`` held test scenes (robot-lab frames, 4:3), drawn at
    ``synthetic_size`` px (the frame height) from ``data_seed``. The
    network sees ``input_size`` px crops; ``width`` scales its channels (1 = VGG-16). Adam at
    ``lr`` (x0.8 every ``lr_step`` epochs), ``epochs1`` landmark epochs then up to ``epochs2``
    classification epochs (early stopping after ``patience``); ``heatmap_sigma`` is the target
    Gaussians' sigma in input pixels. ``overlays`` figures per test set and setting.
    """

    synthetic_n: int
    robotic_n: int
    held_n: int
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
        check_int("robotic_n", self.robotic_n, 1)
        check_int("held_n", self.held_n, 1)
        check_int("overlays", self.overlays, 0)
        # the training settings are checked by fashionnet.config
        self.training_config(Cell("paper", "none", 0), Path("."), "auto", 0)

    def training_config(self, cell: Cell, cache_dir: Path, device: str, workers: int):
        """The fashionnet training config of one cell (a ``fashionnet.config.Config``)."""
        return cfg.with_overrides(
            cfg.Config(),
            {
                "data.source": SYNTHETIC_SOURCE,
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


@dataclass(frozen=True)
class Preset:
    """A named grid: its settings and training seeds."""

    settings: Settings
    seeds: tuple[int, ...]


_FIELD_TYPES = {f.name: {"int": int, "float": float}[f.type] for f in dataclasses.fields(Settings)}


def preset_from_dict(raw: Any, where: str) -> Preset:
    """A Preset from a TOML table {"seeds": [...], <every Settings field>: value}; ValueError
    naming ``where`` and the key for a missing, unknown or mistyped key."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: must be a table, got {raw!r}")
    known = {"seeds", *_FIELD_TYPES}
    unknown = sorted(set(raw) - known)
    missing = sorted(known - set(raw))
    if unknown or missing:
        raise ValueError(f"{where}: unknown keys {unknown}, missing keys {missing}")
    values = {k: cfg.coerce(k, raw[k], t, where) for k, t in _FIELD_TYPES.items()}
    try:
        seeds = check_int_list("seeds", raw["seeds"], 0)
        settings = Settings(**values)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from error
    return Preset(settings, seeds)


def load_presets(path: Path | None = None) -> tuple[dict[str, Preset], int]:
    """({name: Preset}, jobs) from ``path`` (default: the bundled configs/ablation.toml)."""
    path = cfg.bundled_path(CONFIG_NAME) if path is None else Path(path)
    raw = cfg.read_toml(path)
    try:
        jobs = check_int("jobs", raw.pop("jobs", None), 1)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error
    presets = {name: preset_from_dict(table, f"{path} [{name}]") for name, table in raw.items()}
    return presets, jobs


GRIDS, DEFAULT_JOBS = load_presets()
DEFAULT, DEFAULT_SEEDS = GRIDS["default"].settings, GRIDS["default"].seeds
QUICK, QUICK_SEEDS = GRIDS["quick"].settings, GRIDS["quick"].seeds
