"""``python -m elasticwarp demo``: the paper's Fig. 2 (an image and five elastic warps) as a PNG.

The grid has 2 rows x 3 columns of tiles of the input's size: the original, then five warps with
seeds S..S+4. Red crosses mark the landmarks that are visible (input: as given; warps: as
recovered). Without ``--image`` a tee-shirt is drawn with its DeepFashion landmark slots
[collar L, collar R, sleeve L, sleeve R, waistline L, waistline R, hem L, hem R] (waistline
absent on a tee). Needs opencv-python-headless for drawing and file IO.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import elasticwarp

#: Grid of the figure: rows x columns of tiles (the first tile is the original).
GRID_ROWS, GRID_COLS = 2, 3
#: Side of the built-in garment picture, px.
GARMENT_SIZE = 320
#: Largest accepted input picture, pixels (the figure holds six tiles of its size).
MAX_DEMO_PIXELS = 2**25
#: Colours (BGR, as opencv draws them).
BACKGROUND_BGR = (225, 225, 225)
GARMENT_BGR = (160, 110, 40)
COLLAR_BGR = (120, 80, 25)
CROSS_BGR = (0, 0, 255)
CROSS_SIZE = 14
CROSS_THICKNESS = 2

# The tee-shirt outline on a GARMENT_SIZE canvas ((x, y) px) and its landmark slots.
TEE_OUTLINE = [
    (128, 40), (104, 48), (48, 92), (72, 140), (96, 124), (100, 280),
    (220, 280), (224, 124), (248, 140), (272, 92), (216, 48), (192, 40),
    (176, 60), (160, 64), (144, 60),
]  # fmt: skip
TEE_LANDMARKS = [
    (128.0, 42.0), (192.0, 42.0),  # collar L, R
    (60.0, 116.0), (260.0, 116.0),  # sleeve L, R
    None, None,  # waistline L, R: a tee has none
    (101.0, 276.0), (219.0, 276.0),  # hem L, R
]  # fmt: skip


def _import_cv2():
    try:
        import cv2
    except ImportError as exc:
        raise SystemExit(
            "the demo needs opencv: pip install opencv-python-headless (or elasticwarp[fashionnet])"
        ) from exc
    return cv2


def draw_tee(cv2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The built-in garment: (image BGR uint8, landmarks (8, 2) float64, visible (8,) bool)."""
    image = np.full((GARMENT_SIZE, GARMENT_SIZE, 3), BACKGROUND_BGR, np.uint8)
    outline = np.array(TEE_OUTLINE, np.int32)
    cv2.fillPoly(image, [outline], GARMENT_BGR, lineType=cv2.LINE_AA)
    neckline = np.vstack([outline[11:], outline[:1]])
    cv2.polylines(image, [neckline], False, COLLAR_BGR, 3, lineType=cv2.LINE_AA)
    for x in range(108, 216, 18):  # a few stripes make the warp visible
        cv2.line(image, (x, 140), (x + 8, 270), COLLAR_BGR, 2, lineType=cv2.LINE_AA)
    return (image, *parse_landmarks(TEE_LANDMARKS, "built-in landmarks"))


def parse_landmarks(entries, source: str) -> tuple[np.ndarray, np.ndarray]:
    """A list of [x, y] or null into ((K, 2) float64 with NaN for null, (K,) bool visible)."""
    if not isinstance(entries, list):
        raise ValueError(
            f"{source}: expected a list of [x, y] or null, got {type(entries).__name__}"
        )
    points = np.full((len(entries), 2), np.nan)
    for k, entry in enumerate(entries):
        if entry is None:
            continue
        if (
            not isinstance(entry, list | tuple)
            or len(entry) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in entry)
        ):
            raise ValueError(f"{source}: entry {k} must be [x, y] or null, got {entry!r}")
        points[k] = entry
    return points, np.all(np.isfinite(points), axis=1)


def check_inside(landmarks: np.ndarray, shape: tuple[int, int], source: str) -> None:
    """ValueError naming the first given landmark outside the image [0, W-1] x [0, H-1]."""
    height, width = shape
    for k, (x, y) in enumerate(landmarks):
        if np.isfinite(x) and not (0 <= x <= width - 1 and 0 <= y <= height - 1):
            raise ValueError(
                f"{source}: entry {k} ({x:.6g}, {y:.6g}) lies outside the {width} x {height} image"
            )


