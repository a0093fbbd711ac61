"""Draws docs/figures/chain-resampling.png: one chain (rotate + crop + resize + elastic) done
as two resamplings (warpAffine-style, then the elastic warp) and as one elasticwarp.Warp.

    python docs/make_chain_figure.py [--out docs/figures/chain-resampling.png]

The input is a synthetic 960x720 zone plate (no data needed) whose rings get finer away from
the centre, up to the pixel pitch at the corners: where the chain's shrink makes them finer than
the output's pixels they alias (moire) unless prefiltered, and every extra bilinear pass blurs
the rings that remain.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import elasticwarp as ew  # noqa: E402

HEIGHT, WIDTH, OUT = 720, 960, 224
#: The chain: a 25 degree turn about the frame centre, a 500 px window, 224 px, elastic.
ANGLE, WINDOW = 25.0, (230.0, 110.0, 500, 500)
#: Radius (px) where the zone plate's rings reach one cycle per two pixels.
NYQUIST_RADIUS = 600.0


def zone_plate() -> np.ndarray:
    rows, cols = np.indices((HEIGHT, WIDTH), dtype=np.float64)
    radius2 = (cols - WIDTH / 2) ** 2 + (rows - HEIGHT / 2) ** 2
    plate = 0.5 + 0.5 * np.cos(np.pi * radius2 / (2 * NYQUIST_RADIUS))
    return np.repeat((plate * 255).astype(np.uint8)[..., None], 3, axis=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/chain-resampling.png"))
    args = parser.parse_args()
    image = zone_plate()
    geometry = ew.Warp(HEIGHT, WIDTH).rotate(ANGLE, expand=False).crop(*WINDOW).resize(OUT, OUT)
    field = ew.ElasticField.sample(OUT, OUT, alpha=500.0, sigma=40.0, seed=3)
    # Today's path: one affine resample (no prefilter, as cv2.warpAffine), then the field's.
    first = geometry.apply_image(image, border="replicate", antialias=False)
    sequential = field.warp_image(first, border="replicate")
    # One Warp: out(p) = in(S(p)) once, the read region box-reduced first (3x shrink).
    single = geometry.elastic(field).apply_image(image, border="replicate")
    zoom = (slice(0, 80), slice(0, 80))
    figure, axes = plt.subplots(2, 3, figsize=(12, 9.4))
    panels = [
        (axes[0, 0], "input 960x720 (window in red)", image),
        (axes[0, 1], "two resamplings (224 px):\naffine (as cv2.warpAffine), elastic", sequential),
        (axes[0, 2], "one Warp (224 px): one resampling,\n2x2 box prefilter (shrink 2.2x)", single),
        (axes[1, 1], "two resamplings, top-left 80x80 px:\nthe elastic pass replicates the\n"
         "crop's edge", sequential[zoom]),
        (axes[1, 2], "one Warp, top-left 80x80 px:\ncontent from beyond the crop,\n"
         "read once", single[zoom]),
    ]  # fmt: skip
    for axis, title, picture in panels:
        axis.imshow(picture, interpolation="antialiased" if picture is image else "nearest")
        axis.set_title(title, fontsize=11)
    for axis in axes.flat:
        axis.set_xticks([])
        axis.set_yticks([])
    axes[1, 0].axis("off")
    axes[1, 0].text(
        0.0, 0.5,
        "out(p) = in(S(p)), S = B1 o B2 o B3 o B4:\nevery stage's backward map composed,\n"
        "the input read once (bilinear),\nits region box-reduced first when\n"
        "the chain shrinks by more than 2x.",
        fontsize=11, va="center",
    )  # fmt: skip
    window = ew.Warp(HEIGHT, WIDTH).rotate(ANGLE, expand=False).crop(*WINDOW).source_map()
    outline = window[[0, 0, -1, -1, 0], [0, -1, -1, 0, 0]]
    axes[0, 0].plot(outline[:, 0], outline[:, 1], color="red", linewidth=1.5)
    figure.suptitle("rotate 25° + crop 500 px + resize to 224 px + elastic warp", fontsize=12)
    figure.tight_layout(rect=(0, 0, 1, 0.96))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":
    main()
