"""Garment localisation on full camera frames: a light box regressor trained on synthetic
"held" robot-lab scenes only (issue 16), so that a robot without an annotated bbox can crop
the garment as FashionNet expects.

Design (docs/design.md, "Garment localiser"):

- Input: the WHOLE frame stretched to S x S (S = ``input_size``, default 224) with
  fashionnet's evaluation resize (one ``elasticwarp.Warp`` resize, antialiased, replicate
  border) and ImageNet-normalised, exactly like FashionNet's inputs.
- Backbone: EfficientNet-Lite0's stem and its 16 MBConv blocks (fashionnet.backbones),
  ImageNet-pretrained and FROZEN (always in eval mode), giving 320 channels at S/32.
- Head (trained): 1x1 conv (320 -> 96) + BN + ReLU, 3x3 conv (96 -> 96) + BN + ReLU,
  flatten (the spatial layout carries the position), Linear -> 128, ReLU, Linear -> 6 logits:
  two softmaxes over (gap before, extent, gap after) along x and along y, each part floored
  at BOX_EPS. Then x1 = p_before, x2 = 1 - p_after: always inside [0, 1] and x1 < x2 by at
  least BOX_EPS, with no clamping (pure torch ops, exportable).
- Boxes are fractions of the frame in the dataset records' pixel-centre convention:
  x_px = x_frac * (W - 1), y_px = y_frac * (H - 1) (the full frame is [0, 0, W-1, H-1]).
- Training (:func:`train_localiser`): held scenes rendered in memory, each seen as
  ``views`` augmented views (random zoom/shift windows incl. slight zoom-out, horizontal
  flips, white balance, brightness/contrast/saturation, noise, blur, JPEG) plus always one
  plain full frame; the frozen backbone's features are computed once and cached, then only
  the head trains (AdamW, cosine schedule, L1 + GIoU box loss), so a run takes minutes on
  one CPU thread. The epoch with the best mean IoU on a synthetic validation split (held
  drapes and picture seeds never used in training, plain full frames) is kept.
  No real image is used.
- Refinement (``refine=True``; off by default, see docs/design.md): a second head of the
  same shape on the same frozen backbone looks again at the frame cropped to the first box
  grown by ``refine_margin`` of its width / height on each side (:func:`refine_window`,
  cropped as ``fashionnet.transforms.BBoxCrop`` crops, stretched to S x S) and returns the
  box as fractions of that window. It trains on windows around the true box perturbed as a
  first pass errs (``Augmentation.refine_jitter``, ``refine_margins``); its epoch is picked by
  the IoU of the two-pass boxes on the synthetic validation split.
- Snapping (``snap=True``, the trained localiser's default): each box, first or second pass,
  is then snapped to the garment's outline in the frame by GrabCut (fashionnet.snap), which
  needs no training and so does not inherit the synthetic-to-real gap of the heads.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

import elasticwarp
from fashionnet._checks import check_non_negative
from fashionnet.atomic import write_atomic
from fashionnet.backbones import LITE0_STAGES, EfficientNetLite0, read_lite0_state_dict
from fashionnet.boxes import box_iou
from fashionnet.data import held
from fashionnet.data.synthetic import CATEGORIES
from fashionnet.snap import snap_box
from fashionnet.transforms import BBoxCrop
from fashionnet.vocab import DEVICES, IMAGENET_MEAN, IMAGENET_STD, MAX_SEED

#: What Localiser.save writes in its file's "format" entry, and the layout version.
FILE_FORMAT = "fashionnet-localiser"
FILE_VERSION = 3
#: Versions :meth:`Localiser.load` reads (1: no refinement head; 1-2: no snapping).
READ_VERSIONS = (1, 2, 3)
#: Smallest part of each softmax split: a box is at least BOX_EPS of the frame wide/high.
BOX_EPS = 1e-3
#: Channels of the frozen backbone's output (EfficientNet-Lite0 block 15) and its stride.
FEATURE_CHANNELS = LITE0_STAGES[-1][4]
FEATURE_STRIDE = 32
#: Border mode of the input resize (as fashionnet.transforms).
BORDER = "replicate"
#: Margin (fraction of the first box's width / height on each side) of the refinement window.
REFINE_MARGIN = 0.2


@dataclass(frozen=True)
class LocaliserSettings:
    """Every default of the localiser, its training and ``fashionnet train-localiser``.

    Sizes in pixels; ``scene_size`` is the rendered held scenes' height (width 4/3 of it).
    """

    n: int = 1600  # synthetic training scenes
    val_n: int = 200  # synthetic validation scenes (their own drapes)
    seed: int = 0
    input_size: int = 224  # S, a multiple of 32
    scene_size: int = 240
    views: int = 2  # augmented views per training scene (plus one plain full frame)
    epochs: int = 60
    batch_size: int = 64
    lr: float = 2e-4  # 1e-3 saturates the softmax splits (full-frame boxes) within steps
    weight_decay: float = 1e-4
    l1_weight: float = 5.0
    giou_weight: float = 2.0
    head_channels: int = 96
    hidden: int = 128
    dropout: float = 0.1
    feature_batch: int = 32  # frames per frozen-backbone pass while caching
    device: str = "auto"
    refine: bool = False  # also train the second-pass head (module docstring)
    refine_views: int = 3  # refinement windows per training scene
    refine_margin: float = REFINE_MARGIN  # the window's margin at inference
    snap: bool = True  # snap the boxes to the garment by GrabCut (module docstring)


DEFAULTS = LocaliserSettings()


@dataclass(frozen=True)
class Augmentation:
    """Ranges of the training views' augmentation (fractions of the scene, colour gains)."""

    full_frame_p: float = 0.3  # a view that is the whole scene (as at test time)
    zoom: tuple[float, float] = (0.55, 1.15)  # window side / scene side (> 1: zoom out)
    aspect: tuple[float, float] = (0.85, 1.15)  # window aspect jitter
    flip_p: float = 0.5
    white_balance: float = 0.12  # per-channel gain in 1 +- this
    brightness: tuple[float, float] = (0.7, 1.3)
    contrast: tuple[float, float] = (0.7, 1.3)
    saturation: tuple[float, float] = (0.5, 1.3)
    noise: float = 6.0  # largest noise std in 0-255 units
    blur_p: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.3)  # px at input size
    jpeg_p: float = 0.4
    jpeg_quality: tuple[int, int] = (40, 90)
    min_extent: float = 0.05  # smallest box side (fraction) a view may keep
    refine_jitter: float = 0.08  # std of each first-box side's error, fraction of box side
    refine_margins: tuple[float, float] = (0.08, 0.35)  # training windows' margin range


