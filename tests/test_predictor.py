"""fashionnet.Predictor on full frames: the crop is evaluate's, results are in frame pixels
(hand-made frames with a known box), batched equals one by one, boxes from a localiser, bad
frames and boxes are clear errors; ``fashionnet predict --bbox / --boxes``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import fashionnet
from fashionnet import boxes, cli
from fashionnet import config as cfg
from fashionnet.data import SampleDataset, open_dataset, read_image
from fashionnet.data.labels import NUM_CATEGORIES, NUM_LANDMARKS
from fashionnet.inputs import evaluation_set
from fashionnet.loader import make_loader
from fashionnet.localiser import Localiser
from fashionnet.model import FashionNet


@pytest.fixture(scope="module")
def garments(tiny_run):
    """The tiny run's checkpoint and its synthetic garments (records with annotated bboxes)."""
    cache = Path(cfg.load(tiny_run.config).data.cache_dir)
    root = sorted(cache.glob("*/Img/img/*/*.jpg"))[0].parents[3]
    return tiny_run.run_dir / "best.pt", open_dataset(root, "deepfashion")


@pytest.fixture(scope="module")
def predictor(garments):
    return fashionnet.Predictor(garments[0], device="cpu", topk=3)


def _evaluate_path(model, record):
    """Evaluate's prediction of one record (its bbox's crop): input-pixel landmarks, probs."""
    dataset = evaluation_set(SampleDataset([record]), model.input_size)
    batch = next(iter(make_loader(dataset, batch_size=1, shuffle=False, seed=0)))
    with torch.no_grad():
        return model.predict(batch["image"])


def test_predictor_with_the_annotated_box_equals_evaluates_prediction(garments, predictor):
    _, samples = garments
    for record in samples.records[:3]:
        expected = _evaluate_path(predictor.model, record)
        frame = read_image(record["path"])
        result = predictor(frame, record["bbox"])
        assert result.bbox_source == "given" and result.bbox == tuple(record["bbox"])
        points = expected["landmarks"][0].numpy()
        np.testing.assert_allclose(
            result.landmarks, boxes.to_frame(points, record["bbox"], predictor.input_size)
        )
        np.testing.assert_allclose(result.scores, expected["landmark_scores"][0].numpy())
        top = torch.topk(expected["category_probs"][0], 3)
        assert [c.index for c in result.categories] == top.indices.tolist()
        np.testing.assert_allclose([c.probability for c in result.categories], top.values)
        assert (result.visible == (result.scores >= predictor.threshold)).all()


def test_a_garment_pasted_into_a_bigger_frame_gives_the_same_landmarks_shifted(garments, predictor):
    # The same pixels in the crop (integer offset, box inside the garment picture) give the
    # same network input, so the frame-pixel landmarks move by exactly the offset.
    _, samples = garments
    record = samples.records[0]
    garment = read_image(record["path"])
    height, width = garment.shape[:2]
    box = np.array([3.0, 2.0, width - 4.0, height - 5.0])
    offset = np.array([37.0, 21.0])
    canvas = np.full((height + 60, width + 90, 3), 127, np.uint8)
    canvas[21 : 21 + height, 37 : 37 + width] = garment
    alone = predictor(garment, box)
    pasted = predictor(canvas, box + np.tile(offset, 2))
    np.testing.assert_allclose(pasted.landmarks, alone.landmarks + offset, atol=1e-9)
    np.testing.assert_array_equal(pasted.scores, alone.scores)
    assert pasted.categories == alone.categories


