"""elasticwarp.Warp (SPEC §3.1): chains of stages against the float64 oracle of
elasticwarp.reference (composed backward maps, ONE map_coordinates call), points, boxes,
single stages, pickling, antialiasing, bad input."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import elasticwarp as ew
from elasticwarp import reference

if not hasattr(ew, "Warp"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
INLAB = SHARED_DATA / "inlab-sample" / "images"
#: SPEC §1.1 / §3.1: agreement with the oracle, grey levels (integers) and relative (floats).
LEVEL_TOLERANCE = 1
RELATIVE_TOLERANCE = 1e-4
#: SPEC §1.2: residual of recovered points where the map is invertible, px.
POINT_RESIDUAL = 1e-3
#: The oracle's residual under which an elastic stage had an exact preimage, px.
EXACT_PREIMAGE = 1e-6
#: SPEC §3.1: a box image may miss the warped region by this much, and exceed it by at most
#: LOOSEST, px.
BOX_SLACK, BOX_LOOSEST = 0.5, 3.0
#: Rounding slack when deciding whether a source lies in a box or on a frame, px.
EDGE = 1e-6
MAX_SIDE = 300
DTYPES = (np.uint8, np.uint16, np.float32, np.float64)


# ------------------------------------------------------------------------------ strategies


@st.composite
def chains(draw, max_stages=5):
    """(input shape, operations): 1..max_stages stages of every kind in any order; elastic
    operations carry their field (sampled on the current shape)."""
    height, width = draw(st.integers(1, MAX_SIDE)), draw(st.integers(1, MAX_SIDE))
    shape, operations = (height, width), []
    for _ in range(draw(st.integers(1, max_stages))):
        h, w = shape
        kind = draw(st.sampled_from(["rotate", "crop", "resize", "affine", "elastic"]))
        if kind == "rotate":
            angle = draw(st.floats(-180, 180))
            center = draw(st.none() | st.tuples(st.floats(0, w - 1), st.floats(0, h - 1)))
            expand = draw(st.booleans()) and max(shape) <= 200
            operation = ("rotate", angle, center, expand)
            shape = reference.rotation(h, w, angle, center, expand)[1]
        elif kind == "crop":
            cw, ch = draw(st.integers(1, MAX_SIDE)), draw(st.integers(1, MAX_SIDE))
            x = draw(st.floats(-(cw - 1), w - 1))
            y = draw(st.floats(-(ch - 1), h - 1))
            operation, shape = ("crop", x, y, cw, ch), (ch, cw)
        elif kind == "resize":
            shape = (draw(st.integers(1, MAX_SIDE)), draw(st.integers(1, MAX_SIDE)))
            operation = ("resize", *shape)
        elif kind == "affine":
            angle = math.radians(draw(st.floats(-180, 180)))
            sx, sy = draw(st.floats(0.3, 3.0)), draw(st.floats(0.3, 3.0))
            shear = draw(st.floats(-0.5, 0.5))
            c, s = math.cos(angle), math.sin(angle)
            linear = np.array([[c, -s], [s, c]]) @ np.array([[sx, shear * sx], [0.0, sy]])
            shift = [draw(st.floats(-30, 30)), draw(st.floats(-30, 30))]
            matrix = np.column_stack([linear, shift])
            out = draw(st.none() | st.tuples(st.integers(1, MAX_SIDE), st.integers(1, MAX_SIDE)))
            operation = ("affine", matrix, out)
            shape = out or shape
        else:
            sigma = draw(st.floats(2.0, 30.0))
            peak = draw(st.floats(0.0, 15.0))
            alpha = math.sqrt(peak * 2 * math.pi * sigma * sigma)
            field = ew.ElasticField.sample(
                h, w, n_points=draw(st.integers(0, 3)), alpha=alpha, sigma=sigma,
                seed=draw(st.integers(0, 2**32)),
            )  # fmt: skip
            operation = ("elastic", field)
        operations.append(operation)
    return (height, width), operations


def build(shape, operations):
    """The Warp and the oracle's stages of a drawn chain."""
    warp, described = ew.Warp(*shape), []
    for kind, *args in operations:
        if kind == "elastic":
            (field,) = args
            warp = warp.elastic(field)
            described.append(("elastic", field.dx, field.dy))
        else:
            warp = getattr(warp, kind)(*args)
            described.append((kind, *args))
    return warp, reference.chain_stages(*shape, described)


