"""elasticwarp.torchvision.ElasticWarp in torchvision v2 pipelines (SPEC §3.3)."""

from __future__ import annotations

import numpy as np
import PIL.Image
import pytest
import torch
from torchvision import tv_tensors
from torchvision.transforms import v2
from warp_fixtures import ELASTIC, POINTS, SIZE, centroid, dots

import elasticwarp as ew
from elasticwarp.torchvision import ElasticWarp


def keypoints(points=POINTS, size=SIZE) -> tv_tensors.KeyPoints:
    return tv_tensors.KeyPoints(torch.tensor(points, dtype=torch.float32), canvas_size=size)


def params_for(transform: ElasticWarp, *inputs) -> dict:
    return transform.make_params(list(inputs))


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_keypoints_follow_the_content_inside_a_compose(dtype):
    plane = torch.from_numpy(dots(POINTS))
    image = (plane * 255).round().to(torch.uint8) if dtype == torch.uint8 else plane.float()
    image = tv_tensors.Image(image.expand(3, *SIZE).clone())
    pipeline = v2.Compose(
        [v2.RandomRotation(30), ElasticWarp(**ELASTIC), v2.ToDtype(torch.float32, scale=True)]
    )
    checked = 0
    for seed in range(6):
        torch.manual_seed(seed)
        out_image, out_points, label = pipeline(image, keypoints(), 7)
        assert type(out_image) is tv_tensors.Image and out_image.dtype == torch.float32
        assert type(out_points) is tv_tensors.KeyPoints and out_points.canvas_size == SIZE
        assert label == 7
        warped = out_image[0].numpy()
        for point in out_points.numpy():
            inside = np.isfinite(point).all() and (point >= 8).all()
            if inside and point[0] < SIZE[1] - 8 and point[1] < SIZE[0] - 8:
                found = centroid(warped, point)
                assert np.hypot(*(found - point)) <= 1.0, (seed, point, found)
                checked += 1
    assert checked >= 15


def test_image_dtype_and_type_are_kept_and_values_are_the_kernels():
    warp_t = ElasticWarp(**ELASTIC)
    rng = np.random.default_rng(0)
    for dtype in (torch.uint8, torch.uint16, torch.float32, torch.float64):
        array = rng.integers(0, 200, (3, *SIZE)).astype(np.float64)
        image = tv_tensors.Image(torch.from_numpy(array).to(dtype))
        params = params_for(warp_t, image)
        out = warp_t.transform(image, params)
        assert type(out) is tv_tensors.Image and out.dtype == dtype and out.shape == image.shape
        hwc = image.permute(1, 2, 0).numpy()
        expected = params["warp"].apply_image(hwc).transpose(2, 0, 1)
        np.testing.assert_array_equal(out.numpy(), expected)


def test_channels_last_plain_and_pil_inputs_give_the_same_image():
    rng = np.random.default_rng(1)
    array = rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    chw = torch.from_numpy(array).permute(2, 0, 1)  # a channels-last view: read in place
    planar = chw.contiguous()
    transform = ElasticWarp(**ELASTIC)
    params = params_for(transform, planar)
    a = transform.transform(planar, params)
    b = transform.transform(chw, params)
    c = transform.transform(PIL.Image.fromarray(array), params)
    assert isinstance(c, PIL.Image.Image) and c.mode == "RGB" and c.size == (SIZE[1], SIZE[0])
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    np.testing.assert_array_equal(np.asarray(c), a.permute(1, 2, 0).numpy())


def test_masks_hold_input_labels_and_agree_with_the_image():
    labels = np.zeros(SIZE, dtype=np.int64)
    labels[30:90, 40:120] = 1
    labels[70:140, 100:170] = 2
    mask = tv_tensors.Mask(torch.from_numpy(labels))
    image = tv_tensors.Image(torch.from_numpy(labels * 100).to(torch.uint8)[None])
    torch.manual_seed(3)
    out_image, out_mask = ElasticWarp(**ELASTIC)(image, mask)
    assert type(out_mask) is tv_tensors.Mask and out_mask.dtype == torch.int64
    assert set(torch.unique(out_mask).tolist()) <= {0, 1, 2}
    from_image = torch.round(out_image[0].double() / 100).long()
    agree = (from_image == out_mask).double().mean().item()
    assert agree > 0.98, agree
    assert not torch.equal(out_mask, mask)  # it did warp


