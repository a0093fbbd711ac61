"""Latency of ``Localiser.locate`` on one 960 x 720 frame (preprocess + forward), per thread
count: median and p95 wall-clock ms over repeats after warm-up, and the CPU ms of the process
(less disturbed by other users of a shared machine). Untrained head unless --localiser FILE
is given (latency does not depend on the weights). Usage:

    python benches/bench_localiser.py [--localiser FILE] [--threads 1,2] [--repeats 20]
                                      [--size 224] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from fashionnet.localiser import DEFAULTS, Localiser

FRAME_SHAPE = (720, 960, 3)
WARM_UP = 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--localiser", help="a file Localiser.save wrote")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--size", type=int, default=DEFAULTS.input_size)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    args = parser.parse_args()
    if args.localiser:
        model = Localiser.load(args.localiser, device=args.device)
    else:
        model = Localiser(input_size=args.size).to(args.device)
    frame = np.random.default_rng(0).integers(0, 256, FRAME_SHAPE, dtype=np.uint8)
    print(f"locate() on one {FRAME_SHAPE[1]}x{FRAME_SHAPE[0]} frame, input {model.input_size}")
    print("| threads | median ms | p95 ms | CPU ms (median) | frames/s |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        for _ in range(WARM_UP):
            model.locate([frame])
        wall, cpu = [], []
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            model.locate([frame])
            wall.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
        median = statistics.median(wall)
        p95 = float(np.percentile(wall, 95))
        print(
            f"| {threads} | {median:.1f} | {p95:.1f} | {statistics.median(cpu):.1f} | "
            f"{1e3 / median:.1f} |"
        )


if __name__ == "__main__":
    main()
