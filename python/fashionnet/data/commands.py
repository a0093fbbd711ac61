"""The data subcommands of the ``fashionnet`` CLI (SPEC §2.5): ``synth`` and ``check-data``.

``register(subparsers)`` adds both to an argparse subparsers object; each sets ``func`` to a
handler taking the parsed namespace and returning the exit code. ``main(argv)`` runs them
stand-alone (used by the tests).
"""

from __future__ import annotations

import argparse
import sys
import time

from fashionnet.argtypes import positive_int, seed

from .check import CHECKERS, check_dataset, format_report
from .synthetic import STYLES, generate

DEFAULT_SYNTH_SIZE = 256


def _synth(args: argparse.Namespace) -> int:
    start, cpu = time.perf_counter(), time.process_time()
    root = generate(args.out, args.n, args.style, args.seed, args.size, force=args.force)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    print(f"wrote {args.n} {args.style} images ({args.size} px) to {root} in {elapsed:.1f} s "
          f"({args.n / max(elapsed, 1e-9):.0f} images/s; {args.n / max(cpu, 1e-9):.0f} "
          "images/s of CPU time)")  # fmt: skip
    return 0


def _check(args: argparse.Namespace) -> int:
    good, problems = check_dataset(args.root, args.format, decode=args.decode)
    print(format_report(args.root, args.format, good, problems))
    return 1 if len(problems) else 0


def register(subparsers) -> None:
    """Add ``synth`` and ``check-data`` to ``subparsers`` (from ArgumentParser.add_subparsers)."""
    synth = subparsers.add_parser(
        "synth", help="write a synthetic garment dataset in the DeepFashion layout"
    )
    synth.add_argument("--out", required=True, help="output folder")
    synth.add_argument("--n", type=positive_int, required=True, help="number of images")
    synth.add_argument("--style", choices=STYLES, default="upright")
    synth.add_argument("--seed", type=seed, default=0)
    synth.add_argument("--size", type=positive_int, default=DEFAULT_SYNTH_SIZE,
                       help="image px (held: height of a 4:3 picture)")  # fmt: skip
    synth.add_argument("--force", action="store_true", help="write into a non-empty --out")
    synth.set_defaults(func=_synth)
    check = subparsers.add_parser(
        "check-data", help="report every problem in a dataset (exit code 1 if any)"
    )
    check.add_argument("root", help="dataset root folder")
    check.add_argument("--format", choices=tuple(CHECKERS), required=True)
    check.add_argument("--decode", action="store_true", help="also decode every image")
    check.set_defaults(func=_check)


def main(argv: list[str] | None = None) -> int:
    """Run ``synth`` / ``check-data`` from ``argv``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="fashionnet")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