def make_image(shape, channels, dtype, seed):
    rng = np.random.default_rng(seed)
    full = shape if channels is None else (*shape, channels)
    if np.issubdtype(dtype, np.integer):
        return rng.integers(0, np.iinfo(dtype).max, full, endpoint=True).astype(dtype)
    return (rng.random(full) * 100.0).astype(dtype)


def assert_close(actual, expected):
    if np.issubdtype(actual.dtype, np.integer):
        diff = np.abs(actual.astype(np.int64) - expected.astype(np.int64))
        assert diff.max(initial=0) <= LEVEL_TOLERANCE
    else:
        scale = max(1.0, float(np.abs(expected).max(initial=0)))
        assert np.abs(actual - expected).max(initial=0) <= RELATIVE_TOLERANCE * scale


# --------------------------------------------------------------------------------- images


@SETTINGS
@given(
    chain=chains(),
    channels=st.sampled_from([None, 1, 3, 4]),
    dtype=st.sampled_from(DTYPES),
    border=st.sampled_from(ew.BORDERS),
    seed=st.integers(0, 1000),
)
def test_chain_image_equals_the_oracle(chain, channels, dtype, border, seed):
    warp, stages = build(*chain)
    image = make_image(chain[0], channels, dtype, seed)
    fill = 7
    out = warp.apply_image(image, border=border, fill=fill, antialias=False)
    assert out.dtype == image.dtype and out.shape[:2] == warp.shape
    assert out.shape[2:] == image.shape[2:]
    assert_close(out, reference.warp_chain_image(image, stages, border, fill))
    # Antialiased: the shape, dtype and range of blends of input values and the fill.
    smooth = warp.apply_image(image, border=border, fill=fill)
    assert smooth.shape == out.shape and smooth.dtype == out.dtype
    low, high = min(float(image.min()), fill), max(float(image.max()), fill)
    assert smooth.min() >= low - 1e-3 * abs(low) and smooth.max() <= high + 1e-3 * abs(high)


@SETTINGS
@given(
    chain=chains(),
    channels=st.sampled_from([None, 1, 3, 4]),
    dtype=st.sampled_from(DTYPES),
    border=st.sampled_from(ew.BORDERS),
)
def test_nearest_holds_only_input_values(chain, channels, dtype, border):
    warp, stages = build(*chain)
    # Few distinct values, as in a label map.
    labels = make_image(chain[0], channels, np.uint8, 5) % 7
    image = (labels * 3 + 1).astype(dtype)
    fill = 200
    out = warp.apply_image(image, border=border, fill=fill, interpolation="nearest")
    assert out.dtype == image.dtype and out.shape[:2] == warp.shape
    allowed = np.append(np.unique(image), fill if border == "constant" else image.flat[0])
    assert np.isin(out, allowed).all()
    # Equal to the oracle's order-0 read wherever no source sits on a rounding boundary.
    expected = reference.warp_chain_image(image, stages, border, fill, "nearest")
    sources = reference.chain_source_map(stages, chain[0])
    fraction = sources - np.floor(sources)
    clear = np.all(np.abs(fraction - 0.5) > EDGE, axis=-1)
    assert np.array_equal(out[clear], expected[clear])


def test_single_stages_are_todays_warp_and_rotate():
    image = make_image((90, 70), 3, np.uint8, 1)
    landmarks = np.array([[10.0, 12.0], [35.5, 40.25], [69.0, 89.0]])
    for border in ew.BORDERS:
        result = ew.warp(image, landmarks, alpha=300.0, sigma=12.0, seed=4, border=border)
        warp = ew.Warp(90, 70).elastic(result.field)
        assert np.array_equal(warp.apply_image(image, border=border), result.image)
        moved, visible = warp.apply_points(landmarks)
        assert np.array_equal(moved, result.landmarks)
        assert np.array_equal(visible, result.visible)
        for dtype in DTYPES:
            typed = image.astype(dtype)
            rotated = ew.rotate(typed, landmarks, angle_deg=33.0, border=border, fill=5)
            center = (34.5, 44.5)
            warp = ew.Warp(90, 70).rotate(33.0, center)
            assert warp.shape == rotated.image.shape[:2]
            assert np.array_equal(warp.apply_image(typed, border=border, fill=5), rotated.image)
            moved, _ = warp.apply_points(landmarks)
            assert np.array_equal(moved, rotated.landmarks)


