"""Synthetic garment throughput on ONE core (images/s), held style vs upright / robotic.

Rows: "held picture" = one held scene from a drape already simulated (texture, light,
warp, scene, arms, camera) + JPEG encoding, what each picture costs once its drape exists;
"held drape" = one cloth simulation + sprite (per drape, reused IMAGES_PER_DRAPE times);
"held generate" / "upright generate" / "robotic generate" = ``generate()`` end to end
(drapes, pictures, JPEG files, annotation files). OpenCV runs single-threaded; rates are
from CPU time (robust on a shared machine), medians over interleaved rounds; wall time
beside. Issue 14 target: held >= 50 images/s per core at 256 px with drapes cached.

    python benches/bench_synth.py [--quick] [--size 256] [--n 96] [--repeats 5]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from fashionnet.data.held import IMAGES_PER_DRAPE, compose, make_drape, sprite_scale  # noqa: E402
from fashionnet.data.synthetic import CATEGORIES, JPEG_QUALITY, generate  # noqa: E402


def _timed(function) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    function()
    return time.process_time() - cpu, time.perf_counter() - wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="24 pictures, 3 rounds")
    parser.add_argument("--size", type=int, default=256, help="picture height px")
    parser.add_argument("--n", type=int, default=96, help="pictures per round")
    parser.add_argument("--repeats", type=int, default=5, help="rounds")
    args = parser.parse_args()
    n, repeats = (24, 3) if args.quick else (args.n, args.repeats)
    cv2.setNumThreads(1)
    print(f"machine: {platform.machine()} {os.cpu_count()} cpus, load avg "
          f"{os.getloadavg()[0]:.1f}, python {platform.python_version()}, numpy "
          f"{np.__version__}, opencv {cv2.__version__}; one thread")  # fmt: skip
    print(f"size: {args.size} px high (held: 4:3), {n} pictures per round, median of "
          f"{repeats} rounds; held reuses each drape for {IMAGES_PER_DRAPE} pictures")  # fmt: skip
    drapes = [make_drape(np.random.default_rng([0, k]), name, sprite_scale(name, args.size))
              for k, name in enumerate(CATEGORIES)]  # fmt: skip

    def pictures(round_: int):
        for i in range(n):
            rng = np.random.default_rng([1, round_, i])
            image = compose(rng, drapes[i % len(drapes)], args.size).image
            cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])

    def simulate(round_: int):
        for k in range(len(CATEGORIES)):
            name = CATEGORIES[k]
            make_drape(np.random.default_rng([2, round_, k]), name, sprite_scale(name, args.size))

    rows = {
        "held picture (drape cached)": (pictures, n),
        "held drape (simulate + sprite)": (simulate, len(CATEGORIES)),
    }
    with tempfile.TemporaryDirectory() as tmp:
        for style in ("held", "upright", "robotic"):
            rows[f"{style} generate (end to end)"] = (
                lambda r, s=style: generate(f"{tmp}/{s}-{r}", n, s, seed=r, size=args.size),
                n,
            )
        times = {name: ([], []) for name in rows}
        for round_ in tqdm(range(repeats), desc="rounds"):
            for name, (function, count) in rows.items():
                cpu, wall = _timed(lambda f=function, r=round_: f(r))
                times[name][0].append(cpu / count)
                times[name][1].append(wall / count)
    print()
    print("| row | CPU ms / item | items/s (CPU) | wall ms / item |")
    print("| --- | ---: | ---: | ---: |")
    for name, (cpu, wall) in times.items():
        c, w = statistics.median(cpu), statistics.median(wall)
        print(f"| {name} | {1e3 * c:.1f} | {1 / c:.0f} | {1e3 * w:.1f} |")
    held = statistics.median(times["held picture (drape cached)"][0])
    drape = statistics.median(times["held drape (simulate + sprite)"][0])
    print(f"\nheld, drapes cached: {1 / held:.0f} images/s per core; amortised over "
          f"{IMAGES_PER_DRAPE} pictures per drape: {1 / (held + drape / IMAGES_PER_DRAPE):.0f} "
          "images/s per core")  # fmt: skip


if __name__ == "__main__":
    main()
