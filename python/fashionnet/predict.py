"""Landmarks and categories for image files: ``fashionnet predict CHECKPOINT IMAGE...``.

Each picture is taken as the garment's crop (crop to the garment first for best results): it
goes through the evaluation path (``fashionnet.inputs.evaluation_set``) as a sample whose
bbox is the full frame, i.e. one ``elasticwarp.Warp`` resizes it to the network input (S x S,
OpenCV's pixel-centre convention, antialiased when it shrinks) and it is normalised as in
evaluation; the predictions are mapped back to the picture's pixels with
``x = (x_in + 0.5) * W / S - 0.5`` (likewise y with H). The JSON (``predictions.json``) lists,
per image: the path, image size, 8 landmarks (name, x, y in image pixels, score = heatmap
maximum in [0, 1], visible = score >= ``threshold``), the top-k categories with probabilities
and the top-k attributes; an overlay PNG per image as in the paper's Fig. 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet import checkpoint as ckpt
from fashionnet import distributed as dist
from fashionnet._checks import check_int
from fashionnet.data import read_image
from fashionnet.data.labels import CATEGORY_NAMES, LANDMARK_NAMES
from fashionnet.figures import prediction_overlay
from fashionnet.inputs import evaluation_set, whole_image_sample
from fashionnet.rundir import write_json_atomic
from fashionnet.runtime import model_from_checkpoint

PREDICTIONS_JSON = "predictions.json"
DEFAULT_TOPK = 3
VISIBLE_THRESHOLD = 0.5


def preprocess(image: np.ndarray, size: int) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, size, size) float32, ImageNet-normalised: the image as
    evaluation sees a sample whose bbox is the full frame."""
    return evaluation_set([whole_image_sample(image)], size)[0]["image"]


def to_image_pixels(points: np.ndarray, size: int, width: int, height: int) -> np.ndarray:
    """(K, 2) input-pixel (x, y) -> picture pixels (pixel-centre aligned resize inverse)."""
    scale = np.array([width / size, height / size])
    return (np.asarray(points, dtype=np.float64) + 0.5) * scale - 0.5


def overlay_path(out_dir: Path, index: int, image: Path) -> Path:
    """Where the overlay of the ``index``-th image goes."""
    return out_dir / f"{index:03d}_{image.stem}_overlay.png"


def check_outputs(images: list[Path], out_dir: Path, figures: bool, force: bool) -> None:
    """Refuse outputs that would replace an input image (always) or an existing file (unless
    ``force``), before anything is written."""
    outputs = [out_dir / PREDICTIONS_JSON]
    if figures:
        outputs += [overlay_path(out_dir, i, image) for i, image in enumerate(images)]
    inputs = {image.resolve() for image in images}
    clashes = [str(o) for o in outputs if o.resolve() in inputs]
    if clashes:
        raise ValueError(
            f"refusing to write {clashes[0]}: it is an input image of this command "
            "(choose another --out)"
        )
    existing = [o.name for o in outputs if o.exists() or o.is_symlink()]
    if existing and not force:
        shown = ", ".join(existing[:5])
        if len(existing) > 5:
            shown += f" and {len(existing) - 5} more"
        raise ValueError(
            f"{out_dir} already holds {shown}; pass --force to replace them or choose another --out"
        )


def predict_images(
    checkpoint: str | Path,
    images: list[str | Path],
    *,
    out_dir: str | Path,
    topk: int = DEFAULT_TOPK,
    device: str = "auto",
    threshold: float = VISIBLE_THRESHOLD,
    figures: bool = True,
    force: bool = False,
) -> list[dict[str, Any]]:
    """Predict every image; write out_dir/predictions.json and overlays; return the records.

    Existing outputs are replaced only with ``force``; an input image never is."""
    check_int("topk", topk, 1)
    if not images:
        raise ValueError("images must name at least one image file, got none")
    paths = [Path(p) for p in images]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"image files do not exist: {', '.join(missing)}")
    check_outputs(paths, Path(out_dir), figures, force)
    checkpoint = Path(checkpoint)
    state = ckpt.load(checkpoint)
    torch_device = dist.resolve_device(device)
    model = model_from_checkpoint(state, checkpoint).to(torch_device).eval()
    size = model.input_size
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for index, path in enumerate(paths):
        image = read_image(path)
        height, width = image.shape[:2]
        prediction = model.predict(preprocess(image, size).unsqueeze(0).to(torch_device))
        points = to_image_pixels(prediction["landmarks"][0].cpu().numpy(), size, width, height)
        scores = prediction["landmark_scores"][0].float().cpu().numpy()
        probs = prediction["category_probs"][0].cpu()
        k = min(topk, probs.numel())
        top = torch.topk(probs, k)
        attr = torch.topk(prediction["attribute_probs"][0].cpu(), k)
        record = {
            "image": str(path),
            "width": width,
            "height": height,
            "landmarks": [
                {
                    "name": name,
                    "x": float(x),
                    "y": float(y),
                    "score": float(score),
                    "visible": bool(score >= threshold),
                }
                for name, (x, y), score in zip(LANDMARK_NAMES, points, scores, strict=True)
            ],
            "categories": [
                {"index": int(i), "name": CATEGORY_NAMES[int(i)], "probability": float(p)}
                for p, i in zip(top.values, top.indices, strict=True)
            ],
            "attributes": [
                {"index": int(i), "probability": float(p)}
                for p, i in zip(attr.values, attr.indices, strict=True)
            ],
        }
        if figures:
            heatmaps = prediction["heatmaps"][0].float().cpu().numpy()
            overlay = overlay_path(out_dir, index, path)
            best = record["categories"][0]
            prediction_overlay(
                image,
                heatmaps,
                points,
                overlay,
                visible=scores >= threshold,
                title=f"{best['name']} ({best['probability']:.2f})",
            )
            record["overlay"] = str(overlay)
        records.append(record)
    write_json_atomic(out_dir / PREDICTIONS_JSON, records)
    return records
