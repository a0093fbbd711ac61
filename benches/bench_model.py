"""Throughput of FashionNet (paper) vs the Liu & Lu baseline at input 224.

Prints a Markdown table of forward and forward+backward images/s (median over repeats) for
widths 1 and 0.25 on the CPU and, when a GPU is present, on CUDA with AMP (bf16 where
supported, else fp16) and channels_last. Usage:

    python benches/bench_model.py [--quick] [--device cpu|cuda|all] [--threads N]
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
from fashionnet.losses import FashionNetLoss

INPUT_SIZE = 224
WIDTHS = (1.0, 0.25)
MODELS = {"paper": True, "baseline": False}


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_seconds(step: Callable[[], None], device: torch.device, warmup: int, repeats: int):
    for _ in range(warmup):
        step()
    _synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        _synchronize(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _amp_dtype(device: torch.device) -> torch.dtype | None:
    if device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def bench_one(
    rotation_invariant: bool,
    width: float,
    batch: int,
    device: torch.device,
    warmup: int,
    repeats: int,
) -> tuple[float, float]:
    """Return (forward img/s, forward+backward img/s)."""
    torch.manual_seed(0)
    model = FashionNet(rotation_invariant=rotation_invariant, width=width, input_size=INPUT_SIZE)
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
        with torch.no_grad(), autocast():
            model(images)

    def forward_backward() -> None:
        model.zero_grad(set_to_none=True)
        with autocast():
            loss = criterion(model(images), targets)["total"]
        loss.backward()

    model.eval()
    fwd = _median_seconds(forward, device, warmup, repeats)
    model.train()
    fwd_bwd = _median_seconds(forward_backward, device, warmup, repeats)
    return batch / fwd, batch / fwd_bwd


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
    args = parser.parse_args(argv)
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

    print(f"torch {torch.__version__}, input {INPUT_SIZE}x{INPUT_SIZE}, median of {repeats}")
    print()
    print("| device | machine | threads | precision | model | width | batch | forward img/s "
          "| fwd+bwd img/s |")  # fmt: skip
    print("| --- | --- | ---: | --- | --- | ---: | ---: | ---: | ---: |")
    ratios = []
    for device, batch in devices:
        amp = _amp_dtype(device)
        precision = "fp32" if amp is None else f"AMP {str(amp).removeprefix('torch.')} + NHWC"
        for width in WIDTHS:
            speeds = {}
            for name, rotation_invariant in MODELS.items():
                fwd, fwd_bwd = bench_one(rotation_invariant, width, batch, device, warmup, repeats)
                speeds[name] = (fwd, fwd_bwd)
                print(
                    f"| {device.type} | {_machine(device)} | {torch.get_num_threads()} "
                    f"| {precision} | {name} | {width:g} | {batch} | {fwd:.2f} | {fwd_bwd:.2f} |",
                    flush=True,
                )
            ratios.append(
                (
                    device.type,
                    width,
                    speeds["paper"][0] / speeds["baseline"][0],
                    speeds["paper"][1] / speeds["baseline"][1],
                )
            )
    print()
    print("| device | width | paper / baseline forward | paper / baseline fwd+bwd |")
    print("| --- | ---: | ---: | ---: |")
    for device_type, width, fwd_ratio, fwd_bwd_ratio in ratios:
        print(f"| {device_type} | {width:g} | {fwd_ratio:.2f} | {fwd_bwd_ratio:.2f} |")


if __name__ == "__main__":
    main()
