"""Load a local torchvision-format VGG-16 state dict into the baseline's conv1-conv5.

No download happens here: the file must already exist (e.g. torchvision's
``vgg16-397923af.pth`` copied onto the machine). Only the 13 convolutions are loaded; the
classifier (25088 -> 4096 -> 4096 -> 1000) does not match FashionNet's heads and is skipped.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from fashionnet.model import FashionNet

# Indices of the 13 Conv2d layers in torchvision's vgg16().features (no batch norm).
TORCHVISION_VGG16_CONVS = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)


def _baseline_convs(model: FashionNet) -> list[nn.Conv2d]:
    backbone = [m for m in model.encoder.modules() if isinstance(m, nn.Conv2d)]
    backbone += [m for m in model.conv5.modules() if isinstance(m, nn.Conv2d)]
    return backbone


def load_vgg16_state_dict(model: FashionNet, path: str | Path) -> list[str]:
    """Copy the conv weights and biases of a torchvision VGG-16 state dict into ``model``.

    Args:
        model: a baseline FashionNet (``rotation_invariant=False``, ``batch_norm=False``);
            its width must be 1 for the shapes to fit.
        path: a file written by ``torch.save(torchvision.models.vgg16().state_dict(), path)``.

    Returns:
        The state-dict keys that were loaded (26: weight and bias of 13 convs).

    Raises:
        TypeError: ``model`` is not a FashionNet.
        ValueError: the model is not a plain baseline, or the file is not a VGG-16 state dict
            that fits (the message names the file and the first missing or mismatching key).
    """
    if not isinstance(model, FashionNet):
        raise TypeError(f"model must be a FashionNet, got {type(model).__name__}")
    path = Path(path)
    config = model.config
    if config["backbone"] != "vgg16":
        raise ValueError(
            f"VGG-16 weights need backbone='vgg16', the model has {config['backbone']!r}"
        )
    if config["rotation_invariant"]:
        raise ValueError(
            "VGG-16 weights only fit the baseline (rotation_invariant=False): an A-ORConv "
            "layer holds a quarter of the parameters and has no counterpart in a plain conv"
        )
    if config["batch_norm"]:
        raise ValueError("VGG-16 (no BN) weights need a model built with batch_norm=False")
    if not path.is_file():
        raise ValueError(f"VGG-16 state dict file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several unpickling error types
        raise ValueError(f"{path} is not a loadable torch state dict: {error}") from error
    if not isinstance(state, Mapping):
        raise ValueError(f"{path} holds a {type(state).__name__}, not a state dict")

    convs = _baseline_convs(model)
    if len(convs) != len(TORCHVISION_VGG16_CONVS):
        raise ValueError(f"model has {len(convs)} backbone convs, VGG-16 has 13")
    pairs: list[tuple[str, torch.Tensor, torch.Tensor]] = []
    for conv, index in zip(convs, TORCHVISION_VGG16_CONVS, strict=True):
        for name, target in (("weight", conv.weight), ("bias", conv.bias)):
            key = f"features.{index}.{name}"
            if key not in state:
                raise ValueError(f"{path} does not fit VGG-16: key {key!r} is missing")
            source = state[key]
            if not isinstance(source, torch.Tensor) or source.shape != target.shape:
                shape = tuple(source.shape) if isinstance(source, torch.Tensor) else source
                raise ValueError(
                    f"{path} does not fit this model: {key!r} has shape {shape}, "
                    f"the model expects {tuple(target.shape)} (width must be 1)"
                )
            pairs.append((key, target, source))
    with torch.no_grad():
        for _, target, source in pairs:
            target.copy_(source)
    return [key for key, _, _ in pairs]
