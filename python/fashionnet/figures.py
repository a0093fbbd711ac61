"""Figures: prediction overlays as the paper's Fig. 1 (heatmaps in red over the picture, blue
crosses at the maxima) and the training curves of a run. Rendered with matplotlib's Agg
backend (no display needed); every function returns the path of the PNG it wrote.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from fashionnet import boxes
from fashionnet.atomic import write_atomic
from fashionnet.data.labels import CATEGORY_NAMES, LANDMARK_SHORT
from fashionnet.vocab import IMAGENET_MEAN, IMAGENET_STD

HEATMAP_ALPHA = 0.75
HIDDEN_ALPHA = 0.35  # crosses of landmarks predicted as not visible
CROSS_SIZE = 90
DPI = 100
OVERLAY_INCHES = 6.0
MIN_INCHES = 1.5


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def prediction_overlay(
    image: np.ndarray,
    heatmaps: np.ndarray,
    landmarks: np.ndarray,
    path: str | Path,
    *,
    visible: np.ndarray | None = None,
    title: str | None = None,
    bbox: np.ndarray | None = None,
    bbox_label: str | None = None,
) -> Path:
    """Draw ``heatmaps`` in red over ``image`` and a blue cross at each landmark.

    Args:
        image: (H, W, 3) uint8 RGB; drawn at most OVERLAY_INCHES * DPI pixels on its longer
            side (see :func:`figure_inches`).
        heatmaps: (K, h, w) in [0, 1]; resized to H x W (pixel-centre aligned).
        landmarks: (K, 2) (x, y) in image pixels.
        path: PNG to write (folders are created).
        visible: (K,) bool; crosses of False entries are drawn faint (default all solid).
        title: text above the picture.
        bbox: (x1, y1, x2, y2) image pixels of the box the network saw (None: the whole
            image): the heatmaps cover its crop (``fashionnet.boxes``) and it is drawn in
            green with ``bbox_label``.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    if heatmaps.ndim != 3:
        raise ValueError(f"heatmaps must be (K, h, w), got shape {heatmaps.shape}")
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.shape != (heatmaps.shape[0], 2):
        raise ValueError(f"landmarks must be ({heatmaps.shape[0]}, 2), got {landmarks.shape}")
    mask = np.ones(len(landmarks), bool) if visible is None else np.asarray(visible, bool)
    inches = figure_inches(*image.shape[1::-1])
    whole = boxes.full_frame(*image.shape[1::-1])
    box = whole if bbox is None else np.asarray(bbox, dtype=np.float64)
    image, landmarks, factors = _fit(image, landmarks, max(inches) * DPI)
    height, width = image.shape[:2]
    peak = heatmaps.max(axis=0)
    if np.array_equal(box, whole):
        strength = cv2.resize(peak, (width, height), interpolation=cv2.INTER_LINEAR)
    else:  # heatmap px -> image px (the box's crop) -> drawn px (pixel-centre aligned)
        (scale_x, _), (offset_x, _) = boxes.crop_affine(box, peak.shape[1])
        (_, scale_y), (_, offset_y) = boxes.crop_affine(box, peak.shape[0])
        matrix = np.array(
            [
                [scale_x * factors[0], 0.0, (offset_x + 0.5) * factors[0] - 0.5],
                [0.0, scale_y * factors[1], (offset_y + 0.5) * factors[1] - 0.5],
            ]
        )
        strength = cv2.warpAffine(peak, matrix, (width, height), flags=cv2.INTER_LINEAR)
    red = np.zeros((height, width, 4), np.float32)
    red[..., 0] = 1.0
    red[..., 3] = np.clip(strength, 0.0, 1.0) * HEATMAP_ALPHA

    plt = _pyplot()
    figure, axes = plt.subplots(figsize=inches, dpi=DPI)
    axes.imshow(image)
    axes.imshow(red)
    for points, alpha in ((landmarks[mask], 1.0), (landmarks[~mask], HIDDEN_ALPHA)):
        axes.scatter(
            points[:, 0],
            points[:, 1],
            marker="x",
            s=CROSS_SIZE,
            c="blue",
            linewidths=2,
            alpha=alpha,
        )
    for (x, y), name, shown in zip(landmarks, LANDMARK_SHORT, mask, strict=True):
        axes.annotate(
            name,
            (x, y),
            xytext=(4, 4),
            textcoords="offset points",
            color="blue",
            fontsize=7,
            alpha=1.0 if shown else HIDDEN_ALPHA,
        )
    if bbox is not None:
        x1, y1, x2, y2 = ((box.reshape(2, 2) + 0.5) * factors - 0.5).reshape(-1)
        axes.add_patch(
            plt.Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, edgecolor="lime", linewidth=2)
        )
        if bbox_label:
            axes.annotate(bbox_label, (x1, y1), xytext=(2, -10), textcoords="offset points",
                          color="lime", fontsize=8)  # fmt: skip
    axes.set_xlim(-0.5, width - 0.5)
    axes.set_ylim(height - 0.5, -0.5)
    axes.axis("off")
    if title:
        axes.set_title(title, fontsize=9)
    return _save(figure, path)