def test_affine_takes_a_forward_matrix_and_shape():
    image = make_image((30, 40), 3, np.uint8, 6)
    # Forward: output = input shifted by (+3, -2): output (x, y) reads input (x - 3, y + 2).
    warp = ew.Warp(30, 40).affine([[1, 0, 3], [0, 1, -2]], out_shape=np.array([20, 25]))
    assert warp.shape == (20, 25)
    out = warp.apply_image(image)
    assert np.array_equal(out[:18, 3:], image[2:20, :22])
    assert np.array_equal(warp.apply_points([[0.0, 2.0]])[0], [[3.0, 0.0]])


def test_crop_and_resize_follow_their_conventions():
    image = make_image((40, 60), None, np.float64, 2)
    crop = ew.Warp(40, 60).crop(10, 5, 20, 15)
    assert crop.shape == (15, 20)
    assert np.array_equal(crop.apply_image(image), image[5:20, 10:30])
    half = ew.Warp(40, 60).resize(20, 30)
    expected = image.reshape(20, 2, 30, 2).mean(axis=(1, 3))
    # x_out = (x_in + 0.5) / 2 - 0.5: every output pixel is the mean of a 2x2 block.
    assert np.allclose(half.apply_image(image), expected)
    points, _ = half.apply_points([[0.5, 0.5], [59.0, 39.0]])
    assert np.allclose(points, [[0.0, 0.0], [29.25, 19.25]])


# --------------------------------------------------------------------------------- points


@SETTINGS
@given(chain=chains(max_stages=4), seed=st.integers(0, 1000))
def test_points_invert_the_composed_map(chain, seed):
    warp, stages = build(*chain)
    height, width = chain[0]
    rng = np.random.default_rng(seed)
    points = rng.uniform([-5, -5], [width + 4, height + 4], (6, 2))
    points[0] = np.nan
    visible = rng.random(6) < 0.9
    moved, shown = warp.apply_points(points, visible)
    assert moved.shape == (6, 2) and shown.dtype == np.bool_
    assert not shown[0] and np.isnan(moved[0]).all()
    expected = reference.warp_chain_points(stages, points, visible, chain[0])
    exact = expected.residual <= EXACT_PREIMAGE
    # Where every elastic stage had an exact preimage, S(output point) is the input point.
    check = shown & exact
    back = reference.chain_sources(stages, moved[check])
    assert np.all(np.hypot(*(back - points[check]).T) <= POINT_RESIDUAL)
    # Without elastic stages the points are the affine images themselves.
    if all(stage.kind == "affine" for stage in stages):
        finite = np.isfinite(points).all(axis=1)
        assert np.allclose(moved[finite], expected.points[finite], rtol=1e-9, atol=1e-9)
    # Visibility agrees wherever rounding cannot decide it.
    clear = (exact | (expected.residual > 2.0)) & (expected.edge > EDGE)
    assert np.array_equal(shown[clear], expected.visible[clear])


def test_points_of_paper_method_and_visibility_rules():
    field = ew.ElasticField.sample(80, 90, alpha=300.0, sigma=15.0, seed=2)
    warp = ew.Warp(100, 120).crop(10, 10, 90, 80).elastic(field)
    points = np.array([[50.0, 40.0], [5.0, 5.0], [np.nan, 1.0]])
    exact, shown = warp.apply_points(points)
    paper, paper_shown = warp.apply_points(points, method="paper", n_candidates=50)
    assert shown[0] and not shown[1] and not shown[2]
    assert np.array_equal(paper[0], np.round(paper[0])) and paper_shown[0]
    assert np.hypot(*(paper[0] - exact[0])) <= 2.0
    # An invisible point stays invisible; an identity Warp keeps points in its frame only.
    assert not warp.apply_points(points[:1], [False])[1][0]
    moved, inside = ew.Warp(10, 10).apply_points([[3.0, 4.0], [10.0, 1.0]])
    assert np.array_equal(moved, [[3.0, 4.0], [10.0, 1.0]]) and list(inside) == [True, False]


# ---------------------------------------------------------------------------------- boxes


