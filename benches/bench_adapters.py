"""Benchmark of the framework adapters inside each framework's own pipeline.

    python benches/bench_adapters.py [--quick]

Prints Markdown tables: the machine; the median time per sample (one thread everywhere) of
an RGB uint8 image + 8 keypoints + a mask at 224x224 and 960x720 (W x H) through
``v2.Compose([...])`` / ``A.Compose([...], keypoint_params=...)`` with our ElasticWarp and
with that framework's ElasticTransform, and kornia's RandomElasticTransform on the image
alone, with the ratio to ours; then how far each library puts the keypoints from where the
content went (the centroids of Gaussian dots drawn at the keypoints, one channel per dot),
median / p90 / max px. Not a test: nothing is asserted.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"  # before numpy / torch load their thread pools

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import albumentations as A  # noqa: E402
import cv2  # noqa: E402
import kornia  # noqa: E402
import kornia.augmentation as K  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torchvision  # noqa: E402
from bench_warp import cpu_model  # noqa: E402  (benches/ is the script's folder)
from torchvision import tv_tensors  # noqa: E402
from torchvision.transforms import v2  # noqa: E402

import elasticwarp as ew  # noqa: E402
from elasticwarp.albumentations import ElasticWarp as AlbumentationsWarp  # noqa: E402
from elasticwarp.torchvision import ElasticWarp as TorchvisionWarp  # noqa: E402

#: (height, width): a network input and the in-lab camera.
SIZES = [(224, 224), (720, 960)]
N_KEYPOINTS = 8
#: The paper's field parameters.
ALPHA, SIGMA, N_POINTS = 500.0, 40.0, 3
#: Standard deviation (px) of the dots whose centroids track the content.
DOT_SIGMA = 1.0
#: A dot losing more than this share of its mass (it left the frame) is not scored.
MAX_MASS_LOSS = 0.05
#: A call slower than this (s) is timed once.
SLOW_S = 2.0
#: Minimum duration (s) of one timed run (short calls are repeated within it).
MIN_RUN_S = 0.2

NOTES = (
    "Same numbers alpha = 500, sigma = 40 for ours, albumentations and torchvision; they mean "
    "different fields: ours is 3 Gaussian impulses scaled by alpha² (SPEC §1.1), theirs a "
    "dense noise field blurred with sigma and scaled by alpha (torchvision: alpha / width in "
    "grid units, a full 2-D (8 sigma + 1)² blur: minutes at 960x720, so there it runs with "
    "its defaults alpha = 50, sigma = 5). kornia: sigma = 40 in its default 63 x 63 kernel, "
    "its default alpha = 1 (its displacements are in normalised [-1, 1] units), image only "
    "(it moves no keypoints). Keypoints: ours by the exact inverse; albumentations' default "
    "'mask' remapping; torchvision's inverse = identity - displacement."
)


def median_ms(call, repeats: int) -> tuple[float, int]:
    """Median over ``repeats`` runs of the mean time per call (ms), after a warm-up; each run
    repeats the call for at least MIN_RUN_S. A call slower than SLOW_S is timed once."""
    start = time.perf_counter()
    call()
    first = time.perf_counter() - start
    if first > SLOW_S:
        start = time.perf_counter()
        call()
        return 1e3 * (time.perf_counter() - start), 1
    inner = max(1, math.ceil(MIN_RUN_S / max(first, 1e-6)))
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            call()
        runs.append((time.perf_counter() - start) / inner)
    return 1e3 * statistics.median(runs), repeats


def sample(height: int, width: int, seed: int = 0):
    """An RGB uint8 image, a label mask and 8 keypoints (x, y) away from the border."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image = cv2.GaussianBlur(image, (0, 0), 3)
    mask = (image[..., 0] > 128).astype(np.uint8)
    margin = 0.2 * np.array([width, height])
    points = margin + rng.random((N_KEYPOINTS, 2)) * (np.array([width, height]) - 2 * margin)
    return image, mask, points


# --------------------------------------------------------------------------------- pipelines