def mark(cv2, image: np.ndarray, landmarks: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """A copy of ``image`` with red crosses at the visible landmarks."""
    out = image.copy()
    for (x, y), shown in zip(landmarks, visible, strict=True):
        if shown:
            position = (int(round(x)), int(round(y)))
            cv2.drawMarker(out, position, CROSS_BGR, cv2.MARKER_CROSS, CROSS_SIZE, CROSS_THICKNESS)
    return out


def make_figure(
    image: np.ndarray,
    landmarks: np.ndarray,
    visible: np.ndarray,
    *,
    seed: int,
    alpha: float,
    sigma: float,
    n_points: int,
    method: str,
    border: str,
) -> np.ndarray:
    """The 2 x 3 grid (BGR uint8) of the original and five warps with seeds seed..seed+4."""
    cv2 = _import_cv2()
    tiles = [mark(cv2, image, landmarks, visible)]
    for offset in range(GRID_ROWS * GRID_COLS - 1):
        result = elasticwarp.warp(
            image,
            landmarks,
            visible,
            n_points=n_points,
            alpha=alpha,
            sigma=sigma,
            seed=seed + offset,
            method=method,
            border=border,
        )
        tiles.append(mark(cv2, result.image, result.landmarks, result.visible))
    rows = [np.hstack(tiles[r * GRID_COLS : (r + 1) * GRID_COLS]) for r in range(GRID_ROWS)]
    return np.vstack(rows)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m elasticwarp", description=__doc__.split("\n")[0]
    )
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser("demo", help="write the paper's Fig. 2 (original + 5 warps) as PNG")
    demo.add_argument("--out", required=True, type=Path, help="output PNG file")
    demo.add_argument("--image", type=Path, help="input picture (default: a drawn tee-shirt)")
    demo.add_argument("--landmarks", type=Path, help="JSON list of [x, y] or null, in pixels")
    demo.add_argument("--seed", type=int, default=0, help="seed of the first warp (default 0)")
    demo.add_argument("--alpha", type=float, default=500.0, help="field alpha (default 500)")
    demo.add_argument("--sigma", type=float, default=40.0, help="field sigma, px (default 40)")
    demo.add_argument("--n-points", type=int, default=3, help="impulses per warp (default 3)")
    demo.add_argument("--method", choices=["exact", "paper"], default="exact")
    demo.add_argument("--border", choices=["constant", "replicate", "reflect"], default="replicate")
    return parser


def _load_inputs(parser: argparse.ArgumentParser, args, cv2):
    if args.image is None:
        if args.landmarks is not None:
            parser.error("--landmarks needs --image (the built-in garment has its own)")
        return draw_tee(cv2)
    if not args.image.is_file():
        parser.error(f"--image: no such file {str(args.image)!r}")
    try:
        image = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    except (cv2.error, MemoryError) as exc:  # e.g. a header over opencv's pixel limit
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        parser.error(f"--image: cannot decode {str(args.image)!r}: {reason}")
    if image is None:
        parser.error(f"--image: cannot decode {str(args.image)!r} as a picture")
    height, width = image.shape[:2]
    if height * width > MAX_DEMO_PIXELS:
        parser.error(
            f"--image: {str(args.image)!r} has {width} x {height} pixels, over the demo's limit "
            f"of {MAX_DEMO_PIXELS}"
        )
    if args.landmarks is None:
        return image, np.zeros((0, 2)), np.zeros(0, bool)
    if not args.landmarks.is_file():
        parser.error(f"--landmarks: no such file {str(args.landmarks)!r}")
    try:
        entries = json.loads(args.landmarks.read_text())
        source = f"--landmarks {str(args.landmarks)!r}"
        landmarks, visible = parse_landmarks(entries, source)
        check_inside(landmarks, image.shape[:2], source)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        parser.error(f"--landmarks: {str(args.landmarks)!r} is not valid JSON ({exc})")
    except (ValueError, OverflowError) as exc:
        parser.error(str(exc))
    return image, landmarks, visible


def main(argv: list[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.out.suffix.lower() != ".png":
        parser.error(f"--out: expected a .png file, got {str(args.out)!r}")
    cv2 = _import_cv2()
    image, landmarks, visible = _load_inputs(parser, args, cv2)
    try:
        figure = make_figure(
            image,
            landmarks,
            visible,
            seed=args.seed,
            alpha=args.alpha,
            sigma=args.sigma,
            n_points=args.n_points,
            method=args.method,
            border=args.border,
        )
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(args.out), figure):
        parser.error(f"--out: cannot write {str(args.out)!r}")
    print(f"wrote {args.out} ({figure.shape[1]}x{figure.shape[0]} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
