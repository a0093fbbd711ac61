"""The inference graph and the whole predictor (localiser + torch crop + FashionNet) export
with torch.export and ONNX and reproduce eager outputs; the torch crop matches elasticwarp's."""

import cv2
import numpy as np
import pytest
import torch

from fashionnet import FashionNet
from fashionnet import boxes as fn_boxes
from fashionnet.export import (
    OUTPUT_NAMES,
    PREDICTOR_OUTPUT_NAMES,
    PredictorGraph,
    crop_frames,
    export_onnx,
    export_predictor,
    export_predictor_onnx,
    export_program,
    normalise,
)
from fashionnet.heatmaps import heatmap_argmax
from fashionnet.inputs import evaluation_set, frame_sample
from fashionnet.localiser import Localiser
from fashionnet.vocab import IMAGENET_STD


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


# The whole predictor: localiser + torch crop + FashionNet on full frames.


class BoxNet(torch.nn.Module):
    """A test double of fashionnet.localiser.Localiser: a tiny conv net whose boxes (fractions
    of the frame, x1 < x2, y1 < y2) depend on the image; ``locate`` as the API says."""

    input_size = 32

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 4, 3, stride=2)
        self.head = torch.nn.Linear(4, 4)

    def forward(self, image):
        z = torch.sigmoid(self.head(self.conv(image).mean(dim=(2, 3))))
        low, high = 0.3 * z[:, :2], 0.6 + 0.4 * z[:, 2:]
        return torch.cat([low, high], dim=1)

    def preprocess(self, frames):
        samples = [
            frame_sample(frame, fn_boxes.full_frame(*frame.shape[1::-1])) for frame in frames
        ]
        dataset = evaluation_set(samples, self.input_size)
        return torch.stack([dataset[i]["image"] for i in range(len(dataset))])

    def locate(self, frames):
        with torch.no_grad():
            fractions = self(self.preprocess(frames)).double().numpy()
        extent = np.array([[f.shape[1] - 1, f.shape[0] - 1] * 2 for f in frames])
        return fractions * extent


@pytest.fixture(scope="module")
def localiser():
    torch.manual_seed(1)
    return BoxNet().eval()


