"""Losses of FashionNet: masked heatmap MSE, category cross-entropy, weighted attribute BCE.

Each loss is a mean over its normaliser (visible landmarks, labelled samples, labelled
attribute entries); ``*_term`` gives the mean with that count, which is what a multi-process
trainer needs to rescale the mean to the global batch. Every loss is a scalar that is exactly
0 (with a finite, zero gradient) when nothing in the batch is labelled, so that batches without
landmarks, categories or attributes are safe.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from fashionnet._checks import check_choice, check_non_negative, check_positive
from fashionnet.heatmaps import gaussian_heatmaps_torch
from fashionnet.vocab import DEFAULT_HEATMAP_SIGMA, HEATMAP_LOSSES

IGNORE_CATEGORY = -1
DEFAULT_POS_WEIGHT = 10.0
#: The loss terms, in the order of :meth:`FashionNetLoss.terms`'s vectors.
TERMS = ("heatmap", "category", "attributes")
#: The BCE heatmap loss clamps predictions to [BCE_EPS, 1 - BCE_EPS].
BCE_EPS = 1e-6


class Term(NamedTuple):
    """One loss term: ``loss``, the mean over ``count`` items (0 when count is 0)."""

    loss: torch.Tensor
    count: torch.Tensor


def _check_tensor(name: str, value: object, ndim: int) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch tensor, got {type(value).__name__}")
    if value.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(value.shape)}")
    return value


def heatmap_term(
    pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor, kind: str = "mse"
) -> Term:
    """:func:`heatmap_loss` and its count, the number of visible landmarks."""
    check_choice("kind", kind, HEATMAP_LOSSES)
    _check_tensor("pred", pred, 4)
    _check_tensor("target", target, 4)
    _check_tensor("visible", visible, 2)
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    if visible.shape != pred.shape[:2]:
        raise ValueError(
            f"visible must have shape {tuple(pred.shape[:2])}, got {tuple(visible.shape)}"
        )
    mask = visible.to(torch.bool)
    # where() before squaring rather than a multiplication afterwards: a NaN target of an
    # invisible map reaches neither the value nor the gradient.
    count = mask.sum()
    if kind == "bce":
        # invisible maps: pred and target replaced by 0.5 (finite, no gradient), then zeroed
        keep = mask[:, :, None, None]
        half = torch.full_like(pred, 0.5, dtype=torch.float32)
        p = torch.where(keep, pred.float(), half)
        t = torch.where(keep, target.float(), half)
        # written out (not F.binary_cross_entropy, which CUDA autocast refuses); p clamped
        # off 0 and 1 so that neither log is infinite
        p = p.clamp(BCE_EPS, 1.0 - BCE_EPS)
        per_pixel = -(t * torch.log(p) + (1.0 - t) * torch.log1p(-p))
        per_pixel = torch.where(keep, per_pixel, 0.0)
        return Term(per_pixel.mean(dim=(2, 3)).sum() / count.clamp(min=1), count)
    diff = torch.where(mask[:, :, None, None], pred.float() - target.float(), 0.0)
    return Term(diff.square().mean(dim=(2, 3)).sum() / count.clamp(min=1), count)


def heatmap_loss(
    pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor, kind: str = "mse"
) -> torch.Tensor:
    """Mean squared error (``kind`` "mse") or binary cross-entropy ("bce", the targets taken
    as per-pixel probabilities) over the pixels of the visible landmarks' maps.

    Args:
        pred, target: (B, K, H, W) heatmaps.
        visible: (B, K) bool; maps of invisible landmarks do not contribute.

    Returns:
        sum over visible (b, k) and pixels of (pred - target)^2 (or the BCE) / (n_visible *
        H * W); 0 when no landmark is visible.
    """
    return heatmap_term(pred, target, visible, kind).loss


def category_term(logits: torch.Tensor, target: torch.Tensor) -> Term:
    """:func:`category_loss` and its count, the number of labelled samples."""
    _check_tensor("logits", logits, 2)
    _check_tensor("target", target, 1)
    if target.shape[0] != logits.shape[0]:
        raise ValueError(f"target has {target.shape[0]} rows, logits {logits.shape[0]}")
    target = target.long()
    labelled = target != IGNORE_CATEGORY
    total = F.cross_entropy(logits.float(), target, ignore_index=IGNORE_CATEGORY, reduction="sum")
    count = labelled.sum()
    return Term(total / count.clamp(min=1), count)


def category_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of (B, C) logits against (B,) 0-based classes; -1 entries are ignored.

    Returns the mean over labelled samples, 0 when none is labelled.
    """
    return category_term(logits, target).loss


def attribute_pos_weight(attributes: torch.Tensor, max_weight: float = 100.0) -> torch.Tensor:
    """Per-attribute positive weight n_negative / n_positive from (N, A) 1/0 labels (rows
    of -1 are unlabelled and skipped), clipped to [1, max_weight]; attributes never positive
    get ``max_weight``."""
    _check_tensor("attributes", attributes, 2)
    labelled = (attributes >= 0).all(dim=1)
    rows = attributes[labelled].float()
    positives = rows.sum(dim=0)
    negatives = rows.shape[0] - positives
    weight = negatives / positives.clamp(min=1)
    weight = torch.where(positives > 0, weight, torch.full_like(weight, max_weight))
    return weight.clamp(1.0, max_weight)


