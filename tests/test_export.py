"""The inference graph exports with torch.export and ONNX and reproduces eager outputs."""

import numpy as np
import pytest
import torch

from fashionnet import FashionNet
from fashionnet.export import OUTPUT_NAMES, export_onnx, export_program


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return FashionNet(width=0.125, input_size=32, num_categories=5, num_attributes=7).eval()


def eager(model, x):
    with torch.no_grad():
        outputs = model(x)
    return [outputs[name] for name in OUTPUT_NAMES]


def test_exported_program_matches_eager_with_dynamic_batch(model, tmp_path):
    program = export_program(model)
    path = tmp_path / "fashionnet.pt2"
    torch.export.save(program, path)
    loaded = torch.export.load(path).module()
    for batch in (1, 3):
        x = torch.randn(batch, 3, 32, 32)
        got = loaded(x)
        for value, expected in zip(got, eager(model, x), strict=True):
            torch.testing.assert_close(value, expected, rtol=1e-5, atol=1e-6)


def test_onnx_export_matches_eager(model, tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    path = export_onnx(model, tmp_path / "fashionnet.onnx")
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto)
    assert [o.name for o in proto.graph.output] == list(OUTPUT_NAMES)
    assert proto.graph.input[0].type.tensor_type.shape.dim[0].dim_param  # dynamic batch
    evaluator = ReferenceEvaluator(proto)
    for batch in (1, 3):
        x = torch.randn(batch, 3, 32, 32)
        got = evaluator.run(None, {"image": x.numpy()})
        for value, expected in zip(got, eager(model, x), strict=True):
            np.testing.assert_allclose(value, expected.numpy(), rtol=1e-4, atol=1e-5)


def test_export_rejects_bad_arguments(model, tmp_path):
    with pytest.raises(TypeError, match="FashionNet"):
        export_program(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match=r"\.onnx"):
        export_onnx(model, tmp_path / "model.bin")