AUGMENT = Augmentation()


def _check_frame(frame: object, index: int) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        kind = frame.dtype if isinstance(frame, np.ndarray) else type(frame).__name__
        raise TypeError(f"frames[{index}] must be an H x W x 3 uint8 RGB array, got {kind}")
    if frame.ndim != 3 or frame.shape[2] != 3 or min(frame.shape[:2]) < 2:
        raise ValueError(
            f"frames[{index}] must be H x W x 3 (H, W >= 2) RGB, got shape {frame.shape}"
        )
    return frame


def normalise(images: np.ndarray) -> torch.Tensor:
    """(N, S, S, 3) uint8 RGB -> (N, 3, S, S) float32 ImageNet-normalised."""
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def resize_frame(frame: np.ndarray, size: int) -> np.ndarray:
    """The whole frame stretched to size x size uint8 (one elasticwarp resize)."""
    height, width = frame.shape[:2]
    return elasticwarp.Warp(height, width).resize(size, size).apply_image(frame, border=BORDER)


def crop_view(frame: np.ndarray, window: tuple[float, float, int, int], size: int) -> np.ndarray:
    """The ``window`` (x0, y0, width, height) frame px of ``frame`` stretched to size x size
    uint8 (one elasticwarp crop + resize; outside the frame the border is replicated)."""
    height, width = frame.shape[:2]
    warp = elasticwarp.Warp(height, width).crop(*window).resize(size, size)
    return warp.apply_image(frame, border=BORDER)