def torchvision_call(transform, image, mask, points):
    height, width = mask.shape
    inputs = (
        tv_tensors.Image(torch.from_numpy(image).permute(2, 0, 1).contiguous()),
        tv_tensors.Mask(torch.from_numpy(mask)),
        tv_tensors.KeyPoints(torch.from_numpy(points).float(), canvas_size=(height, width)),
    )
    pipeline = v2.Compose([transform])
    return lambda: pipeline(*inputs)


def albumentations_call(transform, image, mask, points):
    pipeline = A.Compose(
        [transform], keypoint_params=A.KeypointParams(format="xy", remove_invisible=False), seed=0
    )
    return lambda: pipeline(image=image, mask=mask, keypoints=points)


def kornia_call(transform, image):
    batch = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
    return lambda: transform(batch)


def torchvision_theirs(height: int) -> tuple[v2.Transform, str]:
    if height <= 224:
        return v2.ElasticTransform(alpha=ALPHA, sigma=SIGMA), "alpha 500, sigma 40"
    return v2.ElasticTransform(), "its defaults alpha 50, sigma 5"


def speed_rows(quick: bool) -> list[str]:
    repeats = 3 if quick else 7
    rows = []
    for height, width in SIZES:
        image, mask, points = sample(height, width)
        tv_theirs, tv_params = torchvision_theirs(height)
        ours_tv, _ = median_ms(
            torchvision_call(TorchvisionWarp(ALPHA, SIGMA, N_POINTS), image, mask, points), repeats
        )
        theirs_tv, runs_tv = median_ms(torchvision_call(tv_theirs, image, mask, points), repeats)
        ours_al, _ = median_ms(
            albumentations_call(
                AlbumentationsWarp(ALPHA, SIGMA, N_POINTS, p=1.0), image, mask, points
            ),
            repeats,
        )
        theirs_al, runs_al = median_ms(
            albumentations_call(A.ElasticTransform(alpha=ALPHA, sigma=SIGMA, p=1.0), image, mask,
                                points),
            repeats,
        )  # fmt: skip
        ours_img, _ = median_ms(
            kornia_call(TorchvisionWarp(ALPHA, SIGMA, N_POINTS), image), repeats
        )
        kornia_t = K.RandomElasticTransform(sigma=(SIGMA, SIGMA), p=1.0)
        theirs_k, runs_k = median_ms(kornia_call(kornia_t, image), repeats)
        size = f"{width}x{height}"
        rows += [
            f"| {size} | torchvision v2.Compose, image + mask + 8 kp | ours | {ours_tv:.2f} | 1 |",
            f"| {size} | | v2.ElasticTransform ({tv_params}; {runs_tv} run) | {theirs_tv:.1f} "
            f"| {theirs_tv / ours_tv:.0f}x |",
            f"| {size} | A.Compose, image + mask + 8 kp | ours | {ours_al:.2f} | 1 |",
            f"| {size} | | A.ElasticTransform ({runs_al} runs) | {theirs_al:.2f} "
            f"| {theirs_al / ours_al:.1f}x |",
            f"| {size} | (1, 3, H, W) float tensor, image only | ours (torchvision adapter) "
            f"| {ours_img:.2f} | 1 |",
            f"| {size} | | kornia RandomElasticTransform ({runs_k} runs) | {theirs_k:.2f} "
            f"| {theirs_k / ours_img:.1f}x |",
        ]
    return rows


# ---------------------------------------------------------------------------------- accuracy


def dot_planes(points: np.ndarray, height: int, width: int) -> np.ndarray:
    """(K, H, W) float32: one Gaussian dot per keypoint, each in its own plane."""
    ys, xs = np.mgrid[:height, :width]
    planes = [np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * DOT_SIGMA**2)) for x, y in points]
    return np.stack(planes).astype(np.float32)


