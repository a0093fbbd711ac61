"""Output digests of the elasticwarp kernels, recorded on main at 8956c49 (before the speed work
of issue 11): sha256 of every output byte of warp / rotate / Warp / warp_batch over a fixed set
of seeds, shapes, dtypes, borders and chains. An optimisation that changes any output bit fails
here; one that changes outputs on purpose must say so and record new digests.

Re-recorded since: the "chain-*" digests, when the exact solver's fallback (no exact preimage)
began to refine its starts in a defined order (by squared distance, then y, then x) instead of
the order std's select_nth_unstable left them in; of equally ranked refinements the first
stays, so one out-of-frame landmark of these chains moved by 1.7e-12 px."""

from __future__ import annotations

import hashlib

import numpy as np

import elasticwarp as ew

DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
BORDERS = ("constant", "replicate", "reflect")
#: (height, width, channels): vector-kernel sizes, odd sizes, one channel, four channels.
SHAPES = ((224, 224, 3), (37, 53, 3), (61, 47, 1), (40, 33, 4))


def _image(shape: tuple[int, ...], dtype, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        return (rng.standard_normal(shape) * 100.0).astype(dtype)
    return rng.integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)


def _landmarks(height: int, width: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 1000)
    return rng.uniform([-5.0, -5.0], [width + 4.0, height + 4.0], (8, 2))


def _digest(*arrays: np.ndarray | None) -> str:
    sha = hashlib.sha256()
    for array in arrays:
        if array is None:
            sha.update(b"none")
            continue
        array = np.ascontiguousarray(array)
        sha.update(f"{array.dtype.str}{array.shape}".encode())
        sha.update(array.tobytes())
    return sha.hexdigest()[:16]


def _shape_tag(shape: tuple[int, ...]) -> str:
    return "x".join(map(str, shape))


def _warp_cases():
    for shape in SHAPES:
        for dtype in DTYPES:
            for border in BORDERS:
                yield shape, dtype, border


def warp_digest(shape, dtype, border, method) -> str:
    height, width = shape[:2]
    image = _image(shape if shape[2] > 1 else shape[:2], dtype, 7)
    parts = []
    for seed in (0, 1, 2):
        result = ew.warp(
            image, _landmarks(height, width, seed), seed=seed, border=border, fill=17,
            method=method,
        )  # fmt: skip
        parts += [result.image, result.landmarks, result.visible, result.field.dx, result.field.dy]
    return _digest(*parts)


def rotate_digest(shape, dtype, border) -> str:
    height, width = shape[:2]
    image = _image(shape, dtype, 3)
    parts = []
    for angle, expand in ((33.0, True), (-127.5, False), (90.0, True)):
        result = ew.rotate(
            image, _landmarks(height, width, 5), [2.0, 3.0, width - 4.0, height - 2.0],
            angle_deg=angle, border=border, expand=expand, fill=9,
        )  # fmt: skip
        parts += [result.image, result.landmarks, result.bbox, result.matrix]
    return _digest(*parts)


def _chain(seed: int, height: int, width: int, out: int) -> ew.Warp:
    angle = float(np.random.default_rng(seed).uniform(-180.0, 180.0))
    return (
        ew.Warp(height, width).rotate(angle, expand=False)
        .crop(width * 0.1, height * 0.15, int(width * 0.7), int(height * 0.6))
        .resize(out, out).elastic(alpha=300.0, sigma=12.0, seed=seed)
    )  # fmt: skip


def chain_digest(dtype, border, antialias, interpolation) -> str:
    height, width = 240, 320
    image = _image((height, width, 3), dtype, 11)
    parts = []
    for seed, out in ((0, 56), (1, 160), (2, 224)):  # shrinks of ~4x, ~1.4x, enlargement
        warp = _chain(seed, height, width, out)
        parts.append(
            warp.apply_image(
                image, border=border, fill=5, antialias=antialias, interpolation=interpolation
            )
        )
        parts += list(warp.apply_points(_landmarks(height, width, seed)))
        parts += list(warp.apply_boxes([[30.0, 40.0, 200.0, 180.0]]))
    parts.append(_chain(3, height, width, 64).source_map(np.float64))
    return _digest(*parts)