def refine_window(box: np.ndarray, margin: float) -> tuple[float, float, int, int]:
    """(x0, y0, width, height) frame px of the refinement crop around ``box`` (x1, y1, x2,
    y2 px): ``BBoxCrop(margin)``'s window, at least 2 px on each side."""
    x0, y0, width, height = BBoxCrop(margin).window(box)
    return x0, y0, max(width, 2), max(height, 2)


def window_to_frame(fractions: np.ndarray, window: tuple[float, float, int, int]) -> np.ndarray:
    """(4,) box fractions of ``window``'s (width - 1, height - 1) -> frame px (the inverse of
    :func:`view_target` inside the window)."""
    x0, y0, width, height = window
    extent = np.array([width - 1, height - 1] * 2, np.float64)
    return np.asarray(fractions, np.float64) * extent + [x0, y0, x0, y0]


def refine_crops(frames, boxes: np.ndarray, margin: float, size: int):
    """The second pass's input: per frame its :func:`refine_window` around ``boxes[i]`` (frame
    px) and that window as a size x size uint8 crop (:func:`crop_view`); (windows, crops)."""
    windows = [refine_window(box, margin) for box in boxes]
    crops = [crop_view(f, w, size) for f, w in zip(frames, windows, strict=True)]
    return windows, crops


def windows_to_frame(fractions: np.ndarray, windows) -> np.ndarray:
    """(N, 4) box fractions of ``windows`` -> (N, 4) frame px (:func:`window_to_frame`)."""
    return np.stack([window_to_frame(f, w) for f, w in zip(fractions, windows, strict=True)])