def dot_errors(planes: np.ndarray, warped: np.ndarray, moved: np.ndarray) -> list[float]:
    """Distances between each moved keypoint and its dot's centroid in the warped planes."""
    height, width = warped.shape[1:]
    ys, xs = np.mgrid[:height, :width]
    errors = []
    for before, after, point in zip(planes, warped.astype(np.float64), moved, strict=True):
        mass = after.sum()
        if mass < (1 - MAX_MASS_LOSS) * before.sum() or not np.isfinite(point).all():
            continue
        centroid = np.array([(after * xs).sum(), (after * ys).sum()]) / mass
        errors.append(float(np.hypot(*(centroid - point))))
    return errors


def accuracy_rows(quick: bool) -> list[str]:
    height, width = SIZES[0]
    draws = 4 if quick else 20
    slow_draws = 1 if quick else 3
    results: dict[str, list[float]] = {}
    for draw in range(draws):
        _, _, points = sample(height, width, seed=100 + draw)
        planes = dot_planes(points, height, width)
        keypoints = tv_tensors.KeyPoints(
            torch.from_numpy(points).float(), canvas_size=(height, width)
        )
        candidates = [("ours (torchvision adapter)", TorchvisionWarp(ALPHA, SIGMA, N_POINTS))]
        if draw < slow_draws:
            candidates.append(
                ("torchvision v2.ElasticTransform", v2.ElasticTransform(ALPHA, SIGMA))
            )
        for name, transform in candidates:
            torch.manual_seed(draw)
            image, moved = transform(tv_tensors.Image(torch.from_numpy(planes)), keypoints)
            results.setdefault(name, []).extend(dot_errors(planes, image.numpy(), moved.numpy()))
        theirs = A.ElasticTransform(alpha=ALPHA, sigma=SIGMA, p=1.0)
        for name, transform in (
            ("ours (albumentations adapter)", AlbumentationsWarp(ALPHA, SIGMA, N_POINTS, p=1.0)),
            ("albumentations A.ElasticTransform", theirs),
        ):
            pipeline = A.Compose(
                [transform],
                keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
                seed=draw,
            )
            out = pipeline(image=planes.transpose(1, 2, 0).copy(), keypoints=points)
            warped = out["image"].transpose(2, 0, 1)
            moved = np.asarray(out["keypoints"], dtype=np.float64)[:, :2]
            results.setdefault(name, []).extend(dot_errors(planes, warped, moved))
    rows = []
    for name, errors in results.items():
        e = np.asarray(errors)
        p90 = np.percentile(e, 90)
        rows.append(f"| {name} | {len(e)} | {np.median(e):.3f} | {p90:.3f} | {e.max():.3f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and draws")
    args = parser.parse_args()
    ew.set_num_threads(1)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    print("## Machine\n")
    print(f"- CPU: {cpu_model()} ({os.cpu_count()} logical cores), one thread everywhere")
    versions = (
        f"Python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}, "
        f"torchvision {torchvision.__version__}, albumentations {A.__version__}, kornia "
        f"{kornia.__version__}, opencv {cv2.__version__}, elasticwarp {ew.__version__}"
    )
    print(f"- {versions}")
    print(f"- load average at start: {os.getloadavg()[0]:.1f}")
    print("\n## Speed inside each framework's pipeline (median ms per sample)\n")
    print("| W x H | pipeline | elastic transform | ms | ratio to ours |")
    print("| --- | --- | --- | --- | --- |")
    for row in speed_rows(args.quick):
        print(row, flush=True)
    print(f"\n{NOTES}\n")
    height, width = SIZES[0]
    print(f"## Keypoint accuracy against tracked dots ({width}x{height}, px)\n")
    print("| library | keypoints scored | median | p90 | max |")
    print("| --- | --- | --- | --- | --- |")
    for row in accuracy_rows(args.quick):
        print(row, flush=True)
    print(
        f"\nOne Gaussian dot (sigma {DOT_SIGMA} px) per keypoint in its own float32 channel; the "
        f"error is the distance from the returned keypoint to its dot's intensity centroid in "
        f"the warped image (dots losing > {MAX_MASS_LOSS:.0%} of their mass at the border are "
        "not scored). torchvision scores fewer draws (each takes seconds to minutes)."
    )


if __name__ == "__main__":
    main()
