"""Sanity check of the EfficientNet-Lite0 ImageNet weights: with no training at all, what
does the wheel's ImageNet head call synthetic garments (``fashionnet synth``)?

Not a target, only a check that the weights load as trained: garments should mostly get
garment classes ('jean', 'jersey, T-shirt', 'sweatshirt', 'cardigan', 'miniskirt', ...).
Each image is cropped to its bbox and resized to 224 px as for training (preset "none").
Prints a Markdown table per (style, category): images, share of garment classes among the
top-1 predictions, and the most frequent top-1 classes. Needs torchvision (for the ImageNet
class names) and the weights wheel (extra [pretrained]). Usage:

    python benches/backbone_sanity.py [--quick] [--n N] [--styles upright,robotic]
"""

from __future__ import annotations

import argparse
import collections
import tempfile
from pathlib import Path

import torch
from torchvision.models import EfficientNet_B0_Weights

from fashionnet.backbones import EfficientNetLite0, default_weights_path, load_lite0_weights
from fashionnet.data import open_dataset
from fashionnet.data.labels import CATEGORY_NAMES
from fashionnet.data.synthetic import generate
from fashionnet.transforms import preset

#: ImageNet classes that are garments (indices into the 1000 classes).
GARMENT_CLASSES = frozenset(
    {399, 400, 411, 445, 459, 465, 474, 501, 568, 578, 601, 608, 610, 614, 617, 638, 639}
    | {652, 655, 689, 697, 735, 775, 824, 834, 841, 842, 869, 887}
)
SHOWN = 3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="16 images per style")
    parser.add_argument("--n", type=int, default=None, help="images per style (default 64)")
    parser.add_argument("--styles", default="upright,robotic")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    n = args.n or (16 if args.quick else 64)
    torch.set_num_threads(2)
    names = EfficientNet_B0_Weights.IMAGENET1K_V1.meta["categories"]
    weights = default_weights_path()
    model = load_lite0_weights(EfficientNetLite0(), weights).eval()
    transform = preset("none", 224, heatmap_sigma=None)
    print(f"weights: {weights.name}; {n} synthetic garments per style, seed {args.seed}")
    print()
    print("| style | category | images | garment class top-1 | most frequent top-1 |")
    print("| --- | --- | ---: | ---: | --- |")
    totals = collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        for style in args.styles.split(","):
            root = generate(Path(tmp) / style, n, style=style, seed=args.seed, size=256)
            dataset = open_dataset(root, "deepfashion", None, transform)
            per_class: dict[str, list[int]] = collections.defaultdict(list)
            for sample in dataset:
                with torch.no_grad():
                    logits = model(sample["image"][None])
                per_class[CATEGORY_NAMES[int(sample["category"])]].append(int(logits.argmax()))
            for category, tops in sorted(per_class.items()):
                garments = sum(t in GARMENT_CLASSES for t in tops)
                totals.update({"images": len(tops), "garments": garments})
                common = ", ".join(
                    f"{names[t]} ({c})" for t, c in collections.Counter(tops).most_common(SHOWN)
                )
                print(
                    f"| {style} | {category} | {len(tops)} | {garments / len(tops):.0%} "
                    f"| {common} |"
                )
    print()
    print(
        f"garment classes in {totals['garments']} of {totals['images']} top-1 predictions "
        f"({totals['garments'] / totals['images']:.0%})"
    )


if __name__ == "__main__":
    main()
