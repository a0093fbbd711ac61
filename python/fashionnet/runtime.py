"""A model on a device: built from a config or restored from a checkpoint, its numeric
precision, batches moved onto its device, seeding, deterministic kernels, DDP sharding of
evaluation sets. Used by training, evaluation, prediction and the experiments alike.
"""

from __future__ import annotations

import contextlib
import os
import random
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Subset

from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet import distributed as dist
from fashionnet.backbones import load_pretrained_backbone
from fashionnet.model import FashionNet
from fashionnet.vocab import NO_WEIGHTS


def build_model(model_config: cfg.ModelConfig, heatmap_sigma: float) -> FashionNet:
    """A fresh FashionNet (kind "paper") or Liu & Lu baseline (kind "baseline") with its
    landmark branch initialised for targets of ``heatmap_sigma`` px
    (:meth:`LandmarkBranch.init_for_targets`); an EfficientNet-Lite0 backbone starts from its
    ImageNet weights unless ``model_config.backbone_weights`` is "none"."""
    model = FashionNet(**model_hparams(model_config))
    model.landmark_branch.init_for_targets(heatmap_sigma, model.input_size)
    weights = model_config.backbone_weights
    if model_config.backbone == "efficientnet-lite0" and weights != NO_WEIGHTS:
        load_pretrained_backbone(model, Path(weights).expanduser() if weights else None)
    return model


def model_hparams(model_config: cfg.ModelConfig) -> dict[str, Any]:
    """The FashionNet keyword arguments of a model config."""
    return {
        "rotation_invariant": model_config.kind == "paper",
        "width": model_config.width,
        "input_size": model_config.input_size,
        "batch_norm": model_config.batch_norm,
        "dropout": model_config.dropout,
        "backbone": model_config.backbone,
        "freeze_backbone": model_config.freeze_backbone,
    }


def check_fits(hparams: dict[str, Any], state: dict[str, Any], path: str | Path) -> None:
    """CheckpointError unless FashionNet(**hparams) has exactly the parameter names and
    shapes of ``state["model"]``. The network is built on the meta device (no memory), so a
    crafted checkpoint cannot make a huge allocation (e.g. width 64: 184 GB) before its
    weights are found not to fit."""
    try:
        with torch.device("meta"):
            shapes = {k: v.shape for k, v in FashionNet(**hparams).state_dict().items()}
    except (TypeError, ValueError) as error:
        raise ckpt.CheckpointError(f"{path}: cannot rebuild the model: {error}") from error
    stored = {k: v.shape for k, v in state["model"].items()}
    if shapes != stored:
        wrong = sorted(k for k in shapes.keys() | stored.keys() if shapes.get(k) != stored.get(k))
        raise ckpt.CheckpointError(
            f"{path}: the weights do not fit the model its settings describe ({len(wrong)} "
            f"tensors missing or of another shape, e.g. {', '.join(wrong[:3])})"
        )


def model_from_checkpoint(state: dict[str, Any], path: str | Path) -> FashionNet:
    """Rebuild the network stored in a loaded checkpoint ``state`` read from ``path``
    (checked with :func:`check_fits` first)."""
    hparams = state["model_hparams"]
    check_fits(hparams, state, path)
    model = FashionNet(**hparams)
    ckpt.load_model_state(model, state, path)
    return model


@dataclass(frozen=True)
class Precision:
    """Mixed precision on CUDA: bf16 autocast where supported, else fp16 with a GradScaler;
    channels_last memory format. On CPU everything stays float32 (autocast disabled)."""

    dtype: torch.dtype | None
    channels_last: bool

    @classmethod
    def for_device(cls, device: torch.device) -> Precision:
        if device.type != "cuda":
            return cls(None, False)
        dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return cls(dtype, True)

    def autocast(self, device: torch.device):
        return torch.autocast(
            device.type, dtype=self.dtype or torch.bfloat16, enabled=self.dtype is not None
        )

    @property
    def memory_format(self) -> torch.memory_format:
        return torch.channels_last if self.channels_last else torch.contiguous_format


def to_device(batch: dict[str, Any], device: torch.device, precision: Precision) -> dict[str, Any]:
    """Tensors of ``batch`` on ``device`` (non-blocking; images in the precision's layout)."""
    moved = {}
    for key, value in batch.items():
        if not isinstance(value, torch.Tensor):
            moved[key] = value
        elif key == "image":
            moved[key] = value.to(device, non_blocking=True, memory_format=precision.memory_format)
        else:
            moved[key] = value.to(device, non_blocking=True)
    return moved


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 (user transforms may draw from it)
    torch.manual_seed(seed)


@contextlib.contextmanager
def determinism(deterministic: bool) -> Iterator[None]:
    """Deterministic kernels (warnings, not errors, where an op has none) and no cuDNN
    autotuning when asked for, else autotuning on; the previous settings come back after."""
    previous = (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
        torch.backends.cudnn.benchmark,
    )
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(deterministic, warn_only=True)
    torch.backends.cudnn.benchmark = not deterministic
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous[0], warn_only=previous[1])
        torch.backends.cudnn.benchmark = previous[2]


def shard(dataset, ctx: dist.Context):
    """This rank's share of an evaluation set: every world_size-th sample, no padding."""
    if not ctx.distributed:
        return dataset
    return Subset(dataset, range(ctx.rank, len(dataset), ctx.world_size))
