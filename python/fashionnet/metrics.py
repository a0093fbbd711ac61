"""Evaluation metrics of SPEC §2.4: normalised landmark error, top-k category accuracy with
cross-dataset class masking, attribute recall@k, per-class accuracy and the paper's tables.

Conventions:

* Landmarks are (x, y) in pixels of the network input (width W, height H). The normalised
  error (NE) of one landmark is the L2 distance between prediction and truth after dividing
  x by W and y by H. NE per landmark slot = mean over the samples where that landmark is
  VISIBLE; the reported mean = unweighted mean of the per-slot values. A slot with no visible
  instance has NE NaN (None in JSON) and is left out of the mean.
* Symmetric scoring (robot views, where left and right are ambiguous): per sample, the
  prediction with its left/right slots swapped is scored instead when that gives a smaller
  mean NE over the sample's visible landmarks.
* Category top-k: logits of classes outside ``allowed`` are set to -inf (cross-dataset masking,
  SPEC §2.4); a sample is right when its top-k contains a class of its ``category_set``.
  Samples whose set is empty (e.g. CTU towels) are not scored.
* Attribute recall@k (DeepFashion's definition, Liu et al. 2016): the sum over images of
  |top-k predicted attributes ∩ positive attributes| divided by the sum over images of
  |positive attributes|. Images without attribute labels (all -1) are not scored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from fashionnet._checks import check_int
from fashionnet.data.labels import (
    CATEGORY_NAMES,
    CTU_CATEGORY_SETS,
    LANDMARK_NAMES,
    LEFT_RIGHT_PAIRS,
    NUM_CATEGORIES,
)

TOPK = (1, 3, 5)
ATTRIBUTE_TOPK = (3, 5)
#: Paper column titles of the landmark slots.
LANDMARK_TITLES = (
    "L.Collar", "R.Collar", "L.Sleeve", "R.Sleeve",
    "L.Waistline", "R.Waistline", "L.Hem", "R.Hem",
)  # fmt: skip
_CTU_NAME_BY_SET = {mask: name for name, mask in CTU_CATEGORY_SETS.items() if mask}
OTHER_GROUP = "other"
DATASET_MASK = "dataset"


def _as_tensor(name: str, value: Any, ndim: int) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch tensor or numpy array, got {type(value).__name__}")
    if value.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(value.shape)}")
    return value.detach().cpu()


def landmark_errors(
    pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor, width: int, height: int
) -> torch.Tensor:
    """Per-sample, per-slot normalised error.

    Args:
        pred, target: (N, K, 2) (x, y) in input pixels.
        visible: (N, K) bool.
        width, height: network input size in pixels.

    Returns:
        (N, K) float64, NaN where the landmark is not visible.
    """
    pred = _as_tensor("pred", pred, 3).double()
    target = _as_tensor("target", target, 3).double()
    visible = _as_tensor("visible", visible, 2).bool()
    if pred.shape != target.shape or pred.shape[-1] != 2:
        raise ValueError(
            f"pred and target must have the same (N, K, 2) shape, got {tuple(pred.shape)} "
            f"and {tuple(target.shape)}"
        )
    if visible.shape != pred.shape[:2]:
        raise ValueError(f"visible must have shape {tuple(pred.shape[:2])}, got {visible.shape}")
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be > 0, got {width!r}, {height!r}")
    scale = torch.tensor([width, height], dtype=torch.float64)
    distance = ((pred - target) / scale).norm(dim=-1)
    return torch.where(visible, distance, torch.full_like(distance, math.nan))


def swap_left_right(landmarks: torch.Tensor) -> torch.Tensor:
    """(N, 8, ...) with the left/right slots of each pair exchanged."""
    order = list(range(landmarks.shape[1]))
    for left, right in LEFT_RIGHT_PAIRS:
        order[left], order[right] = right, left
    return landmarks[:, order]


def topk_hits(
    logits: torch.Tensor,
    category_set: torch.Tensor,
    ks: tuple[int, ...] = TOPK,
    allowed: torch.Tensor | None = None,
) -> torch.Tensor:
    """Whether each sample's masked top-k contains an accepted class (equal logits rank the
    lower class index first, so a constant model is scored deterministically).

    Args:
        logits: (N, C) category scores.
        category_set: (N, C) bool, classes that count as correct.
        ks: the k values.
        allowed: (C,) bool classes a prediction may take (None: all).

    Returns:
        (N, len(ks)) bool.
    """
    logits = _as_tensor("logits", logits, 2).float()
    category_set = _as_tensor("category_set", category_set, 2).bool()
    if category_set.shape != logits.shape:
        raise ValueError(
            f"category_set must have shape {tuple(logits.shape)}, got {tuple(category_set.shape)}"
        )
    if allowed is not None:
        allowed = _as_tensor("allowed", allowed, 1).bool()
        if allowed.shape[0] != logits.shape[1] or not allowed.any():
            raise ValueError(f"allowed must be a non-empty ({logits.shape[1]},) mask")
        logits = logits.masked_fill(~allowed, -math.inf)
    order = logits.argsort(dim=1, descending=True, stable=True)
    hit_at = category_set.gather(1, order)  # (N, C): rank r holds an accepted class
    if allowed is not None:
        hit_at &= allowed[order]
    return torch.stack([hit_at[:, : min(k, logits.shape[1])].any(dim=1) for k in ks], dim=1)


def attribute_hits(
    logits: torch.Tensor, attributes: torch.Tensor, ks: tuple[int, ...] = ATTRIBUTE_TOPK
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per image: |top-k ∩ positives| for each k, and |positives| (equal logits rank the lower
    attribute index first).

    Args:
        logits: (N, A) attribute scores.
        attributes: (N, A) labels 1 (present) / 0 (absent); rows of -1 = unlabelled.

    Returns:
        hits (N, len(ks)) int64 and positives (N,) int64; unlabelled rows count 0 and 0.
    """
    logits = _as_tensor("logits", logits, 2).float()
    attributes = _as_tensor("attributes", attributes, 2)
    if attributes.shape != logits.shape:
        raise ValueError(
            f"attributes must have shape {tuple(logits.shape)}, got {tuple(attributes.shape)}"
        )
    positive = attributes > 0
    order = logits.argsort(dim=1, descending=True, stable=True)
    ranked = positive.gather(1, order)
    hits = torch.stack([ranked[:, :k].sum(dim=1) for k in ks], dim=1)
    return hits.long(), positive.sum(dim=1).long()


