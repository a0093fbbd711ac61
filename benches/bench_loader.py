"""Loader throughput (samples/s) at 224 px on synthetic data, per augmentation setting.

Rows: decode+crop+resize ("none"), + R, + EW, + R & EW (paper parameters: R p=0.9 U(-180,
180); EW p=0.6, n=3, alpha=500, sigma=40, exact landmark recovery). Every setting is one
elasticwarp.Warp per sample, resampled once (fashionnet.transforms). Two pipelines: the
training one (then heatmap targets, ToTensor, Normalize, collate into batches of 32) and the
bare one the issue names (no heatmap targets: ToTensor, Normalize, collate only). Every
library runs single-threaded. With 0 workers the rate is from CPU time (robust on a shared
machine) and wall time; with 2 workers from wall time. Settings are measured interleaved: with
0 workers the four settings' epochs advance a batch at a time in turn, with 2 workers one epoch
each per round (the order reversed every other round); medians over rounds. Ratio = time
per sample / that of "none" (issue 13 target: R & EW <= 1.15 in the bare pipeline); the last
column is the CPU time each setting adds per sample. A last table splits the bare pipeline's
CPU time per sample into its steps (decode, the rng, the draws, the Warp's stages, its elastic
field, the bbox corners that place a stage, the image resample, landmarks, bbox, ToTensor,
Normalize, collate, the rest of Compose, and what no step holds; 0 workers, the settings
interleaved a batch at a time, timers wrapped around the real functions, each step exclusive
of the timed steps inside it) and what each step adds over "none".

    python benches/bench_loader.py [--quick] [--n 256] [--repeats 5] [--size 224]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import platform
import statistics
import tempfile
import time

import cv2
import torch
from torch.utils.data import _utils as torch_data_utils
from tqdm import tqdm

import elasticwarp
from elasticwarp import Warp
from fashionnet import transforms
from fashionnet.data import SampleDataset, open_dataset
from fashionnet.data.synthetic import generate
from fashionnet.loader import AugmentedDataset, make_loader
from fashionnet.transforms import Compose, Normalize, ToTensor, preset

ROWS = ("none", "R", "EW", "R+EW")
PIPELINES = (
    ("training pipeline (with heatmap targets)", {}),
    ("bare pipeline (no heatmap targets)", {"heatmap_sigma": None}),
)
BATCH = 32


def _epoch(loader, epoch: int) -> tuple[int, float, float]:
    """(samples, wall s, CPU s of this process) of one pass."""
    loader.set_epoch(epoch)
    wall, cpu = time.perf_counter(), time.process_time()
    count = sum(len(batch["path"]) for batch in loader)
    return count, time.perf_counter() - wall, time.process_time() - cpu


def _lockstep(loaders, epoch: int, on_switch=None) -> list[tuple[int, float, float]]:
    """:func:`_epoch` of each 0-worker loader, the passes taken a batch at a time in turn
    (the order rotating every batch), so that the machine's drifts hit every setting alike;
    ``on_switch(i)`` runs before each batch of loader ``i``."""
    for loader in loaders:
        loader.set_epoch(epoch)
    iterators = [iter(loader) for loader in loaders]
    totals = [[0, 0.0, 0.0] for _ in loaders]
    live = set(range(len(loaders)))
    step = 0
    while live:
        for i in (i % len(loaders) for i in range(step, step + len(loaders))):
            if i not in live:
                continue
            if on_switch is not None:
                on_switch(i)
            wall, cpu = time.perf_counter(), time.process_time()
            batch = next(iterators[i], None)
            if batch is None:
                live.discard(i)
                continue
            totals[i][0] += len(batch["path"])
            totals[i][1] += time.perf_counter() - wall
            totals[i][2] += time.process_time() - cpu
        step += 1
    return [tuple(t) for t in totals]


#: Steps of the bare pipeline: label -> (what it holds, the (owner, attribute) functions timed
#: under it).
STEPS = {
    "decode": ("read + decode + annotation copy", ((SampleDataset, "load"),)),
    "rng": ("the sample's seeded numpy Generator", ((AugmentedDataset, "rng"),)),
    "draws": ("the transforms' random parameters", ((Compose, "get_params"),)),
    "stages": ("Warp(), rotate, crop, resize (Python checks + Rust)",
               ((Warp, "__init__"), (Warp, "rotate"), (Warp, "crop"), (Warp, "resize"))),
    "field": ("Warp.elastic: sample the field, evaluate its dense grid", ((Warp, "elastic"),)),
    "corners": ("the bbox's corners through the chain so far (crop window, rotation centre)",
                ((transforms, "current_bbox"),)),
    "image": ("Warp.apply_image: the one resample", ((Warp, "apply_image"),)),
    "points": ("Warp.apply_points of the landmarks (exact recovery through a field)",
               ((Warp, "apply_points"),)),
    "bbox": ("Warp.apply_boxes", ((Warp, "apply_boxes"),)),
    "totensor": ("ToTensor", ((ToTensor, "_apply"),)),
    "normalize": ("Normalize", ((Normalize, "_apply"),)),
    "collate": ("default_collate into batches", ((torch_data_utils.collate, "default_collate"),)),
    "compose": ("the rest of Compose: extend glue, sample copies, visibility bookkeeping",
                ((Compose, "_apply"),)),
}  # fmt: skip
#: The epoch's CPU time that no step holds.
OTHER = ("other", "untimed: loader, sampler, dataset indexing, garbage collection")


@contextlib.contextmanager
def timed(sink: dict):
    """Wraps every STEPS function with an exclusive CPU-time accumulator (ms) into
    ``sink["totals"]``: a call counts its own time less that of the timed calls inside it
    (``corners`` calls ``apply_points``, ``compose`` calls most steps)."""
    originals = {(owner, attr): getattr(owner, attr) for _, pairs in STEPS.values()
                 for owner, attr in pairs}  # fmt: skip
    inner = []  # per open timed call: the time of the timed calls inside it

    def wrap(label, function):
        @functools.wraps(function)
        def timed_call(*args, **kwargs):
            start = time.process_time()
            inner.append(0.0)
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.process_time() - start
                sink["totals"][label] += (elapsed - inner.pop()) * 1e3
                if inner:
                    inner[-1] += elapsed

        return timed_call

    try:
        for label, (_, pairs) in STEPS.items():
            for owner, attr in pairs:
                setattr(owner, attr, wrap(label, originals[owner, attr]))
        yield
    finally:
        for (owner, attr), function in originals.items():
            setattr(owner, attr, function)


def _switch(sink: dict, totals: list[dict], i: int) -> None:
    """Points the timers at setting ``i``'s totals."""
    sink["totals"] = totals[i]