@pytest.mark.parametrize("dtype", [torch.bool, torch.uint8, torch.int32])
def test_masks_of_any_dtype_keep_it(dtype):
    mask = tv_tensors.Mask(torch.zeros(2, *SIZE, dtype=dtype))
    mask[:, 50:100, 50:100] = 1
    out = ElasticWarp(**ELASTIC)(mask)
    assert out.dtype == dtype and out.shape == mask.shape
    assert set(torch.unique(out.to(torch.int64)).tolist()) <= {0, 1}


@pytest.mark.parametrize("fmt", ["XYXY", "XYWH", "CXCYWH", "XYWHR", "CXCYWHR", "XYXYXYXY"])
def test_boxes_contain_the_warped_object_in_every_format(fmt):
    x1, y1, x2, y2 = 50, 40, 120, 110
    plane = torch.zeros(SIZE)
    plane[y1 : y2 + 1, x1 : x2 + 1] = 1.0
    image = tv_tensors.Image(plane[None])
    # torchvision's boxes are continuous: pixel i spans [i, i + 1)
    xyxy = torch.tensor([[x1, y1, x2 + 1, y2 + 1]], dtype=torch.float64)
    if fmt in ("XYWHR", "CXCYWHR", "XYXYXYXY"):
        corners = xyxy[:, [0, 1, 2, 1, 2, 3, 0, 3]]
        boxes = v2.functional.convert_bounding_box_format(corners, "XYXYXYXY", fmt)
    else:
        boxes = v2.functional.convert_bounding_box_format(xyxy, "XYXY", fmt)
    boxes = tv_tensors.BoundingBoxes(boxes, format=fmt, canvas_size=SIZE)
    transform = ElasticWarp(**ELASTIC)
    params = params_for(transform, image)
    params["warp"] = ew.Warp(*SIZE)
    torch.testing.assert_close(transform.transform(boxes, params), boxes)  # identity: exact
    for seed in range(4):
        torch.manual_seed(seed)
        out_image, out_boxes = transform(image, boxes)
        assert out_boxes.format.value == fmt and out_boxes.dtype == torch.float64
        if fmt in ("XYWHR", "CXCYWHR", "XYXYXYXY"):
            corners = v2.functional.convert_bounding_box_format(out_boxes, new_format="XYXYXYXY")
            quad = corners.reshape(4, 2)
            hull = torch.cat([quad.min(0).values, quad.max(0).values])
        else:
            hull = v2.functional.convert_bounding_box_format(out_boxes, new_format="XYXY")[0]
        # pixels reading the object more than half: their sources lie within 0.5 px of it
        ys, xs = torch.nonzero(out_image[0] > 0.5, as_tuple=True)
        assert xs.min() >= hull[0] - 1 and xs.max() + 1 <= hull[2] + 1
        assert ys.min() >= hull[1] - 1 and ys.max() + 1 <= hull[3] + 1
        assert (hull[2] - hull[0]) <= (xs.max() + 1 - xs.min()) + 3  # not loose either


def test_batches_share_one_draw_and_match_single_images():
    rng = np.random.default_rng(2)
    single = torch.from_numpy(rng.integers(0, 256, (3, *SIZE), dtype=np.uint8))
    batch = torch.stack([single, single.flip(-1), single])
    transform = ElasticWarp(**ELASTIC)
    params = params_for(transform, batch)
    out = transform.transform(batch, params)
    assert out.shape == batch.shape and out.dtype == torch.uint8
    for b in range(len(batch)):
        torch.testing.assert_close(out[b], transform.transform(batch[b], params))
    torch.testing.assert_close(out[0], out[2])
    video = tv_tensors.Video(batch[None])
    torch.testing.assert_close(transform.transform(video, params)[0], out)


