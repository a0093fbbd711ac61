"""How rotation invariant are FashionNet's features F on each backbone? Measured, not assumed.

For synthetic garments (``fashionnet synth``, cropped to the bbox, 224 px) and quarter turns
k = 1, 2, 3 of the input it prints, per model (untrained branches; Lite0 layers from the
ImageNet weights; VGG-16 untrained at width 0.25):

* pooled F change: |GAP F(rot^k x) - GAP F(x)| / |GAP F(x)| (0 = invariant),
* F equivariance error: |F(rot^k x) - rot^k F(x)| / |F(x)| (0 = F turns with the image),
* for Lite0 the same two numbers for ONE pass of the pretrained layers ([s8, up2(s16)]; the
  paper model runs them on the four turns of the image, which makes F equivariant),
* as a scale, the pooled change between two DIFFERENT garments (median over pairs),
* and for the bare ImageNet classifier the share of images whose top-1 class survives the turn.

Usage:  python benches/rotation_invariance.py [--quick] [--n N]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import torch

from fashionnet import FashionNet
from fashionnet.backbones import (
    EfficientNetLite0,
    default_weights_path,
    load_lite0_weights,
    load_pretrained_backbone,
)
from fashionnet.data import open_dataset
from fashionnet.data.synthetic import generate
from fashionnet.transforms import preset

SIZE = 224
TURNS = (1, 2, 3)
MODELS = (
    ("vgg16", True, 0.25),
    ("vgg16", False, 0.25),
    ("efficientnet-lite0", True, 1.0),
    ("efficientnet-lite0", False, 1.0),
)


def _relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm().clamp_min(1e-12)).item()


def _measure(features, images: torch.Tensor) -> tuple[float, float, float]:
    """(median pooled change, median equivariance error, median pooled distance between
    different images) of ``features`` over images and turns."""
    pooled, equivariance = [], []
    with torch.no_grad():
        base = [features(x[None]) for x in images]
        for x, f in zip(images, base, strict=True):
            for k in TURNS:
                g = features(torch.rot90(x, k, (-2, -1))[None])
                pooled.append(_relative(g.mean((2, 3)), f.mean((2, 3))))
                equivariance.append(_relative(g, torch.rot90(f, k, (-2, -1))))
    others = [
        _relative(base[i].mean((2, 3)), base[i - 1].mean((2, 3))) for i in range(1, len(base))
    ]
    return statistics.median(pooled), statistics.median(equivariance), statistics.median(others)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 garments")
    parser.add_argument("--n", type=int, default=None, help="garments (default 32)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    n = args.n or (8 if args.quick else 32)
    torch.set_num_threads(2)
    transform = preset("none", SIZE, heatmap_sigma=None)
    with tempfile.TemporaryDirectory() as tmp:
        root = generate(Path(tmp) / "upright", n, style="upright", seed=args.seed, size=256)
        images = torch.stack(
            [s["image"] for s in open_dataset(root, "deepfashion", None, transform)]
        )
    weights = default_weights_path()
    print(f"{n} synthetic upright garments at {SIZE} px, quarter turns {TURNS}; medians")
    print()
    print("| backbone | model | features | pooled change under rotation | equivariance error "
          "| pooled change between garments |")  # fmt: skip
    print("| --- | --- | --- | ---: | ---: | ---: |")
    for backbone, rotation_invariant, width in MODELS:
        torch.manual_seed(0)
        model = FashionNet(
            rotation_invariant=rotation_invariant, width=width, input_size=SIZE, backbone=backbone
        ).eval()
        kind = "paper" if rotation_invariant else "baseline"
        rows = [("F", model.encoder)]
        if backbone != "vgg16":
            load_pretrained_backbone(model, weights)
            if rotation_invariant:  # the same pretrained layers in both Lite0 models
                rows.insert(0, ("one pretrained pass [s8, up2(s16)]", model.encoder.lateral))
        for name, features in rows:
            pooled, equivariance, between = _measure(features, images)
            print(
                f"| {backbone} | {kind} | {name} | {pooled:.2e} | {equivariance:.2e} "
                f"| {between:.2e} |",
                flush=True,
            )
    classifier = load_lite0_weights(EfficientNetLite0(), weights).eval()
    with torch.no_grad():
        top = classifier(images).argmax(1)
        kept = [
            (classifier(torch.rot90(images, k, (-2, -1))).argmax(1) == top).float().mean().item()
            for k in TURNS
        ]
    print()
    print(
        "| ImageNet classifier (EfficientNet-Lite0) | "
        + " | ".join(f"{k * 90} deg" for k in TURNS)
        + " |"
    )
    print("| --- |" + " ---: |" * len(TURNS))
    print("| top-1 class unchanged | " + " | ".join(f"{v:.0%}" for v in kept) + " |")


if __name__ == "__main__":
    main()
