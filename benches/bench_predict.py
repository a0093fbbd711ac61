"""Latency of the robot pipeline per 960 x 720 camera frame: localisation + landmarks +
category (``fashionnet.Predictor``, batch 1, as a control loop calls it).

Frames are synthetic held scenes (fashionnet.data.held: two robot arms holding a garment, its
bbox known); nothing is trained. Per config input size (small 64, sim2real 128, paper 224)
and torch thread count (1, 2; elasticwarp gets the same count) it prints the median and p95
latency of ``predictor(frame, bbox)`` end to end (crop + resize with elasticwarp, network,
decoding to frame pixels), the network's share (median of ``model.predict`` on the prepared
input) and the frames per second a robot gets (1 / median). With ``--localiser PATH`` the
localiser runs on the full frame in each call (bbox from it); without one the given-bbox path
is timed and the table says the localiser is absent. Untrained weights unless
``--checkpoint`` (speed does not depend on them); with trained weights it also prints how
far the exportable torch-crop graph's landmarks (fashionnet.export.crop_frames) lie from the
elasticwarp path's on the same boxes (untrained heatmaps are flat: no comparison). Usage:

    python benches/bench_predict.py [--quick] [--device cpu|cuda] [--threads 1,2]
        [--configs small,sim2real,paper] [--localiser PATH] [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from bench_warp import cpu_model  # benches/ is the script's folder

import elasticwarp
from fashionnet import Predictor
from fashionnet import config as cfg
from fashionnet.boxes import crop_affine, to_frame
from fashionnet.data.held import draw_held
from fashionnet.export import crop_frames, normalise
from fashionnet.heatmaps import heatmap_argmax
from fashionnet.inputs import evaluation_set, frame_sample
from fashionnet.model import FashionNet
from fashionnet.runtime import model_hparams
from fashionnet.vocab import NO_WEIGHTS

FRAME_HEIGHT = 720  # held frames are 4:3: 960 x 720
CONFIGS = ("small", "sim2real", "paper")
GARMENTS = ("Jeans", "Tee", "Hoodie", "Skirt")


def frames(count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(frame, bbox) of ``count`` held scenes at 960 x 720."""
    scenes = []
    for i in range(count):
        name = GARMENTS[i % len(GARMENTS)]
        image, _, _, bbox, _ = draw_held(np.random.default_rng([7, i]), name, FRAME_HEIGHT)
        scenes.append((image, np.asarray(bbox, dtype=np.float64)))
    return scenes


def model_for(name: str, checkpoint: str | None) -> FashionNet | str:
    if checkpoint:
        return checkpoint
    config = cfg.load(name)
    config.model.backbone_weights = NO_WEIGHTS
    torch.manual_seed(0)
    return FashionNet(**model_hparams(config.model)).eval()


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def time_calls(call, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return times


def bench(predictor: Predictor, scenes, repeats: int, warmup: int, use_box: bool):
    """(end-to-end seconds per frame, network seconds per frame)."""
    state = {"i": 0}

    def step():
        frame, box = scenes[state["i"] % len(scenes)]
        state["i"] += 1
        predictor(frame, box if use_box else None)

    total = time_calls(step, repeats, warmup)
    frame, box = scenes[0]
    chosen = predictor.boxes([frame], [box if use_box else None])
    x = evaluation_set([frame_sample(frame, chosen[0][0])], predictor.input_size)[0]["image"]
    x = x[None].to(predictor.device, memory_format=predictor.precision.memory_format)

    def network():
        with torch.inference_mode(), predictor.precision.autocast(predictor.device):
            predictor.model.predict(x)
        if predictor.device.type == "cuda":
            torch.cuda.synchronize(predictor.device)

    return total, time_calls(network, repeats, warmup)


def crop_agreement(predictor: Predictor, scenes) -> str:
    """Median and p95 frame-px distance between the landmarks of the elasticwarp path and of
    the torch-crop graph path (crop_frames, 2 x 2 supersampling) on the scenes' boxes, and the
    share within one network-input pixel."""
    distances, near = [], []
    size = predictor.input_size
    for frame, box in scenes:
        result = predictor(frame, box)
        x = torch.from_numpy(frame).permute(2, 0, 1)[None].float().div(255).to(predictor.device)
        boxes = torch.tensor(box[None], dtype=torch.float32, device=predictor.device)
        with torch.inference_mode():
            heatmaps = predictor.model(normalise(crop_frames(x, boxes, size)))["heatmaps"]
        coords = heatmap_argmax(heatmaps.float())[0][0].cpu().numpy() * (size / heatmaps.shape[-1])
        apart = np.abs(to_frame(coords, box, size) - result.landmarks)
        near.extend((apart <= crop_affine(box, size)[0] + 1e-6).all(axis=1))
        distances.extend(np.linalg.norm(apart, axis=1))
    return (
        f"{statistics.median(distances):.1f} / {percentile(distances, 95):.1f}; "
        f"{np.mean(near):.0%} within 1 input px"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats (a smoke run)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--threads", default="1,2", help="torch thread counts (CPU)")
    parser.add_argument("--configs", default=",".join(CONFIGS))
    parser.add_argument("--localiser", help="a localiser file (fashionnet.localiser)")
    parser.add_argument("--checkpoint", help="time these weights (one config: its own)")
    args = parser.parse_args()
    repeats, warmup, count = (12, 2, 4) if args.quick else (60, 5, 8)
    threads = [int(t) for t in args.threads.split(",")] if args.device == "cpu" else [0]
    names = [args.checkpoint] if args.checkpoint else args.configs.split(",")
    scenes = frames(count)
    load = os.getloadavg()
    localiser = "localiser " + args.localiser if args.localiser else "localiser absent: given bbox"
    print(
        f"# bench_predict: {scenes[0][0].shape[1]} x {scenes[0][0].shape[0]} held frames, batch 1"
        f"\n# {cpu_model()}, {os.cpu_count()} CPUs, load {load[0]:.2f} {load[1]:.2f}; "
        f"torch {torch.__version__}, elasticwarp {elasticwarp.__version__}; device {args.device}"
        f"{' ' + torch.cuda.get_device_name() if args.device == 'cuda' else ''}; {localiser}; "
        f"{'trained' if args.checkpoint else 'untrained'} weights; {repeats} frames per row"
    )
    print(
        "\n| config | input | threads | median ms | p95 ms | network median ms | frames/s "
        "| torch-crop vs elasticwarp landmarks (median / p95 frame px) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in names:
        predictor = Predictor(model_for(name, args.checkpoint), device=args.device,
                              localiser=args.localiser)  # fmt: skip
        agreement = "n/a (untrained)"
        if args.checkpoint:
            agreement = crop_agreement(predictor, scenes)
        for count_threads in threads:
            if count_threads:
                torch.set_num_threads(count_threads)
                elasticwarp.set_num_threads(count_threads)
            total, network = bench(predictor, scenes, repeats, warmup, not args.localiser)
            median = statistics.median(total)
            print(
                f"| {Path(name).stem} | {predictor.input_size} | {count_threads or '-'} "
                f"| {median * 1e3:.1f} | {percentile(total, 95) * 1e3:.1f} "
                f"| {statistics.median(network) * 1e3:.1f} | {1 / median:.1f} "
                f"| {agreement} |"
            )


if __name__ == "__main__":
    main()