@SETTINGS
@given(chain=chains(max_stages=4), seed=st.integers(0, 1000))
def test_box_images_hold_every_warped_pixel(chain, seed):
    warp, stages = build(*chain)
    height, width = chain[0]
    rng = np.random.default_rng(seed)
    corners = rng.uniform([-10, -10], [width + 10, height + 10], (5, 2, 2))
    boxes = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    out, valid = warp.apply_boxes(boxes)
    assert out.shape == (5, 4) and valid.shape == (5,)
    out_h, out_w = warp.shape
    sources = reference.chain_source_map(stages, chain[0])
    rows, cols = np.indices((out_h, out_w))
    for box, image, ok in zip(boxes, out, valid, strict=True):
        x1, y1, x2, y2 = box
        sx, sy = sources[..., 0], sources[..., 1]
        surely = (sx >= x1 + EDGE) & (sx <= x2 - EDGE) & (sy >= y1 + EDGE) & (sy <= y2 - EDGE)
        maybe = (sx >= x1 - EDGE) & (sx <= x2 + EDGE) & (sy >= y1 - EDGE) & (sy <= y2 + EDGE)
        if surely.any():
            assert ok
        if not maybe.any():
            assert not ok
        if not ok:
            assert np.isnan(image).all()
            continue
        assert 0 <= image[0] <= image[2] <= out_w - 1 and 0 <= image[1] <= image[3] <= out_h - 1
        xs, ys = cols[surely], rows[surely]
        assert np.all(xs >= image[0] - BOX_SLACK) and np.all(xs <= image[2] + BOX_SLACK)
        assert np.all(ys >= image[1] - BOX_SLACK) and np.all(ys <= image[3] + BOX_SLACK)
        xs, ys = cols[maybe], rows[maybe]
        hull = [xs.min(), ys.min(), xs.max(), ys.max()]
        assert image[0] >= hull[0] - BOX_LOOSEST and image[2] <= hull[2] + BOX_LOOSEST
        assert image[1] >= hull[1] - BOX_LOOSEST and image[3] <= hull[3] + BOX_LOOSEST


def test_box_of_a_quarter_turn():
    warp = ew.Warp(100, 100).rotate(90.0, expand=False)
    out, valid = warp.apply_boxes([[10.0, 20.0, 30.0, 25.5], [200.0, 0.0, 300.0, 5.0]])
    # (x, y) -> (y, 99 - x) about (49.5, 49.5).
    assert list(valid) == [True, False]
    assert np.array_equal(out[0], [20.0, 69.0, 25.0, 89.0]) and np.isnan(out[1]).all()


# ----------------------------------------------------------------------- maps and pickling


def test_source_map_is_the_oracles():
    field = ew.ElasticField.sample(50, 40, alpha=150.0, sigma=8.0, seed=3)
    operations = [("rotate", 25.0, None, True), ("resize", 50, 40), ("elastic", field)]
    warp, stages = build((60, 70), operations)
    sources = warp.source_map()
    assert sources.dtype == np.float32 and sources.shape == (50, 40, 2)
    exact = warp.source_map(np.float64)
    assert np.abs(exact - reference.chain_source_map(stages, (60, 70))).max() < 1e-9
    assert np.abs(sources - exact).max() < 1e-4
    with pytest.raises(TypeError, match="dtype"):
        warp.source_map(np.int32)


def test_pickle_rebuilds_bit_identically():
    image = make_image((120, 90), 3, np.uint8, 3)
    arrays = ew.ElasticField.from_arrays(np.full((70, 60), 1.5), np.zeros((70, 60)))
    impulses = ew.ElasticField.from_impulses(
        70, 60, [[10, 20]], [[200.0, -100.0]], alpha=100.0, sigma=9.0
    )
    warp = (
        ew.Warp(120, 90).rotate(-20.0).crop(5.5, 7.0, 60, 70).elastic(seed=11)
        .affine([[1.0, 0.1, 2.0], [0.0, 0.9, -1.0]]).elastic(arrays).elastic(impulses)
        .resize(40, 30)
    )  # fmt: skip
    again = pickle.loads(pickle.dumps(warp))
    assert again.shape == warp.shape and again.input_shape == warp.input_shape
    assert repr(again) == repr(warp)
    assert np.array_equal(again.apply_image(image), warp.apply_image(image))
    assert np.array_equal(again.source_map(np.float64), warp.source_map(np.float64))
    # A seeded field travels as its seed: the pickle holds no field arrays.
    small = pickle.dumps(ew.Warp(400, 400).elastic(seed=5))
    assert len(small) < 1000


