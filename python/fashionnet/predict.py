"""Landmarks and categories for image files: ``fashionnet predict CHECKPOINT IMAGE...``.

Each picture goes through :class:`fashionnet.Predictor` (the one inference path): cropped to
its box exactly as evaluation crops a sample to its annotated bbox
(``fashionnet.inputs.evaluation_set``; one ``elasticwarp.Warp`` resizes the crop to the
network input S x S, OpenCV's pixel-centre convention, antialiased when it shrinks) and
normalised as in evaluation; the predictions are mapped back to the picture's pixels
(``fashionnet.boxes.to_frame``; for the full frame ``x = (x_in + 0.5) * W / S - 0.5``). The
box is the one given (``--bbox`` / ``--boxes``), else the localiser's (``--localiser``),
else the full frame. The JSON (``predictions.json``) lists, per image: the path, image
size, the bbox (x1, y1, x2, y2 frame pixels) and its source ("given", "localiser",
"full-frame"), 8 landmarks (name, x, y in image pixels, score = heatmap maximum in [0, 1],
visible = score >= ``threshold``), the top-k categories with probabilities and the top-k
attributes; an overlay PNG per image as in the paper's Fig. 1, with the box drawn (unless
it is the full frame).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fashionnet import boxes
from fashionnet._checks import check_int
from fashionnet.data import read_image
from fashionnet.data.images import image_size
from fashionnet.figures import prediction_overlay
from fashionnet.predictor import DEFAULT_TOPK, VISIBLE_THRESHOLD, Predictor
from fashionnet.rundir import write_json_atomic

__all__ = ["DEFAULT_TOPK", "PREDICTIONS_JSON", "VISIBLE_THRESHOLD", "predict_images"]

PREDICTIONS_JSON = "predictions.json"
BOXES_CSV_HEADER = ("image", "x1", "y1", "x2", "y2")


def parse_box(text: str) -> tuple[float, float, float, float]:
    """ "x1,y1,x2,y2" -> 4 finite floats with x1 < x2 and y1 < y2 (ValueError naming the
    text otherwise; the frame bounds are checked once the image is read)."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"box must be 4 numbers x1,y1,x2,y2, got {text!r}") from None
    if len(values) != 4:
        raise ValueError(f"box must be 4 numbers x1,y1,x2,y2, got {len(values)} in {text!r}")
    if not np.isfinite(values).all():
        raise ValueError(f"box must be finite, got {text!r}")
    if not (values[0] < values[2] and values[1] < values[3]):
        raise ValueError(f"box is empty (needs x1 < x2 and y1 < y2), got {text!r}")
    return tuple(values)


def read_boxes(path: str | Path) -> dict[str, tuple[float, float, float, float]]:
    """Boxes per image path from a CSV file (header image,x1,y1,x2,y2) or a ``.json`` file
    ({"image path": [x1, y1, x2, y2]}); ValueError naming the file and entry otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--boxes file {str(path)!r} does not exist")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            entries = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"--boxes {path}: not valid JSON ({error})") from None
        if not isinstance(entries, dict):
            raise ValueError(f"--boxes {path}: must hold an object {{image: [x1, y1, x2, y2]}}")
        items = [
            (str(k), ",".join(map(str, v)) if isinstance(v, list) else repr(v))
            for k, v in entries.items()
        ]
    else:
        rows = [row for row in csv.reader(text.splitlines()) if row]
        header = tuple(c.strip() for c in rows[0]) if rows else ()
        if header != BOXES_CSV_HEADER:
            raise ValueError(
                f"--boxes {path}: the CSV header must be {','.join(BOXES_CSV_HEADER)}, "
                f"got {','.join(header)!r}"
            )
        items = [(row[0].strip(), ",".join(row[1:])) for row in rows[1:]]
    found: dict[str, tuple[float, float, float, float]] = {}
    for image, value in items:
        if image in found:
            raise ValueError(f"--boxes {path}: image {image!r} has two boxes")
        try:
            found[image] = parse_box(value)
        except ValueError as error:
            raise ValueError(f"--boxes {path}: image {image!r}: {error}") from None
    return found


def boxes_for_images(
    images: Sequence[str | Path], table: dict[str, Sequence[float]], source: str
) -> list[Sequence[float]]:
    """The box of each image from ``table`` (keys: paths as given or naming the same file);
    ValueError for an image without a box or an entry naming none of the images."""
    by_file = {Path(k).resolve(): v for k, v in table.items()}
    chosen, used = [], set()
    for image in images:
        key = Path(image).resolve()
        if key not in by_file:
            raise ValueError(f"{source} has no box for image {str(image)!r}")
        chosen.append(by_file[key])
        used.add(key)
    unknown = [k for k in table if Path(k).resolve() not in used]
    if unknown:
        raise ValueError(f"{source} names images not given to predict: {', '.join(unknown[:5])}")
    return chosen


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
    bboxes: Sequence[Sequence[float] | None] | None = None,
    bbox_option: str = "bbox",
    localiser: Any = None,
) -> list[dict[str, Any]]:
    """Predict every image; write out_dir/predictions.json and overlays; return the records.

    ``bboxes``: None, or one box (x1, y1, x2, y2 frame pixels) or None per image; images
    without one are cropped to the ``localiser``'s box (see :class:`Predictor`), else taken
    whole. Every box is checked against its image before anything is predicted (errors name
    ``bbox_option`` and the value). Existing outputs are replaced only with ``force``; an
    input image never is."""
    check_int("topk", topk, 1)
    if not images:
        raise ValueError("images must name at least one image file, got none")
    paths = [Path(p) for p in images]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"image files do not exist: {', '.join(missing)}")
    if bboxes is None:
        bboxes = [None] * len(paths)
    if len(bboxes) != len(paths):
        raise ValueError(f"bboxes must hold one entry per image ({len(paths)}), got {len(bboxes)}")
    bboxes = [
        None
        if box is None
        else boxes.check_box(f"{bbox_option} for {path}", box, *image_size(path))
        for path, box in zip(paths, bboxes, strict=True)
    ]
    check_outputs(paths, Path(out_dir), figures, force)
    predictor = Predictor(checkpoint, device=device, localiser=localiser, topk=topk,
                          threshold=threshold)  # fmt: skip
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for index, (path, box) in enumerate(zip(paths, bboxes, strict=True)):
        image = read_image(path)
        result = predictor(image, box)
        record = {"image": str(path), **result.to_record()}
        if figures:
            overlay = overlay_path(out_dir, index, path)
            best = result.categories[0]
            whole = result.bbox_source == boxes.FULL_FRAME  # drawn as before: no box
            prediction_overlay(
                image,
                result.heatmaps,
                result.landmarks,
                overlay,
                visible=result.visible,
                title=f"{best.name} ({best.probability:.2f})",
                bbox=None if whole else np.array(result.bbox),
                bbox_label=result.bbox_source,
            )
            record["overlay"] = str(overlay)
        records.append(record)
    write_json_atomic(out_dir / PREDICTIONS_JSON, records)
    return records