class BoxHead(nn.Module):
    """(N, 320, s, s) backbone features -> (N, 4) boxes (x1, y1, x2, y2) as frame fractions
    (see the module docstring for the parametrisation)."""

    def __init__(self, grid: int, channels: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(FEATURE_CHANNELS, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )
        self.fc = nn.Sequential(
            nn.Flatten(),
            nn.Dropout(dropout),
            nn.Linear(channels * grid * grid, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 6),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        logits = self.fc(self.conv(features)).view(-1, 2, 3)  # (N, axis x/y, before/in/after)
        parts = BOX_EPS + (1.0 - 3.0 * BOX_EPS) * torch.softmax(logits, dim=-1)
        low = parts[..., 0]  # (N, 2): x1, y1
        high = 1.0 - parts[..., 2]  # (N, 2): x2, y2
        return torch.cat([low, high], dim=1)


class Localiser(nn.Module):
    """The garment localiser (docs/design.md; interface in LOCALISER_API.md): a frozen
    EfficientNet-Lite0 (stem + blocks 0-15) and a trained :class:`BoxHead`.

    Build it with :meth:`pretrained` (ImageNet backbone, untrained head) or :meth:`load`;
    ``Localiser(...)`` alone starts fully random (shapes only, e.g. for tests).
    """

    def __init__(
        self,
        input_size: int = DEFAULTS.input_size,
        head_channels: int = DEFAULTS.head_channels,
        hidden: int = DEFAULTS.hidden,
        dropout: float = DEFAULTS.dropout,
        refine: bool = False,
        refine_margin: float = REFINE_MARGIN,
        snap: bool = False,
    ) -> None:
        super().__init__()
        if (
            not isinstance(input_size, int)
            or input_size < FEATURE_STRIDE
            or input_size % FEATURE_STRIDE
        ):
            raise ValueError(
                f"input_size must be a positive multiple of {FEATURE_STRIDE}, got {input_size!r}"
            )
        for name, value in (("head_channels", head_channels), ("hidden", hidden)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0.0 <= float(dropout) < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout!r}")
        if not isinstance(refine, bool):
            raise TypeError(f"refine must be a bool, got {refine!r}")
        if not isinstance(snap, bool):
            raise TypeError(f"snap must be a bool, got {snap!r}")
        self.input_size, self.snap = input_size, snap
        self.refine_margin = check_non_negative("refine_margin", refine_margin)
        self.arch = {
            "input_size": input_size,
            "head_channels": head_channels,
            "hidden": hidden,
            "dropout": float(dropout),
            "refine": refine,
            "refine_margin": self.refine_margin,
            "snap": snap,
        }
        lite = EfficientNetLite0()
        self.stem = lite.stem
        self.blocks = lite.blocks
        for module in (self.stem, self.blocks):
            module.requires_grad_(False)
        grid = input_size // FEATURE_STRIDE
        self.head = BoxHead(grid, head_channels, hidden, dropout)
        self.refine_head = BoxHead(grid, head_channels, hidden, dropout) if refine else None
        self.train(False)

    @classmethod
    def pretrained(cls, weights: str | Path | None = None, **arch) -> Localiser:
        """A Localiser whose backbone holds the ImageNet EfficientNet-Lite0 weights
        (``weights``: the file; None = the installed ``pretrained`` extra's wheel)."""
        model = cls(**arch)
        state = read_lite0_state_dict(weights)
        model.stem.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("stem.")})
        model.blocks.load_state_dict(
            {k[7:]: v for k, v in state.items() if k.startswith("blocks.")}
        )
        return model

    def train(self, mode: bool = True) -> Localiser:
        """Only the head changes mode: the frozen backbone stays in eval mode."""
        super().train(mode)
        self.stem.eval()
        self.blocks.eval()
        return self

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) -> the frozen backbone's (N, 320, S/32, S/32)."""
        return self.blocks(self.stem(image))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) float32 normalised whole frames -> (N, 4) float32 boxes (x1, y1, x2,
        y2) as fractions of the frame's (W - 1, H - 1), in [0, 1], x1 < x2, y1 < y2."""
        return self.head(self.features(image))

    def forward_refine(self, window: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) float32 normalised refinement windows (:func:`refine_window`) ->
        (N, 4) float32 boxes as fractions of each window's (width - 1, height - 1)."""
        if self.refine_head is None:
            raise ValueError("this localiser has no refinement head (it was built refine=False)")
        return self.refine_head(self.features(window))

    @property
    def device(self) -> torch.device:
        return next(self.head.parameters()).device

    def preprocess(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """H x W x 3 uint8 RGB frames (any sizes) -> the (N, 3, S, S) float32 batch of
        :meth:`forward` (on the CPU)."""
        if isinstance(frames, np.ndarray) or not isinstance(frames, Sequence):
            raise TypeError(
                f"frames must be a sequence of H x W x 3 uint8 arrays, got {type(frames).__name__}"
            )
        if len(frames) == 0:
            raise ValueError("frames must hold at least one frame, got an empty sequence")
        resized = [resize_frame(_check_frame(f, i), self.input_size) for i, f in enumerate(frames)]
        return normalise(np.stack(resized))

    def locate(
        self, frames: Sequence[np.ndarray], refine: bool = True, snap: bool | None = None
    ) -> np.ndarray:
        """(N, 4) float64 garment boxes (x1, y1, x2, y2) in frame pixels, pixel-centre
        convention (full frame = [0, 0, W-1, H-1]); with ``refine`` (and a refinement head)
        the second pass's boxes, else the first pass's; then, with ``snap`` (None: the
        localiser's own ``snap``), snapped to the garment (fashionnet.snap). No file I/O."""
        if snap is not None and not isinstance(snap, bool):
            raise TypeError(f"snap must be None or a bool, got {snap!r}")
        batch = self.preprocess(frames)
        with torch.no_grad():
            boxes = self(batch.to(self.device)).double().cpu().numpy()
        scale = np.array([[f.shape[1] - 1, f.shape[0] - 1] * 2 for f in frames], np.float64)
        boxes = boxes * scale
        if refine and self.refine_head is not None:
            windows, crops = refine_crops(frames, boxes, self.refine_margin, self.input_size)
            with torch.no_grad():
                fractions = self.forward_refine(normalise(np.stack(crops)).to(self.device))
            boxes = windows_to_frame(fractions.double().cpu().numpy(), windows)
        if not (self.snap if snap is None else snap):
            return boxes
        return np.stack([snap_box(frame, box) for frame, box in zip(frames, boxes, strict=True)])

    def save(self, path: str | Path) -> Path:
        """Write the localiser (architecture + weights) to ``path`` atomically."""
        payload = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "arch": dict(self.arch),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
        }
        return write_atomic(path, lambda stream: torch.save(payload, stream))

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> Localiser:
        """A localiser that :meth:`save` wrote, on ``device``, in eval mode.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is not a fashionnet localiser (the message says why).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"localiser file not found: {str(path)!r}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises several unpickling error types
            raise ValueError(f"{str(path)!r} is not a loadable torch file: {error}") from error
        if not isinstance(payload, Mapping) or payload.get("format") != FILE_FORMAT:
            raise ValueError(
                f"{str(path)!r} is not a fashionnet localiser (no format {FILE_FORMAT!r}; "
                "write one with `fashionnet train-localiser`)"
            )
        if payload.get("version") not in READ_VERSIONS:
            raise ValueError(
                f"{str(path)!r} is a localiser file of version {payload.get('version')!r}; "
                f"this fashionnet reads versions {READ_VERSIONS}"
            )
        arch, state = payload.get("arch"), payload.get("state_dict")
        if not isinstance(arch, Mapping) or not isinstance(state, Mapping):
            raise ValueError(f"{str(path)!r} lacks the localiser's 'arch' or 'state_dict'")
        try:
            model = cls(**arch)
        except TypeError as error:
            raise ValueError(f"{str(path)!r} has an unknown localiser arch {dict(arch)}") from error
        try:
            model.load_state_dict(state)
        except RuntimeError as error:
            raise ValueError(f"{str(path)!r} holds weights of another network: {error}") from error
        return model.to(device).train(False)


# -- metrics and losses -------------------------------------------------------------------


def giou_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Per-box 1 - GIoU (Rezatofighi et al. 2019) of (N, 4) x1, y1, x2, y2 boxes, (N,)."""
    px1, py1, px2, py2 = pred.unbind(dim=-1)
    tx1, ty1, tx2, ty2 = target.unbind(dim=-1)
    inter = (torch.minimum(px2, tx2) - torch.maximum(px1, tx1)).clamp(min=0) * (
        torch.minimum(py2, ty2) - torch.maximum(py1, ty1)
    ).clamp(min=0)
    union = (px2 - px1) * (py2 - py1) + (tx2 - tx1) * (ty2 - ty1) - inter + eps
    hull = (torch.maximum(px2, tx2) - torch.minimum(px1, tx1)) * (
        torch.maximum(py2, ty2) - torch.minimum(py1, ty1)
    )
    return 1 - (inter / union - (hull - union) / (hull + eps))