def group_name(category: int, category_set: np.ndarray) -> str:
    """The class a sample is reported under in per-class tables: its DeepFashion category
    name, else the CTU type whose mapping equals its set, else "other"."""
    if 0 <= category < NUM_CATEGORIES:
        return CATEGORY_NAMES[category]
    key = frozenset(np.flatnonzero(category_set).tolist())
    return _CTU_NAME_BY_SET.get(key, OTHER_GROUP)


@dataclass
class EvaluationAccumulator:
    """Collects per-sample results over batches, then computes the metrics.

    Args:
        width, height: network input size in pixels (NE normalisation).
        allowed: class mask for top-k: None (no masking), a (C,) bool mask, or "dataset"
            (the union of the ``category_set`` of all samples seen, SPEC §2.4).
        symmetric: also score left/right-swapped landmarks (see module docstring).
    """

    width: int
    height: int
    allowed: Any = None
    symmetric: bool = False
    _ne: list[torch.Tensor] = field(default_factory=list, repr=False)
    _ne_swapped: list[torch.Tensor] = field(default_factory=list, repr=False)
    _logits: list[torch.Tensor] = field(default_factory=list, repr=False)
    _sets: list[torch.Tensor] = field(default_factory=list, repr=False)
    _groups: list[str] = field(default_factory=list, repr=False)
    _attr_hits: list[torch.Tensor] = field(default_factory=list, repr=False)
    _attr_pos: list[torch.Tensor] = field(default_factory=list, repr=False)
    _attr_labelled: list[torch.Tensor] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.allowed, str):
            if self.allowed != DATASET_MASK:
                raise ValueError(f"allowed must be None, a mask or 'dataset', got {self.allowed!r}")
        elif self.allowed is not None:
            self.allowed = _as_tensor("allowed", self.allowed, 1).bool()
        for name in ("width", "height"):
            check_int(name, getattr(self, name), 1)

    def update(
        self,
        landmarks: torch.Tensor,
        category_logits: torch.Tensor,
        attribute_logits: torch.Tensor | None,
        batch: dict[str, Any],
    ) -> None:
        """Add one batch: predictions (landmarks (B, K, 2) input pixels, logits) and the batch
        dict (keys landmarks, visible, category, category_set, attributes)."""
        target = batch["landmarks"]
        visible = batch["visible"]
        self._ne.append(landmark_errors(landmarks, target, visible, self.width, self.height))
        if self.symmetric:
            swapped = swap_left_right(_as_tensor("landmarks", landmarks, 3))
            self._ne_swapped.append(
                landmark_errors(swapped, target, visible, self.width, self.height)
            )
        self._logits.append(_as_tensor("category_logits", category_logits, 2).float())
        sets = _as_tensor("category_set", batch["category_set"], 2).bool()
        self._sets.append(sets)
        categories = _as_tensor("category", batch["category"], 1).tolist()
        self._groups.extend(group_name(c, s) for c, s in zip(categories, sets.numpy(), strict=True))
        if attribute_logits is not None and "attributes" in batch:
            labels = _as_tensor("attributes", batch["attributes"], 2)
            hits, positives = attribute_hits(attribute_logits, labels)
            self._attr_hits.append(hits)
            self._attr_pos.append(positives)
            self._attr_labelled.append((labels >= 0).all(dim=1))

    def state(self) -> dict[str, Any]:
        """Per-sample arrays (for gathering across processes)."""
        cat = _concat
        return {
            "ne": cat(self._ne, (0, len(LANDMARK_NAMES))),
            "ne_swapped": (
                cat(self._ne_swapped, (0, len(LANDMARK_NAMES))) if self.symmetric else None
            ),
            "logits": cat(self._logits, (0, NUM_CATEGORIES), torch.float32),
            "sets": cat(self._sets, (0, NUM_CATEGORIES), torch.bool),
            "groups": list(self._groups),
            "attr_hits": cat(self._attr_hits, (0, len(ATTRIBUTE_TOPK)), torch.long),
            "attr_pos": cat(self._attr_pos, (0,), torch.long),
            "attr_labelled": cat(self._attr_labelled, (0,), torch.bool),
        }

    def merge(self, states: list[dict[str, Any]]) -> None:
        """Replace the collected samples by the concatenation of ``states`` (from
        :meth:`state` of every process, in rank order)."""
        self._ne = [s["ne"] for s in states]
        self._ne_swapped = [s["ne_swapped"] for s in states] if self.symmetric else []
        self._logits = [s["logits"] for s in states]
        self._sets = [s["sets"] for s in states]
        self._groups = [g for s in states for g in s["groups"]]
        self._attr_hits = [s["attr_hits"] for s in states]
        self._attr_pos = [s["attr_pos"] for s in states]
        self._attr_labelled = [s["attr_labelled"] for s in states]

    def compute(self) -> dict[str, Any]:
        """The metrics dict (SPEC §2.5 schema): ne {slot name: float|None, "mean"}, top1/3/5,
        n_images, n_scored, attr_recall@3/@5 (when any image has attribute labels),
        per_class {name: {"n", "top1", "top3"}}, symmetric, masked_classes."""
        state = self.state()
        ne = state["ne"]
        n_images = int(ne.shape[0])
        if self.symmetric and n_images:
            own = _nanmean_rows(ne)
            swapped = _nanmean_rows(state["ne_swapped"])
            use_swapped = swapped < own
            ne = torch.where(use_swapped[:, None], state["ne_swapped"], ne)
        per_slot = _nanmean_columns(ne, len(LANDMARK_NAMES))
        finite = [v for v in per_slot if v is not None]
        result: dict[str, Any] = {
            "ne": {
                **dict(zip(LANDMARK_NAMES, per_slot, strict=True)),
                "mean": float(np.mean(finite)) if finite else None,
            },
            "n_images": n_images,
        }
        sets = state["sets"]
        allowed = self.allowed
        if isinstance(allowed, str):  # DATASET_MASK: the union of the sets seen
            allowed = sets.any(dim=0) if sets.any() else None
        scored = sets.any(dim=1)
        hits = topk_hits(state["logits"], sets, TOPK, allowed)
        for index, k in enumerate(TOPK):
            result[f"top{k}"] = _fraction(hits[scored, index])
        result["n_scored"] = int(scored.sum())
        result["masked_classes"] = (
            None if allowed is None else [CATEGORY_NAMES[i] for i in torch.nonzero(allowed)[:, 0]]
        )
        result["per_class"] = _per_class(state["groups"], scored, hits)
        labelled = state["attr_labelled"]
        if labelled.any():
            positives = int(state["attr_pos"][labelled].sum())
            for index, k in enumerate(ATTRIBUTE_TOPK):
                total = int(state["attr_hits"][labelled, index].sum())
                result[f"attr_recall@{k}"] = total / positives if positives else None
        result["symmetric"] = self.symmetric
        return result