def step_times(base, size: int, repeats: int) -> dict[str, dict[str, float]]:
    """{setting: {step: CPU ms per sample}} of the bare pipeline with 0 workers, the settings'
    epochs interleaved a batch at a time (as the throughput table), every step exclusive of
    the steps inside it; "other" is the epoch's CPU time that no step holds."""
    rounds: dict[str, list[dict[str, float]]] = {name: [] for name in ROWS}
    sink: dict = {}
    with timed(sink):  # loaders take the (timed) collate function when built
        loaders = [
            make_loader(AugmentedDataset(base, preset(name, size, heatmap_sigma=None), 0),
                        batch_size=BATCH, shuffle=True, seed=0)
            for name in ROWS
        ]  # fmt: skip
        for round_ in range(1, repeats + 1):
            totals = [dict.fromkeys(STEPS, 0.0) for _ in ROWS]
            switch = functools.partial(_switch, sink, totals)
            passes = _lockstep(loaders, round_, switch)
            for name, total, (count, _, cpu) in zip(ROWS, totals, passes, strict=True):
                total[OTHER[0]] = cpu * 1e3 - sum(total.values())
                rounds[name].append({k: v / count for k, v in total.items()})
    labels = [*STEPS, OTHER[0]]
    return {name: {k: statistics.median(r[k] for r in rs) for k in labels}
            for name, rs in rounds.items()}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="64 images, 3 rounds")
    parser.add_argument("--n", type=int, default=256, help="synthetic images (256 px)")
    parser.add_argument("--repeats", type=int, default=5, help="rounds")
    parser.add_argument("--size", type=int, default=224, help="network input px")
    parser.add_argument("--workers", type=int, default=2, help="worker count of the 2nd column")
    args = parser.parse_args()
    n, repeats = (64, 3) if args.quick else (args.n, args.repeats)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    elasticwarp.set_num_threads(1)
    print(f"machine: {platform.machine()} {os.cpu_count()} cpus, load avg "
          f"{os.getloadavg()[0]:.1f}, python {platform.python_version()}, "
          f"torch {torch.__version__}, opencv {cv2.__version__}")  # fmt: skip
    print(f"data: {n} synthetic robotic images 256x256 JPEG q90 -> {args.size} px, batch "
          f"{BATCH}, median of {repeats} rounds (0 workers: the settings' passes interleaved "
          "a batch at a time)")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        base = open_dataset(generate(tmp, n, "robotic", seed=0, size=256), "deepfashion")
        loaders = {}
        for pipeline, extra in PIPELINES:
            for name in ROWS:
                transform = preset(name, args.size, **extra)
                dataset = AugmentedDataset(base, transform, 0)
                loaders[pipeline, name] = [
                    make_loader(dataset, batch_size=BATCH, shuffle=True, seed=0, num_workers=w)
                    for w in (0, args.workers)
                ]
        results = {key: ([], [], []) for key in loaders}
        for _, parallel in loaders.values():
            _epoch(parallel, 0)  # start the persistent workers
        for round_ in tqdm(range(1, repeats + 1), desc="rounds", leave=False):
            for pipeline, _ in PIPELINES:
                keys = [(pipeline, name) for name in ROWS]
                passes = _lockstep([loaders[key][0] for key in keys], round_)
                for key, (count, wall, cpu) in zip(keys, passes, strict=True):
                    results[key][0].append(count / cpu)
                    results[key][1].append(count / wall)
                # Worker passes one after the other (their prefetching would overlap), in
                # reverse order every other round.
                for key in keys if round_ % 2 else keys[::-1]:
                    count, wall, _ = _epoch(loaders[key][1], round_)
                    results[key][2].append(count / wall)
        steps = step_times(base, args.size, repeats)
    medians = {key: [statistics.median(r) for r in rs] for key, rs in results.items()}
    header = ("0 workers CPU/s", "0 workers wall/s", f"{args.workers} workers wall/s")
    for pipeline, _ in PIPELINES:
        print(f"\n{pipeline}")
        print(f"{'setting':<11}" + "".join(f"{h:>18}{'ratio':>7}" for h in header)
              + f"{'added CPU ms/sample':>21}")  # fmt: skip
        for name in ROWS:
            line = f"{name:<11}"
            for value, ref in zip(medians[pipeline, name], medians[pipeline, "none"], strict=True):
                line += f"{value:>18.1f}{ref / value:>7.2f}"
            cpu, cpu_ref = medians[pipeline, name][0], medians[pipeline, "none"][0]
            print(line + f"{1e3 / cpu - 1e3 / cpu_ref:>21.3f}")
    print("ratio = time per sample / time per sample of 'none' (target: R+EW <= 1.15); added = "
          "CPU time per sample over 'none' with 0 workers")  # fmt: skip
    names = [*STEPS, OTHER[0]]
    print("\nbare pipeline, CPU ms per sample by step (0 workers, the settings interleaved a batch "
          "at a time; each step exclusive of the steps inside it; median of rounds)")  # fmt: skip
    print(f"{'setting':<8}" + "".join(f"{n:>10}" for n in names) + f"{'total':>10}")
    for name in ROWS:
        row = steps[name]
        print(f"{name:<8}" + "".join(f"{row[n]:>10.3f}" for n in names)
              + f"{sum(row.values()):>10.3f}")  # fmt: skip
    for name in ROWS[1:]:
        added = {n: steps[name][n] - steps["none"][n] for n in names}
        print(f"{'+' + name:<8}" + "".join(f"{added[n]:>+10.3f}" for n in names)
              + f"{sum(added.values()):>+10.3f}")  # fmt: skip
    for name, (holds, _) in STEPS.items():
        print(f"  {name}: {holds}")
    print(f"  {OTHER[0]}: {OTHER[1]}")


if __name__ == "__main__":
    main()