class DotNet(FashionNet):
    """A stand-in network whose landmarks are all the brightest input pixel (its score 1)."""

    def predict(self, x):
        flat = x[:, 0].flatten(1).argmax(dim=1)
        size = x.shape[-1]
        point = torch.stack([flat % size, flat // size], dim=1).float()
        batch = len(x)
        return {
            "landmarks": point[:, None].expand(batch, NUM_LANDMARKS, 2),
            "landmark_scores": torch.ones(batch, NUM_LANDMARKS),
            "category_probs": torch.softmax(torch.zeros(batch, NUM_CATEGORIES), dim=1),
            "attribute_probs": torch.full((batch, 5), 0.5),
            "heatmaps": x[:, :1].expand(batch, NUM_LANDMARKS, size, size),
        }


@pytest.mark.parametrize(
    ("box", "dot"),
    [
        ((100.0, 50.0, 163.0, 113.0), (130, 80)),  # 64 x 64 window -> 32 px: half scale
        ((20.5, 10.25, 275.0, 190.0), (201, 47)),  # sub-pixel origin, 2 different scales
        ((0.0, 0.0, 299.0, 199.0), (250, 160)),  # the full frame
    ],
)
def test_landmarks_come_back_in_frame_pixels_at_any_offset_and_scale(box, dot):
    # A dark frame with one bright 5 x 5 spot: the stand-in finds it in the crop's input;
    # mapped back it must be the spot's frame position within one input pixel of the crop.
    model = DotNet(width=0.125, input_size=32, num_attributes=5).eval()
    predictor = fashionnet.Predictor(model)
    frame = np.zeros((200, 300, 3), np.uint8)
    x, y = dot
    frame[y - 2 : y + 3, x - 2 : x + 3] = 255
    result = predictor(frame, box)
    scale, _ = boxes.crop_affine(np.array(box), 32)
    assert result.bbox_source == "given"
    assert (np.abs(result.landmarks - np.array(dot)) <= scale).all(), (result.landmarks[0], scale)


def test_batched_equals_one_by_one_and_frames_may_differ_in_size(garments, predictor):
    _, samples = garments
    frames = [read_image(r["path"]) for r in samples.records[:3]]
    frames[1] = np.ascontiguousarray(np.pad(frames[1], ((5, 9), (0, 30), (0, 0)), mode="edge"))
    given = [samples.records[0]["bbox"], None, (4.0, 6.0, 40.0, 50.5)]
    batched = predictor(frames, bboxes=given)
    assert [r.bbox_source for r in batched] == ["given", "full-frame", "given"]
    assert batched[1].bbox == (0.0, 0.0, frames[1].shape[1] - 1.0, frames[1].shape[0] - 1.0)
    for frame, box, together in zip(frames, given, batched, strict=True):
        alone = predictor(frame, box)
        np.testing.assert_allclose(together.landmarks, alone.landmarks, atol=1e-9)
        np.testing.assert_allclose(together.scores, alone.scores, rtol=1e-5, atol=1e-6)
        assert [c.index for c in together.categories] == [c.index for c in alone.categories]
        assert (together.width, together.height) == frame.shape[1::-1]


class ListLocaliser:
    """A test double of fashionnet.localiser.Localiser.locate: the boxes it was given, in turn."""

    def __init__(self, found):
        self.found = list(found)
        self.calls = []

    def locate(self, frames):
        self.calls.append(len(frames))
        out, self.found = self.found[: len(frames)], self.found[len(frames) :]
        return np.array(out, dtype=np.float64)


def test_a_localiser_boxes_the_frames_without_a_given_box(garments, predictor):
    checkpoint, samples = garments
    frames = [read_image(r["path"]) for r in samples.records[:3]]
    located = [samples.records[0]["bbox"], samples.records[2]["bbox"] + 1.0]
    localiser = ListLocaliser(located)
    with_localiser = fashionnet.Predictor(checkpoint, localiser=localiser)
    results = with_localiser(frames, bboxes=[None, (2.0, 2.0, 30.0, 30.0), None])
    assert localiser.calls == [2]  # one call for the frames without a box
    assert [r.bbox_source for r in results] == ["localiser", "given", "localiser"]
    for result, frame, box in zip((results[0], results[2]), frames[::2], located, strict=True):
        assert result.bbox == tuple(box)
        np.testing.assert_allclose(result.landmarks, predictor(frame, box).landmarks)
    bad = fashionnet.Predictor(checkpoint, localiser=ListLocaliser([(5.0, 5.0, 5.0, 9.0)]))
    with pytest.raises(ValueError, match=r"localiser's box of frames\[0\].*empty"):
        bad(frames[0])


def test_a_localiser_file_is_loaded_and_boxes_the_frames(garments, predictor, tmp_path):
    checkpoint, samples = garments
    frames = [read_image(r["path"]) for r in samples.records[:2]]
    torch.manual_seed(0)
    localiser = Localiser(input_size=64, head_channels=8, hidden=16)
    path = localiser.save(tmp_path / "loc.pt")
    results = fashionnet.Predictor(checkpoint, localiser=path)(frames)
    for result, frame, box in zip(results, frames, localiser.locate(frames), strict=True):
        assert result.bbox_source == "localiser"
        np.testing.assert_allclose(result.bbox, box)
        np.testing.assert_allclose(result.landmarks, predictor(frame, tuple(box)).landmarks)
    with pytest.raises(TypeError, match="locate"):
        fashionnet.Predictor(checkpoint, localiser=42)


@pytest.mark.parametrize(
    ("box", "message"),
    [
        ((10.0, 10.0, 10.0, 40.0), "empty"),
        ((30.0, 10.0, 20.0, 40.0), "empty"),
        ((0.0, 0.0, 30.0), "4 numbers"),
        ((0.0, 0.0, 30.0, 30.0, 1.0), "4 numbers"),
        ((0.0, float("nan"), 30.0, 30.0), "finite"),
        ((-40.0, 0.0, 30.0, 30.0), "outside the 64 x 64 frame"),
        ((0.0, 0.0, 30.0, 90.0), "outside the 64 x 64 frame"),
        ("0,0,30,30", "4 numbers"),
    ],
)
def test_bad_boxes_are_clear_errors(predictor, box, message):
    frame = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match=r"bboxes\[0\]") as error:
        predictor(frame, box)
    assert message in str(error.value)


def test_bad_frames_and_counts_are_clear_errors(predictor):
    frame = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match=r"frames\[1\].*uint8"):
        predictor([frame, frame.astype(np.float32)])
    with pytest.raises(TypeError, match=r"frames\[0\]"):
        predictor([[[0, 0, 0]]])
    with pytest.raises(ValueError, match="one box per frame"):
        predictor([frame, frame], bboxes=[None])
    with pytest.raises(ValueError, match="at least one"):
        predictor([])