def _concat(parts: list[torch.Tensor], empty_shape: tuple[int, ...], dtype=torch.float64):
    if parts:
        return torch.cat(parts)
    return torch.zeros(empty_shape, dtype=dtype)


def _nanmean_rows(values: torch.Tensor) -> torch.Tensor:
    """Row means over finite entries; rows with none get +inf (never preferred)."""
    finite = torch.isfinite(values)
    total = torch.where(finite, values, torch.zeros_like(values)).sum(dim=1)
    count = finite.sum(dim=1)
    return torch.where(count > 0, total / count.clamp(min=1), torch.full_like(total, math.inf))


def _nanmean_columns(values: torch.Tensor, columns: int) -> list[float | None]:
    if values.numel() == 0:
        return [None] * columns
    finite = torch.isfinite(values)
    total = torch.where(finite, values, torch.zeros_like(values)).sum(dim=0)
    count = finite.sum(dim=0)
    return [
        float(t / c) if c else None for t, c in zip(total.tolist(), count.tolist(), strict=True)
    ]


def _fraction(flags: torch.Tensor) -> float | None:
    return float(flags.float().mean()) if flags.numel() else None


def _per_class(groups: list[str], scored: torch.Tensor, hits: torch.Tensor) -> dict[str, Any]:
    table: dict[str, Any] = {}
    names = np.asarray(groups, dtype=object)
    for name in dict.fromkeys(g for g, s in zip(groups, scored.tolist(), strict=True) if s):
        rows = torch.from_numpy(names == name) & scored
        table[name] = {
            "n": int(rows.sum()),
            "top1": _fraction(hits[rows, 0]),
            "top3": _fraction(hits[rows, 1]),
        }
    return dict(sorted(table.items(), key=lambda item: _group_order(item[0])))


