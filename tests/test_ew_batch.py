"""elasticwarp.warp_batch (SPEC §3.2): bit-identical to the per-sample warp loop, mixed shapes
and dtypes, any thread count, the GIL released, bad input."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import elasticwarp as ew

if not hasattr(ew, "warp_batch"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

KEYWORDS = {"alpha": 300.0, "sigma": 12.0, "n_points": 3, "border": "reflect", "fill": 0}


def assert_same(batch, loop):
    assert len(batch) == len(loop)
    for got, want in zip(batch, loop, strict=True):
        assert got.image.dtype == want.image.dtype
        assert got.image.tobytes() == want.image.tobytes()
        assert got.image.shape == want.image.shape
        for name in ("landmarks", "visible"):
            a, b = getattr(got, name), getattr(want, name)
            assert (a is None) == (b is None)
            if a is not None:
                assert a.tobytes() == b.tobytes()
        assert got.field.dx.tobytes() == want.field.dx.tobytes()
        assert got.field.points.tobytes() == want.field.points.tobytes()
        assert got.field.seed == want.field.seed


@pytest.fixture
def threads():
    previous = ew.get_num_threads()
    yield ew.set_num_threads
    ew.set_num_threads(previous)


def test_array_batch_equals_the_loop(threads):
    # Large enough (about 2 ms of work) to run on the pool with 2 or more threads.
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (6, 160, 200, 3), dtype=np.uint8)
    landmarks = rng.uniform(0, 159, (6, 5, 2))
    visible = rng.random((6, 5)) < 0.8
    seeds = [3, 1, 4, 1, 5, 2**64 - 1]
    loop = [
        ew.warp(images[b], landmarks[b], visible[b], seed=seeds[b], **KEYWORDS) for b in range(6)
    ]
    for n in (1, 2, 4):
        threads(n)
        assert_same(ew.warp_batch(images, landmarks, visible, seeds=seeds, **KEYWORDS), loop)


def test_mixed_list_equals_the_loop(threads):
    rng = np.random.default_rng(1)
    images = [
        rng.integers(0, 256, (30, 40, 3), dtype=np.uint8),
        rng.random((25, 35)).astype(np.float32),
        rng.integers(0, 65536, (20, 20, 4), dtype=np.uint16),
        rng.random((50, 12, 1)),
        rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)[::2, ::-1],  # any strides
    ]
    landmarks = [rng.uniform(0, 19, (k, 2)) for k in (3, 0, 2)] + [None, [[1.0, 2.0]]]
    visible = [None, None, [True, False], None, [False]]
    seeds = np.arange(5, dtype=np.int64) * 7
    loop = [
        ew.warp(image, marks, flags, seed=int(seed), method="paper", fill=1)
        for image, marks, flags, seed in zip(images, landmarks, visible, seeds, strict=True)
    ]
    for n in (1, 2):
        threads(n)
        batch = ew.warp_batch(images, landmarks, visible, seeds=seeds, method="paper", fill=1)
        assert_same(batch, loop)
    assert ew.warp_batch([], seeds=[]) == []


def test_inputs_are_not_modified():
    images = np.zeros((2, 10, 10), np.uint8)
    images[:, 3:6, 3:6] = 200
    landmarks = np.full((2, 1, 2), 4.0)
    before = (images.copy(), landmarks.copy())
    out = ew.warp_batch(images, landmarks, seeds=[1, 2], alpha=100.0, sigma=3.0)
    assert np.array_equal(images, before[0]) and np.array_equal(landmarks, before[1])
    assert out[0].image is not images[0]


def ticks_during_a_batch(images) -> tuple[int, float]:
    """How often another Python thread ran during one warp_batch call, and the call's time."""
    ticks = []
    done = threading.Event()

    def count():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    ticker = threading.Thread(target=count)
    ticker.start()
    try:
        start = time.perf_counter()
        ew.warp_batch(images, seeds=list(range(len(images))))
        end = time.perf_counter()
    finally:
        done.set()
        ticker.join()
    return sum(start < t < end for t in ticks), end - start


def test_gil_is_released_during_the_batch(threads):
    threads(1)
    images = np.zeros((24, 512, 512, 3), np.uint8)
    # A call holding the GIL would let the other thread run at most at its edges, however long
    # it takes. The batch grows until one call lasts long enough to count ticks in (a fast or
    # idle machine finishes 24 images in under 50 ms), and a loaded machine may starve the
    # ticker once, so a few attempts.
    for _ in range(6):
        ticks, seconds = ticks_during_a_batch(images)
        if seconds < 0.1 and len(images) < 400:
            images = np.concatenate([images, images])
        elif ticks >= 5:
            break
    assert seconds >= 0.05 and ticks >= 5, f"{ticks} ticks in {seconds * 1e3:.0f} ms"


def test_bad_input_names_the_argument():
    images = np.zeros((3, 8, 8), np.uint8)
    cases = [
        (lambda: ew.warp_batch(images, seeds=[1, 2]), ValueError, "seeds"),
        (lambda: ew.warp_batch(images, seeds=None), TypeError, "seeds"),
        (lambda: ew.warp_batch(images, seeds=[1, 2, "3"]), TypeError, r"seeds\[2\]"),
        (lambda: ew.warp_batch(images, seeds=[1, 2, -3]), ValueError, r"seeds\[2\]"),
        (lambda: ew.warp_batch(images[0, 0], seeds=[1]), ValueError, "images"),
        (lambda: ew.warp_batch("images", seeds=[1]), TypeError, "images"),
        (lambda: ew.warp_batch([images[0], [[1]]], seeds=[1, 2]), TypeError, r"images\[1\]"),
        (
            lambda: ew.warp_batch([images[0], images[0].astype(np.int16)], seeds=[1, 2]),
            TypeError,
            r"images\[1\]",
        ),
        (lambda: ew.warp_batch(images, [None] * 2, seeds=[1, 2, 3]), ValueError, "landmarks"),
        (
            lambda: ew.warp_batch(images, [[[1, 2], [3]], None, None], seeds=[1, 2, 3]),
            ValueError,
            r"landmarks\[0\]",
        ),
        (
            lambda: ew.warp_batch(images, [np.zeros((2, 3)), None, None], seeds=[1, 2, 3]),
            ValueError,
            r"landmarks\[0\]",
        ),
        (
            lambda: ew.warp_batch(images, None, [None, None, None], seeds=[1, 2, 3]),
            ValueError,
            "visible",
        ),
        (
            lambda: ew.warp_batch(
                images, [np.zeros((2, 2))] * 3, [[True], None, None], seeds=[1, 2, 3]
            ),
            ValueError,
            r"visible\[0\]",
        ),
        (
            lambda: ew.warp_batch(
                images, [None, np.zeros((1, 2)), None], [None, None, [True]], seeds=[1, 2, 3]
            ),  # fmt: skip
            ValueError,
            r"visible\[2\]",
        ),
        (lambda: ew.warp_batch(images, seeds=[1, 2, 3], sigma=0), ValueError, "sigma"),
        (lambda: ew.warp_batch(images, seeds=[1, 2, 3], border="wrap"), ValueError, "border"),
        (lambda: ew.warp_batch(images, seeds=[1, 2, 3], method="fast"), ValueError, "method"),
        (lambda: ew.warp_batch(images, seeds=[1, 2, 3], fill=[1, 2]), ValueError, "fill"),
    ]
    for call, kind, name in cases:
        with pytest.raises(kind, match=name):
            call()