def test_dicts_and_nested_structures_share_the_draw():
    labels = torch.zeros(SIZE, dtype=torch.uint8)
    labels[40:120, 50:150] = 1
    image = tv_tensors.Image(labels[None] * 200)
    mask = tv_tensors.Mask(labels.clone())
    sample = {"a": [image, (mask, {"points": keypoints(), "name": "x"})], "id": torch.tensor(5)}
    torch.manual_seed(4)
    out = ElasticWarp(**ELASTIC)(sample)
    assert out["id"] is sample["id"] and out["a"][1][1]["name"] == "x"
    out_image, (out_mask, inner) = out["a"]
    assert type(out_mask) is tv_tensors.Mask and type(inner["points"]) is tv_tensors.KeyPoints
    assert not torch.equal(out_mask, mask)
    # one draw for all: the nearest mask and the bilinear image of it coincide
    agree = ((out_image[0] >= 100) == (out_mask == 1)).double().mean().item()
    assert agree > 0.99, agree
    torch.manual_seed(4)
    again = ElasticWarp(**ELASTIC)(sample)
    torch.testing.assert_close(again["a"][0], out_image)
    torch.testing.assert_close(again["a"][1][1]["points"], inner["points"], equal_nan=True)


def test_p_zero_is_the_identity_and_seeds_replay():
    image = tv_tensors.Image(torch.randint(0, 256, (3, *SIZE), dtype=torch.uint8))
    points = keypoints()
    out_image, out_points = ElasticWarp(p=0.0)(image, points)
    assert out_image is image and out_points is points
    transform = ElasticWarp(p=0.5, **ELASTIC)
    torch.manual_seed(11)
    first = [transform(image) for _ in range(8)]
    torch.manual_seed(11)
    second = [transform(image) for _ in range(8)]
    for a, b in zip(first, second, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    unchanged = sum(a is image for a in first)
    assert 0 < unchanged < 8


@pytest.mark.parametrize("border", ["constant", "replicate", "reflect"])
def test_the_grid_sample_route_matches_the_kernel(border):
    rng = np.random.default_rng(5)
    fill = (30, 60, 90) if border == "constant" else 0
    kernel = ElasticWarp(border=border, fill=fill, **ELASTIC)
    torch_route = ElasticWarp(border=border, fill=fill, backend="grid_sample", **ELASTIC)
    image8 = tv_tensors.Image(torch.from_numpy(rng.integers(0, 256, (2, 3, *SIZE), dtype=np.uint8)))
    image32 = tv_tensors.Image(image8.float() / 255)
    labels = tv_tensors.Mask(torch.from_numpy(rng.integers(0, 5, SIZE)))
    points, boxes = (
        keypoints(),
        tv_tensors.BoundingBoxes(
            torch.tensor([[20.0, 30.0, 90.0, 120.0]]), format="XYXY", canvas_size=SIZE
        ),
    )
    params = params_for(kernel, image8)
    a8, b8 = kernel.transform(image8, params), torch_route.transform(image8, params)
    assert b8.dtype == torch.uint8 and (a8.int() - b8.int()).abs().max() <= 1
    fill32 = tuple(f / 255 for f in fill) if border == "constant" else 0
    kernel = ElasticWarp(border=border, fill=fill32, **ELASTIC)
    torch_route = ElasticWarp(border=border, fill=fill32, backend="grid_sample", **ELASTIC)
    a32, b32 = kernel.transform(image32, params), torch_route.transform(image32, params)
    torch.testing.assert_close(a32, b32, rtol=0, atol=1e-4)
    same = (kernel.transform(labels, params) == torch_route.transform(labels, params)).double()
    assert same.mean() > 0.999  # only exact .5 ties may round apart
    for inpt in (points, boxes):
        torch.testing.assert_close(
            kernel.transform(inpt, params), torch_route.transform(inpt, params), equal_nan=True
        )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_tensors_stay_on_their_device_and_match_the_cpu():
    rng = np.random.default_rng(6)
    image = tv_tensors.Image(torch.from_numpy(rng.integers(0, 256, (4, 3, *SIZE), dtype=np.uint8)))
    mask = tv_tensors.Mask(torch.from_numpy(rng.integers(0, 5, SIZE)))
    transform = ElasticWarp(fill=(10, 20, 30), **ELASTIC)
    params = params_for(transform, image)
    gpu_image = transform.transform(image.cuda(), params)
    gpu_mask = transform.transform(mask.cuda(), params)
    gpu_points = transform.transform(keypoints().cuda(), params)
    assert gpu_image.is_cuda and gpu_mask.is_cuda and gpu_points.is_cuda
    assert type(gpu_image) is tv_tensors.Image and gpu_image.dtype == torch.uint8
    cpu = transform.transform(image, params)
    assert (gpu_image.cpu().int() - cpu.int()).abs().max() <= 1
    assert (gpu_mask.cpu() == transform.transform(mask, params)).double().mean() > 0.999
    torch.testing.assert_close(
        gpu_points.cpu(), transform.transform(keypoints(), params), equal_nan=True
    )


def test_points_whose_content_leaves_the_frame_become_nan_for_sanitize():
    points = keypoints(np.array([[1.0, 1.0], [96.0, 80.0], [190.0, 2.0]]))
    image = tv_tensors.Image(torch.zeros(1, *SIZE))
    lost = 0
    for seed in range(20):
        torch.manual_seed(seed)
        _, moved = ElasticWarp(alpha=600.0, sigma=20.0)(image, points)
        assert moved.shape == points.shape  # kept, as torchvision keeps them
        lost += int(torch.isnan(moved).any(dim=1).sum())
        kept = v2.SanitizeKeyPoints()(moved)
        assert not torch.isnan(kept).any()
    assert lost > 0


def test_the_rust_route_reads_channels_last_and_single_planes_in_place(monkeypatch):
    seen = []
    original = ew.Warp.apply_image

    def spy(self, image, **kwargs):
        seen.append(image)
        return original(self, image, **kwargs)

    monkeypatch.setattr(ew.Warp, "apply_image", spy)
    transform = ElasticWarp(**ELASTIC)
    hwc = torch.zeros(2, *SIZE, 3, dtype=torch.uint8)
    channels_last = hwc.permute(0, 3, 1, 2)  # (B, C, H, W) in channels-last memory
    planes = torch.zeros(4, 1, *SIZE, dtype=torch.float32)
    for tensor, memory in ((channels_last, hwc), (planes, planes)):
        seen.clear()
        out = transform.transform(tensor, params_for(transform, tensor))
        assert len(seen) == len(tensor)
        assert all(np.shares_memory(array, memory.numpy()) for array in seen)
        assert out.stride() == tensor.stride()  # the output keeps the input's memory layout
    planar = torch.zeros(3, *SIZE, dtype=torch.uint8)
    assert transform.transform(planar, params_for(transform, planar)).is_contiguous()


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda t: t(torch.zeros(5)), ValueError, r"image must be a \(\.\.\., C, H, W\)"),
        (lambda t: t(torch.zeros(3, 8, 8, dtype=torch.float16)), TypeError, "image dtype"),
        (lambda t: t(torch.zeros(3, 8, 8, dtype=torch.int32)), TypeError, "image dtype"),
        (lambda t: t(tv_tensors.Mask(torch.zeros(4))), ValueError, "mask must be"),
        (
            lambda t: t(
                tv_tensors.Image(torch.zeros(3, *SIZE)), keypoints(size=(SIZE[0], SIZE[1] + 1))
            ),
            ValueError,
            "same canvas",
        ),
    ],
)
def test_bad_inputs_raise_clear_errors(call, error, match):
    with pytest.raises(error, match=match):
        call(ElasticWarp())


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"p": 1.5}, ValueError, "p must be"),
        ({"sigma": 0}, ValueError, "sigma must be"),
        ({"border": "wrap"}, ValueError, "border must be"),
        ({"method": "guess"}, ValueError, "method must be"),
        ({"fill": "red"}, TypeError, "fill"),
        ({"fill": {"Mask": 0}}, TypeError, "fill keys"),
        ({"backend": "cuda"}, ValueError, "backend must be"),
    ],
)
def test_bad_settings_raise_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        ElasticWarp(**kwargs)