def test_results_are_frozen(predictor):
    result = predictor(np.zeros((40, 50, 3), np.uint8))
    assert result.bbox_source == "full-frame" and result.bbox == (0.0, 0.0, 49.0, 39.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.bbox = (0, 0, 1, 1)
    with pytest.raises(ValueError, match="read-only"):
        result.landmarks[0, 0] = 1.0
    assert result.landmarks.shape == (NUM_LANDMARKS, 2) and result.heatmaps.ndim == 3


# ``fashionnet predict --bbox / --boxes``


def _predict(checkpoint, images, folder, *extra):
    args = ["predict", str(checkpoint), *map(str, images), "--out", str(folder), "--no-figures"]
    return cli.main([*args, *extra])


def test_predict_bbox_writes_the_box_and_the_predictors_landmarks(garments, predictor, tmp_path):
    checkpoint, samples = garments
    record = samples.records[0]
    box = ",".join(str(v) for v in record["bbox"])
    assert _predict(checkpoint, [record["path"]], tmp_path / "a", "--bbox", box) == 0
    (found,) = json.loads((tmp_path / "a" / "predictions.json").read_text())
    assert found["bbox"] == list(record["bbox"]) and found["bbox_source"] == "given"
    expected = predictor(read_image(record["path"]), record["bbox"])
    np.testing.assert_allclose([[m["x"], m["y"]] for m in found["landmarks"]], expected.landmarks)
    assert _predict(checkpoint, [record["path"]], tmp_path / "b") == 0
    (whole,) = json.loads((tmp_path / "b" / "predictions.json").read_text())
    assert whole["bbox_source"] == "full-frame"
    assert whole["bbox"] == [0.0, 0.0, whole["width"] - 1.0, whole["height"] - 1.0]


def test_predict_boxes_from_csv_and_json_files(garments, predictor, tmp_path):
    checkpoint, samples = garments
    records = samples.records[:2]
    paths = [r["path"] for r in records]
    rows = ["image,x1,y1,x2,y2"] + [
        ",".join([r["path"], *(str(v) for v in r["bbox"])]) for r in records[::-1]
    ]
    (tmp_path / "boxes.csv").write_text("\n".join(rows) + "\n")
    table = {r["path"]: [float(v) for v in r["bbox"]] for r in records}
    (tmp_path / "boxes.json").write_text(json.dumps(table))
    for name in ("boxes.csv", "boxes.json"):
        folder = tmp_path / name.replace(".", "-")
        assert _predict(checkpoint, paths, folder, "--boxes", str(tmp_path / name)) == 0
        found = json.loads((folder / "predictions.json").read_text())
        for record, entry in zip(records, found, strict=True):
            assert entry["bbox"] == list(record["bbox"])
            expected = predictor(read_image(record["path"]), record["bbox"]).landmarks
            np.testing.assert_allclose([[m["x"], m["y"]] for m in entry["landmarks"]], expected)


@pytest.mark.parametrize(
    ("value", "message"),
    [("1,2,3", "4 numbers"), ("1,2,3,x", "4 numbers"), ("1,nan,3,4", "finite"),
     ("5,2,5,9", "empty"), ("", "4 numbers")],
)  # fmt: skip
def test_predict_bad_bbox_text_is_an_argparse_error(garments, tmp_path, capsys, value, message):
    checkpoint, samples = garments
    with pytest.raises(SystemExit) as error:
        _predict(checkpoint, [samples.records[0]["path"]], tmp_path, f"--bbox={value}")
    assert error.value.code == 2
    err = capsys.readouterr().err
    assert "--bbox" in err and message in err


def test_predict_boxes_outside_the_frame_or_files_that_do_not_fit_are_errors(
    garments, tmp_path, capsys
):
    checkpoint, samples = garments
    paths = [r["path"] for r in samples.records[:2]]
    folder = tmp_path / "out"
    assert _predict(checkpoint, paths[:1], folder, "--bbox", "0,0,200,30") == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "--bbox 0,0,200,30" in err and "outside the 64 x 64 frame" in err
    assert _predict(checkpoint, paths[:1], tmp_path / "in", "--bbox=-4,0,30,30") == 0  # margin
    cases = {
        "unknown.csv": ("image,x1,y1,x2,y2\n" + "".join(f"{p},1,1,9,9\n" for p in paths)
                        + "/no/such.jpg,1,1,9,9\n", "names images not given"),
        "missing.json": (json.dumps({paths[0]: [1, 1, 9, 9]}), f"no box for image {paths[1]!r}"),
        "count.json": (json.dumps({paths[0]: [1, 1, 9], paths[1]: [1, 1, 9, 9]}), "4 numbers"),
        "header.csv": ("path,a,b,c,d\n", "header must be image,x1,y1,x2,y2"),
        "nan.csv": (f"image,x1,y1,x2,y2\n{paths[0]},1,nan,9,9\n{paths[1]},1,1,9,9\n", "finite"),
    }  # fmt: skip
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        code = _predict(checkpoint, paths, folder, "--boxes", str(tmp_path / name))
        err = capsys.readouterr().err
        assert code == cli.EXIT_ERROR, name
        assert "--boxes" in err and message in err, (name, err)
    assert not (folder / "predictions.json").exists()
    assert _predict(checkpoint, paths, folder, "--bbox", "1,1,9,9", "--boxes", "x.csv") == 1
    assert "exclude each other" in capsys.readouterr().err


def test_predict_overlay_draws_the_box(garments, tmp_path):
    checkpoint, samples = garments
    record = samples.records[0]
    box = ",".join(str(v) for v in record["bbox"])
    args = ["predict", str(checkpoint), record["path"], "--out", str(tmp_path), "--bbox", box]
    assert cli.main(args) == 0
    (found,) = json.loads((tmp_path / "predictions.json").read_text())
    assert Path(found["overlay"]).stat().st_size > 0
