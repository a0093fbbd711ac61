"""The "mean layout" baseline that evaluation prints beside the network.

A network's landmark numbers are only worth reading where they beat a fixed layout. The
baseline puts every landmark slot at its mean bbox-relative position over the TRAINING split
(never a test set), and scores categories and attributes by their training frequencies (the
most frequent allowed training class first; ties go to the lower class index). It is scored
by the same code as the network (``evaluate.run_evaluation``), on the same samples, masks and
symmetric option.

Bbox-relative positions use the crop of evaluation (``transforms.BBoxCrop`` with margin 0,
then a resize to the input side S): a landmark at image x in a crop window starting at x0,
w px wide, lands at input pixel (x - x0 + 0.5) * S / w - 0.5, so its relative position is
u = (x - x0 + 0.5) / w and the baseline predicts u * S - 0.5 at any input size. The mean of
a slot is taken over the training samples where it is visible and inside the window; a slot
never seen there is predicted at the box centre (u = 0.5).

Training stores the layout in its checkpoints (key ``mean_layout``, :meth:`MeanLayout.to_state`);
for a checkpoint without it, :func:`layout_for_checkpoint` recomputes it from the training
split of the checkpoint's config (deterministic: the same records give the same layout).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet import config as cfg
from fashionnet import distributed as dist
from fashionnet import metrics as m
from fashionnet.data.labels import LANDMARK_NAMES, NUM_ATTRIBUTES, NUM_CATEGORIES
from fashionnet.inputs import data_format, open_split, resolve_data_root
from fashionnet.transforms import BBoxCrop

STATE_KEY = "mean_layout"
LABEL = "Mean layout (train)"
UNSEEN_POSITION = 0.5
#: How to read the baseline row (printed under the tables).
NOTE = (
    "Mean layout (train): every landmark at its mean bbox-relative position over the "
    "{n_train} training images, categories and attributes ranked by their training "
    "frequency; no image is looked at. A network number is only worth reading where it "
    "beats this row (lower NE, higher accuracy)."
)


@dataclass(frozen=True)
class MeanLayout:
    """Mean bbox-relative landmark positions and label frequencies of a training split.

    ``positions`` (8, 2) float64 relative (u, v) in [0, 1] per slot; ``counts`` (8,) visible
    training instances per slot; ``category_counts`` (50,) training samples per class;
    ``attribute_rates`` (1000,) fraction of attribute-labelled training samples with each
    attribute; ``n_train`` the training samples.
    """

    positions: np.ndarray
    counts: np.ndarray
    category_counts: np.ndarray
    attribute_rates: np.ndarray
    n_train: int

    @classmethod
    def from_records(cls, records: Sequence[dict]) -> MeanLayout:
        """The layout of training ``records`` (reader records or samples: landmarks, visible,
        bbox, category, attributes); ValueError when there are none."""
        if len(records) == 0:
            raise ValueError("records must hold at least one training sample, got none")
        crop = BBoxCrop()
        total = np.zeros((len(LANDMARK_NAMES), 2))
        counts = np.zeros(len(LANDMARK_NAMES), dtype=np.int64)
        categories = np.zeros(NUM_CATEGORIES, dtype=np.int64)
        attributes = np.zeros(NUM_ATTRIBUTES)
        labelled = 0
        for record in records:
            x0, y0, width, height = crop.window(record["bbox"])
            relative = (np.asarray(record["landmarks"], dtype=np.float64) - (x0, y0) + 0.5) / (
                width,
                height,
            )
            with np.errstate(invalid="ignore"):
                inside = np.isfinite(relative).all(axis=1) & (relative >= 0).all(axis=1)
                inside &= (relative <= 1).all(axis=1)
            use = np.asarray(record["visible"], dtype=bool) & inside
            total[use] += relative[use]
            counts += use
            if record["category"] >= 0:
                categories[record["category"]] += 1
            labels = np.asarray(record["attributes"])
            if (labels >= 0).all():
                attributes += labels > 0
                labelled += 1
        positions = np.full_like(total, UNSEEN_POSITION)
        seen = counts > 0
        positions[seen] = total[seen] / counts[seen, None]
        rates = attributes / labelled if labelled else attributes
        return cls(positions, counts, categories, rates, len(records))

    def to_state(self) -> dict[str, Any]:
        """Plain lists (what a checkpoint stores under ``mean_layout``)."""
        return {
            "positions": self.positions.tolist(),
            "counts": self.counts.tolist(),
            "category_counts": self.category_counts.tolist(),
            "attribute_rates": self.attribute_rates.tolist(),
            "n_train": self.n_train,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> MeanLayout:
        return cls(
            np.asarray(state["positions"], dtype=np.float64).reshape(len(LANDMARK_NAMES), 2),
            np.asarray(state["counts"], dtype=np.int64),
            np.asarray(state["category_counts"], dtype=np.int64),
            np.asarray(state["attribute_rates"], dtype=np.float64),
            int(state["n_train"]),
        )


class MeanLayoutPredictor:
    """A stand-in for a FashionNet in ``evaluate.run_evaluation``: the same prediction for
    every image (``predict(images)``: landmarks at the layout, category and attribute scores
    by training frequency)."""

    def __init__(self, layout: MeanLayout, input_size: int) -> None:
        self.input_size = int(input_size)
        self.landmarks = torch.from_numpy(layout.positions) * self.input_size - 0.5
        counts = torch.from_numpy(layout.category_counts).double()
        # Add-one frequencies, nudged so that equal counts rank the lower class index first.
        ties = torch.arange(NUM_CATEGORIES, dtype=torch.float64) / (2 * NUM_CATEGORIES)
        scores = counts + 1 - ties
        self.category = (scores / scores.sum()).float()
        self.attributes = torch.from_numpy(layout.attribute_rates).float()

    def predict(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        batch = images.shape[0]

        def repeat(value: torch.Tensor) -> torch.Tensor:
            return value.to(images.device).expand(batch, *value.shape)

        return {
            "landmarks": repeat(self.landmarks),
            "category_probs": repeat(self.category),
            "attribute_probs": repeat(self.attributes),
        }


def training_layout(config: cfg.Config) -> MeanLayout:
    """The layout of the training split of ``config``'s data (the synthetic garments are
    generated into the cache first when missing)."""
    ctx = dist.Context(0, 1, 0, torch.device("cpu"))
    root = resolve_data_root(config.data, ctx)
    return MeanLayout.from_records(open_split(root, data_format(config.data), "train").records)


def layout_for_checkpoint(state: dict[str, Any], path: str | Path) -> MeanLayout:
    """The layout stored in a loaded checkpoint, else recomputed from its config's training
    split."""
    if STATE_KEY in state:
        return MeanLayout.from_state(state[STATE_KEY])
    return training_layout(cfg.from_dict(state["config"], where=str(path)))


def _wins(network: float | None, baseline: float | None, lower_is_better: bool) -> bool | None:
    if network is None or baseline is None or math.isnan(network) or math.isnan(baseline):
        return None
    return network < baseline if lower_is_better else network > baseline


def verdict(network: dict[str, Any], baseline: dict[str, Any]) -> str:
    """One line: on how many landmark slots, and on top-1, the network beats the baseline."""
    slots = [_wins(network["ne"][n], baseline["ne"][n], True) for n in LANDMARK_NAMES]
    scored = [s for s in slots if s is not None]
    top1 = _wins(network["top1"], baseline["top1"], False)
    mean = _wins(network["ne"]["mean"], baseline["ne"]["mean"], True)
    words = {True: "beats", False: "does not beat", None: "cannot be compared with"}
    return (
        f"The network beats the mean layout on {sum(scored)} of {len(scored)} landmarks; "
        f"it {words[mean]} it on the mean NE and {words[top1]} it on top-1."
    )


def comparison_report(
    network: dict[str, Any],
    label: str,
    baseline: dict[str, Any],
    n_train: int,
    fmt: str = "markdown",
) -> str:
    """The report's three tables with the mean-layout row under the network's, the note on
    reading it and the verdict line."""
    render = m.markdown if fmt == "markdown" else m.plain
    parts = []
    for title, table in (
        ("Landmarks (normalised error)", m.landmark_table),
        ("Categories (accuracy %, per class)", m.category_table),
        ("Summary", m.summary_table),
    ):
        rows = table(network, label)
        rows.append(table(baseline, LABEL)[1])
        parts.append((title, rows))
    prefix = "### " if fmt == "markdown" else ""
    text = "\n\n".join(f"{prefix}{title}\n\n{render(rows)}" for title, rows in parts)
    note = textwrap.fill(f"{NOTE.format(n_train=n_train)} {verdict(network, baseline)}", 100)
    return f"{text}\n\n{note}\n"