def batch_digest() -> str:
    images = _image((6, 224, 224, 3), np.uint8, 13)
    landmarks = np.stack([_landmarks(224, 224, b) for b in range(6)])
    parts = []
    for result in ew.warp_batch(images, landmarks, seeds=range(40, 46), border="reflect"):
        parts += [result.image, result.landmarks, result.visible]
    return _digest(*parts)


def test_digests_recorded_on_main():
    """RECORDED (below) was printed by ``python tests/test_ew_digest.py`` on main."""
    computed = all_digests()
    assert computed == RECORDED


def all_digests() -> dict[str, str]:
    previous = ew.get_num_threads()
    ew.set_num_threads(1)
    digests = {}
    try:
        for shape, dtype, border in _warp_cases():
            tag = f"warp-{_shape_tag(shape)}-{np.dtype(dtype).name}-{border}"
            method = "exact" if border != "reflect" else "paper"
            digests[tag] = warp_digest(shape, dtype, border, method)
        for dtype in DTYPES:
            for border in BORDERS:
                digests[f"rotate-{np.dtype(dtype).name}-{border}"] = rotate_digest(
                    (50, 70, 3), dtype, border
                )
        for dtype in (np.uint8, np.float32):
            for border in BORDERS:
                for antialias in (True, False):
                    tag = f"chain-{np.dtype(dtype).name}-{border}-aa{int(antialias)}"
                    digests[tag] = chain_digest(dtype, border, antialias, "bilinear")
        digests["chain-uint8-constant-nearest"] = chain_digest(
            np.uint8, "constant", False, "nearest"
        )
        digests["batch-uint8-reflect"] = batch_digest()
    finally:
        ew.set_num_threads(previous)
    return digests


def test_digests_do_not_depend_on_threads():
    """With two threads warp_batch runs its samples in parallel: the same bits."""
    previous = ew.get_num_threads()
    ew.set_num_threads(2)
    try:
        assert (
            chain_digest(np.uint8, "replicate", True, "bilinear")
            == RECORDED["chain-uint8-replicate-aa1"]
        )
        assert batch_digest() == RECORDED["batch-uint8-reflect"]
    finally:
        ew.set_num_threads(previous)


