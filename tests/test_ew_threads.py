"""Determinism per seed, thread safety, and release of the GIL during heavy calls."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import elasticwarp as ew

if not hasattr(ew, "ElasticField"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

LANDMARKS = np.array([[10.0, 12.0], [50.5, 40.25], [np.nan, 1.0], [79.0, 59.0]])
#: How often the GIL check is retried before concluding the GIL was held.
GIL_ATTEMPTS = 5
#: Part of a call at each end where a GIL-holding call could still let another thread run, s.
EDGE_S = 0.012


def make_image(height=60, width=80, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def run_warp(seed, method="exact"):
    result = ew.warp(make_image(), LANDMARKS, alpha=400.0, sigma=15.0, seed=seed, method=method)
    return result.image, result.landmarks, result.visible, result.field.dx, result.field.dy


@pytest.fixture
def single_thread():
    previous = ew.get_num_threads()
    ew.set_num_threads(1)
    yield
    ew.set_num_threads(previous)


def test_same_seed_gives_identical_bytes():
    for method in ("exact", "paper"):
        first, second = run_warp(1234, method), run_warp(1234, method)
        for a, b in zip(first, second, strict=True):
            assert a.tobytes() == b.tobytes()
    one = ew.ElasticField.sample(50, 70, seed=99)
    two = ew.ElasticField.sample(50, 70, seed=99)
    assert one.points.tobytes() == two.points.tobytes()
    assert one.values.tobytes() == two.values.tobytes()
    assert one.seed == 99


def test_different_seeds_differ():
    first, second = run_warp(1), run_warp(2)
    assert first[0].tobytes() != second[0].tobytes()
    assert first[3].tobytes() != second[3].tobytes()


def test_unseeded_fields_differ_and_report_their_seed():
    one, two = ew.ElasticField.sample(30, 30), ew.ElasticField.sample(30, 30)
    assert one.seed != two.seed
    again = ew.ElasticField.sample(30, 30, seed=one.seed)
    assert np.array_equal(again.dx, one.dx)


def test_result_does_not_depend_on_thread_count():
    previous = ew.get_num_threads()
    try:
        ew.set_num_threads(1)
        assert ew.get_num_threads() == 1
        serial = run_warp(77)
        ew.set_num_threads(4)
        assert ew.get_num_threads() == 4
        parallel = run_warp(77)
    finally:
        ew.set_num_threads(previous)
    for a, b in zip(serial, parallel, strict=True):
        assert a.tobytes() == b.tobytes()


def test_eight_threads_at_once_match_serial_calls():
    seeds = list(range(100, 116))
    methods = ["exact", "paper"] * 8
    serial = [run_warp(s, m) for s, m in zip(seeds, methods, strict=True)]
    barrier = threading.Barrier(8)

    def call(args):
        if args[0] < seeds[8]:  # the first eight start together
            barrier.wait()
        return run_warp(*args)

    with ThreadPoolExecutor(max_workers=8) as pool:
        concurrent = list(pool.map(call, zip(seeds, methods, strict=True)))
    for one, two in zip(serial, concurrent, strict=True):
        for a, b in zip(one, two, strict=True):
            assert a.tobytes() == b.tobytes()


def python_progress_during(call):
    """Run ``call`` while another thread executes Python bytecode, and say whether that thread
    made progress in the middle of the call, which it can only do if the call dropped the GIL
    (the edges are excluded: a thread holding the GIL still yields before and after the Rust
    part, within the interpreter's switch interval).
    """
    ticks = []
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            sum(range(200))

    thread = threading.Thread(target=ticker)
    thread.start()
    while not ticks:
        time.sleep(0.001)
    start = time.perf_counter()
    call()
    end = time.perf_counter()
    stop.set()
    thread.join()
    edge = max(0.25 * (end - start), EDGE_S)
    return any(start + edge < t < end - edge for t in ticks), end - start


def heavy_calls():
    """One Rust call each (a Python loop around several would yield the GIL in between)."""
    big = make_image(2048, 2048)
    # float32 (no AVX2 uint8 kernel): slow enough on an idle machine to see the GIL released
    big_float = big.astype(np.float32)
    field = ew.ElasticField.sample(2048, 2048, alpha=500.0, sigma=40.0, seed=5)
    landmarks = np.random.default_rng(1).uniform(0, 2000, (256, 2))
    many = np.random.default_rng(2).uniform(0, 2000, (8192, 2))  # exact is fast per landmark
    return {
        # sample keeps the impulses; the dense grid is evaluated on first use (here: dx)
        "sample + grid": lambda: ew.ElasticField.sample(2048, 2048, n_points=20, seed=1).dx,
        "warp_image": lambda: field.warp_image(big_float),
        "warp_landmarks exact": lambda: field.warp_landmarks(many),
        "warp_landmarks paper": lambda: field.warp_landmarks(landmarks, method="paper"),
        "warp": lambda: ew.warp(big, landmarks, seed=2),
        "rotate": lambda: ew.rotate(big, landmarks, angle_deg=30.0),
    }


@pytest.mark.parametrize(
    "name",
    [
        "sample + grid",
        "warp_image",
        "warp_landmarks exact",
        "warp_landmarks paper",
        "warp",
        "rotate",
    ],
)
def test_heavy_calls_release_the_gil(single_thread, name):
    call = heavy_calls()[name]
    durations = []
    for _ in range(GIL_ATTEMPTS):
        progressed, duration = python_progress_during(call)
        durations.append(round(duration, 3))
        if progressed:
            return
    if max(durations) < 4 * EDGE_S:
        pytest.skip(f"{name} too quick ({durations} s) to tell whether it released the GIL")
    pytest.fail(f"{name}: no Python thread ran in the middle of the call (GIL held?) {durations}")
