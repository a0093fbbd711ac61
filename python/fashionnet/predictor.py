"""``fashionnet.Predictor``: landmarks and categories of full camera frames for a robot's
control loop (no file I/O per call; the network is loaded once).

``p = Predictor("best.pt", device="cpu"); r = p(frame)`` for one H x W x 3 uint8 RGB frame,
``p([frame, ...], bboxes=[box | None, ...])`` for a batch. Each frame is cropped to its box
exactly as ``fashionnet evaluate`` crops a sample to its annotated bbox
(``fashionnet.inputs.evaluation_set`` on a sample whose bbox is the box; one
``elasticwarp.Warp``), the crops go through the network as one batch, and the landmarks come
back in frame pixels (``fashionnet.boxes``). The box of a frame is the one given, else the
localiser's (``localiser``: a file ``fashionnet.localiser.Localiser.save`` wrote, or any
object with ``locate(frames) -> (N, 4)`` frame-pixel boxes), else the full frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from fashionnet import boxes
from fashionnet import checkpoint as ckpt
from fashionnet import distributed as dist
from fashionnet._checks import check_frame, check_int
from fashionnet.data.labels import CATEGORY_NAMES, LANDMARK_NAMES
from fashionnet.inputs import evaluation_set, frame_sample
from fashionnet.localiser import Localiser
from fashionnet.model import FashionNet
from fashionnet.runtime import Precision, model_from_checkpoint

DEFAULT_TOPK = 3
VISIBLE_THRESHOLD = 0.5


class Ranked(NamedTuple):
    """One of the top-k classes: index, name (attributes: the index as text), probability."""

    index: int
    name: str
    probability: float


@dataclass(frozen=True, eq=False)
class Prediction:
    """What the network sees in one frame. Coordinates are frame pixels (pixel centres at
    integers, as the dataset records).

    categories / attributes: top-k, most probable first. bbox: (x1, y1, x2, y2) the crop was
    taken from; bbox_source: "given", "localiser" or "full-frame". landmarks (K, 2) float64
    (x, y); scores (K,) the heatmap maxima in [0, 1]; visible (K,) scores >= the predictor's
    threshold; heatmaps (K, S, S) float32 over the box's S x S network input (read-only
    arrays).
    """

    categories: tuple[Ranked, ...]
    attributes: tuple[Ranked, ...]
    bbox: tuple[float, float, float, float]
    bbox_source: str
    landmarks: np.ndarray
    scores: np.ndarray
    visible: np.ndarray
    width: int
    height: int
    heatmaps: np.ndarray = field(repr=False)

    def to_record(self) -> dict[str, Any]:
        """The JSON record of ``fashionnet predict`` (without the image path)."""
        return {
            "width": self.width,
            "height": self.height,
            "bbox": list(self.bbox),
            "bbox_source": self.bbox_source,
            "landmarks": [
                {"name": name, "x": float(x), "y": float(y), "score": float(s), "visible": bool(v)}
                for name, (x, y), s, v in zip(
                    LANDMARK_NAMES, self.landmarks, self.scores, self.visible, strict=True
                )
            ],
            "categories": [c._asdict() for c in self.categories],
            "attributes": [
                {"index": a.index, "probability": a.probability} for a in self.attributes
            ],
        }


class Predictor:
    """A FashionNet (a checkpoint path, or a model: moved to ``device`` and put in eval mode
    in place) ready for frames; see the module docstring.

    ``device`` "cpu", "cuda" or "auto" (CUDA when available); on CUDA the network runs in
    channels_last under autocast as in evaluation. ``topk`` classes are reported;
    ``threshold`` is the heatmap maximum from which a landmark counts as visible.
    """

    def __init__(
        self,
        checkpoint: str | Path | FashionNet,
        device: str = "cpu",
        localiser: Any = None,
        *,
        topk: int = DEFAULT_TOPK,
        threshold: float = VISIBLE_THRESHOLD,
    ) -> None:
        self.topk = check_int("topk", topk, 1)
        self.threshold = float(threshold)
        self.device = dist.resolve_device(device)
        self.precision = Precision.for_device(self.device)
        if isinstance(checkpoint, FashionNet):
            model = checkpoint
        elif isinstance(checkpoint, str | Path):
            path = Path(checkpoint)
            model = model_from_checkpoint(ckpt.load(path), path)
        else:
            raise TypeError(
                f"checkpoint must be a path or a FashionNet, got {type(checkpoint).__name__}"
            )
        self.model = model.to(self.device, memory_format=self.precision.memory_format).eval()
        self.input_size = model.input_size
        self.localiser = load_localiser(localiser, self.device)

    def __call__(self, frames, bboxes=None):
        """Predict one frame (H x W x 3 uint8 RGB; ``bboxes`` None or one box) -> Prediction,
        or a sequence of frames (``bboxes`` None or one box or None per frame) -> list."""
        single = isinstance(frames, np.ndarray) and frames.ndim == 3
        if single:
            frames, bboxes = [frames], None if bboxes is None else [bboxes]
        frames = [check_frame(f"frames[{i}]", frame) for i, frame in enumerate(frames)]
        if not frames:
            raise ValueError("frames must hold at least one frame, got none")
        chosen = self.boxes(frames, bboxes)
        results = self._predict(frames, chosen)
        return results[0] if single else results

    def boxes(self, frames: list[np.ndarray], bboxes=None) -> list[tuple[np.ndarray, str]]:
        """The (box, source) of every frame: the given ones (checked), the localiser's for
        the frames without one, else the full frames."""
        if bboxes is None:
            bboxes = [None] * len(frames)
        if len(bboxes) != len(frames):
            raise ValueError(
                f"bboxes must hold one box per frame ({len(frames)}), got {len(bboxes)}"
            )
        chosen: list[Any] = [None] * len(frames)
        for i, (frame, box) in enumerate(zip(frames, bboxes, strict=True)):
            if box is not None:
                chosen[i] = (boxes.check_box(f"bboxes[{i}]", box, *frame.shape[1::-1]), boxes.GIVEN)
        missing = [i for i, item in enumerate(chosen) if item is None]
        if self.localiser is None:
            for i in missing:
                chosen[i] = (boxes.full_frame(*frames[i].shape[1::-1]), boxes.FULL_FRAME)
        elif missing:
            names = [f"frames[{i}]" for i in missing]
            found = locate(self.localiser, [frames[i] for i in missing], names)
            for i, box in zip(missing, found, strict=True):
                chosen[i] = (box, boxes.LOCALISER)
        return chosen

    def _predict(self, frames, chosen) -> list[Prediction]:
        size = self.input_size
        dataset = evaluation_set(
            [frame_sample(f, box) for f, (box, _) in zip(frames, chosen, strict=True)], size
        )
        batch = torch.stack([dataset[i]["image"] for i in range(len(dataset))])
        batch = batch.to(self.device, memory_format=self.precision.memory_format)
        with torch.inference_mode(), self.precision.autocast(self.device):
            output = self.model.predict(batch)
        output = {k: v.float().cpu().numpy() for k, v in output.items()}
        k_cat = min(self.topk, output["category_probs"].shape[1])
        k_attr = min(self.topk, output["attribute_probs"].shape[1])
        results = []
        for i, (frame, (box, source)) in enumerate(zip(frames, chosen, strict=True)):
            scores = output["landmark_scores"][i].astype(np.float64)
            categories = _top(output["category_probs"][i], k_cat, CATEGORY_NAMES)
            attributes = _top(output["attribute_probs"][i], k_attr, None)
            results.append(
                Prediction(
                    categories=categories,
                    attributes=attributes,
                    bbox=tuple(float(v) for v in box),
                    bbox_source=source,
                    landmarks=_frozen(boxes.to_frame(output["landmarks"][i], box, size)),
                    scores=_frozen(scores),
                    visible=_frozen(scores >= self.threshold),
                    width=frame.shape[1],
                    height=frame.shape[0],
                    heatmaps=_frozen(output["heatmaps"][i]),
                )
            )
        return results


def _top(probs: np.ndarray, k: int, names: Sequence[str] | None) -> tuple[Ranked, ...]:
    top = torch.topk(torch.from_numpy(probs), k)
    return tuple(
        Ranked(int(i), names[int(i)] if names and int(i) < len(names) else str(int(i)), float(p))
        for p, i in zip(top.values, top.indices, strict=True)
    )


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array)
    array.setflags(write=False)
    return array


def locate(localiser: Any, frames: list[np.ndarray], names: list[str]) -> list[np.ndarray]:
    """The localiser's boxes of ``frames``, each checked (``boxes.check_box``) against its
    frame; ``names[i]`` names frame i in the errors."""
    found = np.asarray(localiser.locate(frames), np.float64)
    if found.shape != (len(frames), 4):
        raise ValueError(f"the localiser must return ({len(frames)}, 4) boxes, got {found.shape}")
    return [
        boxes.check_box(f"the localiser's box of {name}", box, *frame.shape[1::-1])
        for name, frame, box in zip(names, frames, found, strict=True)
    ]


def load_localiser(localiser: Any, device: torch.device) -> Any:
    """None, an object with ``locate``, or a file ``Localiser.save`` wrote (loaded here)."""
    if localiser is None or callable(getattr(localiser, "locate", None)):
        return localiser
    if not isinstance(localiser, str | Path):
        raise TypeError(
            "localiser must be None, a file path or an object with locate(frames), got "
            f"{type(localiser).__name__}"
        )
    return Localiser.load(localiser, device=str(device))
