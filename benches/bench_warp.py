"""Benchmark of elastic warping: elasticwarp (Rust) vs the scipy reference and other libraries.

    python benches/bench_warp.py [--quick] [--only SECTION ...]

Prints Markdown tables: the machine; the median time per image (single thread everywhere) of
field sampling + image warp + 8 landmarks at three sizes, with the speed ratio against the
scipy reference; one 224 px warp against a bare cv2.remap with precomputed fixed-point maps
and a memcpy of the same bytes; how far the paper's pixel recovery lands from the exact
sub-pixel one; how 4 Python threads scale (the Rust calls release the GIL); a whole
augmentation chain (rotate + crop + resize + elastic of 960x720 to 224 with landmarks) as one
Warp vs today's two-step path and other libraries; warp_batch vs the per-sample loop; the
default thread count vs one thread (set explicitly, and never set: in a fresh process, where
the default is what a user who never calls set_num_threads gets). Not a test: nothing is
asserted.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"  # before numpy / torch load their thread pools

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ThreadPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402

import elasticwarp as ew  # noqa: E402
from elasticwarp import reference  # noqa: E402

#: (height, width) of the benchmarked images: a network input, the in-lab camera, CTU.
SIZES = [(224, 224), (720, 960), (1024, 1280)]
CHANNELS = 3
N_LANDMARKS = 8
#: The paper's field parameters.
ALPHA, SIGMA, N_POINTS = 500.0, 40.0, 3
#: Residual (px) under which an exact recovery counts as solved.
EXACT_TOLERANCE = 1e-3
#: The reference's minimal residual (px) under which a landmark has a preimage in the frame.
PREIMAGE_RESIDUAL = 1e-6
#: Another library slower than this per image (s) is timed once, and not at larger sizes.
SLOW_S = 2.0
#: Minimum duration (s) of one timed run (short calls are repeated within it).
MIN_RUN_S = 0.1
#: Python threads of the scaling check.
SCALING_THREADS = 4

OTHER_LIBRARIES_NOTE = (
    "albumentations / torchvision: image only (no landmark recovery); they draw a dense "
    "random field (unit-max noise per pixel) blurred with sigma and scaled by alpha "
    "(torchvision: alpha/width in normalised grid units), not 3 impulses with the alpha² "
    "scaling of SPEC §1.1, so the same alpha/sigma give different displacement magnitudes. "
    "torchvision blurs with a full 2-D (8 sigma + 1)² kernel, hence its cost at sigma = 40."
)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def optional_version(module_name: str) -> str:
    try:
        module = __import__(module_name)
    except ImportError:
        return "not installed"
    return getattr(module, "__version__", "unknown")


def median_seconds(call, repeats: int, slow_s: float = math.inf) -> tuple[float, int]:
    """Median over ``repeats`` runs of the mean time per call, after a warm-up; each run
    repeats the call (each time with a new seed, so a new field) for at least
    ``MIN_RUN_S``. A single call is timed when the warm-up alone exceeds ``slow_s``.
    Returns (seconds per call, runs)."""
    start = time.perf_counter()
    call(0)  # warm-up
    first = time.perf_counter() - start
    if first > slow_s:
        return first, 1
    per_run = max(1, math.ceil(MIN_RUN_S / max(first, 1e-6)))
    times = []
    for repeat in range(repeats):
        start = time.perf_counter()
        for k in range(per_run):
            call(1 + repeat * per_run + k)
        times.append((time.perf_counter() - start) / per_run)
    return statistics.median(times), repeats


def make_inputs(height: int, width: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width, CHANNELS), dtype=np.uint8)
    landmarks = rng.uniform([0, 0], [width - 1, height - 1], (N_LANDMARKS, 2))
    return image, landmarks


def reference_call(image, landmarks):
    """The scipy baseline: random impulses, gaussian_filter field, map_coordinates, paper."""
    height, width = image.shape[:2]

    def call(seed):
        rng = np.random.default_rng(seed)
        points = np.column_stack(
            [rng.integers(0, width, N_POINTS), rng.integers(0, height, N_POINTS)]
        )
        values = rng.uniform(-ALPHA, ALPHA, (N_POINTS, 2))
        reference.warp(
            image, landmarks, points=points, values=values, alpha=ALPHA, sigma=SIGMA,
            method="paper",
        )  # fmt: skip

    return call


def elasticwarp_call(image, landmarks, method):
    def call(seed):
        ew.warp(image, landmarks, n_points=N_POINTS, alpha=ALPHA, sigma=SIGMA, seed=seed,
                method=method)  # fmt: skip

    return call


def albumentations_call(image):
    try:
        import albumentations
    except ImportError:
        return None
    transform = albumentations.ElasticTransform(alpha=ALPHA, sigma=SIGMA, p=1.0)

    def call(seed):
        transform.set_random_seed(seed)
        transform(image=image)

    return call


def torchvision_call(image):
    try:
        import torch
        from torchvision.transforms import v2
    except ImportError:
        return None
    torch.set_num_threads(1)
    transform = v2.ElasticTransform(alpha=ALPHA, sigma=SIGMA)
    tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))

    def call(seed):
        torch.manual_seed(seed)
        transform(tensor)

    return call


def timing_table(repeats: int) -> None:
    """Prints the timing table row by row."""
    print("| size (W x H x C) | method | median ms / image | speed vs scipy reference |")
    print("| --- | --- | ---: | ---: |")
    too_slow = set()
    for height, width in SIZES:
        image, landmarks = make_inputs(height, width)
        calls = {
            "scipy reference (paper landmarks)": reference_call(image, landmarks),
            "elasticwarp exact": elasticwarp_call(image, landmarks, "exact"),
            "elasticwarp paper": elasticwarp_call(image, landmarks, "paper"),
            "albumentations ElasticTransform (image only)": albumentations_call(image),
            "torchvision v2.ElasticTransform (image only)": torchvision_call(image),
        }
        baseline = None
        for name, call in calls.items():
            size = f"{width}x{height}x{CHANNELS}"
            if call is None:
                print(f"| {size} | {name} | not installed | |")
                continue
            if name in too_slow:
                print(f"| {size} | {name} | skipped (> {SLOW_S:.0f} s at a smaller size) | |")
                continue
            if baseline is None:  # the reference, always timed fully
                seconds, runs = median_seconds(call, repeats)
                baseline = seconds
            else:
                seconds, runs = median_seconds(call, repeats, SLOW_S)
                if seconds > SLOW_S:
                    too_slow.add(name)
            note = "" if runs == repeats else f" ({runs} run)"
            print(
                f"| {size} | {name} | {seconds * 1e3:.2f}{note} | {baseline / seconds:.2f}x |",
                flush=True,
            )


def landmark_error_table(n_fields: int) -> list[str]:
    """Paper vs exact recovery on the same fields, and how often the exact one is solved.

    A visible landmark whose exact residual exceeds EXACT_TOLERANCE counts as unsolved only
    if it has a preimage (the reference's minimal residual is ~0); otherwise its content sits
    just outside the frame and the edge point is the best there is.
    """
    rows = [
        "| size (W x H) | fields x landmarks | paper vs exact median px | p90 px | max px "
        "| exact residual <= 1e-3 (with a preimage) | visible, no preimage |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for height, width in SIZES:
        errors, unsolved, edge_only, with_preimage = [], 0, 0, 0
        for seed in range(n_fields):
            _, landmarks = make_inputs(height, width, seed=seed)
            field = ew.ElasticField.sample(
                height, width, n_points=N_POINTS, alpha=ALPHA, sigma=SIGMA, seed=seed
            )
            exact, exact_visible = field.warp_landmarks(landmarks, method="exact")
            paper, paper_visible = field.warp_landmarks(landmarks, method="paper")
            both = exact_visible & paper_visible
            errors.extend(np.hypot(*(paper[both] - exact[both]).T).tolist())
            sources = reference.source_points(field.dx, field.dy, np.nan_to_num(exact))
            residual = np.hypot(*(sources - landmarks).T)
            for k in np.flatnonzero(exact_visible):
                if residual[k] <= EXACT_TOLERANCE:
                    with_preimage += 1
                elif reference.min_residual(field.dx, field.dy, landmarks[k]) <= PREIMAGE_RESIDUAL:
                    with_preimage += 1
                    unsolved += 1
                else:
                    edge_only += 1
        errors = np.array(errors)
        solved = with_preimage - unsolved
        rows.append(
            f"| {width}x{height} | {n_fields} x {N_LANDMARKS} | {np.median(errors):.3f} "
            f"| {np.percentile(errors, 90):.3f} | {errors.max():.3f} "
            f"| {solved / max(with_preimage, 1):.4f} ({solved}/{with_preimage}) | {edge_only} |"
        )
    return rows


def scaling_rows(repeats: int) -> list[str]:
    height, width = SIZES[-1]
    image, landmarks = make_inputs(height, width)
    jobs = SCALING_THREADS * 2

    def one(seed):
        ew.warp(image, landmarks, seed=seed)

    def serial():
        for seed in range(jobs):
            one(seed)

    def threaded():
        with ThreadPoolExecutor(SCALING_THREADS) as pool:
            list(pool.map(one, range(jobs)))

    serial_s = statistics.median(_timed(serial) for _ in range(repeats))
    threaded_s = statistics.median(_timed(threaded) for _ in range(repeats))
    return [
        f"{jobs} warps of {width}x{height}x{CHANNELS} (elasticwarp threads = 1): serial "
        f"{serial_s * 1e3:.0f} ms, {SCALING_THREADS} Python threads {threaded_s * 1e3:.0f} ms "
        f"({serial_s / threaded_s:.2f}x on {os.cpu_count()} cores)"
    ]


def _timed(call) -> float:
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


def single_warp_rows(repeats: int) -> list[str]:
    """One warp of 224x224x3 uint8 + 8 landmarks (paper parameters) against cv2.remap of the
    same image with precomputed CV_16SC2 fixed-point maps, and a copy of the same bytes (the
    floor), interleaved in the same minutes; one thread everywhere."""
    try:
        import cv2
    except ImportError:
        return ["opencv not installed"]
    side = 224
    image, landmarks = make_inputs(side, side)
    field = ew.ElasticField.sample(side, side, n_points=N_POINTS, alpha=ALPHA, sigma=SIGMA, seed=0)
    columns, rows = np.meshgrid(
        np.arange(side, dtype=np.float32), np.arange(side, dtype=np.float32)
    )
    maps = cv2.convertMaps(columns + field.dx, rows + field.dy, cv2.CV_16SC2)
    out = np.empty_like(image)
    calls = {
        "elasticwarp.warp (field + image + 8 landmarks)": elasticwarp_call(
            image, landmarks, "exact"
        ),
        "elasticwarp.warp, image only (field + image)": lambda seed: ew.warp(
            image, n_points=N_POINTS, alpha=ALPHA, sigma=SIGMA, seed=seed
        ),
        "ElasticField.warp_image (image only, field given)": lambda seed: field.warp_image(image),
        "cv2.remap INTER_LINEAR, precomputed CV_16SC2 maps": lambda seed: cv2.remap(
            image, *maps, cv2.INTER_LINEAR, dst=out
        ),
        "memcpy of the same bytes (floor)": lambda seed: np.copyto(out, image),
    }
    walls, cpus = {}, {}
    for _ in range(2):  # interleaved, so that load changes hit every call alike
        for name, call in calls.items():
            wall, cpu, _ = cpu_and_wall(call, repeats)
            walls[name] = min(walls.get(name, math.inf), wall)
            cpus[name] = min(cpus.get(name, math.inf), cpu)
    remap_s = cpus["cv2.remap INTER_LINEAR, precomputed CV_16SC2 maps"]
    rows_out = [
        f"| call ({side}x{side}x{CHANNELS} uint8, 1 thread) | median ms (wall) "
        "| median CPU ms | CPU speed vs cv2.remap |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, cpu in cpus.items():
        rows_out.append(
            f"| {name} | {walls[name] * 1e3:.4f} | {cpu * 1e3:.4f} | {remap_s / cpu:.2f}x |"
        )
    return rows_out


# ---------------------------------------------------------------------------------- chain

#: The chain benchmark: a 960x720 camera frame, the garment box of the first in-lab photograph,
#: rotated about its centre, cropped to the rotated box's hull, resized to the network input.
CHAIN_FRAME = (720, 960)
CHAIN_BOX = (377.0, 151.0, 701.0, 654.0)
CHAIN_OUT = 224


def chain_geometry(seed: int):
    """(angle, centre, crop window (x0, y0, width, height)) of sample ``seed``."""
    import cv2

    angle = float(np.random.default_rng(seed).uniform(-180.0, 180.0))
    x1, y1, x2, y2 = CHAIN_BOX
    centre = ((x1 + x2) / 2.0, (y1 + y2) / 2.0)
    rotation = cv2.getRotationMatrix2D(centre, angle, 1.0)
    corners = np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]]) @ rotation[:, :2].T
    corners += rotation[:, 2]
    low, high = corners.min(axis=0), corners.max(axis=0)
    width, height = (round(v) + 1 for v in high - low)
    return angle, centre, (float(low[0]), float(low[1]), int(width), int(height)), rotation


def chain_calls(image, landmarks):
    """The four ways of the issue, each a call(seed) doing one sample (image + landmarks)."""
    import cv2

    def one_warp(seed, antialias=True):
        angle, centre, (x0, y0, width, height), _ = chain_geometry(seed)
        warp = (
            ew.Warp(*CHAIN_FRAME).rotate(angle, centre, expand=False).crop(x0, y0, width, height)
            .resize(CHAIN_OUT, CHAIN_OUT).elastic(alpha=ALPHA, sigma=SIGMA, seed=seed)
        )  # fmt: skip
        warp.apply_image(image, border="replicate", antialias=antialias)
        warp.apply_points(landmarks)

    def two_steps(seed):
        angle, _, (x0, y0, width, height), rotation = chain_geometry(seed)
        sx, sy = CHAIN_OUT / width, CHAIN_OUT / height
        scale = np.array([[sx, 0.0, 0.5 * sx - 0.5 - sx * x0], [0.0, sy, 0.5 * sy - 0.5 - sy * y0]])
        matrix = scale[:, :2] @ rotation
        matrix[:, 2] += scale[:, 2]
        out = cv2.warpAffine(
            image, matrix, (CHAIN_OUT, CHAIN_OUT), flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip
        moved = landmarks @ matrix[:, :2].T + matrix[:, 2]
        ew.warp(out, moved, alpha=ALPHA, sigma=SIGMA, seed=seed, border="replicate")

    calls = {
        "(a) one elasticwarp.Warp, antialias on": one_warp,
        "(a') one elasticwarp.Warp, antialias off": lambda seed: one_warp(seed, False),
        "(b) cv2.warpAffine + elasticwarp.warp (fashionnet today)": two_steps,
        "(c) albumentations Affine + Crop + Resize + ElasticTransform": None,
        "(d) torchvision v2 rotate + crop + resize + ElasticTransform": None,
    }
    try:
        import albumentations as A

        # Built once (building per sample costs ~3 ms): the rotation about the frame centre
        # drawn by the transform, the crop window of the widest rotated box.
        _, _, window, _ = chain_geometry(0)
        x0, y0, width, height = (max(0, int(v)) for v in window)
        pipeline = A.Compose(
            [
                A.Affine(rotate=(-180, 180), border_mode=cv2.BORDER_REPLICATE, p=1.0),
                A.Crop(x0, y0, min(x0 + width, CHAIN_FRAME[1]), min(y0 + height, CHAIN_FRAME[0])),
                A.Resize(CHAIN_OUT, CHAIN_OUT),
                A.ElasticTransform(alpha=ALPHA, sigma=SIGMA, p=1.0),
            ],
            keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        )

        def albumentations_chain(seed):
            pipeline.set_random_seed(seed)
            pipeline(image=image, keypoints=landmarks)

        calls["(c) albumentations Affine + Crop + Resize + ElasticTransform"] = albumentations_chain
    except ImportError:
        pass
    try:
        import torch
        from torchvision import tv_tensors
        from torchvision.transforms import v2
        from torchvision.transforms.v2 import functional as F

        torch.set_num_threads(1)
        tensor = tv_tensors.Image(torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))))
        points = tv_tensors.KeyPoints(torch.from_numpy(landmarks), canvas_size=CHAIN_FRAME)
        elastic = v2.ElasticTransform(alpha=ALPHA, sigma=SIGMA)

        def torchvision_chain(seed):
            torch.manual_seed(seed)
            angle, centre, (x0, y0, width, height), _ = chain_geometry(seed)
            out, moved = (
                F.rotate(tensor, angle, center=list(centre)),
                F.rotate(points, angle, center=list(centre)),
            )
            box = (round(y0), round(x0), height, width)
            out, moved = F.crop(out, *box), F.crop(moved, *box)
            size = [CHAIN_OUT, CHAIN_OUT]
            out, moved = F.resize(out, size), F.resize(moved, size)
            elastic(out, moved)

        calls["(d) torchvision v2 rotate + crop + resize + ElasticTransform"] = torchvision_chain
    except ImportError:
        pass
    return calls


def cpu_and_wall(call, repeats: int) -> tuple[float, float, int]:
    """Medians over ``repeats`` runs of >= MIN_RUN_S of the wall and process CPU time per call
    (each call with a new seed), after a warm-up; a single call when the warm-up alone takes
    more than SLOW_S. Returns (wall s, CPU s, runs)."""
    wall, cpu = time.perf_counter(), time.process_time()
    call(0)
    if time.perf_counter() - wall > SLOW_S:
        return time.perf_counter() - wall, time.process_time() - cpu, 1
    start = time.perf_counter()
    call(1)
    per_run = max(1, math.ceil(MIN_RUN_S / max(time.perf_counter() - start, 1e-6)))
    walls, cpus = [], []
    for repeat in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for k in range(per_run):
            call(2 + repeat * per_run + k)
        walls.append((time.perf_counter() - wall) / per_run)
        cpus.append((time.process_time() - cpu) / per_run)
    return statistics.median(walls), statistics.median(cpus), repeats


def chain_table(repeats: int) -> list[str]:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (*CHAIN_FRAME, CHANNELS), dtype=np.uint8)
    x1, y1, x2, y2 = CHAIN_BOX
    landmarks = rng.uniform([x1, y1], [x2, y2], (N_LANDMARKS, 2))
    rows = [
        "| method | median ms / sample (wall) | median CPU ms / sample | CPU time vs (a) |",
        "| --- | ---: | ---: | ---: |",
    ]
    baseline = None
    for name, call in chain_calls(image, landmarks).items():
        if call is None:
            rows.append(f"| {name} | not installed | | |")
            continue
        wall, cpu, runs = cpu_and_wall(call, repeats)
        baseline = baseline or cpu
        note = "" if runs == repeats else f" ({runs} run)"
        rows.append(
            f"| {name} | {wall * 1e3:.3f}{note} | {cpu * 1e3:.3f} | {cpu / baseline:.2f}x |"
        )
    return rows


# ---------------------------------------------------------------------------- batch, threads


def batch_rows(repeats: int) -> list[str]:
    """warp_batch of 64 images at 224 on 2 threads vs the per-sample loop on 1 thread."""
    rng = np.random.default_rng(0)
    count = 64
    images = rng.integers(0, 256, (count, 224, 224, CHANNELS), dtype=np.uint8)
    landmarks = rng.uniform(0, 223, (count, N_LANDMARKS, 2))
    seeds = list(range(count))

    def loop():
        # Results kept, as warp_batch keeps them (64 fresh outputs and fields cost page faults).
        return [ew.warp(images[b], landmarks[b], seed=seeds[b]) for b in range(count)]

    def batch():
        ew.warp_batch(images, landmarks, seeds=seeds)

    rows = ["| call (64 x 224x224x3 + 8 landmarks) | threads | median ms | vs loop |",
            "| --- | ---: | ---: | ---: |"]  # fmt: skip
    ew.set_num_threads(1)
    loop_s = statistics.median(_timed(loop) for _ in range(repeats))
    rows.append(f"| per-sample warp loop | 1 | {loop_s * 1e3:.1f} | 1.00x |")
    for threads in (1, 2):
        ew.set_num_threads(threads)
        batch_s = statistics.median(_timed(batch) for _ in range(repeats))
        rows.append(f"| warp_batch | {threads} | {batch_s * 1e3:.1f} | {loop_s / batch_s:.2f}x |")
    ew.set_num_threads(1)
    return rows


def thread_rows(repeats: int, default_threads: int) -> list[str]:
    """ew.warp (field + image + 8 landmarks) with the default thread count vs one thread."""
    rows = [
        f"| size | 1 thread ms | default ({default_threads} threads) ms | default vs 1 |",
        "| --- | ---: | ---: | ---: |",
    ]
    for side in (64, 224, 960, 2048):
        image, landmarks = make_inputs(side, side)

        def call(seed, image=image, landmarks=landmarks):
            ew.warp(image, landmarks, seed=seed)

        times = {}
        # Interleaved, twice, so that load changes hit both settings alike.
        for threads in (1, default_threads, 1, default_threads):
            ew.set_num_threads(threads)
            seconds, _ = median_seconds(call, repeats)
            times[threads] = min(times.get(threads, math.inf), seconds)
        one, default = times[1], times[default_threads]
        rows.append(
            f"| {side}x{side}x{CHANNELS} | {one * 1e3:.3f} | {default * 1e3:.3f} | "
            f"{one / default:.2f}x |"
        )
    side = 224
    child = (
        "import sys; sys.path.insert(0, sys.argv[1]); import bench_warp; "
        "print(*bench_warp.unset_vs_one(int(sys.argv[2]), int(sys.argv[3])))"
    )
    args = [sys.executable, "-c", child, os.path.dirname(os.path.abspath(__file__))]
    out = subprocess.run([*args, str(side), str(repeats)], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    unset, one = map(float, out.split())
    rows.append(
        f"| {side}x{side}x{CHANNELS}, count never set (fresh process) | {one * 1e3:.3f} | "
        f"{unset * 1e3:.3f} | {one / unset:.2f}x |"
    )
    ew.set_num_threads(1)
    return rows


def unset_vs_one(side: int, repeats: int) -> tuple[float, float]:
    """(s per ew.warp with the thread count never set, s with 1 thread) in this process: the
    default a user gets who never calls set_num_threads (the rows above set it)."""
    image, landmarks = make_inputs(side, side)

    def call(seed):
        ew.warp(image, landmarks, seed=seed)

    unset, _ = median_seconds(call, repeats)
    ew.set_num_threads(1)
    one, _ = median_seconds(call, repeats)
    return unset, one


#: The sections main() prints (--only picks some).
SECTIONS = ("sizes", "single", "landmarks", "scaling", "chain", "batch", "threads")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="few repeats and fields")
    parser.add_argument(
        "--only", choices=SECTIONS, action="append",
        help="print only this section (repeatable; default: all)",
    )  # fmt: skip
    args = parser.parse_args()
    show = set(args.only or SECTIONS)
    repeats, n_fields = (3, 20) if args.quick else (9, 200)

    default_threads = ew.get_num_threads()
    ew.set_num_threads(1)
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass

    print("## Machine\n")
    print(f"- CPU: {cpu_model()} ({os.cpu_count()} logical cores), load average "
          f"{os.getloadavg()[0]:.1f} at the start")  # fmt: skip
    print(
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"opencv {optional_version('cv2')}, albumentations {optional_version('albumentations')}, "
        f"torch {optional_version('torch')}, torchvision {optional_version('torchvision')}"
    )
    print(f"- single thread everywhere; alpha={ALPHA}, sigma={SIGMA}, n_points={N_POINTS}, "
          f"{N_LANDMARKS} landmarks; median of {repeats} runs of >= {MIN_RUN_S} s (a new "
          "field per call) after a warm-up")  # fmt: skip
    if "sizes" in show:
        print("\n## Time per image (field + image warp + landmarks)\n")
        timing_table(repeats)
        print(f"\n{OTHER_LIBRARIES_NOTE}")
    if "single" in show:
        print("\n## One warp against a bare cv2.remap\n")
        print("\n".join(single_warp_rows(repeats)))
    if "landmarks" in show:
        print("\n## Paper method vs exact method (landmarks visible in both)\n")
        print("\n".join(landmark_error_table(n_fields)))
    if "scaling" in show:
        print("\n## Python threads (GIL released during the Rust calls)\n")
        print("\n".join(scaling_rows(max(repeats // 3, 1))))
    if "chain" in show:
        chain_section(repeats)
    if "batch" in show:
        print("\n## warp_batch vs the per-sample loop\n")
        print("\n".join(batch_rows(max(repeats // 3, 2))))
    if "threads" in show:
        print("\n## Default thread count vs one thread (elasticwarp.warp, 8 landmarks)\n")
        print("\n".join(thread_rows(max(repeats // 3, 2), default_threads)))
        print(
            f"\nBelow {ew.MIN_PARALLEL_NS / 1e6:g} ms of estimated single-thread work a kernel "
            "runs in the calling thread (elasticwarp.MIN_PARALLEL_NS): small images never pay "
            "the pool's hand-off."
        )


def chain_section(repeats: int) -> None:
    print(
        f"\n## One resampling for a whole chain: {CHAIN_FRAME[1]}x{CHAIN_FRAME[0]}x{CHANNELS} "
        f"uint8 -> {CHAIN_OUT}x{CHAIN_OUT}, rotate + crop + resize + elastic, "
        f"{N_LANDMARKS} landmarks\n"
    )
    print("\n".join(chain_table(repeats)))
    print(
        "\nSingle thread everywhere; each sample draws an angle in [-180, 180) about the centre "
        f"of the box {CHAIN_BOX}, crops its rotated hull (about {chain_geometry(0)[2][2]} x "
        f"{chain_geometry(0)[2][3]} px for sample 0: a 2.4-2.7x shrink, so (a) prefilters) "
        "and warps with alpha / sigma as above. (c) draws its rotation about the frame centre "
        "and crops one fixed window (building an albumentations pipeline per sample costs "
        "~3 ms); (c) and (d) warp with their own dense random fields (see the note above). "
        "CPU time is the process's (less sensitive to other load than wall time on a shared "
        "machine)."
    )


if __name__ == "__main__":
    main()