def box_loss(pred: torch.Tensor, target: torch.Tensor, settings: LocaliserSettings):
    """Mean over (N, 4) fraction boxes of l1_weight * L1 (summed over the 4 coordinates) +
    giou_weight * (1 - GIoU)."""
    l1 = (pred - target).abs().sum(dim=1).mean()
    return settings.l1_weight * l1 + settings.giou_weight * giou_loss(pred, target).mean()


# -- synthetic training data --------------------------------------------------------------


def _quiet(progress: bool | None) -> bool | None:
    """tqdm's ``disable`` for ``progress`` (None: bars only on a terminal)."""
    return None if progress is None else not progress


def render_scenes(
    n: int, split: str, seed: int, size: int, progress: bool | None = None, first: int = 0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Held scenes ``first`` .. ``first + n - 1`` (image (size, 4/3 size, 3) uint8, bbox (4,)
    px) of ``split``'s drapes: picture i draws from ``default_rng([seed, i])``, so disjoint
    index ranges share no scene, light, camera or placement (categories cycle through the
    synthetic set)."""
    names = [CATEGORIES[i % len(CATEGORIES)] for i in range(first + n)]
    series = held.HeldSeries(seed, size, names, [split] * (first + n))
    out = []
    pictures = range(first, first + n)
    for i in tqdm(pictures, desc=f"held scenes ({split})", unit="img", disable=_quiet(progress)):
        picture = series.picture(i)
        out.append((picture.image, picture.bbox.astype(np.float64)))
    return out


def _colour(rng: np.random.Generator, image: np.ndarray, aug: Augmentation) -> np.ndarray:
    x = image.astype(np.float32)
    x *= (1.0 + rng.uniform(-aug.white_balance, aug.white_balance, 3)).astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * np.float32(rng.uniform(*aug.saturation))
    mean = x.mean()
    x = mean + (x - mean) * np.float32(rng.uniform(*aug.contrast))
    x *= np.float32(rng.uniform(*aug.brightness))
    x += rng.normal(0.0, rng.uniform(0, aug.noise), x.shape).astype(np.float32)
    out = np.clip(x, 0, 255).astype(np.uint8)
    if rng.random() < aug.blur_p:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(*aug.blur_sigma)))
    if rng.random() < aug.jpeg_p:
        quality = int(rng.integers(*aug.jpeg_quality, endpoint=True))
        ok, buffer = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    return out


def view_target(bbox: np.ndarray, window: tuple[float, float, int, int]) -> np.ndarray:
    """The box ``bbox`` (frame px) as fractions of the crop ``window`` (x0, y0, width,
    height), clipped to [0, 1]."""
    x0, y0, w, h = window
    t = (np.asarray(bbox, np.float64) - [x0, y0, x0, y0]) / [w - 1, h - 1, w - 1, h - 1]
    return np.clip(t, 0.0, 1.0)


def augmented_view(
    rng: np.random.Generator,
    image: np.ndarray,
    bbox: np.ndarray,
    size: int,
    aug: Augmentation = AUGMENT,
) -> tuple[np.ndarray, np.ndarray]:
    """One training view of a scene: (size x size x 3 uint8, target (4,) fractions)."""
    height, width = image.shape[:2]
    window = (0.0, 0.0, width, height)
    if rng.random() >= aug.full_frame_p:
        for _ in range(10):
            zoom, aspect = rng.uniform(*aug.zoom), math.sqrt(rng.uniform(*aug.aspect))
            w = max(int(round(width * zoom * aspect)), 8)
            h = max(int(round(height * zoom / aspect)), 8)
            x0 = rng.uniform(min(0, width - w), max(0, width - w))
            y0 = rng.uniform(min(0, height - h), max(0, height - h))
            t = view_target(bbox, (x0, y0, w, h))
            if min(t[2] - t[0], t[3] - t[1]) >= aug.min_extent:
                window = (x0, y0, w, h)
                break
    return _finish_view(rng, crop_view(image, window, size), view_target(bbox, window), aug)


def refine_view(
    rng: np.random.Generator,
    image: np.ndarray,
    bbox: np.ndarray,
    size: int,
    aug: Augmentation = AUGMENT,
) -> tuple[np.ndarray, np.ndarray]:
    """One training view of the refinement head: the window around ``bbox`` (px) with each
    side moved by N(0, refine_jitter) of the box's width / height, as a first pass errs, and
    a margin drawn from ``refine_margins``; (size x size x 3 uint8, target (4,) fractions)."""
    bbox = np.asarray(bbox, np.float64)
    extent = np.array([bbox[2] - bbox[0], bbox[3] - bbox[1]] * 2)
    first = bbox + rng.normal(0.0, aug.refine_jitter, 4) * extent
    if first[2] - first[0] < 1 or first[3] - first[1] < 1:  # a side crossed over: no error
        first = bbox
    window = refine_window(first, float(rng.uniform(*aug.refine_margins)))
    return _finish_view(rng, crop_view(image, window, size), view_target(bbox, window), aug)


def _finish_view(
    rng: np.random.Generator, view: np.ndarray, target: np.ndarray, aug: Augmentation
) -> tuple[np.ndarray, np.ndarray]:
    """A random horizontal flip of ``view`` and its target fractions, then colour and camera
    augmentation (:func:`_colour`)."""
    if rng.random() < aug.flip_p:
        view = view[:, ::-1]
        target = np.array([1 - target[2], target[1], 1 - target[0], target[3]])
    return _colour(rng, view, aug), target


def _features(model: Localiser, views: list[np.ndarray], batch: int, desc: str, progress):
    """Frozen-backbone features of uint8 views, on the CPU."""
    out = []
    starts = range(0, len(views), batch)
    with torch.no_grad():
        for start in tqdm(starts, desc=desc, unit="batch", disable=_quiet(progress)):
            x = normalise(np.stack(views[start : start + batch])).to(model.device)
            out.append(model.features(x).cpu())
    return torch.cat(out)


def _resolve_device(device: str) -> torch.device:
    if device not in DEVICES:
        raise ValueError(f"device must be one of {DEVICES}, got {device!r}")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for but CUDA is not available")
    return torch.device(device)


@dataclass
class HeadFit:
    """One head's training: the best epoch's (1-based) mean synthetic-val IoU, the per-epoch
    mean training losses and val IoUs."""

    val_iou: float = -1.0
    best_epoch: int = 0
    losses: list[float] = field(default_factory=list)
    val_ious: list[float] = field(default_factory=list)


@dataclass
class TrainResult:
    """What :func:`train_localiser` returns: the trained localiser (each head at its best
    synthetic-val epoch), the first head's fit, the refinement head's (None without
    refinement) and the wall seconds. ``val_iou`` is the mean val IoU of the heads' boxes
    (two-pass with refinement), ``snapped_val_iou`` that of :meth:`Localiser.locate`'s
    snapped boxes (None without snapping)."""

    localiser: Localiser
    first: HeadFit
    refined: HeadFit | None = None
    seconds: float = 0.0
    snapped_val_iou: float | None = None

    @property
    def val_iou(self) -> float:
        return (self.refined or self.first).val_iou


def _check_settings(s: LocaliserSettings) -> None:
    names = ("n", "val_n", "views", "epochs", "batch_size", "feature_batch", "scene_size")
    for name in (*names, "refine_views"):
        value = getattr(s, name)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not isinstance(s.seed, int) or not 0 <= s.seed <= MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED}], got {s.seed!r}")
    if s.lr <= 0:
        raise ValueError(f"lr must be positive, got {s.lr!r}")
    for name in ("refine", "snap"):
        if not isinstance(getattr(s, name), bool):
            raise ValueError(f"{name} must be a bool, got {getattr(s, name)!r}")
    check_non_negative("refine_margin", s.refine_margin)


def _fit_head(head, features, target, score, settings: LocaliserSettings, desc, progress):
    """Train ``head`` on cached backbone ``features`` (N, 320, s, s) and ``target`` (N, 4)
    fractions (AdamW, cosine schedule, :func:`box_loss`); ``score(head)`` gives the mean
    synthetic-val IoU after each epoch. Leaves ``head`` at its best epoch, in eval mode."""
    device = next(head.parameters()).device
    optimiser = torch.optim.AdamW(
        head.parameters(), lr=settings.lr, weight_decay=settings.weight_decay
    )
    steps_per_epoch = math.ceil(len(features) / settings.batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimiser, T_max=settings.epochs * steps_per_epoch
    )
    generator = torch.Generator().manual_seed(settings.seed)
    fit, best_state = HeadFit(), None
    bar = tqdm(range(settings.epochs), desc=desc, unit="epoch", disable=_quiet(progress))
    for epoch in bar:
        head.train(True)
        order = torch.randperm(len(features), generator=generator)
        total = 0.0
        for step in range(steps_per_epoch):
            index = order[step * settings.batch_size : (step + 1) * settings.batch_size]
            pred = head(features[index].to(device))
            loss = box_loss(pred, target[index].to(device), settings)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
        head.train(False)
        iou = float(score(head))
        fit.losses.append(total / len(features))
        fit.val_ious.append(iou)
        if iou > fit.val_iou:
            fit.val_iou, fit.best_epoch = iou, epoch + 1
            best_state = copy.deepcopy(head.state_dict())
        bar.set_postfix(loss=f"{fit.losses[-1]:.4f}", val_iou=f"{iou:.3f}")
    head.load_state_dict(best_state)
    head.train(False)
    return fit


def _predict(head, features: torch.Tensor) -> np.ndarray:
    """(N, 4) float64 fractions ``head`` gives for cached ``features``."""
    with torch.no_grad():
        return head(features.to(next(head.parameters()).device)).double().cpu().numpy()


def train_localiser(
    settings: LocaliserSettings = DEFAULTS,
    *,
    weights: str | Path | None = None,
    scenes: tuple[list, list] | None = None,
    progress: bool | None = None,
) -> TrainResult:
    """Train the localiser's head on synthetic held scenes (see the module docstring).

    Args:
        settings: sizes, seed, epochs, optimiser and loss weights.
        weights: EfficientNet-Lite0 ImageNet file (None: the ``pretrained`` extra's wheel).
        scenes: (train, val) lists of (image, bbox px) instead of rendering
            ``settings.n`` / ``settings.val_n`` held scenes (e.g. in tests).
        progress: tqdm bars (None: on a terminal).

    Same settings and scenes => the same weights (on the same device and library versions).
    """
    _check_settings(settings)
    start = time.perf_counter()
    device = _resolve_device(settings.device)
    torch.manual_seed(settings.seed)
    model = Localiser.pretrained(
        weights,
        input_size=settings.input_size,
        head_channels=settings.head_channels,
        hidden=settings.hidden,
        dropout=settings.dropout,
        refine=settings.refine,
        refine_margin=settings.refine_margin,
        snap=settings.snap,
    ).to(device)
    if scenes is None:
        train_scenes = render_scenes(
            settings.n, "train", settings.seed, settings.scene_size, progress
        )
        val_scenes = render_scenes(  # other drapes and other picture seeds than training
            settings.val_n, "val", settings.seed, settings.scene_size, progress, settings.n
        )
    else:
        train_scenes, val_scenes = scenes
    size = settings.input_size
    views, targets = [], []
    for i, (image, bbox) in enumerate(train_scenes):
        rng = np.random.default_rng([settings.seed, i])
        height, width = image.shape[:2]
        views.append(resize_frame(image, size))
        targets.append(view_target(bbox, (0.0, 0.0, width, height)))
        for _ in range(settings.views):
            view, target = augmented_view(rng, image, bbox, size)
            views.append(view)
            targets.append(target)
    features = _features(model, views, settings.feature_batch, "features (train)", progress)
    target = torch.tensor(np.stack(targets), dtype=torch.float32)
    val_views = [resize_frame(image, size) for image, _ in val_scenes]
    val_features = _features(model, val_views, settings.feature_batch, "features (val)", progress)
    val_truth = np.stack([box for _, box in val_scenes])
    val_scale = np.array([[im.shape[1] - 1, im.shape[0] - 1] * 2 for im, _ in val_scenes])
    val_boxes = val_truth / val_scale  # the full frames' target fractions

    first = _fit_head(
        model.head,
        features,
        target,
        lambda head: box_iou(_predict(head, val_features), val_boxes).mean(),
        settings,
        "localiser head",
        progress,
    )
    refined = None
    if settings.refine:
        refined = _fit_refinement(
            model, train_scenes, val_scenes, _predict(model.head, val_features) * val_scale,
            settings, progress,
        )  # fmt: skip
    model.train(False)
    snapped = None
    if settings.snap:  # the heads' epochs are picked unsnapped; this scores what locate gives
        frames = [image for image, _ in val_scenes]
        snapped = float(box_iou(model.locate(frames), val_truth).mean())
    return TrainResult(model, first, refined, time.perf_counter() - start, snapped)


def _fit_refinement(model, train_scenes, val_scenes, first_boxes, settings, progress) -> HeadFit:
    """Train the refinement head on :func:`refine_view` windows of the training scenes;
    its epochs are scored by the IoU of the two-pass boxes on the validation scenes, whose
    windows grow the first head's boxes ``first_boxes`` (frame px) by ``refine_margin``."""
    size = model.input_size
    views, targets = [], []
    for i, (image, bbox) in enumerate(train_scenes):
        rng = np.random.default_rng([settings.seed, i, 1])  # not the first head's stream
        for _ in range(settings.refine_views):
            view, target = refine_view(rng, image, bbox, size)
            views.append(view)
            targets.append(target)
    features = _features(model, views, settings.feature_batch, "features (refine)", progress)
    target = torch.tensor(np.stack(targets), dtype=torch.float32)
    frames = [image for image, _ in val_scenes]
    windows, val_views = refine_crops(frames, first_boxes, settings.refine_margin, size)
    val_features = _features(model, val_views, settings.feature_batch, "features (val)", progress)
    truth = np.stack([box for _, box in val_scenes])

    def score(head) -> float:
        return box_iou(windows_to_frame(_predict(head, val_features), windows), truth).mean()

    return _fit_head(model.refine_head, features, target, score, settings, "refine head", progress)
