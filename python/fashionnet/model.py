"""FashionNet (Ziegler et al. 2020) and its Liu & Lu 2018 baseline, pure PyTorch.

Data flow at input 224, width 1 (SPEC 2.1)::

    image (B, 3, 224, 224)
      -> conv1..conv4 of VGG-16 (A-ORConv, N = 4; plain convs in the baseline), pools 1-3
      -> F = conv4_3 (B, 512, 28, 28) -> S-ORAlign (not in the baseline)
      -> landmark branch: heatmaps (B, K, 224, 224) in [0, 1]
      -> attention A = tanh(conv1x1((A_L + A_C) * A_channel));  U = (1 + A) * F
      -> pool4 -> conv5_1..3 (plain) -> pool5 (B, 512, 7, 7) -> flatten 25088
      -> category head 25088 -> 1024 -> C;  attribute head 25088 -> 1024 -> A

Submodules (names used by training to freeze stage-1 parts): ``encoder`` (conv1-conv4 and
S-ORAlign), ``landmark_branch``, ``attention``, ``conv5``, ``category_head``,
``attribute_head``. With ``backbone="efficientnet-lite0"`` the encoder is
:class:`fashionnet.backbones.LiteEncoder` and conv5 :class:`fashionnet.backbones.LiteTail`
(same names, same roles).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fashionnet._checks import check_int, check_number, check_positive
from fashionnet.backbones import STRIDE8_CHANNELS, STRIDE16_CHANNELS, LiteEncoder, LiteTail
from fashionnet.heatmaps import heatmap_argmax
from fashionnet.layers import (
    DEFAULT_ORIENTATIONS,
    SE_REDUCTION,
    AttentionBranch,
    LandmarkBranch,
    ORBatchNorm2d,
    ORConv2d,
    SORAlign,
)
from fashionnet.vocab import BACKBONES

INPUT_CHANNELS = 3
INPUT_MULTIPLE = 32  # five 2x poolings
FEATURE_STRIDE = 8  # F is after three poolings
CHANNEL_MULTIPLE = 4  # keeps ARF channel counts divisible by N = 4
MIN_CHANNELS = 4
VGG_STAGES: tuple[tuple[int, ...], ...] = (
    (64, 64),
    (128, 128),
    (256, 256, 256),
    (512, 512, 512),
)
VGG_CONV5: tuple[int, ...] = (512, 512, 512)
LANDMARK_REDUCED = 64
LANDMARK_BLOCKS: tuple[int, ...] = (32, 16, 16)
UNET_BASE = 32
HEAD_HIDDEN = 1024
MIN_HEAD_HIDDEN = 16
LINEAR_INIT_STD = 0.01
#: EfficientNet-Lite0 backbone: the neck's input ([s8, up2(s16)]) and F's channels at width 1.
LITE_LATERAL_CHANNELS = STRIDE8_CHANNELS + STRIDE16_CHANNELS
LITE_NECK_CHANNELS = 128


def scaled_channels(channels: int, width: float, minimum: int = MIN_CHANNELS) -> int:
    """``channels * width`` rounded to a multiple of 4, at least ``minimum``."""
    value = CHANNEL_MULTIPLE * round(channels * width / CHANNEL_MULTIPLE)
    return max(minimum, value)


def _conv_unit(
    in_channels: int,
    out_channels: int,
    *,
    oriented: bool,
    first: bool,
    batch_norm: bool,
    kernel_size: int = 3,
) -> nn.Sequential:
    """k x k (default 3x3) "same" convolution (+ BatchNorm) + ReLU."""
    layers: list[nn.Module] = []
    k, pad = kernel_size, kernel_size // 2
    if oriented:
        layers.append(
            ORConv2d(
                in_channels, out_channels, k, padding=pad, bias=not batch_norm, first_layer=first
            )
        )
        if batch_norm:
            layers.append(ORBatchNorm2d(out_channels, DEFAULT_ORIENTATIONS))
    else:
        conv = nn.Conv2d(in_channels, out_channels, k, padding=pad, bias=not batch_norm)
        nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")
        if conv.bias is not None:
            nn.init.zeros_(conv.bias)
        layers.append(conv)
        if batch_norm:
            layers.append(nn.BatchNorm2d(out_channels))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _head(in_features: int, hidden: int, out_features: int, dropout: float) -> nn.Sequential:
    head = nn.Sequential(
        nn.Flatten(),
        nn.Linear(in_features, hidden),
        nn.ReLU(inplace=True),
        nn.Dropout(dropout),
        nn.Linear(hidden, out_features),
    )
    for module in head:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, 0.0, LINEAR_INIT_STD)
            nn.init.zeros_(module.bias)
    return head


class FashionNet(nn.Module):
    """The paper's network (``rotation_invariant=True``) or the Liu & Lu 2018 baseline.

    Args:
        num_categories: C, category logits (50 DeepFashion classes, 0-based).
        num_attributes: attribute logits (1000).
        num_landmarks: K heatmaps (8 slots, see docs/design.md).
        rotation_invariant: True = A-ORConv conv1-conv4 + S-ORAlign (the paper); False =
            plain VGG-16 convs, no S-ORAlign (Liu & Lu 2018).
        width: channel multiplier for every layer (1.0 = VGG-16); channel counts are rounded
            to multiples of 4 (at least 4), the head's hidden size to at least 16.
        input_size: side S of the square input in pixels, a positive multiple of 32.
        batch_norm: BatchNorm after every backbone conv (orientation-shared for A-ORConv);
            False is the paper's plain VGG-16.
        dropout: dropout probability in the heads.
        backbone: "vgg16" (the paper) or "efficientnet-lite0": EfficientNet-Lite0 to stride
            16 under a neck that makes F (paper model: Lite0 run on the four quarter turns of
            the image, A-ORConvs + S-ORAlign, so that F turns with the image; baseline: one
            pass, plain convs), the same branches on F, and Lite0's blocks 11-15 + head as
            conv5, global average pooling (1280 features) into the heads (docs/design.md).
            ``width`` then scales the neck, branches and heads only; the Lite0 layers are
            fixed. The weights start random:
            ``fashionnet.backbones.load_pretrained_backbone`` fills the Lite0 layers.
        freeze_backbone: (efficientnet-lite0 only) the Lite0 layers under F keep their
            weights and BatchNorm statistics in both training stages (LiteEncoder.frozen).

    ``forward(x)`` takes (B, 3, S, S) and returns {"heatmaps": (B, K, S, S) in [0, 1],
    "category": (B, C) logits, "attributes": (B, A) logits}.
    """

    def __init__(
        self,
        num_categories: int = 50,
        num_attributes: int = 1000,
        num_landmarks: int = 8,
        rotation_invariant: bool = True,
        width: float = 1.0,
        input_size: int = 224,
        *,
        batch_norm: bool = False,
        dropout: float = 0.5,
        backbone: str = "vgg16",
        freeze_backbone: bool = False,
    ) -> None:
        super().__init__()
        check_int("num_categories", num_categories, 1)
        check_int("num_attributes", num_attributes, 1)
        check_int("num_landmarks", num_landmarks, 1)
        check_int("input_size", input_size, 1)
        if input_size % INPUT_MULTIPLE:
            raise ValueError(
                f"input_size must be a positive multiple of {INPUT_MULTIPLE}, got {input_size}"
            )
        check_positive("width", width)
        if not 0.0 <= check_number("dropout", dropout) < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout!r}")
        if backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {list(BACKBONES)}, got {backbone!r}")
        if freeze_backbone and backbone == "vgg16":
            raise ValueError("freeze_backbone needs backbone='efficientnet-lite0'")
        self._config: dict[str, Any] = {
            "num_categories": num_categories,
            "num_attributes": num_attributes,
            "num_landmarks": num_landmarks,
            "rotation_invariant": bool(rotation_invariant),
            "width": float(width),
            "input_size": input_size,
            "batch_norm": bool(batch_norm),
            "dropout": float(dropout),
            "backbone": backbone,
            "freeze_backbone": bool(freeze_backbone),
        }
        self.input_size = input_size
        self.rotation_invariant = bool(rotation_invariant)
        self.backbone = backbone

        if backbone == "vgg16":
            self.encoder, channels = self._vgg_encoder(width, batch_norm)
        else:
            self.encoder, channels = self._lite_encoder(width, batch_norm, freeze_backbone)
        self.feature_channels = channels

        self.landmark_branch = LandmarkBranch(
            channels,
            num_landmarks,
            scaled_channels(LANDMARK_REDUCED, width),
            tuple(scaled_channels(c, width) for c in LANDMARK_BLOCKS),
        )
        self.attention = AttentionBranch(channels, scaled_channels(UNET_BASE, width), SE_REDUCTION)

        if backbone == "vgg16":
            conv5: list[nn.Module] = [nn.MaxPool2d(2)]
            for out in VGG_CONV5:
                out = scaled_channels(out, width)
                conv5.append(
                    _conv_unit(channels, out, oriented=False, first=False, batch_norm=batch_norm)
                )
                channels = out
            conv5.append(nn.MaxPool2d(2))
            self.conv5 = nn.Sequential(*conv5)
            flat = channels * (input_size // INPUT_MULTIPLE) ** 2
        else:
            self.conv5 = LiteTail(channels)
            flat = self.conv5.out_channels

        hidden = max(MIN_HEAD_HIDDEN, round(HEAD_HIDDEN * width))
        self.flat_features = flat
        self.category_head = _head(flat, hidden, num_categories, dropout)
        self.attribute_head = _head(flat, hidden, num_attributes, dropout)

    def _vgg_encoder(self, width: float, batch_norm: bool) -> tuple[nn.Sequential, int]:
        """conv1-conv4 of VGG-16 (A-ORConv or plain) + S-ORAlign; (encoder, F channels)."""
        encoder: list[nn.Module] = []
        channels = INPUT_CHANNELS
        for stage_index, stage in enumerate(VGG_STAGES):
            if stage_index:
                encoder.append(nn.MaxPool2d(2))
            for out in stage:
                out = scaled_channels(out, width)
                encoder.append(
                    _conv_unit(
                        channels,
                        out,
                        oriented=self.rotation_invariant,
                        first=channels == INPUT_CHANNELS,
                        batch_norm=batch_norm,
                    )
                )
                channels = out
        if self.rotation_invariant:
            encoder.append(SORAlign(DEFAULT_ORIENTATIONS))
        return nn.Sequential(*encoder), channels

    def _lite_encoder(
        self, width: float, batch_norm: bool, frozen: bool
    ) -> tuple[LiteEncoder, int]:
        """EfficientNet-Lite0 to stride 16 + the neck, a 1x1 and a 3x3 conv on the lateral
        features [s8, up2(s16)]; (encoder, F channels).

        Paper model: Lite0 runs on the 4 quarter turns of the image (lifted, see LiteEncoder),
        the neck is two A-ORConvs on the 4 x 152 oriented channels, then S-ORAlign.
        Baseline: Lite0 once, plain convs, no S-ORAlign.
        """
        oriented = self.rotation_invariant
        lateral = LITE_LATERAL_CHANNELS * (DEFAULT_ORIENTATIONS if oriented else 1)
        channels = scaled_channels(LITE_NECK_CHANNELS, width)
        neck: list[nn.Module] = [
            _conv_unit(
                lateral,
                channels,
                oriented=oriented,
                first=False,
                batch_norm=batch_norm,
                kernel_size=1,
            ),
            _conv_unit(channels, channels, oriented=oriented, first=False, batch_norm=batch_norm),
        ]
        if oriented:
            neck.append(SORAlign(DEFAULT_ORIENTATIONS))
        turns = DEFAULT_ORIENTATIONS if oriented else 1
        return LiteEncoder(nn.Sequential(*neck), turns, frozen), channels

    @property
    def config(self) -> dict[str, Any]:
        """Constructor keyword arguments; ``FashionNet(**model.config)`` rebuilds it."""
        return dict(self._config)

    def _check_input(self, x: torch.Tensor) -> None:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"x must be a torch tensor, got {type(x).__name__}")
        expected = (INPUT_CHANNELS, self.input_size, self.input_size)
        if x.ndim != 4 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"x must have shape (B, {INPUT_CHANNELS}, {self.input_size}, "
                f"{self.input_size}), got {tuple(x.shape)}"
            )

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 3, S, S) normalised image -> heatmaps, category and attribute logits."""
        self._check_input(x)
        features = self.encoder(x)
        heatmaps = self.landmark_branch(features)
        attention = self.attention(features, heatmaps)
        pooled = self.conv5((1.0 + attention) * features)
        return {
            "heatmaps": heatmaps,
            "category": self.category_head(pooled),
            "attributes": self.attribute_head(pooled),
        }

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Inference in eval mode (the training mode is restored afterwards).

        Returns "landmarks" (B, K, 2) float32 (x, y) in input pixels (pixel centres at
        integers; argmax of each heatmap), "landmark_scores" (B, K) heatmap maxima,
        "category_probs" (B, C) softmax, "attribute_probs" (B, A) sigmoid, and "heatmaps".
        """
        was_training = self.training
        self.eval()
        try:
            outputs = self(x)
        finally:
            self.train(was_training)
        heatmaps = outputs["heatmaps"].float()
        coords, scores = heatmap_argmax(heatmaps)
        coords = coords * (self.input_size / heatmaps.shape[-1])
        return {
            "landmarks": coords,
            "landmark_scores": scores,
            "category_probs": torch.softmax(outputs["category"].float(), dim=1),
            "attribute_probs": torch.sigmoid(outputs["attributes"].float()),
            "heatmaps": heatmaps,
        }