@pytest.mark.parametrize(
    "stages",
    [lambda w: w, lambda w: w.rotate(33.0), lambda w: w.resize(13, 29),
     lambda w: w.elastic(n_points=3, alpha=60.0, sigma=5.0, seed=2)],
)  # fmt: skip
def test_a_rectangle_given_by_its_corners_moves_as_the_box(stages):
    """move_quads (rotated boxes) on an axis-aligned rectangle is move_boxes (the Rust hull):
    the same pixels have their source inside, small boxes near pixel centres included."""
    from elasticwarp._augment import move_boxes, move_quads

    warp = stages(ew.Warp(17, 23))
    boxes = np.array([[2.3, 3.3, 2.7, 3.7], [4.2, 1.1, 15.6, 9.9], [0.0, 0.0, 23.0, 17.0],
                      [7.45, 8.05, 9.55, 8.95]])  # fmt: skip
    corners = boxes[:, [0, 1, 2, 1, 2, 3, 0, 3]].reshape(-1, 4, 2)
    np.testing.assert_array_equal(move_quads(warp, corners), move_boxes(warp, boxes))
    np.testing.assert_array_equal(move_quads(warp, corners[:, ::-1]), move_boxes(warp, boxes))


def test_points_move_by_the_method_asked_for():
    from elasticwarp._augment import move_points

    warp = ew.Warp(16, 12).elastic(n_points=3, alpha=30.0, sigma=4.0, seed=4)
    points = np.array([[5.3, 7.6], [2.2, 3.9]])
    for method in ("exact", "paper"):
        moved, shown = warp.apply_points(points, method=method)
        np.testing.assert_array_equal(move_points(warp, points, method)[shown], moved[shown])
    assert not np.array_equal(
        move_points(warp, points, "exact"), move_points(warp, points, "paper")
    )


