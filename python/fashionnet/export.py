"""Export FashionNet's inference graph for deployment (torch.export and ONNX).

The exported graph takes a (B, 3, S, S) float32 normalised image and returns the tuple
(heatmaps (B, K, S, S), category logits (B, C), attribute logits (B, A)); the batch size B is
dynamic, S is fixed by the model's ``input_size``. The model is exported in eval mode.

The whole predictor (:class:`PredictorGraph`, :func:`export_predictor`: localiser, crop in
torch ops, FashionNet) takes full frames of one fixed size and returns boxes and landmarks in
frame pixels with the logits.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import torch
from torch import nn

from fashionnet._checks import check_int
from fashionnet.heatmaps import heatmap_argmax
from fashionnet.model import INPUT_CHANNELS, FashionNet
from fashionnet.vocab import IMAGENET_MEAN, IMAGENET_STD

OUTPUT_NAMES = ("heatmaps", "category", "attributes")
INPUT_NAME = "image"
EXAMPLE_BATCH = 2
MAX_BATCH = 1024


class InferenceGraph(nn.Module):
    """FashionNet's forward with a tuple output (heatmaps, category, attributes)."""

    def __init__(self, model: FashionNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        outputs = self.model(image)
        return tuple(outputs[name] for name in OUTPUT_NAMES)


def _prepare(model: FashionNet) -> tuple[InferenceGraph, torch.Tensor, dict]:
    if not isinstance(model, FashionNet):
        raise TypeError(f"model must be a FashionNet, got {type(model).__name__}")
    graph = InferenceGraph(model)
    parameter = next(model.parameters())
    size = model.input_size
    example = torch.zeros(
        EXAMPLE_BATCH, INPUT_CHANNELS, size, size, dtype=parameter.dtype, device=parameter.device
    )
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    return graph, example, {"image": {0: batch}}


@contextmanager
def _evaluating(*modules: nn.Module):
    """Eval mode while exporting; each module's training mode is restored afterwards."""
    modes = [module.training for module in modules]
    try:
        for module in modules:
            module.eval()
        yield
    finally:
        for module, mode in zip(modules, modes, strict=True):
            module.train(mode)


def _onnx_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix != ".onnx":
        raise ValueError(f"path must end in .onnx, got {str(path)!r}")
    return path


def _save_onnx(
    graph: nn.Module,
    example: torch.Tensor,
    dynamic: dict,
    names: tuple[str, tuple[str, ...]],
    path: Path,
) -> Path:
    """ONNX-export ``graph`` on ``example`` (dynamo exporter; ``names`` = (input, outputs))
    and write it to ``path``."""
    program = torch.onnx.export(
        graph,
        (example,),
        dynamo=True,
        verbose=False,
        input_names=[names[0]],
        output_names=list(names[1]),
        dynamic_shapes=dynamic,
        external_data=False,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    program.save(str(path))
    return path


def export_program(model: FashionNet) -> torch.export.ExportedProgram:
    """torch.export the eval-mode inference graph (dynamic batch).

    Run it with ``program.module()(image)`` -> (heatmaps, category, attributes); save it with
    ``torch.export.save(program, "model.pt2")``.
    """
    graph, example, dynamic = _prepare(model)
    with _evaluating(model):
        return torch.export.export(graph, (example,), dynamic_shapes=dynamic)


def export_onnx(model: FashionNet, path: str | Path) -> Path:
    """Write the eval-mode inference graph to an ONNX file (dynamo exporter, dynamic batch).

    Input "image" (B, 3, S, S) float32; outputs "heatmaps", "category", "attributes".
    Returns the path written.
    """
    path = _onnx_path(path)
    graph, example, dynamic = _prepare(model)
    with _evaluating(model):
        return _save_onnx(graph, example, dynamic, (INPUT_NAME, OUTPUT_NAMES), path)


#: Outputs of the whole predictor's graph (:class:`PredictorGraph`).
PREDICTOR_OUTPUT_NAMES = ("boxes", "landmarks", "scores", "heatmaps", "category", "attributes")
FRAME_NAME = "frame"
#: Sub-samples per output pixel and axis of the graph's crop (see :func:`crop_frames`).
DEFAULT_SUPERSAMPLE = 2


def normalise(image: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> ImageNet-normalised (fashionnet.vocab)."""
    mean = torch.tensor(IMAGENET_MEAN, dtype=image.dtype, device=image.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=image.dtype, device=image.device).view(1, 3, 1, 1)
    return (image - mean) / std


def crop_windows(boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 4) frame-pixel boxes -> (origin (B, 2), size (B, 2)) of evaluation's crop window:
    origin (x1, y1), size round(x2 - x1) + 1 by round(y2 - y1) + 1 px (at least 1), as
    ``fashionnet.transforms.BBoxCrop`` without margin."""
    origin = boxes[:, :2]
    size = torch.clamp(torch.round(boxes[:, 2:] - boxes[:, :2]) + 1.0, min=1.0)
    return origin, size


def crop_frames(
    frames: torch.Tensor, boxes: torch.Tensor, size: int, supersample: int = DEFAULT_SUPERSAMPLE
) -> torch.Tensor:
    """Evaluation's crop-and-resize of each frame to its box in pure torch ops.

    frames (B, C, H, W), boxes (B, 4) frame pixels -> (B, C, size, size): output pixel i
    samples frame x = x1 + (i + 0.5) * w / size - 0.5 (w the crop window's width; likewise y)
    bilinearly, replicating the border, as ``Warp.crop`` + ``Warp.resize`` do. With
    ``supersample`` f > 1 each output pixel averages f x f such samples (a box filter against
    aliasing where the crop shrinks; elasticwarp antialiases its resize)."""
    batch, channels, height, width = frames.shape
    origin, window = crop_windows(boxes)
    frame_size = torch.tensor([width, height], dtype=frames.dtype, device=frames.device)
    scale = window / frame_size  # (B, 2)
    shift = (2.0 * origin + window) / frame_size - 1.0
    zero = torch.zeros_like(scale[:, 0])
    theta = torch.stack(
        [
            torch.stack([scale[:, 0], zero, shift[:, 0]], dim=1),
            torch.stack([zero, scale[:, 1], shift[:, 1]], dim=1),
        ],
        dim=1,
    )
    side = size * supersample
    grid = nn.functional.affine_grid(theta, [batch, channels, side, side], align_corners=False)
    crops = nn.functional.grid_sample(
        frames, grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return nn.functional.avg_pool2d(crops, supersample) if supersample > 1 else crops


class PredictorGraph(nn.Module):
    """The whole predictor (localiser + FashionNet) on frames of one fixed size.

    Input ``frame`` (B, 3, H, W) float32 RGB in [0, 1] (uint8 / 255). The frame is resized to
    the localiser's S_l x S_l (bilinear, antialiased) and normalised; the localiser's boxes
    (fractions) are scaled by (W-1, H-1) to frame pixels (then refined by its second pass
    when it has a ``refine_head``); each frame is cropped to its box by
    :func:`crop_frames` at the network's input size S and normalised; FashionNet runs on the
    crops. Returns (boxes (B, 4) frame px, landmarks (B, K, 2) frame px (heatmap argmax
    mapped as fashionnet.boxes.to_frame), scores (B, K) heatmap maxima, heatmaps
    (B, K, h, w), category logits (B, C), attribute logits (B, A)).

    A snapping localiser's GrabCut step (fashionnet.snap, OpenCV host code, not a tensor
    program) is not in the graph: its boxes are ``locate(frames, snap=False)``'s.
    """

    def __init__(
        self, localiser: nn.Module, model: FashionNet, supersample: int = DEFAULT_SUPERSAMPLE
    ) -> None:
        super().__init__()
        if not isinstance(model, FashionNet):
            raise TypeError(f"model must be a FashionNet, got {type(model).__name__}")
        if not isinstance(localiser, nn.Module) or not hasattr(localiser, "input_size"):
            raise TypeError(
                "localiser must be an nn.Module with input_size (fashionnet.localiser), got "
                f"{type(localiser).__name__}"
            )
        self.localiser, self.model = localiser, model
        self.supersample = check_int("supersample", supersample, 1)

    def forward(self, frame: torch.Tensor) -> tuple[torch.Tensor, ...]:
        height, width = frame.shape[-2:]
        side = self.localiser.input_size
        small = nn.functional.interpolate(
            frame, size=(side, side), mode="bilinear", align_corners=False, antialias=True
        )
        fractions = self.localiser(normalise(small))
        extent = torch.tensor(
            [width - 1, height - 1, width - 1, height - 1], dtype=frame.dtype, device=frame.device
        )
        boxes = fractions * extent
        if getattr(self.localiser, "refine_head", None) is not None:
            boxes = self._refine(frame, boxes)
        size = self.model.input_size
        crops = normalise(crop_frames(frame, boxes, size, self.supersample))
        outputs = self.model(crops)
        heatmaps = outputs["heatmaps"].float()
        coords, scores = heatmap_argmax(heatmaps)
        inputs = coords * (size / heatmaps.shape[-1])
        origin, window = crop_windows(boxes)
        landmarks = origin[:, None] + (inputs + 0.5) * (window[:, None] / size) - 0.5
        return boxes, landmarks, scores, heatmaps, outputs["category"], outputs["attributes"]

    def _refine(self, frame: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """The localiser's second pass (fashionnet.localiser.refine_window): the frame
        cropped to each box grown by ``refine_margin`` per side, the refinement head's
        fractions of that window mapped back to frame pixels."""
        margin = self.localiser.refine_margin
        extent = boxes[:, 2:] - boxes[:, :2]
        origin = boxes[:, :2] - margin * extent
        window = torch.clamp(torch.round(extent * (1 + 2 * margin)) + 1.0, min=2.0)
        crop = torch.cat([origin, origin + window - 1.0], dim=1)
        side = self.localiser.input_size
        fractions = self.localiser.forward_refine(
            normalise(crop_frames(frame, crop, side, self.supersample))
        )
        return origin.repeat(1, 2) + fractions * (window - 1.0).repeat(1, 2)


def _predictor_example(graph: PredictorGraph, frame_size: tuple[int, int]):
    width, height = (check_int("frame_size", side, 1) for side in frame_size)
    parameter = next(graph.model.parameters())
    example = torch.rand(EXAMPLE_BATCH, INPUT_CHANNELS, height, width, dtype=parameter.dtype,
                         device=parameter.device)  # fmt: skip
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    return example, {FRAME_NAME: {0: batch}}


def export_predictor(
    localiser: nn.Module,
    model: FashionNet,
    frame_size: tuple[int, int],
    supersample: int = DEFAULT_SUPERSAMPLE,
) -> torch.export.ExportedProgram:
    """torch.export the eval-mode :class:`PredictorGraph` for (width, height) ``frame_size``
    frames (dynamic batch). Run it with ``program.module()(frame)``."""
    graph = PredictorGraph(localiser, model, supersample)
    with _evaluating(localiser, model):
        example, dynamic = _predictor_example(graph, frame_size)
        return torch.export.export(graph, (example,), dynamic_shapes=dynamic)


def export_predictor_onnx(
    localiser: nn.Module,
    model: FashionNet,
    frame_size: tuple[int, int],
    path: str | Path,
    supersample: int = DEFAULT_SUPERSAMPLE,
) -> Path:
    """Write the eval-mode :class:`PredictorGraph` for (width, height) ``frame_size`` frames to
    an ONNX file (dynamo exporter, dynamic batch). Input "frame" (B, 3, H, W) float32 in
    [0, 1]; outputs PREDICTOR_OUTPUT_NAMES. Returns the path written."""
    path = _onnx_path(path)
    graph = PredictorGraph(localiser, model, supersample)
    with _evaluating(localiser, model):
        example, dynamic = _predictor_example(graph, frame_size)
        names = (FRAME_NAME, PREDICTOR_OUTPUT_NAMES)
        return _save_onnx(graph, example, dynamic, names, path)