def test_warp_is_immutable_and_reusable():
    base = ew.Warp(30, 40)
    cropped = base.crop(0, 0, 10, 10)
    assert base.shape == (30, 40) and cropped.shape == (10, 10) and len(cropped) == 1
    with pytest.raises(AttributeError, match="immutable"):
        base._stages = ()
    image = make_image((30, 40), 3, np.uint8, 4)
    view = image[:, ::-1]  # any strides
    assert np.array_equal(cropped.apply_image(view), view[:10, :10])
    before = image.copy()
    cropped.apply_image(image)
    assert np.array_equal(image, before)
    fields = ew.Warp(30, 40).elastic(seed=1).resize(10, 10).elastic(seed=2).fields
    assert [f.shape for f in fields] == [(30, 40), (10, 10)] and fields[1].seed == 2


# --------------------------------------------------------------------------- antialiasing


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    error = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 10 * math.log10(255.0**2 / error)


@pytest.mark.skipif(not INLAB.is_dir(), reason="no ../shared/data/inlab-sample (shared data)")
def test_resize_matches_inter_area_on_the_inlab_photographs():
    cv2 = pytest.importorskip("cv2")
    paths = sorted(INLAB.glob("*.jpg"))
    assert paths
    for path in paths:
        image = cv2.imread(str(path))
        assert image.shape == (720, 960, 3)
        warp = ew.Warp(720, 960).resize(224, 224)
        area = cv2.resize(image, (224, 224), interpolation=cv2.INTER_AREA)
        assert psnr(warp.apply_image(image), area) >= 38.5, path.name
        # What the prefilter buys: plain bilinear scores below.
        assert psnr(warp.apply_image(image, antialias=False), area) < 38.5


def test_checkerboard_shrinks_flat():
    board = (np.indices((720, 960)).sum(axis=0) % 2 * 255).astype(np.uint8)
    warp = ew.Warp(720, 960).resize(224, 224)
    assert warp.apply_image(board).std() <= 8
    assert warp.apply_image(board, antialias=False).std() > 30
    turned = ew.Warp(720, 960).rotate(30.0).resize(224, 224)
    assert turned.apply_image(board, border="reflect")[30:-30, 30:-30].std() <= 8


def test_prefilter_keeps_smooth_content_in_place():
    rows, cols = np.indices((600, 800))
    smooth = (127 + 100 * np.sin(cols / 60.0) * np.cos(rows / 45.0)).astype(np.uint8)
    field = ew.ElasticField.sample(150, 160, alpha=200.0, sigma=20.0, seed=9)
    warp = ew.Warp(600, 800).rotate(20.0).crop(100, 80, 700, 560).resize(150, 160).elastic(field)
    sharp = warp.apply_image(smooth, border="replicate", antialias=False).astype(int)
    soft = warp.apply_image(smooth, border="replicate").astype(int)
    assert np.abs(sharp - soft).max() <= 6
    # No prefilter within 2x: identical bits.
    mild = ew.Warp(600, 800).rotate(20.0).resize(450, 500)
    assert np.array_equal(mild.apply_image(smooth), mild.apply_image(smooth, antialias=False))


# ------------------------------------------------------------------------------ bad input