@pytest.mark.parametrize("angle", [0.0, 27.0, -61.0])
def test_a_rotated_box_holds_the_pixels_whose_source_is_inside_it(angle):
    """move_quads against an independent test: a pixel's source, turned into the box's own
    frame, lies within its half sides (the box edges here pass through pixel centres too)."""
    from elasticwarp._augment import move_quads

    warp = ew.Warp(19, 23).rotate(angle, expand=False)
    sources = warp.source_map(np.float64).reshape(-1, 2)
    ys, xs = np.divmod(np.arange(19 * 23), 23)
    for centre, (half_w, half_h), turn in (((10.5, 9.5), (4.0, 2.0), 0.0),
                                           ((11.3, 8.7), (5.2, 2.6), 0.6),
                                           ((6.5, 12.5), (1.0, 1.0), 0.0)):  # fmt: skip
        c, s = np.cos(turn), np.sin(turn)
        local = np.array(
            [[-half_w, -half_h], [half_w, -half_h], [half_w, half_h], [-half_w, half_h]]
        )
        quad = local @ np.array([[c, s], [-s, c]]) + centre
        offset = sources - (np.array(centre) - 0.5)  # the frameworks' pixel i spans [i, i + 1)
        u, v = (offset @ np.array([[c, -s], [s, c]])).T  # turned back by -turn
        inside = (np.abs(u) <= half_w + 1e-9) & (np.abs(v) <= half_h + 1e-9)
        expected = [xs[inside].min(), ys[inside].min(), xs[inside].max() + 1.0,
                    ys[inside].max() + 1.0]  # fmt: skip
        np.testing.assert_array_equal(move_quads(warp, quad[None])[0], expected)
        np.testing.assert_array_equal(move_quads(warp, quad[None, ::-1])[0], expected)
