"""A forked child (DataLoader workers use fork) never deadlocks on the parent's thread pool."""

from __future__ import annotations

import multiprocessing
import sys

import numpy as np
import pytest

import elasticwarp as ew

#: Seconds a child may take before the test concludes it hung.
CHILD_TIMEOUT_S = 60
#: Large enough (pixels) that the kernels really fan out to the pool.
SIDE = 256


def warp_once() -> tuple[bytes, bytes]:
    image = np.random.default_rng(0).integers(0, 256, (SIDE, SIDE, 3), dtype=np.uint8)
    landmarks = np.array([[10.0, 20.0], [128.5, 100.25], [250.0, 3.0]])
    result = ew.warp(image, landmarks, alpha=300.0, sigma=12.0, seed=21, method="paper")
    return result.image.tobytes(), result.landmarks.tobytes()


def child(queue, threads: int) -> None:
    ew.set_num_threads(threads)
    queue.put(warp_once())


@pytest.mark.skipif(sys.platform != "linux", reason="fork start method is Linux-only here")
@pytest.mark.parametrize("child_threads", [1, 3])
def test_forked_child_warps_like_the_parent(child_threads):
    previous = ew.get_num_threads()
    try:
        ew.set_num_threads(4)
        expected = warp_once()  # the parent's pool now exists and has run work
        context = multiprocessing.get_context("fork")
        queue = context.Queue()
        process = context.Process(target=child, args=(queue, child_threads))
        process.start()
        got = queue.get(timeout=CHILD_TIMEOUT_S)
        process.join(CHILD_TIMEOUT_S)
        assert process.exitcode == 0
        assert got == expected
        # The parent's own pool is untouched by the child.
        assert warp_once() == expected
    finally:
        ew.set_num_threads(previous)


def test_forked_child_without_changing_threads():
    previous = ew.get_num_threads()
    try:
        ew.set_num_threads(4)
        expected = warp_once()
        context = multiprocessing.get_context("fork")
        with context.Pool(2) as pool:
            results = pool.starmap(_warp_in_child, [()] * 4, chunksize=1)
        assert all(r == expected for r in results)
    finally:
        ew.set_num_threads(previous)


def _warp_in_child() -> tuple[bytes, bytes]:
    assert ew.get_num_threads() == 4  # the setting is inherited, the pool is rebuilt
    return warp_once()