RECORDED: dict[str, str] = {
    "warp-224x224x3-uint8-constant": "c57ab151e7fa3c26",
    "warp-224x224x3-uint8-replicate": "aa211988391f9cf6",
    "warp-224x224x3-uint8-reflect": "0f314fab7ea18daf",
    "warp-224x224x3-uint16-constant": "9414bfb283084d6d",
    "warp-224x224x3-uint16-replicate": "27f11e802d785397",
    "warp-224x224x3-uint16-reflect": "33da41a4048d225c",
    "warp-224x224x3-float32-constant": "c8fe1626100fd59f",
    "warp-224x224x3-float32-replicate": "1534b3b1b4ef93ff",
    "warp-224x224x3-float32-reflect": "d8769418ff51284e",
    "warp-224x224x3-float64-constant": "2be1312c0a019f6f",
    "warp-224x224x3-float64-replicate": "8292661bf67e18f8",
    "warp-224x224x3-float64-reflect": "018800d05c9a2afa",
    "warp-37x53x3-uint8-constant": "ab4391eaf97bc6f0",
    "warp-37x53x3-uint8-replicate": "cb714fbdd622b157",
    "warp-37x53x3-uint8-reflect": "5f8bf656e4781320",
    "warp-37x53x3-uint16-constant": "f2dd623f30ef49fc",
    "warp-37x53x3-uint16-replicate": "b5e1b883e3603a01",
    "warp-37x53x3-uint16-reflect": "911f2a601ead0dc8",
    "warp-37x53x3-float32-constant": "bf5c66a391d28cbb",
    "warp-37x53x3-float32-replicate": "9810b4b5f58724e3",
    "warp-37x53x3-float32-reflect": "23c1c4b515f60878",
    "warp-37x53x3-float64-constant": "2c2f770df2104c2c",
    "warp-37x53x3-float64-replicate": "4895a1d5bb4f57c7",
    "warp-37x53x3-float64-reflect": "00ed86287158c8a5",
    "warp-61x47x1-uint8-constant": "9de658cb3311b6cd",
    "warp-61x47x1-uint8-replicate": "6cedf9acd167c35e",
    "warp-61x47x1-uint8-reflect": "a02c51d25fb3d90a",
    "warp-61x47x1-uint16-constant": "d2b62f00ff7db408",
    "warp-61x47x1-uint16-replicate": "628e50a47bfcb0f9",
    "warp-61x47x1-uint16-reflect": "6a29eb76b74394dc",
    "warp-61x47x1-float32-constant": "7495a15f2291b7b6",
    "warp-61x47x1-float32-replicate": "d1aa192ded84cf38",
    "warp-61x47x1-float32-reflect": "93f6cddef5900e71",
    "warp-61x47x1-float64-constant": "c3148da4fc943f50",
    "warp-61x47x1-float64-replicate": "9238d43c9d61234a",
    "warp-61x47x1-float64-reflect": "f7d86d05855578d4",
    "warp-40x33x4-uint8-constant": "e7e525c1ba3bbccc",
    "warp-40x33x4-uint8-replicate": "e08ed89b4d58069e",
    "warp-40x33x4-uint8-reflect": "178dcefcf107059c",
    "warp-40x33x4-uint16-constant": "4070fbd6f5429eca",
    "warp-40x33x4-uint16-replicate": "b563e6024ed6e7f8",
    "warp-40x33x4-uint16-reflect": "c749f245d5b6b110",
    "warp-40x33x4-float32-constant": "d9dab3f110eaaf71",
    "warp-40x33x4-float32-replicate": "e03d15c87b30ee6c",
    "warp-40x33x4-float32-reflect": "96772ba94c8f229a",
    "warp-40x33x4-float64-constant": "cdbee1f783b2715a",
    "warp-40x33x4-float64-replicate": "d7797c63eea3e46f",
    "warp-40x33x4-float64-reflect": "898b138b7d4390f4",
    "rotate-uint8-constant": "4c8f34e8e7ca844d",
    "rotate-uint8-replicate": "ee8f78cdd9da91cf",
    "rotate-uint8-reflect": "d9dcc8e07beb2690",
    "rotate-uint16-constant": "3b02dcde13be433e",
    "rotate-uint16-replicate": "e93afb5ca5934e40",
    "rotate-uint16-reflect": "3d401a87efd2c36a",
    "rotate-float32-constant": "d81ae3e497b74427",
    "rotate-float32-replicate": "60d3759f83d5b414",
    "rotate-float32-reflect": "eda4ab07579f1ea6",
    "rotate-float64-constant": "410f11f1577f34f1",
    "rotate-float64-replicate": "69e7fa438610d07c",
    "rotate-float64-reflect": "dbc56f72913e7ff5",
    "chain-uint8-constant-aa1": "17ff0b8a6961b6f7",
    "chain-uint8-constant-aa0": "66ad12c1ae89e4bd",
    "chain-uint8-replicate-aa1": "365bd9f572ea9b25",
    "chain-uint8-replicate-aa0": "7c34f2041a4c8d7c",
    "chain-uint8-reflect-aa1": "084474af5788dbc2",
    "chain-uint8-reflect-aa0": "054d52c2feac62e0",
    "chain-float32-constant-aa1": "e12698fec3f3717a",
    "chain-float32-constant-aa0": "b24af71d3cd6d4d7",
    "chain-float32-replicate-aa1": "d2be18803605116e",
    "chain-float32-replicate-aa0": "6fb45003258dc94d",
    "chain-float32-reflect-aa1": "523ba86699f78e2c",
    "chain-float32-reflect-aa0": "2caa7b0d980d9f58",
    "chain-uint8-constant-nearest": "aa68a238954865d6",
    "batch-uint8-reflect": "489a6aaad4b2891a",
}

if __name__ == "__main__":
    for key, value in all_digests().items():
        print(f'    "{key}": "{value}",')
