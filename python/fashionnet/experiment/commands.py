"""``fashionnet experiment ablation`` on the command line (a ``fashionnet.cli`` plugin). Only
the grid vocabulary and the presets are imported here; the runner is imported when the
subcommand runs, so that building the parser stays fast."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fashionnet.argtypes import non_negative_int, positive_int, seed
from fashionnet.experiment.grid import AUGS, MODELS
from fashionnet.experiment.settings import (
    DEFAULT,
    DEFAULT_JOBS,
    DEFAULT_SEEDS,
    QUICK,
    QUICK_SEEDS,
)
from fashionnet.vocab import DEVICES

RUNS_DIR = "runs"


def command_line(argv: Sequence[str] | None) -> str:
    """The command as typed (for the report): ``fashionnet`` and its arguments."""
    args = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["fashionnet", *args]) if args else "fashionnet experiment ablation"


def _ablation(args: argparse.Namespace) -> int:
    from fashionnet.experiment.ablation import ABLATION_MD, run_ablation
    from fashionnet.experiment.cells import OVERLAYS_DIR

    settings = QUICK if args.quick else DEFAULT
    seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    out = args.out or str(Path(RUNS_DIR) / ("ablation-quick" if args.quick else "ablation"))
    result = run_ablation(
        out,
        settings,
        models=args.models,
        augs=args.augs,
        seeds=seeds,
        inlab=args.inlab,
        use_default_inlab=not args.no_inlab,
        cache_dir=args.cache_dir,
        device=args.device,
        workers=args.workers,
        jobs=args.jobs,
        progress=args.progress if args.progress is not None else sys.stderr.isatty(),
        command=command_line(None),
    )
    print((result.out_dir / ABLATION_MD).read_text(encoding="utf-8"))
    for path in result.files:
        print(f"wrote {path}")
    print(f"overlays: {result.out_dir / OVERLAYS_DIR}")
    return 0


def _seeds_text(seeds: Sequence[int]) -> str:
    return " ".join(map(str, seeds))


def register(subparsers) -> None:
    """Add ``experiment ablation`` to the fashionnet command line (fashionnet.cli plugin)."""
    experiment = subparsers.add_parser(
        "experiment",
        help="experiments of the paper (ablation)",
        description="Experiments of the paper at a CPU-friendly size.",
    )
    commands = experiment.add_subparsers(dest="experiment", required=True)
    parser = commands.add_parser(
        "ablation",
        help="{baseline, paper} x {none, R, EW, R+EW}: train upright, test robotic + held + in-lab",
        description="Train on synthetic upright garments, test on synthetic robotic garments, "
        "synthetic held scenes and in-lab images beside the training set's mean layout; "
        "writes ablation.json, ablation.md, ablation.png and overlays. "
        "Finished cells are skipped on rerun.",
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes, 1 seed (minutes)")
    parser.add_argument("--out", help="output folder (default runs/ablation[-quick])")
    parser.add_argument(
        "--inlab", help="in-lab-format folder (default ../shared/data/inlab-sample)"
    )
    parser.add_argument("--no-inlab", action="store_true", help="skip the in-lab test")
    parser.add_argument(
        "--seeds",
        type=seed,
        nargs="+",
        help=f"training seeds (default {_seeds_text(DEFAULT_SEEDS)}; "
        f"quick {_seeds_text(QUICK_SEEDS)})",
    )
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument("--augs", nargs="+", choices=AUGS, default=list(AUGS))
    parser.add_argument("--device", choices=DEVICES, default="auto")
    parser.add_argument("--workers", type=non_negative_int, default=0, help="loader workers")
    parser.add_argument(
        "--jobs", type=positive_int, default=DEFAULT_JOBS, help="cells trained at once"
    )
    parser.add_argument("--cache-dir", help="folder for the generated synthetic data")
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, help="tqdm bar (default: on a tty)"
    )
    parser.set_defaults(func=_ablation)
