"""Hostile inputs to elasticwarp (issue 15, "elasticwarp"): each case runs in a child process
with a timeout and a memory cap (tests/hostile.py) and must end in a clear TypeError /
ValueError naming the argument the user passed, or a MemoryError, never in an abort, a hang,
a traceback of the demo CLI or silent garbage."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from hostile import png_header, run_isolated

import elasticwarp
from elasticwarp._field import MAX_IMPULSE_WORK, _rebuild

MiB = 2**20
#: Pixels of the images of the allocation cases (their buffers are a few hundred MiB).
BIG_PIXELS = 2**25


# ------------------------------------------------------------------ cases (run in the child)


def _big_image(strided: bool) -> np.ndarray:
    """A BIG_PIXELS uint8 image, every other column of a twice-wider array when strided."""
    side = int(BIG_PIXELS**0.5)
    if strided:
        return np.zeros((side, 2 * side), np.uint8)[:, ::2]
    return np.zeros((side, side), np.uint8)


def rotate_strided_case() -> tuple:
    return elasticwarp.rotate(_big_image(True), angle_deg=0.0, expand=False).image.shape


def batch_strided_case() -> int:
    return len(elasticwarp.warp_batch([_big_image(True)], seeds=[0], n_points=0))


def from_arrays_case() -> tuple:
    dx = np.zeros((BIG_PIXELS // 4096, 4096), np.float32)
    dy = np.zeros((BIG_PIXELS // 4096, 4096), np.float32)
    return elasticwarp.ElasticField.from_arrays(dx, dy).shape


def field_plane_case() -> tuple:
    field = elasticwarp.ElasticField.sample(BIG_PIXELS // 4096, 4096, n_points=0, seed=0)
    return field.dx.shape


def paper_candidates_case() -> tuple:
    field = elasticwarp.ElasticField.sample(BIG_PIXELS // 8192, 4096, n_points=0, seed=0)
    landmarks = field.warp_landmarks([[5.0, 5.0]], method="paper", n_candidates=2**24)[0]
    return landmarks.shape


def source_map_case() -> tuple:
    return elasticwarp.Warp(BIG_PIXELS // 4096, 4096).source_map(np.float64).shape


def call_case(name: str, *args, **kwargs):
    """``elasticwarp.<name>(*args, **kwargs)`` (dotted names reach methods of classes)."""
    target = elasticwarp
    for part in name.split("."):
        target = getattr(target, part)
    result = target(*args, **kwargs)
    return repr(result)[:200]


def warp_chain_case(stage: str, *args) -> tuple:
    return getattr(elasticwarp.Warp(10, 10), stage)(*args).shape


def rotate_case(center, bbox=None, landmarks=((1.0, 2.0),)) -> tuple:
    result = elasticwarp.rotate(
        np.zeros((10, 10), np.uint8), np.array(landmarks), bbox, angle_deg=30.0, center=center
    )
    return result.image.shape, result.landmarks.tolist()


def impulses_case(count: int, side: int) -> tuple:
    rng = np.random.default_rng(0)
    points = rng.uniform(0, side, (count, 2))
    values = rng.uniform(-1, 1, (count, 2))
    field = elasticwarp.ElasticField.from_impulses(
        side, side, points, values, alpha=500.0, sigma=40.0
    )
    return field.shape


def rebuild_case(seed: object) -> str:
    field = elasticwarp.ElasticField.sample(8, 8, seed=1)
    args = field.__reduce__()[1]
    return repr(_rebuild(*args[:-1], seed))


# ------------------------------------------------------------------ helpers


def _raised(outcome, kinds: tuple[str, ...], *fragments: str) -> str:
    assert outcome.status == "raised" and outcome.error_type.rsplit(".", 1)[-1] in kinds, (
        outcome.describe()
    )
    for fragment in fragments:
        assert fragment in outcome.message, outcome.describe()
    return outcome.message


def _compact(message: str) -> None:
    """No number in the message is written with more than 20 digits (no '1000...0')."""
    assert not re.search(r"\d{21,}", message), message
    assert len(message) < 400, message


# ------------------------------------------------------------------ allocation failures


@pytest.mark.parametrize(
    ("case", "memory", "buffer"),
    [
        # the strided input (2 B/px) fits, its contiguous copy (1 B/px) does not
        (rotate_strided_case, 2 * BIG_PIXELS + BIG_PIXELS // 2, "contiguous copy"),
        (batch_strided_case, 2 * BIG_PIXELS + BIG_PIXELS // 2, "contiguous copy"),
        # the field (8 B/px) fits, a copy of dx (4 B/px) does not
        (field_plane_case, 8 * BIG_PIXELS + 160 * MiB, "field plane"),
        # the field (8 B/px of half the pixels) fits, 2**24 ranked candidates (256 MiB) not
        (paper_candidates_case, 4 * BIG_PIXELS + 192 * MiB, "paper candidates"),
    ],
    ids=["rotate-strided", "warp_batch-strided", "field-dx", "paper-candidates"],
)
def test_allocation_failure_raises_memory_error(case, memory, buffer):
    outcome = run_isolated(case, memory_bytes=memory, timeout_s=120)
    _raised(outcome, ("MemoryError",), "cannot allocate", buffer)


@pytest.mark.parametrize(
    ("case", "memory", "shape"),
    [
        # dx, dy and their float32 copies (16 B/px) and the field (8 B/px) fit; a further
        # copy of dx and dy (8 B/px) would not
        (from_arrays_case, 28 * BIG_PIXELS, (BIG_PIXELS // 4096, 4096)),
        # 16 B/px for the map itself; a flattened copy of it would need as much again
        (source_map_case, 20 * BIG_PIXELS, (BIG_PIXELS // 4096, 4096, 2)),
    ],
    ids=["from_arrays", "source_map"],
)
def test_large_outputs_are_built_without_a_second_copy(case, memory, shape):
    outcome = run_isolated(case, memory_bytes=memory, timeout_s=120)
    assert outcome.status == "returned", outcome.describe()
    assert outcome.value == shape


# ------------------------------------------------------------------ rotation about far centres


@pytest.mark.parametrize("distance", [1e7, 1e16, 1e100, 1e308, -1e308])
def test_rotate_refuses_a_centre_far_outside_the_image(distance):
    outcome = run_isolated(rotate_case, (distance, distance))
    message = _raised(outcome, ("ValueError",), "center")
    _compact(message)


def test_rotate_blames_the_bbox_whose_centre_is_far_away():
    outcome = run_isolated(rotate_case, None, [0.0, 0.0, 1e300, 1e300])
    message = _raised(outcome, ("ValueError",), "bbox")
    assert "center" not in message, message
    _compact(message)


def test_rotate_about_a_centre_a_million_pixels_away_is_well_conditioned():
    # with expand the centre only translates the content, which is then centred on the canvas
    outcome = run_isolated(rotate_case, (1e6, -1e6))
    assert outcome.status == "returned", outcome.describe()
    near = rotate_case(None)
    assert outcome.value[0] == near[0]
    np.testing.assert_allclose(outcome.value[1], near[1], atol=1e-6)


def test_chain_rotate_refuses_a_far_centre():
    outcome = run_isolated(warp_chain_case, "rotate", 30.0, (1e16, 1e16))
    _compact(_raised(outcome, ("ValueError",), "center"))


# ------------------------------------------------------------------ bounded work


def test_many_impulses_are_refused_quickly():
    # 2**18 impulses on 512 x 512 took 73 s (and ignored Ctrl-C) before the work bound
    outcome = run_isolated(impulses_case, 2**18, 512, timeout_s=20)
    message = _raised(outcome, ("ValueError",), "points", str(MAX_IMPULSE_WORK))
    _compact(message)


def test_sample_bounds_the_work_by_n_points():
    outcome = run_isolated(
        call_case, "ElasticField.sample", 512, 512, n_points=2**18, seed=0, timeout_s=20
    )
    _raised(outcome, ("ValueError",), "n_points")


def test_warp_batch_bounds_the_work_by_n_points():
    images = [np.zeros((512, 512), np.uint8)]
    outcome = run_isolated(call_case, "warp_batch", images, seeds=[0], n_points=2**18)
    _raised(outcome, ("ValueError",), "n_points")


def test_work_just_under_the_bound_is_accepted():
    count = MAX_IMPULSE_WORK // (64 * 64)
    outcome = run_isolated(impulses_case, min(count, 2**12), 64, timeout_s=60)
    assert outcome.status == "returned", outcome.describe()


# ------------------------------------------------------------------ peak_displacement


@pytest.mark.parametrize(("alpha", "sigma"), [(1e300, 1e-300), (1e200, 1.0), (1.0, 1e-200)])
def test_peak_displacement_beyond_float64_is_a_value_error(alpha, sigma):
    with pytest.raises(ValueError, match="alpha") as error:
        elasticwarp.peak_displacement(alpha, sigma)
    _compact(str(error.value))


def test_peak_displacement_is_accurate_at_extreme_but_finite_values():
    assert elasticwarp.peak_displacement(1e150, 1e150) == pytest.approx(1 / (2 * np.pi))
    assert elasticwarp.peak_displacement(500.0, 40.0) == pytest.approx(24.868, abs=1e-3)


# ------------------------------------------------------------------ ragged lists


RAGGED = [[1.0, 2.0], [3.0]]


@pytest.mark.parametrize(
    ("name", "args", "kwargs", "argument"),
    [
        ("rotate", (np.zeros((4, 4)),), {"bbox": [1, [2, 3], 3, 4], "angle_deg": 1}, "bbox"),
        ("rotate", (np.zeros((4, 4)), RAGGED), {"angle_deg": 1}, "landmarks"),
        ("rotate", (np.zeros((4, 4)),), {"angle_deg": 1, "center": [1, [2]]}, "center"),
        ("ElasticField.from_arrays", (RAGGED, RAGGED), {}, "dx"),
        (
            "ElasticField.from_impulses",
            (4, 4, RAGGED, [[1, 1]]),
            {"alpha": 1, "sigma": 1},
            "points",
        ),
        ("warp", (np.zeros((4, 4)), RAGGED), {}, "landmarks"),
        ("warp_batch", ([np.zeros((4, 4))], [RAGGED]), {"seeds": [0]}, "landmarks[0]"),
    ],
)
def test_ragged_lists_name_the_argument(name, args, kwargs, argument):
    outcome = run_isolated(call_case, name, *args, **kwargs)
    _raised(outcome, ("ValueError",), argument)


@pytest.mark.parametrize(
    ("stage", "args", "argument"),
    [
        ("apply_points", (RAGGED,), "points"),
        ("apply_boxes", ([[1, 2, 3, 4], [3]],), "boxes"),
        ("affine", ([[1, 0, 0], [0, 1]],), "matrix"),
        ("rotate", (1.0, [1, [2]]), "center"),
    ],
)
def test_ragged_lists_to_warp_name_the_argument(stage, args, argument):
    with pytest.raises(ValueError, match=re.escape(argument)):
        getattr(elasticwarp.Warp(4, 4), stage)(*args)


# ------------------------------------------------------------------ messages


@pytest.mark.parametrize(
    ("name", "args", "kwargs", "argument"),
    [
        ("ElasticField.sample", (10, 10), {"alpha": 1e300, "sigma": 1e-300}, "alpha"),
        ("ElasticField.sample", (10**300, 10), {}, "height"),
        ("ElasticField.sample", (10, 10), {"seed": 10**300}, "seed"),
        ("Warp", (10, 10**300), {}, "width"),
        ("set_num_threads", (10**300,), {}, "n"),
    ],
)
def test_messages_are_compact(name, args, kwargs, argument):
    outcome = run_isolated(call_case, name, *args, **kwargs)
    _compact(_raised(outcome, ("ValueError",), argument))


@pytest.mark.parametrize(
    ("stage", "args", "argument"),
    [("crop", (1e300, 0.0, 10, 10), "crop"), ("crop", (-1e300, 0.0, 10, 10), "crop")],
)
def test_chain_messages_are_compact(stage, args, argument):
    outcome = run_isolated(warp_chain_case, stage, *args)
    _compact(_raised(outcome, ("ValueError",), argument))


def test_huge_values_are_blamed_on_values_not_alpha_sigma():
    outcome = run_isolated(
        call_case, "ElasticField.from_impulses", 10, 10, [[1.0, 2.0]], [[1e308, 1.0]],
        alpha=1.0, sigma=1.0,
    )  # fmt: skip
    message = _raised(outcome, ("ValueError",), "values")
    assert "alpha/sigma" not in message, message
    _compact(message)


def test_alpha_and_sigma_are_blamed_when_they_overflow():
    outcome = run_isolated(call_case, "ElasticField.sample", 10, 10, alpha=1e30, sigma=1e-10)
    _compact(_raised(outcome, ("ValueError",), "alpha"))


# ------------------------------------------------------------------ unpickling


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, "x", True])
def test_rebuild_refuses_an_invalid_seed(seed):
    outcome = run_isolated(rebuild_case, seed)
    _raised(outcome, ("TypeError", "ValueError"), "seed")


def test_rebuild_keeps_a_valid_seed():
    outcome = run_isolated(rebuild_case, 2**64 - 1)
    assert outcome.status == "returned" and f"seed={2**64 - 1}" in outcome.value, outcome.describe()


# ------------------------------------------------------------------ demo CLI


def _demo(tmp_path, *args) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "elasticwarp", "demo", "--out", str(tmp_path / "o.png")]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=120)


@pytest.fixture
def small_png(tmp_path):
    cv2 = pytest.importorskip("cv2")
    path = tmp_path / "small.png"
    cv2.imwrite(str(path), np.zeros((40, 50, 3), np.uint8))
    return path


@pytest.mark.parametrize("entry", [[1e308, 1e308], [-1e20, 3.0], [60.0, 10.0]])
def test_demo_refuses_landmarks_outside_the_image(tmp_path, small_png, entry):
    landmarks = tmp_path / "landmarks.json"
    landmarks.write_text(json.dumps([[10.0, 10.0], entry]))
    done = _demo(tmp_path, "--image", str(small_png), "--landmarks", str(landmarks))
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "--landmarks" in done.stderr, done.stderr
    assert "entry 1" in done.stderr and "outside" in done.stderr, done.stderr
    _compact(done.stderr.splitlines()[-1])


def test_demo_refuses_an_image_over_the_pixel_limit(tmp_path):
    pytest.importorskip("cv2")
    path = tmp_path / "big.png"
    path.write_bytes(png_header(40000, 30000))
    done = _demo(tmp_path, "--image", str(path))
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "--image" in done.stderr, done.stderr
    assert not (tmp_path / "o.png").exists()


# ------------------------------------------------------------------ Warp and warp_batch


def warp_resized_case(output: str) -> tuple:
    chain = elasticwarp.Warp(10, 10).resize(2**15, 2**15)
    if output == "image":
        return chain.apply_image(np.zeros((10, 10), np.uint8)).shape
    return chain.source_map(np.float64).shape


def warp_shrink_strided_case() -> tuple:
    image = _big_image(True)
    return elasticwarp.Warp(*image.shape).resize(1, 1).apply_image(image).shape


def warp_pickle_case(input_shape: object, stages: object) -> str:
    from elasticwarp._warp import _rebuild as rebuild_warp

    return repr(rebuild_warp(input_shape, stages))


@pytest.mark.parametrize("output", ["image", "source_map"])
def test_warp_output_too_large_for_memory_raises_memory_error(output):
    outcome = run_isolated(warp_resized_case, output, memory_bytes=512 * MiB)
    _raised(outcome, ("MemoryError",), "cannot allocate")


def test_warp_strided_input_too_large_to_copy_raises_memory_error():
    memory = 2 * BIG_PIXELS + BIG_PIXELS // 2
    outcome = run_isolated(warp_shrink_strided_case, memory_bytes=memory, timeout_s=120)
    _raised(outcome, ("MemoryError",), "contiguous copy")


@pytest.mark.parametrize(
    ("stage", "args", "argument"),
    [
        ("affine", (np.eye(2, 3), (2**40, 1)), "out_shape[0]"),
        ("crop", (0.0, 0.0, 2**40, 1), "width"),
        ("resize", (2**31, 2**31), "height/width"),
        ("rotate", (1e308,), None),
    ],
)
def test_warp_stages_with_extreme_sizes(stage, args, argument):
    outcome = run_isolated(warp_chain_case, stage, *args)
    if argument is None:  # any finite angle is a rotation
        assert outcome.status == "returned", outcome.describe()
        return
    _compact(_raised(outcome, ("ValueError",), argument))


def test_warp_elastic_bounds_the_work():
    outcome = run_isolated(call_case, "Warp", 512, 512, timeout_s=20)
    assert outcome.status == "returned", outcome.describe()
    chain = elasticwarp.Warp(512, 512)
    with pytest.raises(ValueError, match="n_points"):
        chain.elastic(n_points=2**18, seed=0)


@pytest.mark.parametrize(
    ("input_shape", "stages", "fragment"),
    [
        ((10, 10), (5,), "stage 0"),
        ((10, 10), (("nope", 1),), "stage 0"),
        ((10, 10), (("resize", 4, 4), ("elastic", ("sampled", 3))), "stage 1"),
        ((10, 10), (("crop", 0.0, 0.0),), "stage 0 (crop)"),
        ((10, 10), (("elastic", ("sampled", 3, 500.0, 40.0, -1)),), "seed"),
        ((-1, 10), (), "input_shape[0]"),
        ((10, 10), [("resize", 4, 4)], "stages"),
    ],
)
def test_crafted_warp_pickles_are_refused_by_name(input_shape, stages, fragment):
    outcome = run_isolated(warp_pickle_case, input_shape, stages)
    _raised(outcome, ("TypeError", "ValueError"), fragment)


@pytest.mark.parametrize(
    ("name", "args", "kwargs"),
    [
        ("warp_batch", ([np.zeros((4, 4), np.uint8)],), {"seeds": [0], "fill": 1e300}),
        ("warp", (np.zeros((4, 4), np.uint16),), {"fill": 1e300}),
        ("warp_batch", ([np.zeros((4, 4))],), {"seeds": [2**64]}),
    ],
)
def test_batch_and_warp_messages_are_compact(name, args, kwargs):
    outcome = run_isolated(call_case, name, *args, **kwargs)
    _compact(_raised(outcome, ("ValueError",), next(iter(kwargs.keys() - {"seeds"}), "seeds")))


def test_warp_apply_image_fill_message_is_compact():
    with pytest.raises(ValueError, match="fill") as error:
        elasticwarp.Warp(4, 4).apply_image(np.zeros((4, 4), np.float32), fill=1e300)
    _compact(str(error.value))
