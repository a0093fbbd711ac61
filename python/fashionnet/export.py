"""Export FashionNet's inference graph for deployment (torch.export and ONNX).

The exported graph takes a (B, 3, S, S) float32 normalised image and returns the tuple
(heatmaps (B, K, S, S), category logits (B, C), attribute logits (B, A)); the batch size B is
dynamic, S is fixed by the model's ``input_size``. The model is exported in eval mode.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from fashionnet.model import INPUT_CHANNELS, FashionNet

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
    graph = InferenceGraph(model).eval()
    parameter = next(model.parameters())
    size = model.input_size
    example = torch.zeros(
        EXAMPLE_BATCH, INPUT_CHANNELS, size, size, dtype=parameter.dtype, device=parameter.device
    )
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    return graph, example, {"image": {0: batch}}


def export_program(model: FashionNet) -> torch.export.ExportedProgram:
    """torch.export the eval-mode inference graph (dynamic batch).

    Run it with ``program.module()(image)`` -> (heatmaps, category, attributes); save it with
    ``torch.export.save(program, "model.pt2")``.
    """
    graph, example, dynamic = _prepare(model)
    was_training = model.training
    try:
        return torch.export.export(graph, (example,), dynamic_shapes=dynamic)
    finally:
        model.train(was_training)


def export_onnx(model: FashionNet, path: str | Path) -> Path:
    """Write the eval-mode inference graph to an ONNX file (dynamo exporter, dynamic batch).

    Input "image" (B, 3, S, S) float32; outputs "heatmaps", "category", "attributes".
    Returns the path written.
    """
    path = Path(path)
    if path.suffix != ".onnx":
        raise ValueError(f"path must end in .onnx, got {str(path)!r}")
    graph, example, dynamic = _prepare(model)
    was_training = model.training
    try:
        program = torch.onnx.export(
            graph,
            (example,),
            dynamo=True,
            verbose=False,
            input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES),
            dynamic_shapes=dynamic,
            external_data=False,
        )
    finally:
        model.train(was_training)
    path.parent.mkdir(parents=True, exist_ok=True)
    program.save(str(path))
    return path