def attribute_term(
    logits: torch.Tensor,
    target: torch.Tensor,
    pos_weight: float | torch.Tensor = DEFAULT_POS_WEIGHT,
) -> Term:
    """:func:`attribute_loss` and its count, the number of labelled entries."""
    _check_tensor("logits", logits, 2)
    _check_tensor("target", target, 2)
    if logits.shape != target.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    labelled = target >= 0
    weight = torch.as_tensor(pos_weight, dtype=torch.float32, device=logits.device)
    safe_target = torch.where(
        labelled, target.float(), torch.zeros_like(target, dtype=torch.float32)
    )
    per_entry = F.binary_cross_entropy_with_logits(
        logits.float(), safe_target, pos_weight=weight, reduction="none"
    )
    per_entry = torch.where(labelled, per_entry, torch.zeros_like(per_entry))
    count = labelled.sum()
    return Term(per_entry.sum() / count.clamp(min=1), count)


def attribute_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    pos_weight: float | torch.Tensor = DEFAULT_POS_WEIGHT,
) -> torch.Tensor:
    """Positive-weighted binary cross-entropy of (B, A) logits against 1/0 labels.

    Entries labelled -1 (a dataset without attributes writes whole rows of -1) are ignored.
    ``pos_weight`` is a scalar or an (A,) tensor multiplying the positive term. Returns the
    mean over labelled entries, 0 when none is labelled.
    """
    return attribute_term(logits, target, pos_weight).loss


class FashionNetLoss(nn.Module):
    """Weighted sum of the three losses.

    Args:
        heatmap_weight, category_weight, attribute_weight: non-negative weights.
        attribute_pos_weight: scalar or (A,) tensor for :func:`attribute_loss`.
        heatmap_sigma: Gaussian sigma in input pixels, used to render targets from
            ``batch["landmarks"]`` when the batch has no "heatmaps".
        heatmap_loss: "mse" (the paper's) or "bce" (:func:`heatmap_loss`).

    ``forward(outputs, batch)`` takes the model's dict and a batch dict (docs/design.md:
    "heatmaps" or "landmarks", "visible", "category", "attributes") and returns
    {"total", "heatmap", "category", "attributes"} scalars (parts unweighted);
    :meth:`terms` gives the parts with their counts (what the trainer reduces over processes).
    """

    def __init__(
        self,
        heatmap_weight: float = 1.0,
        category_weight: float = 1.0,
        attribute_weight: float = 1.0,
        attribute_pos_weight: float | torch.Tensor = DEFAULT_POS_WEIGHT,
        heatmap_sigma: float = DEFAULT_HEATMAP_SIGMA,
        heatmap_loss: str = "mse",
    ) -> None:
        super().__init__()
        self.heatmap_weight = check_non_negative("heatmap_weight", heatmap_weight)
        self.category_weight = check_non_negative("category_weight", category_weight)
        self.attribute_weight = check_non_negative("attribute_weight", attribute_weight)
        self.heatmap_sigma = check_positive("heatmap_sigma", heatmap_sigma)
        self.heatmap_loss = check_choice("heatmap_loss", heatmap_loss, HEATMAP_LOSSES)
        self.register_buffer(
            "attribute_pos_weight", torch.as_tensor(attribute_pos_weight, dtype=torch.float32)
        )

    def terms(
        self,
        outputs: Mapping[str, torch.Tensor],
        batch: Mapping[str, torch.Tensor],
        names: Sequence[str] = TERMS,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(losses, counts): (3,) float32 vectors in :data:`TERMS` order, each unweighted
        term's mean and its count; terms not in ``names`` are 0 with count 0 (their outputs
        and labels are not read)."""
        unknown = [n for n in names if n not in TERMS]
        if unknown:
            raise ValueError(f"names must be a subset of {TERMS}, got {list(names)}")
        some_output = next(iter(outputs.values()))
        zero = torch.zeros((), device=some_output.device)
        losses, counts = [zero] * len(TERMS), [zero] * len(TERMS)
        for i, name in enumerate(TERMS):
            if name in names:
                term = self._term(name, outputs, batch)
                losses[i], counts[i] = term.loss, term.count.float()
        return torch.stack(losses), torch.stack(counts)

    def _term(
        self, name: str, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]
    ) -> Term:
        if name == "category":
            pred = outputs["category"]
            return category_term(pred, batch["category"].to(pred.device))
        if name == "attributes":
            pred = outputs["attributes"]
            target = batch["attributes"].to(pred.device)
            return attribute_term(pred, target, self.attribute_pos_weight)
        pred = outputs["heatmaps"]
        visible = batch["visible"].to(pred.device)
        if "heatmaps" in batch:
            target = batch["heatmaps"].to(pred.device)
        else:
            height, width = pred.shape[-2:]
            target = gaussian_heatmaps_torch(
                batch["landmarks"].to(pred.device, torch.float32),
                visible,
                height,
                width,
                self.heatmap_sigma,
            )
        return heatmap_term(pred, target, visible, self.heatmap_loss)

    def forward(
        self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Total loss and its parts."""
        parts = {name: self._term(name, outputs, batch).loss for name in TERMS}
        total = (
            self.heatmap_weight * parts["heatmap"]
            + self.category_weight * parts["category"]
            + self.attribute_weight * parts["attributes"]
        )
        return {"total": total, **parts}
