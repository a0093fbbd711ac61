"""The ``fashionnet`` command line (SPEC §2.5): synth, check-data, train, evaluate, predict,
train-localiser and, when installed, experiment.

Every subcommand's handler takes the parsed namespace and returns the exit code; expected
failures (bad config, missing dataset, unusable run folder or checkpoint, full disk) print one
``fashionnet: error: ...`` line on stderr and exit with status 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any

from fashionnet import config as cfg
from fashionnet.argtypes import non_negative_int, positive_int, seed
from fashionnet.atomic import DiskFullError
from fashionnet.vocab import (
    DATA_FORMATS,
    DEVICES,
    MODEL_KINDS,
    PRESETS,
    SYNTHETIC_SOURCE,
    SYNTHETIC_STYLES,
)

EXIT_ERROR = 1
EXIT_INTERRUPTED = 130
DEFAULT_CONFIG = "paper"
RUNS_DIR = "runs"
#: Files `fashionnet train-localiser` writes in --out.
LOCALISER_FILE = "localiser.pt"
LOCALISER_REPORT = "localiser.json"
#: train flag (argparse dest) -> config key it overrides.
TRAIN_OVERRIDES = {
    "data": "data.source",
    "format": "data.format",
    "synthetic_n": "data.synthetic_n",
    "synthetic_style": "data.synthetic_style",
    "synthetic_size": "data.synthetic_size",
    "cache_dir": "data.cache_dir",
    "model": "model.kind",
    "width": "model.width",
    "input_size": "model.input_size",
    "vgg16_weights": "model.vgg16_weights",
    "aug": "augment.preset",
    "seed": "train.seed",
    "batch_size": "train.batch_size",
    "lr": "train.lr",
    "epochs1": "train.epochs1",
    "epochs2": "train.epochs2",
    "workers": "train.workers",
    "device": "train.device",
    "deterministic": "train.deterministic",
    "estimate_steps": "train.estimate_steps",
}
#: Optional modules that add subcommands with a ``register(subparsers)`` function.
PLUGINS = ("fashionnet.experiment.commands",)


def _absolute_path(text: str) -> str:
    return os.path.abspath(os.path.expanduser(text))


def _box(text: str) -> tuple[float, float, float, float]:
    from fashionnet.predict import parse_box

    try:
        return parse_box(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _data_source(text: str) -> str:
    return text if text == SYNTHETIC_SOURCE else _absolute_path(text)


def train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """{"section.key": value} for the train flags that were given."""
    return {
        key: getattr(args, dest)
        for dest, key in TRAIN_OVERRIDES.items()
        if getattr(args, dest, None) is not None
    }


def _train(args: argparse.Namespace) -> int:
    from fashionnet.train import train

    overrides = train_overrides(args)
    if args.resume and args.config is None:
        config = None  # as saved in the run, with the overrides applied to it
    else:
        config = cfg.with_overrides(cfg.load(args.config or DEFAULT_CONFIG), overrides)
        overrides = {}
    if args.out is None:
        if args.resume:
            raise ValueError("--resume needs --out RUN_DIR (the run folder to continue)")
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            raise ValueError("--out RUN_DIR is required when running under torchrun")
        name = Path(args.config or DEFAULT_CONFIG).stem
        args.out = str(Path(RUNS_DIR) / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}")
    vgg = config is not None and config.model.backbone == "vgg16"
    if vgg and config.model.width >= 1 and _cpu_only(config):
        print(
            "note: a full-width model on the CPU is slow; `--config small` is the CPU demo",
            file=sys.stderr,
        )
    result = train(
        config,
        args.out,
        resume=args.resume,
        overrides=overrides,
        progress=args.progress,
        figures=args.figures,
    )
    if result.report:
        print()
        print(f"Test split, best checkpoint {Path(result.run_dir) / 'best.pt'}:")
        print(result.report)
        print(f"metrics: {Path(result.run_dir) / 'metrics.json'} and metrics.md")
        for figure in result.figures:
            print(f"figure: {figure}")
    return 0


def _cpu_only(config: cfg.Config) -> bool:
    if config.train.device == "cpu":
        return True
    import torch

    return config.train.device == "auto" and not torch.cuda.is_available()


def _evaluate(args: argparse.Namespace) -> int:
    from fashionnet.evaluate import evaluate_checkpoint

    result = evaluate_checkpoint(
        args.checkpoint,
        data=args.data,
        fmt=args.format,
        split=args.split,
        out_dir=args.out,
        symmetric=args.symmetric,
        mask=args.mask,
        batch_size=args.batch_size,
        workers=args.workers,
        device=args.device,
        synthetic_style=args.synthetic_style,
        synthetic_n=args.synthetic_n,
        force=args.force,
        bbox=args.bbox,
        localiser=args.localiser,
    )
    print(result.report)
    print(f"wrote {result.out_dir / 'metrics.json'} and {result.out_dir / 'metrics.md'}")
    return 0


def _predict(args: argparse.Namespace) -> int:
    from fashionnet.predict import PREDICTIONS_JSON, boxes_for_images, predict_images, read_boxes

    given = [option for option in ("bbox", "boxes", "localiser") if getattr(args, option)]
    if len(given) > 1:
        raise ValueError(f"--{given[0]} and --{given[1]} exclude each other: give one box source")
    bboxes, option = None, "--bbox"
    if args.bbox is not None:
        bboxes = [args.bbox] * len(args.images)
        option = f"--bbox {','.join(f'{v:g}' for v in args.bbox)}"
    elif args.boxes is not None:
        option = f"--boxes {args.boxes}"
        bboxes = boxes_for_images(args.images, read_boxes(args.boxes), option)
    records = predict_images(
        args.checkpoint,
        args.images,
        out_dir=args.out,
        topk=args.topk,
        device=args.device,
        threshold=args.threshold,
        figures=args.figures,
        force=args.force,
        bboxes=bboxes,
        bbox_option=option,
        localiser=args.localiser,
    )
    for record in records:
        top = ", ".join(f"{c['name']} {c['probability']:.2f}" for c in record["categories"])
        visible = sum(lm["visible"] for lm in record["landmarks"])
        line = f"{record['image']}: {top}; {visible}/8 landmarks visible"
        if record["bbox_source"] != "full-frame":
            box = ",".join(f"{v:.1f}" for v in record["bbox"])
            line += f"; bbox {box} ({record['bbox_source']})"
        if "overlay" in record:
            line += f"; figure: {record['overlay']}"
        print(line)
    print(f"wrote {Path(args.out) / PREDICTIONS_JSON}")
    return 0


def _train_localiser(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    from fashionnet.atomic import write_bytes_atomic
    from fashionnet.localiser import DEFAULTS, train_localiser

    given = {"n": args.n, "seed": args.seed, "input_size": args.size, "epochs": args.epochs}
    given.update(device=args.device, refine=args.refine, snap=args.snap)
    settings = dataclasses.replace(DEFAULTS, **{k: v for k, v in given.items() if v is not None})
    result = train_localiser(settings, progress=args.progress)
    out = Path(args.out)
    path = result.localiser.save(out / LOCALISER_FILE)
    fits = {"first": result.first, "refined": result.refined}
    report = {
        "settings": dataclasses.asdict(settings),
        "val_iou": result.val_iou,
        "snapped_val_iou": result.snapped_val_iou,
        **{name: dataclasses.asdict(fit) for name, fit in fits.items() if fit is not None},
        "seconds": result.seconds,
    }
    write_bytes_atomic(out / LOCALISER_REPORT, json.dumps(report, indent=2).encode())
    passes = ", ".join(
        f"{name} {fit.val_iou:.3f} (epoch {fit.best_epoch}/{settings.epochs})"
        for name, fit in fits.items()
        if fit is not None
    )
    if result.snapped_val_iou is not None:
        passes += f", snapped {result.snapped_val_iou:.3f}"
    print(
        f"synthetic held validation ({settings.val_n} scenes): mean IoU {passes}; "
        f"trained in {result.seconds:.0f} s"
    )
    print(f"wrote {path} and {out / LOCALISER_REPORT}")
    return 0


def _add_train_localiser(subparsers) -> None:
    from fashionnet.localiser import DEFAULTS

    parser = subparsers.add_parser(
        "train-localiser",
        help="train the garment localiser (box regressor for full frames) on synthetic scenes",
        description="Render synthetic held robot-lab scenes, train the localiser's box head on "
        "a frozen ImageNet EfficientNet-Lite0 (needs the 'pretrained' extra) and keep the "
        "epoch with the best synthetic validation IoU; with --refine also a second head "
        "that looks again at the frame cropped around the first box; its boxes are snapped "
        "to the garment by GrabCut unless --no-snap. Writes "
        "OUT/localiser.pt (for predict --localiser and evaluate --bbox auto) and "
        "OUT/localiser.json.",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--n", type=positive_int, help=f"training scenes (default {DEFAULTS.n})")
    parser.add_argument("--seed", type=seed, help=f"default {DEFAULTS.seed}")
    parser.add_argument(
        "--size",
        type=positive_int,
        help=f"input px, multiple of 32 (default {DEFAULTS.input_size})",
    )
    parser.add_argument("--epochs", type=positive_int, help=f"default {DEFAULTS.epochs}")
    parser.add_argument("--device", choices=DEVICES, help=f"default {DEFAULTS.device}")
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        help=f"train the second-pass refinement head (default {DEFAULTS.refine})",
    )
    parser.add_argument(
        "--snap",
        action=argparse.BooleanOptionalAction,
        help=f"snap its boxes to the garment by GrabCut (default {DEFAULTS.snap})",
    )
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, help="tqdm bars (default: on a tty)"
    )
    parser.set_defaults(func=_train_localiser)


def _add_train(subparsers) -> None:
    parser = subparsers.add_parser(
        "train",
        help="two-stage training (landmarks, then categories) and a test-split evaluation",
        description="Train from a config (bundled 'paper' or 'small', or a TOML file); flags "
        "override single settings. Without --data the garments are synthetic, generated once "
        "into a cache folder ($FASHIONNET_CACHE or ~/.cache/fashionnet).",
    )
    parser.add_argument(
        "--config", help="paper | small | sim2real | path to a TOML file (default paper)"
    )
    parser.add_argument("--data", type=_data_source, help="synthetic | dataset root folder")
    parser.add_argument("--format", choices=DATA_FORMATS, help="reader for --data ROOT")
    parser.add_argument("--model", choices=MODEL_KINDS, help="paper | baseline (Liu & Lu)")
    parser.add_argument("--aug", choices=PRESETS, help="augmentation preset")
    parser.add_argument("--out", help="run folder (default runs/<time>-<config>)")
    parser.add_argument("--seed", type=seed)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--device", choices=DEVICES)
    parser.add_argument("--epochs1", type=non_negative_int, help="stage-1 (landmark) epochs")
    parser.add_argument("--epochs2", type=non_negative_int, help="max stage-2 epochs")
    parser.add_argument("--batch-size", type=positive_int, help="global training batch")
    parser.add_argument("--lr", type=float, help="initial learning rate of both stages")
    parser.add_argument("--width", type=float, help="channel multiplier (1 = VGG-16)")
    parser.add_argument("--input-size", type=positive_int, help="input px (multiple of 32)")
    parser.add_argument(
        "--vgg16-weights", type=_absolute_path, help="torchvision VGG-16 file (baseline only)"
    )
    parser.add_argument("--workers", type=non_negative_int, help="DataLoader workers")
    parser.add_argument(
        "--estimate-steps",
        type=non_negative_int,
        help="time this many steps per stage and print the run's time estimate (0: none)",
    )
    parser.add_argument("--synthetic-n", type=positive_int, help="synthetic images")
    parser.add_argument("--synthetic-style", choices=SYNTHETIC_STYLES)
    parser.add_argument("--synthetic-size", type=positive_int, help="synthetic image px")
    parser.add_argument("--cache-dir", help="folder for generated synthetic data")
    parser.add_argument(
        "--deterministic", action="store_const", const=True, help="deterministic kernels"
    )
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, help="tqdm bars (default: on a tty)"
    )
    parser.add_argument(
        "--figures", action=argparse.BooleanOptionalAction, default=True, help="write figures"
    )
    parser.set_defaults(func=_train)


def _add_evaluate(subparsers) -> None:
    from fashionnet.data.labels import SPLITS
    from fashionnet.evaluate import ALL_SPLITS, BBOX_MODES, MASKS

    parser = subparsers.add_parser(
        "evaluate",
        help="score a checkpoint; writes metrics.json and metrics.md",
        description="Per-landmark normalised error, top-1/3/5 (per class top-1/3), attribute "
        "recall@3/@5, with SPEC §2.4's cross-dataset class masking.",
    )
    parser.add_argument("checkpoint", help="best.pt / last.pt of a run")
    parser.add_argument(
        "--data", type=_data_source, default=SYNTHETIC_SOURCE, help="ROOT | synthetic"
    )
    parser.add_argument("--format", choices=DATA_FORMATS, default="deepfashion")
    parser.add_argument("--split", choices=(*SPLITS, ALL_SPLITS), default="test", help="or all")
    parser.add_argument(
        "--out", help="output folder (default <checkpoint dir>/eval-<data>-<split>)"
    )
    parser.add_argument(
        "--symmetric", action="store_true", help="score L/R-swapped landmarks too (robot views)"
    )
    parser.add_argument("--mask", choices=MASKS, default="auto", help="class masking")
    parser.add_argument(
        "--bbox",
        choices=BBOX_MODES,
        default=BBOX_MODES[0],
        help="crop to the annotated boxes, the --localiser's boxes (auto) or the full frames",
    )
    parser.add_argument(
        "--localiser", type=_absolute_path, metavar="PATH", help="localiser file (--bbox auto)"
    )
    parser.add_argument("--batch-size", type=positive_int)
    parser.add_argument("--workers", type=non_negative_int, default=0)
    parser.add_argument("--device", choices=DEVICES, default="auto")
    parser.add_argument("--synthetic-style", choices=SYNTHETIC_STYLES)
    parser.add_argument("--synthetic-n", type=positive_int)
    parser.add_argument("--force", action="store_true", help="replace an existing report")
    parser.set_defaults(func=_evaluate)


def _add_predict(subparsers) -> None:
    from fashionnet.predict import DEFAULT_TOPK, VISIBLE_THRESHOLD

    parser = subparsers.add_parser(
        "predict", help="landmarks, visibility and top-k categories of images (JSON + figures)"
    )
    parser.add_argument("checkpoint")
    parser.add_argument("images", nargs="+", metavar="IMAGE")
    parser.add_argument("--out", default="predictions", help="output folder")
    parser.add_argument(
        "--bbox",
        type=_box,
        metavar="X1,Y1,X2,Y2",
        help="the garment's box in frame pixels (every image); cropped as evaluate crops "
        "(a negative x1: --bbox=-4,10,300,400)",
    )
    parser.add_argument(
        "--boxes",
        type=_absolute_path,
        metavar="FILE",
        help="a box per image: CSV (header image,x1,y1,x2,y2) or JSON {image: [x1,y1,x2,y2]}",
    )
    parser.add_argument(
        "--localiser",
        type=_absolute_path,
        metavar="PATH",
        help="a localiser file: boxes predicted on the full frames (default: the full frame)",
    )
    parser.add_argument("--topk", type=positive_int, default=DEFAULT_TOPK)
    parser.add_argument(
        "--threshold",
        type=float,
        default=VISIBLE_THRESHOLD,
        help="heatmap maximum above which a landmark counts as visible",
    )
    parser.add_argument("--device", choices=DEVICES, default="auto")
    parser.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument(
        "--force", action="store_true", help="replace outputs of an earlier predict in --out"
    )
    parser.set_defaults(func=_predict)


def build_parser() -> argparse.ArgumentParser:
    """The full parser (data commands, train, evaluate, predict, installed plugins)."""
    from fashionnet import __version__
    from fashionnet.data import commands

    parser = argparse.ArgumentParser(
        prog="fashionnet",
        description="Fashion landmark detection and category classification (Ziegler et al.)",
    )
    parser.add_argument("--version", action="version", version=f"fashionnet {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True)
    commands.register(subparsers)
    _add_train(subparsers)
    _add_evaluate(subparsers)
    _add_predict(subparsers)
    _add_train_localiser(subparsers)
    for name in PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as error:
            if error.name != name:
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fashionnet`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("fashionnet: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (
        ValueError,
        FileNotFoundError,
        NotADirectoryError,
        PermissionError,
        DiskFullError,
    ) as error:
        print(f"fashionnet: error: {error}", file=sys.stderr)
        return EXIT_ERROR