def figure_inches(width: int, height: int) -> tuple[float, float]:
    """Overlay figure size for a ``width`` x ``height`` picture: its longer side
    OVERLAY_INCHES, the shorter one in proportion but at least MIN_INCHES (a 5000 x 1 strip
    gets a legible figure, not a 6 x 30000-inch one)."""
    if width >= height:
        return OVERLAY_INCHES, max(OVERLAY_INCHES * height / width, MIN_INCHES)
    return max(OVERLAY_INCHES * width / height, MIN_INCHES), OVERLAY_INCHES


def _fit(image: np.ndarray, landmarks: np.ndarray, pixels: float):
    """``image`` shrunk (INTER_AREA) so its longer side is at most ``pixels`` (the figure
    cannot show more; the overlay's memory stays bounded), ``landmarks`` with it, and the
    (x, y) shrink factors."""
    height, width = image.shape[:2]
    scale = pixels / max(height, width)
    if scale >= 1:
        return image, landmarks, np.ones(2)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    factors = np.array([size[0] / width, size[1] / height])
    shrunk = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return shrunk, (landmarks + 0.5) * factors - 0.5, factors


def denormalize(image: torch.Tensor) -> np.ndarray:
    """(3, S, S) ImageNet-normalised tensor -> (S, S, 3) uint8 RGB."""
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    pixels = (image.detach().cpu().float() * std + mean).clamp(0, 1) * 255
    return pixels.round().byte().permute(1, 2, 0).numpy()


def dataset_overlays(model, dataset, out_dir: str | Path, count: int, device) -> list[Path]:
    """Overlays of the model's predictions on the first ``count`` (transformed) samples."""
    paths = []
    for index in range(min(count, len(dataset))):
        sample = dataset[index]
        x = sample["image"].unsqueeze(0).to(device)
        prediction = model.predict(x)
        probs = prediction["category_probs"][0].cpu()
        title = f"{CATEGORY_NAMES[int(probs.argmax())]} ({float(probs.max()):.2f})"
        paths.append(
            prediction_overlay(
                denormalize(sample["image"]),
                prediction["heatmaps"][0].cpu().numpy(),
                prediction["landmarks"][0].cpu().numpy(),
                Path(out_dir) / f"test_{index:03d}.png",
                title=title,
            )
        )
    return paths


def training_curves(history: list[dict[str, Any]], path: str | Path) -> Path:
    """Loss, validation NE and validation top-1 per epoch of both stages."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.5), dpi=DPI)
    panels = (
        ("training loss", ("loss_heatmap", "loss_category", "loss_attributes")),
        ("validation NE (mean)", ("val_ne_mean",)),
        ("validation accuracy", ("val_top1", "val_top3")),
    )
    steps = np.arange(1, len(history) + 1)
    for axis, (title, keys) in zip(axes, panels, strict=True):
        for key in keys:
            values = [row.get(key) for row in history]
            values = np.array([np.nan if v is None else v for v in values], dtype=float)
            if np.isfinite(values).any():
                axis.plot(steps, values, marker="o", markersize=3, label=key)
        boundary = sum(1 for row in history if row["stage"] == 1)
        if 0 < boundary < len(history):
            axis.axvline(boundary + 0.5, color="grey", linestyle="--", linewidth=1)
        axis.set_title(title, fontsize=10)
        axis.set_xlabel("epoch (stage 1, then stage 2)")
        if axis.lines:
            axis.legend(fontsize=7)
    return _save(figure, path)


def _save(figure, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close ``figure``; returns the path."""
    try:
        figure.tight_layout()
        return write_atomic(path, lambda stream: figure.savefig(stream, format="png"))
    finally:
        _pyplot().close(figure)
