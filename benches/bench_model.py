"""Throughput of FashionNet (paper) vs the Liu & Lu baseline at input 224, on each backbone.

Prints a Markdown table of forward and forward+backward images/s (median over repeats) for
the VGG-16 and EfficientNet-Lite0 backbones at widths 1 and 0.25 (on Lite0 the width scales
the neck, branches and heads only), plus the bare EfficientNet-Lite0 ImageNet classifier, on
the CPU and, when a GPU is present, on CUDA with AMP (bf16 where supported, else fp16) and
channels_last; then the paper / baseline and Lite0 / VGG-16 ratios (of the wall-clock
speeds). On the CPU it also gives images per CPU-second of this process (all threads), which
a shared, busy machine disturbs less than the wall clock (run it with --threads 1 for that).
Untrained weights (speed does not depend on them). Usage:

    python benches/bench_model.py [--quick] [--device cpu|cuda|all] [--threads N]
                                  [--backbone vgg16|efficientnet-lite0|all] [--widths 1,0.25]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import torch

from fashionnet import FashionNet
from fashionnet.backbones import EfficientNetLite0
from fashionnet.config import BACKBONES
from fashionnet.losses import FashionNetLoss

INPUT_SIZE = 224
WIDTHS = (1.0, 0.25)
MODELS = {"paper": True, "baseline": False}
#: The bare ImageNet network, for comparison with FashionNet on it.
CLASSIFIER = "ImageNet classifier"
#: The paper model on Lite0 with its pretrained layers frozen (no backward through them).
FROZEN = "paper, frozen backbone"


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _amp_dtype(device: torch.device) -> torch.dtype | None:
    if device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def _build(backbone: str, model_name: str, width: float) -> torch.nn.Module:
    torch.manual_seed(0)
    if model_name == CLASSIFIER:
        return EfficientNetLite0()
    if model_name == FROZEN:
        return FashionNet(
            width=width, input_size=INPUT_SIZE, backbone=backbone, freeze_backbone=True
        )
    return FashionNet(
        rotation_invariant=MODELS[model_name],
        width=width,
        input_size=INPUT_SIZE,
        backbone=backbone,
    )


def _steps(
    model: torch.nn.Module, batch: int, device: torch.device
) -> tuple[Callable[[], None], Callable[[], None]]:
    """(forward, forward+backward) closures of ``model`` on a random batch."""
    model = model.to(device)
    amp = _amp_dtype(device)
    memory_format = torch.channels_last if device.type == "cuda" else torch.contiguous_format
    model = model.to(memory_format=memory_format)
    images = torch.randn(batch, 3, INPUT_SIZE, INPUT_SIZE, device=device)
    images = images.contiguous(memory_format=memory_format)
    targets = {
        "heatmaps": torch.rand(batch, 8, INPUT_SIZE, INPUT_SIZE, device=device),
        "visible": torch.ones(batch, 8, dtype=torch.bool, device=device),
        "category": torch.randint(0, 50, (batch,), device=device),
        "attributes": (torch.rand(batch, 1000, device=device) > 0.9).float(),
    }
    criterion = FashionNetLoss().to(device)

    def autocast():
        return torch.autocast(device.type, dtype=amp, enabled=amp is not None)

    def forward() -> None:
        model.eval()
        with torch.no_grad(), autocast():
            model(images)

    def forward_backward() -> None:
        model.train()
        model.zero_grad(set_to_none=True)
        with autocast():
            outputs = model(images)
            if isinstance(outputs, dict):
                loss = criterion(outputs, targets)["total"]
            else:  # the ImageNet classifier's logits
                loss = torch.nn.functional.cross_entropy(outputs.float(), targets["category"])
        loss.backward()

    return forward, forward_backward


def interleaved_medians(
    steps: dict[str, Callable[[], None]], device: torch.device, warmup: int, repeats: int
) -> dict[str, tuple[float, float]]:
    """Median (wall seconds, process CPU seconds) per step of each entry, timed in
    interleaved rounds (one step of each per round) so that a change of machine load hits
    all of them alike. CPU seconds count every thread of this process: on a shared, busy
    machine they estimate the work a step needs better than the wall clock does."""
    for step in steps.values():
        for _ in range(warmup):
            step()
    _synchronize(device)
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            wall, cpu = time.perf_counter(), time.process_time()
            step()
            _synchronize(device)
            times[name].append((time.perf_counter() - wall, time.process_time() - cpu))
    return {
        name: (statistics.median(w for w, _ in values), statistics.median(c for _, c in values))
        for name, values in times.items()
    }


def _machine(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, small CPU batch")
    parser.add_argument("--device", choices=("cpu", "cuda", "all"), default="all")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--cpu-batch", type=int, default=None)
    parser.add_argument("--cuda-batch", type=int, default=32)
    parser.add_argument("--backbone", choices=(*BACKBONES, "all"), default="all")
    parser.add_argument("--widths", default=",".join(f"{w:g}" for w in WIDTHS))
    args = parser.parse_args(argv)
    widths = tuple(float(w) for w in args.widths.split(","))
    backbones = BACKBONES if args.backbone == "all" else (args.backbone,)
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    warmup, repeats = (1, 3) if args.quick else (2, 7)
    cpu_batch = args.cpu_batch or (2 if args.quick else 8)

    devices = []
    if args.device in ("cpu", "all"):
        devices.append((torch.device("cpu"), cpu_batch))
    if args.device in ("cuda", "all"):
        if torch.cuda.is_available():
            devices.append((torch.device("cuda"), args.cuda_batch))
        elif args.device == "cuda":
            parser.error("--device cuda: no GPU is available")

    print(
        f"torch {torch.__version__}, input {INPUT_SIZE}x{INPUT_SIZE}, median of {repeats} "
        "interleaved rounds (one step of every model per round)"
    )
    print()
    print("| device | machine | threads | precision | backbone | model | width | batch "
          "| forward img/s | fwd+bwd img/s | forward img/CPU-s | fwd+bwd img/CPU-s |")  # fmt: skip
    print("| --- | --- | ---: | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    speeds: dict[tuple[str, str, str, float], tuple[float, float]] = {}
    for device, batch in devices:
        amp = _amp_dtype(device)
        precision = "fp32" if amp is None else f"AMP {str(amp).removeprefix('torch.')} + NHWC"
        cases = [(b, m, w) for b in backbones for w in widths for m in MODELS]
        if "efficientnet-lite0" in backbones:
            cases += [("efficientnet-lite0", FROZEN, w) for w in widths]
            cases.append(("efficientnet-lite0", CLASSIFIER, 1.0))
        steps = {case: _steps(_build(*case), batch, device) for case in cases}
        fwd = interleaved_medians({c: f for c, (f, _) in steps.items()}, device, warmup, repeats)
        both = interleaved_medians({c: b for c, (_, b) in steps.items()}, device, warmup, repeats)
        for backbone, name, width in cases:
            case = (backbone, name, width)
            speed = (batch / fwd[case][0], batch / both[case][0])
            speeds[(device.type, backbone, name, width)] = speed
            shown = "-" if name == CLASSIFIER else f"{width:g}"
            per_cpu = (
                f"{batch / fwd[case][1]:.2f} | {batch / both[case][1]:.2f}"
                if device.type == "cpu"
                else "- | -"
            )
            print(
                f"| {device.type} | {_machine(device)} | {torch.get_num_threads()} "
                f"| {precision} | {backbone} | {name} | {shown} | {batch} | {speed[0]:.2f} "
                f"| {speed[1]:.2f} | {per_cpu} |",
                flush=True,
            )
    print()
    print("| device | backbone | width | paper / baseline forward | paper / baseline fwd+bwd |")
    print("| --- | --- | ---: | ---: | ---: |")
    for (device_type, backbone, name, width), (fwd, fwd_bwd) in speeds.items():
        if name != "paper":
            continue
        base = speeds[(device_type, backbone, "baseline", width)]
        print(
            f"| {device_type} | {backbone} | {width:g} | {fwd / base[0]:.2f} "
            f"| {fwd_bwd / base[1]:.2f} |"
        )
    if len(backbones) == len(BACKBONES):
        print()
        print("| device | model | width | lite0 / vgg16 forward | lite0 / vgg16 fwd+bwd |")
        print("| --- | --- | ---: | ---: | ---: |")
        for (device_type, backbone, name, width), (fwd, fwd_bwd) in speeds.items():
            if backbone != "vgg16" or name not in MODELS:
                continue
            lite = speeds[(device_type, "efficientnet-lite0", name, width)]
            print(
                f"| {device_type} | {name} | {width:g} | {lite[0] / fwd:.2f} "
                f"| {lite[1] / fwd_bwd:.2f} |"
            )


if __name__ == "__main__":
    main()