def _smooth_frames(count, height=90, width=120):
    """Frames with smooth content (resampling them is meaningful, unlike noise)."""
    rng = np.random.default_rng(3)
    small = rng.integers(0, 256, (count, height // 10, width // 10, 3), dtype=np.uint8)
    return [cv2.resize(f, (width, height), interpolation=cv2.INTER_CUBIC) for f in small]


def _tensor(frames):
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float() / 255.0


def test_exported_predictor_matches_eager_with_dynamic_batch(model, localiser, tmp_path):
    program = export_predictor(localiser, model, (120, 90))
    torch.export.save(program, tmp_path / "predictor.pt2")
    loaded = torch.export.load(tmp_path / "predictor.pt2").module()
    graph = PredictorGraph(localiser, model).eval()
    for batch in (1, 3):
        x = _tensor(_smooth_frames(batch))
        with torch.no_grad():
            expected = graph(x)
        got = loaded(x)
        assert len(got) == len(PREDICTOR_OUTPUT_NAMES)
        for value, want in zip(got, expected, strict=True):
            torch.testing.assert_close(value, want, rtol=1e-5, atol=1e-5)
    boxes, landmarks = expected[:2]
    assert ((boxes[:, 2:] > boxes[:, :2]).all() and (boxes >= 0).all()
            and (boxes[:, 2] <= 119).all() and (boxes[:, 3] <= 89).all())  # fmt: skip
    assert landmarks.shape == (3, 8, 2)


def test_predictor_graph_boxes_and_landmark_mapping_follow_the_predictor(model, localiser):
    # The graph's boxes are the localiser's up to its (torch vs elasticwarp) resize; with the
    # graph's boxes given to fashionnet.Predictor, the same heatmap argmax maps to the same
    # frame pixels (boxes.to_frame) where both crops agree on the argmax.
    frames = _smooth_frames(4)
    graph = PredictorGraph(localiser, model).eval()
    with torch.no_grad():
        boxes, landmarks, scores, heatmaps, _, _ = graph(_tensor(frames))
    np.testing.assert_allclose(boxes.numpy(), localiser.locate(frames), atol=1.0)
    for i in range(len(frames)):
        coords = heatmap_argmax(heatmaps[i : i + 1])[0][0].numpy() * (32 / heatmaps.shape[-1])
        box = boxes[i].double().numpy()
        expected = fn_boxes.to_frame(coords, box, 32)
        np.testing.assert_allclose(landmarks[i].numpy(), expected, rtol=1e-5, atol=1e-3)


def test_torch_crop_equals_the_elasticwarp_crop(localiser):
    frame = _smooth_frames(1)[0]
    x = _tensor([frame])
    # on the pixel grid (integer origin, window of S px) both copy pixels: equal
    box = np.array([10.0, 20.0, 41.0, 51.0])
    expected = evaluation_set([frame_sample(frame, box)], 32)[0]["image"]
    got = normalise(crop_frames(x, torch.tensor(box[None], dtype=torch.float32), 32, 1))[0]
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-4)
    # shrinking sub-pixel crops: within about one 8-bit level on average (antialiasing
    # differs: elasticwarp's filter vs the graph's 2 x 2 supersampling)
    for box in ([5.3, 7.1, 100.2, 80.9], [0.0, 0.0, 119.0, 89.0], [30.0, 10.0, 60.0, 70.5]):
        box = np.array(box)
        expected = evaluation_set([frame_sample(frame, box)], 32)[0]["image"]
        crop = crop_frames(x, torch.tensor(box[None], dtype=torch.float32), 32)
        levels = (normalise(crop)[0] - expected).abs() * torch.tensor(IMAGENET_STD).view(3, 1, 1)
        assert float(levels.mean()) * 255 < 1.5, box


def test_exported_predictor_runs_the_localisers_refinement_pass(model, tmp_path):
    torch.manual_seed(2)
    refining = Localiser(input_size=32, head_channels=4, hidden=8, refine=True).eval()
    frames = _smooth_frames(2)
    x = _tensor(frames)
    graph = PredictorGraph(refining, model).eval()
    with torch.no_grad():
        expected = graph(x)
        first = PredictorGraph(Localiser(input_size=32, head_channels=4, hidden=8), model)
        first.localiser.load_state_dict(refining.state_dict(), strict=False)
        unrefined = first.eval()(x)[0]
    # the two-pass boxes: elasticwarp's crop in locate, the graph's torch crop here
    np.testing.assert_allclose(expected[0].numpy(), refining.locate(frames), atol=1.5)
    np.testing.assert_allclose(unrefined.numpy(), refining.locate(frames, refine=False), atol=1.0)
    assert not np.allclose(expected[0].numpy(), unrefined.numpy(), atol=1.0)
    program = export_predictor(refining, model, (120, 90))
    torch.export.save(program, tmp_path / "refining.pt2")
    got = torch.export.load(tmp_path / "refining.pt2").module()(x)
    for value, want in zip(got, expected, strict=True):
        torch.testing.assert_close(value, want, rtol=1e-5, atol=1e-5)


def test_predictor_onnx_export_matches_eager(model, localiser, tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    path = export_predictor_onnx(localiser, model, (48, 40), tmp_path / "predictor.onnx")
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto)
    assert [o.name for o in proto.graph.output] == list(PREDICTOR_OUTPUT_NAMES)
    x = _tensor(_smooth_frames(1, 40, 48))
    got = ReferenceEvaluator(proto).run(None, {"frame": x.numpy()})
    with torch.no_grad():
        expected = PredictorGraph(localiser, model).eval()(x)
    for value, want in zip(got, expected, strict=True):
        np.testing.assert_allclose(value, want.numpy(), rtol=1e-4, atol=1e-4)


def test_predictor_export_rejects_bad_arguments(model, localiser, tmp_path):
    with pytest.raises(TypeError, match="input_size"):
        PredictorGraph(torch.nn.Linear(2, 2), model)
    with pytest.raises(TypeError, match="FashionNet"):
        PredictorGraph(localiser, torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="supersample"):
        PredictorGraph(localiser, model, supersample=0)
    with pytest.raises(ValueError, match=r"\.onnx"):
        export_predictor_onnx(localiser, model, (48, 40), tmp_path / "p.bin")


def test_exports_restore_the_modules_training_modes(localiser):
    torch.manual_seed(2)
    training = FashionNet(width=0.125, input_size=32, num_categories=5, num_attributes=7).train()
    export_program(training)
    assert training.training
    localiser.train()
    try:
        export_predictor(localiser, training, (120, 90))
        assert training.training and localiser.training
    finally:
        localiser.eval()
    assert not localiser.training