def _group_order(name: str) -> tuple[int, int, str]:
    if name in CATEGORY_NAMES:
        return (0, CATEGORY_NAMES.index(name), name)
    ctu = list(CTU_CATEGORY_SETS)
    return (1, ctu.index(name), name) if name in ctu else (2, 0, name)


def _cell(value: float | None, scale: float = 1.0, digits: int = 4) -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f}"


def landmark_table(metrics: dict[str, Any], label: str = "Model") -> list[list[str]]:
    """Rows of the paper's NE table: header, then one row (8 slots + Avg.)."""
    ne = metrics["ne"]
    return [
        ["Method", *LANDMARK_TITLES, "Avg."],
        [label, *(_cell(ne[name]) for name in LANDMARK_NAMES), _cell(ne["mean"])],
    ]


def category_table(metrics: dict[str, Any], label: str = "Model") -> list[list[str]]:
    """Rows of the paper's per-class table: header, then top-1 / top-3 in percent per class and
    Overall."""
    per_class = metrics["per_class"]
    header = ["Method"]
    row = [label]
    for name, values in per_class.items():
        header += [f"{name} top-1", f"{name} top-3"]
        row += [_cell(values["top1"], 100, 2), _cell(values["top3"], 100, 2)]
    header += ["Overall top-1", "Overall top-3"]
    row += [_cell(metrics["top1"], 100, 2), _cell(metrics["top3"], 100, 2)]
    return [header, row]


def summary_table(metrics: dict[str, Any], label: str = "Model") -> list[list[str]]:
    """Top-1/3/5 (percent), attribute recall@3/@5 (percent) and the image count."""
    header = ["Method", "top-1", "top-3", "top-5"]
    row = [label] + [_cell(metrics[f"top{k}"], 100, 2) for k in TOPK]
    for k in ATTRIBUTE_TOPK:
        key = f"attr_recall@{k}"
        if key in metrics:
            header.append(f"attr recall@{k}")
            row.append(_cell(metrics[key], 100, 2))
    header.append("images")
    row.append(str(metrics["n_images"]))
    return [header, row]


def markdown(rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def plain(rows: list[list[str]]) -> str:
    """A fixed-width text table for the terminal."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def report(metrics: dict[str, Any], label: str = "Model", fmt: str = "markdown") -> str:
    """The three tables (landmarks, categories per class, summary) as Markdown or plain text."""
    render = markdown if fmt == "markdown" else plain
    parts = [
        ("Landmarks (normalised error)", landmark_table(metrics, label)),
        ("Categories (accuracy %, per class)", category_table(metrics, label)),
        ("Summary", summary_table(metrics, label)),
    ]
    prefix = "### " if fmt == "markdown" else ""
    return "\n\n".join(f"{prefix}{title}\n\n{render(rows)}" for title, rows in parts) + "\n"