def test_bad_stage_arguments_name_the_argument():
    warp = ew.Warp(20, 30)
    cases = [
        (lambda: ew.Warp(0, 5), ValueError, "height"),
        (lambda: ew.Warp(5.0, 5), TypeError, "height"),
        (lambda: warp.affine([[1, 2, 0], [2, 4, 0]]), ValueError, "matrix"),
        (lambda: warp.affine([[np.nan, 0, 0], [0, 1, 0]]), ValueError, "matrix"),
        (lambda: warp.affine(np.eye(3)), ValueError, "matrix"),
        (lambda: warp.affine("eye"), TypeError, "matrix"),
        (lambda: warp.affine([[1, 0, 0], [0, 1]]), ValueError, "matrix"),
        (lambda: warp.affine(np.eye(2, 3), out_shape=(0, 4)), ValueError, "out_shape"),
        (lambda: warp.affine(np.eye(2, 3), out_shape=5), TypeError, "out_shape"),
        (lambda: warp.affine(np.eye(2, 3), out_shape=(4.0, 4)), TypeError, "out_shape"),
        (lambda: warp.rotate(np.inf), ValueError, "angle_deg"),
        (lambda: warp.rotate(10, center=(1,)), ValueError, "center"),
        (lambda: warp.rotate(10, expand="yes"), TypeError, "expand"),
        (lambda: warp.crop(40, 0, 5, 5), ValueError, "crop"),
        (lambda: warp.crop(-10, 0, 5, 5), ValueError, "crop"),
        (lambda: warp.crop(0, 0, 0, 5), ValueError, "width"),
        (lambda: warp.crop(np.nan, 0, 5, 5), ValueError, "x"),
        (lambda: warp.resize(5, 0), ValueError, "width"),
        (lambda: warp.elastic(np.zeros((20, 30))), TypeError, "field"),
        (lambda: warp.elastic(ew.ElasticField.sample(20, 31, seed=1)), ValueError, "shape"),
        (lambda: warp.elastic(ew.ElasticField.sample(20, 30, seed=1), seed=3), TypeError, "field"),
        (lambda: warp.elastic(sigma=0.0), ValueError, "sigma"),
        (lambda: warp.elastic(seed=-1), ValueError, "seed"),
    ]
    for call, kind, name in cases:
        with pytest.raises(kind, match=name):
            call()


def test_bad_apply_arguments_name_the_argument():
    warp = ew.Warp(20, 30).rotate(10.0)
    image = np.zeros((20, 30, 3), np.uint8)
    cases = [
        (lambda: warp.apply_image(np.zeros((20, 31), np.uint8)), ValueError, "image shape"),
        (lambda: warp.apply_image([[0]]), TypeError, "image"),
        (lambda: warp.apply_image(image.astype(np.int8)), TypeError, "dtype"),
        (lambda: warp.apply_image(image, interpolation="cubic"), ValueError, "interpolation"),
        (lambda: warp.apply_image(image, interpolation=1), TypeError, "interpolation"),
        (lambda: warp.apply_image(image, border="wrap"), ValueError, "border"),
        (lambda: warp.apply_image(image, fill=[1, 2]), ValueError, "fill"),
        (lambda: warp.apply_image(image, fill=300), ValueError, "fill"),
        (lambda: warp.apply_image(image, antialias=1), TypeError, "antialias"),
        (lambda: warp.apply_points([[1, 2, 3]]), ValueError, "points"),
        (lambda: warp.apply_points([[1, 2], [3]]), ValueError, "points"),
        (lambda: warp.apply_points([["a", "b"]]), TypeError, "points"),
        (lambda: warp.apply_points([[1, 2]], [True, False]), ValueError, "visible"),
        (lambda: warp.apply_points([[1, 2]], method="nearest"), ValueError, "method"),
        (lambda: warp.apply_points([[1, 2]], max_residual=0), ValueError, "max_residual"),
        (lambda: warp.apply_points([[1, 2]], n_candidates=0), ValueError, "n_candidates"),
        (lambda: warp.apply_boxes([[1, 2, 3]]), ValueError, "boxes"),
        (lambda: warp.apply_boxes([[5, 2, 3, 4]]), ValueError, "boxes"),
        (lambda: warp.apply_boxes([[1, 2, np.nan, 4]]), ValueError, "boxes"),
    ]
    for call, kind, name in cases:
        with pytest.raises(kind, match=name):
            call()


def test_a_pickle_keeps_every_stage_argument_and_the_fields_seeds():
    import pickle

    field = ew.ElasticField.sample(12, 10, n_points=5, alpha=40.0, sigma=6.0, seed=17)
    again = pickle.loads(pickle.dumps(field))
    assert again.seed == 17 and np.array_equal(again.dx, field.dx)
    warp = (ew.Warp(20, 16).affine([[1.0, 0.1, 2.0], [0.0, 1.0, 1.0]], out_shape=(18, 14))
            .rotate(20.0, center=(3.0, 4.0), expand=False).crop(1.5, 2.0, 10, 12)
            .elastic(n_points=5, alpha=40.0, sigma=6.0, seed=3))  # fmt: skip
    copy = pickle.loads(pickle.dumps(warp))
    assert copy.shape == warp.shape == (12, 10) and repr(copy) == repr(warp)
    assert [len(f.points) for f in copy.fields] == [5] and copy.fields[0].seed == 3
    np.testing.assert_array_equal(copy.source_map(np.float64), warp.source_map(np.float64))
