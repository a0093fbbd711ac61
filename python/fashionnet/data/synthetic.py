"""Procedurally drawn garments written in the DeepFashion layout (SPEC §2.3).

``generate(out, n, style, seed)`` draws ``n`` garments of eight DeepFashion categories (Tee,
Tank, Sweater, Hoodie, Jacket, Jeans, Skirt, Dress) with their landmarks at the drawn collar,
sleeve-end, waistline and hem points, and writes Anno/, Eval/ and Img/img/ exactly as
DeepFashion does, so ``read_deepfashion`` loads the result. Attributes (colour, pattern, sleeve
length, hood, zipper, buttons, pocket, ribbed trim, length) follow from what was drawn.

Styles: "upright" (catalogue-like: upright garment, plain background), "robotic" (like the
paper's in-lab images: any orientation, crumpled by a smooth random displacement field of this
module, cluttered background, grey robot arms with grippers holding the garment at shoulders
or waist; landmarks covered by an arm get visibility code 1, landmarks outside the frame 2)
and "held" (4:3 robot-lab scenes of garments draped by a cloth simulation and held by two
white robot arms; see ``fashionnet.data.held``). A "mix" dataset draws picture i in
``DRAWN_STYLES[i % 3]`` (upright, robotic, held in turn); "mix-held" draws 3 of every 5
pictures held (``vocab.MIX_CYCLES``).
Garment geometry lives in a canonical frame (garment height 1, centred at 0, +x = the
wearer's left, i.e. the image right for a front view, as in DeepFashion and the in-lab set).
Same seed => same files: image i is drawn from ``np.random.default_rng([seed, i])``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from fashionnet.vocab import DRAWN_STYLES, MAX_SEED, MIX_CYCLES
from fashionnet.vocab import SYNTHETIC_STYLES as STYLES

from . import deepfashion as df
from . import held
from .garments import CATEGORIES, Garment, make_garment
from .labels import (
    CATEGORY_INDEX,
    CATEGORY_NAMES,
    NUM_ATTRIBUTES,
    SLOTS_BY_TYPE,
    VIS_CUT_OFF,
    VIS_OCCLUDED,
    VIS_VISIBLE,
    category_type,
)

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (200, 30, 35), "orange": (240, 130, 30), "yellow": (240, 215, 50),
    "green": (40, 150, 60), "blue": (40, 90, 210), "navy": (25, 35, 90),
    "purple": (120, 50, 160), "pink": (240, 140, 180), "brown": (120, 75, 40),
    "black": (25, 25, 28), "grey": (128, 128, 130), "white": (240, 240, 236),
}  # fmt: skip
PATTERNS = ("solid", "striped", "dotted", "plaid")
SLEEVES = ("sleeveless", "short sleeve", "long sleeve")
PARTS = ("hood", "zipper", "buttons", "pocket", "ribbed trim")
LENGTHS = ("short length", "long length")
TEXTURE_TYPE, SHAPE_TYPE, PART_TYPE, STYLE_TYPE = 1, 3, 4, 5
ATTRIBUTES: tuple[tuple[str, int], ...] = (
    tuple((f"{c} colour", STYLE_TYPE) for c in COLOURS)
    + tuple((p, TEXTURE_TYPE) for p in PATTERNS)
    + tuple((s, SHAPE_TYPE) for s in SLEEVES)
    + tuple((p, PART_TYPE) for p in PARTS)
    + tuple((n, SHAPE_TYPE) for n in LENGTHS)
)
ATTRIBUTE_INDEX = {name: i for i, (name, _) in enumerate(ATTRIBUTES)}
UNUSED_ATTRIBUTE_TYPE = 2
JPEG_QUALITY = 90
SUBPIXEL_SHIFT = 4  # cv2 drawing with 1/16 px vertex precision
SUBPIXEL = 1 << SUBPIXEL_SHIFT
CACHE_VERSION = 1
EDGE_SHARPNESS = 3.0  # pattern edges blend over 1/3 of a half-resolution pixel
FIELD_STEP = 4  # crumple field evaluated every FIELD_STEP px, then upsampled


def _placement(rng, garment: Garment, size: int, style: str) -> np.ndarray:
    """2x3 affine canonical -> image pixels: rotation, scale to fit, translation."""
    robotic = style == "robotic"
    angle = np.deg2rad(rng.uniform(-180, 180) if robotic else rng.uniform(-8, 8))
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    points = np.concatenate([garment.body, *garment.behind]) @ rotation.T
    lo, hi = points.min(axis=0), points.max(axis=0)
    fill = rng.uniform(0.6, 0.95) if robotic else rng.uniform(0.7, 0.9)
    scale = fill * size / max(hi - lo)
    jitter = rng.uniform(-0.12, 0.12, 2) if robotic else rng.uniform(-0.04, 0.04, 2)
    offset = (size - 1) / 2 + jitter * size - scale * (lo + hi) / 2
    return np.hstack([scale * rotation, offset[:, None]])


def _apply(matrix: np.ndarray, points) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return points @ matrix[:, :2].T + matrix[:, 2]


def _stripes(phase: np.ndarray, threshold: float, gain: float) -> np.ndarray:
    """Soft (anti-aliased) stripe weight in [0, 1]: 1 where sin(phase) > threshold."""
    return np.clip((np.sin(phase) - threshold) * gain + 0.5, 0.0, 1.0)


def _texture(rng, matrix, size, pattern, colour, second) -> np.ndarray:
    """(size, size, 3) uint8 fabric in canonical coordinates (patterns move with the cloth).

    Evaluated at half resolution (pixel i of the half grid is full-resolution x = 2i + 0.5,
    cv2.resize's alignment) with soft pattern edges, then upsampled bilinearly: 4x cheaper
    than full resolution, without staircase edges.
    """
    inverse = [float(v) for v in cv2.invertAffineTransform(matrix).ravel()]
    half = -(-size // 2)
    xs = np.arange(half, dtype=np.float32) * 2 + 0.5
    u = (inverse[0] * xs + inverse[2])[None, :] + (inverse[1] * xs)[:, None]
    v = (inverse[3] * xs + inverse[5])[None, :] + (inverse[4] * xs)[:, None]
    frequency = float(2 * np.pi / rng.uniform(0.05, 0.12))
    period = 2 * np.pi / frequency
    texel = 2.0 * float(np.sqrt(abs(inverse[0] * inverse[4] - inverse[1] * inverse[3])))
    # sin changes by <= frequency * texel per half pixel: edges blend over ~1/EDGE_SHARPNESS of one
    gain = EDGE_SHARPNESS / (frequency * texel)
    if pattern == "solid":
        weight = None
    elif pattern == "striped":
        weight = _stripes((v if rng.random() < 0.7 else u) * frequency, 0.3, gain)
    elif pattern == "dotted":
        radius = period * rng.uniform(0.18, 0.3)
        du, dv = np.mod(u, period) - period / 2, np.mod(v, period) - period / 2
        edge = (radius - np.sqrt(du * du + dv * dv)) * (EDGE_SHARPNESS / texel)
        weight = np.clip(edge + 0.5, 0.0, 1.0)
    else:
        weight = np.maximum(_stripes(u * frequency, 0.5, gain), _stripes(v * frequency, 0.5, gain))
    gu, gv = (float(g) for g in rng.uniform(-0.12, 0.12, 2))
    shade = (1.0 + gu * u + gv * v)[..., None]
    base = np.asarray(colour, dtype=np.float32)
    if weight is None:
        fabric = base * shade
    else:
        other = np.asarray(second, dtype=np.float32) - base
        fabric = (base + weight[..., None] * other) * shade
    fabric = cv2.resize(cv2.convertScaleAbs(fabric), (2 * half, 2 * half))
    return np.ascontiguousarray(fabric[:size, :size])


class _Crumple:
    """A smooth random displacement (sum of Gaussian bumps), out(p) = in(p + d(p))."""

    def __init__(self, rng, size: int, n_bumps: int = 4):
        self.centres = rng.uniform(0, size, (n_bumps, 2))
        self.sigmas = size * rng.uniform(0.1, 0.22, n_bumps)
        self.amps = rng.uniform(-0.45, 0.45, (n_bumps, 2)) * self.sigmas[:, None]
        self.heights = rng.uniform(-1, 1, n_bumps)
        self.size = size

    def displacement(self, points: np.ndarray) -> np.ndarray:
        diff = points[:, None, :] - self.centres[None]
        bump = np.exp(-(diff**2).sum(-1) / (2 * self.sigmas**2))
        return bump @ self.amps

    def fields(self):
        """(dx, dy, height) on the pixel grid, float32; height shades the folds.

        Evaluated on a grid FIELD_STEP times coarser and upsampled bilinearly (the bumps are
        >= 0.1 * size wide; measured deviation from ``displacement`` < 0.25 px, below the
        integer rounding of the written landmarks).
        """
        low = -(-self.size // FIELD_STEP)
        xs = (np.arange(low, dtype=np.float64) + 0.5) * FIELD_STEP - 0.5
        grid = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
        diff = grid[:, None, :] - self.centres[None]
        bump = np.exp(-(diff**2).sum(-1) / (2 * self.sigmas**2))
        coarse = (bump @ np.column_stack([self.amps, self.heights])).astype(np.float32)
        full = cv2.resize(coarse.reshape(low, low, 3), (low * FIELD_STEP,) * 2)
        full = full[: self.size, : self.size]
        return full[..., 0].copy(), full[..., 1].copy(), full[..., 2].copy()

    def forward(self, points: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Output positions p with p + d(p) = points (fixed-point iteration)."""
        out = np.array(points, dtype=np.float64)
        for _ in range(iterations):
            out = points - self.displacement(out)
        return out


def _background(rng, size: int, style: str) -> np.ndarray:
    ramp = np.linspace(-1, 1, size, dtype=np.float32)
    if style == "upright":
        base = (rng.uniform(205, 250) + rng.uniform(-8, 8, 3)).astype(np.float32)
        tilt = rng.uniform(-12, 12, (2, 3)).astype(np.float32)
        return base + ramp[:, None, None] * tilt[0] + ramp[None, :, None] * tilt[1]
    base = rng.uniform(60, 190, 3)
    grain = rng.uniform(-30, 30, (6, 6, 1)) + rng.uniform(-8, 8, (6, 6, 3))
    table = cv2.resize(np.clip(base + grain, 0, 255).astype(np.uint8), (size, size))
    for _ in range(int(rng.integers(3, 9))):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = (int(c) for c in rng.integers(0, size, 2))
        extent = int(rng.integers(size // 20, size // 4))
        kind = rng.integers(3)
        if kind == 0:
            cv2.rectangle(table, (x, y), (x + extent, y + extent // 2), colour, -1)
        elif kind == 1:
            cv2.circle(table, (x, y), extent // 2, colour, -1)
        else:
            end = (x + int(rng.integers(-extent, extent)), y + int(rng.integers(-extent, extent)))
            cv2.line(table, (x, y), end, colour, max(1, extent // 8))
    return table.astype(np.float32)


def _draw_arm(image, mask, grip, direction, size, rng) -> None:
    """A grey robot arm entering from far outside the frame and ending in a two-finger gripper."""
    thickness = max(3, int(size * rng.uniform(0.07, 0.1)))
    grey = int(rng.uniform(120, 175))
    bend = np.deg2rad(rng.uniform(-40, 40))
    elbow = grip + direction * size * rng.uniform(0.25, 0.4)
    c, s = np.cos(bend), np.sin(bend)
    far = elbow + np.array([[c, -s], [s, c]]) @ direction * 2 * size
    perp = np.array([-direction[1], direction[0]])
    segments = [(grip + direction * 0.5 * thickness, elbow), (elbow, far)]
    fingers = [(grip + direction * 0.3 * thickness + side * perp * 0.35 * thickness,
                grip - direction * 0.9 * thickness + side * perp * 0.35 * thickness)
               for side in (-1, 1)]  # fmt: skip
    for target, value, outline in ((image, (grey,) * 3, (60, 60, 60)), (mask, 255, 255)):
        for a, b in segments:
            a, b = tuple(int(v) for v in np.round(a)), tuple(int(v) for v in np.round(b))
            cv2.line(target, a, b, outline, thickness + 2)
            cv2.line(target, a, b, value, thickness)
        centre = tuple(int(v) for v in np.round(grip + direction * 0.5 * thickness))
        cv2.circle(target, centre, int(0.6 * thickness), value, -1)
        for a, b in fingers:
            a, b = tuple(int(v) for v in np.round(a)), tuple(int(v) for v in np.round(b))
            cv2.line(target, a, b, outline, max(2, thickness // 4))


def draw_garment(rng: np.random.Generator, name: str, size: int = 256, style: str = "upright"):
    """One synthetic image: (image (S, S, 3) uint8 RGB, landmarks (8, 2), codes (8,), bbox (4,),
    attribute names). codes are DeepFashion visibility codes (0 visible, 1 occluded,
    2 cut off); slots the clothes type lacks hold code 2 and are not written. The "held"
    style draws (S, round(4 S / 3), 3) scenes (``fashionnet.data.held.draw_held``)."""
    if style not in DRAWN_STYLES:
        raise ValueError(f"style must be one of {DRAWN_STYLES}, got {style!r}")
    if size < 32:
        raise ValueError(f"size must be >= 32 px, got {size!r}")
    if style == "held":
        return held.draw_held(rng, name, size)
    garment = make_garment(rng, name)
    matrix = _placement(rng, garment, size, style)
    colour_name = str(rng.choice(list(COLOURS)))
    second = COLOURS[str(rng.choice([c for c in COLOURS if c != colour_name]))]
    colour = np.clip(np.array(COLOURS[colour_name]) + rng.uniform(-12, 12, 3), 0, 255)
    pattern = str(rng.choice(PATTERNS))
    layer = _texture(rng, matrix, size, pattern, colour, second)
    dark = tuple(float(c) for c in 0.6 * colour)
    mask = np.zeros((size, size), np.uint8)

    def pixels(points):
        return np.round(_apply(matrix, points) * SUBPIXEL).astype(np.int32)

    if garment.behind:
        fabric = layer.copy()
        cv2.fillPoly(layer, [pixels(p) for p in garment.behind], dark, cv2.LINE_AA, SUBPIXEL_SHIFT)
        cv2.fillPoly(mask, [pixels(p) for p in garment.behind], 255, cv2.LINE_AA, SUBPIXEL_SHIFT)
        body = np.zeros_like(mask)
        cv2.fillPoly(body, [pixels(garment.body)], 255, cv2.LINE_AA, SUBPIXEL_SHIFT)
        np.copyto(layer, fabric, where=body[..., None] > 0)
        np.maximum(mask, body, out=mask)
    else:
        cv2.fillPoly(mask, [pixels(garment.body)], 255, cv2.LINE_AA, SUBPIXEL_SHIFT)
    if garment.trims:
        cv2.fillPoly(layer, [pixels(p) for p in garment.trims], dark, cv2.LINE_AA, SUBPIXEL_SHIFT)
    width = max(1, size // 128)
    if garment.lines:
        lines = [pixels(p) for p in garment.lines]
        cv2.polylines(layer, lines, False, dark, width, cv2.LINE_AA, SUBPIXEL_SHIFT)
    for dot in garment.dots:
        cv2.circle(layer, tuple(pixels(dot)[0]), 2 * width * SUBPIXEL, dark, -1, cv2.LINE_AA,
                   SUBPIXEL_SHIFT)  # fmt: skip
    cv2.polylines(layer, [pixels(garment.body)], True, dark, width, cv2.LINE_AA, SUBPIXEL_SHIFT)

    landmarks = _apply(matrix, garment.landmarks)
    grips = _apply(matrix, garment.grips)
    background = _background(rng, size, style)
    shade = None
    if style == "robotic":
        crumple = _Crumple(rng, size)
        dx, dy, height = crumple.fields()
        xs = np.arange(size, dtype=np.float32)
        map_x, map_y = xs[None, :] + dx, xs[:, None] + dy
        layered = cv2.remap(np.dstack([layer, mask]), map_x, map_y, cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT)  # fmt: skip
        layer, mask = layered[..., :3], layered[..., 3]
        shade = (1.0 + 0.25 * height)[..., None]
        landmarks = crumple.forward(landmarks)
        grips = crumple.forward(grips)
    alpha = mask.astype(np.float32)[..., None] * np.float32(1.0 / 255.0)
    fabric = layer.astype(np.float32)
    if shade is not None:
        fabric *= shade
    image = cv2.convertScaleAbs(background + alpha * (fabric - background))
    garment_mask = (mask > 127).astype(np.uint8)
    x, y, w, h = cv2.boundingRect(garment_mask)
    bbox = np.array([x, y, x + max(w, 1) - 1, y + max(h, 1) - 1], dtype=np.float64)

    arm_mask = np.zeros((size, size), np.uint8)
    if style == "robotic":
        n_arms = int(rng.choice([0, 1, 2], p=[0.1, 0.15, 0.75]))
        centre = grips.mean(axis=0)
        for grip in grips[rng.permutation(2)[:n_arms]]:
            away = grip - centre
            turn = np.deg2rad(rng.uniform(-35, 35))
            c, s = np.cos(turn), np.sin(turn)
            direction = np.array([[c, -s], [s, c]]) @ (away / max(np.linalg.norm(away), 1e-6))
            _draw_arm(image, arm_mask, grip, direction, size, rng)

    kind = category_type(CATEGORY_INDEX[name])
    codes = np.full(8, VIS_CUT_OFF, dtype=np.int64)
    for slot in SLOTS_BY_TYPE[kind]:
        px, py = landmarks[slot]
        inside = 0 <= px <= size - 1 and 0 <= py <= size - 1
        if not inside:
            continue
        covered = arm_mask[int(round(py)), int(round(px))] > 0
        codes[slot] = VIS_OCCLUDED if covered else VIS_VISIBLE
    attributes = {f"{colour_name} colour", pattern} | garment.attributes
    return image, landmarks, codes, bbox, attributes


def attribute_vector(names: set[str]) -> np.ndarray:
    """(1000,) int in {1, -1}: 1 for each named synthetic attribute, -1 elsewhere."""
    unknown = names - set(ATTRIBUTE_INDEX)
    if unknown:
        raise ValueError(f"unknown synthetic attributes {sorted(unknown)}")
    vector = np.full(NUM_ATTRIBUTES, -1, dtype=np.int64)
    vector[[ATTRIBUTE_INDEX[n] for n in names]] = 1
    return vector


def picture_styles(style: str, n: int) -> list[str]:
    """The drawn style of each of the ``n`` pictures of a ``style`` dataset."""
    if style in MIX_CYCLES:
        cycle = MIX_CYCLES[style]
        return [cycle[i % len(cycle)] for i in range(n)]
    return [style] * n


def _list_file(path: Path, header: str, rows: list[str]) -> None:
    path.write_text(f"{len(rows)}\n{header}\n" + "".join(r + "\n" for r in rows), "utf-8")


def generate(
    out: str | Path,
    n: int,
    style: str = "upright",
    seed: int = 0,
    size: int = 256,
    split: tuple[float, float, float] = (0.8, 0.1, 0.1),
    *,
    force: bool = False,
) -> Path:
    """Write ``n`` synthetic garments in the DeepFashion layout under ``out``; returns ``out``.

    Categories cycle through CATEGORIES (image i has CATEGORIES[i % 8]); the train/val/test
    partition takes round(n * split[k]) images of a seeded permutation (test gets the rest).
    Image i is drawn from ``np.random.default_rng([seed, i])``: same seed => same dataset
    ("held": its cloth drapes are seeded from ``seed`` too and never shared between splits).
    A folder that exists and is not empty is refused unless ``force`` (then the dataset's
    files are replaced; other files stay).
    """
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {style!r}")
    if not isinstance(seed, int | np.integer) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    if len(split) != 3 or min(split) < 0 or not np.isclose(sum(split), 1.0):
        raise ValueError(f"split must be 3 non-negative fractions summing to 1, got {split!r}")
    out = Path(out)
    if out.is_dir() and not force and any(out.iterdir()):
        raise ValueError(
            f"{str(out)!r} is not empty: pass --force (force=True) to replace the dataset "
            "there, or choose another --out"
        )
    for folder in (df.ANNO, df.EVAL, df.IMG):
        (out / folder).mkdir(parents=True, exist_ok=True)
    order = np.random.default_rng([seed, n]).permutation(n)
    n_train, n_val = round(n * split[0]), round(n * split[1])
    status = np.empty(n, dtype=object)
    status[order[:n_train]] = "train"
    status[order[n_train : n_train + n_val]] = "val"
    status[order[n_train + n_val :]] = "test"
    rows: dict[str, list[str]] = {k: [] for k in ("cat", "bbox", "lm", "attr", "part")}
    styles = picture_styles(style, n)
    names = [CATEGORIES[i % len(CATEGORIES)] for i in range(n)]
    series = held.HeldSeries(seed, size, names, list(status)) if "held" in styles else None
    pictures = range(n)
    if series is not None:  # minutes for a training set: show progress (on a terminal)
        pictures = tqdm(pictures, desc=f"{style} garments", unit="img", disable=None)
    for i in pictures:
        name = names[i]
        variation = 1 if styles[i] == "upright" else 3
        if styles[i] == "held":
            image, landmarks, codes, bbox, attributes = series.draw(i)
        else:
            image, landmarks, codes, bbox, attributes = draw_garment(
                np.random.default_rng([seed, i]), name, size, styles[i]
            )
        image_name = f"img/Synthetic_{name}/img_{i:08d}.jpg"
        path = out / df.IMG / image_name
        path.parent.mkdir(parents=True, exist_ok=True)
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise OSError(f"could not write {path}")
        kind = category_type(CATEGORY_INDEX[name])
        triples = [f"{codes[s]} {round(landmarks[s, 0])} {round(landmarks[s, 1])}"
                   for s in SLOTS_BY_TYPE[kind]]  # fmt: skip
        rows["cat"].append(f"{image_name} {CATEGORY_INDEX[name] + 1}")
        rows["bbox"].append(f"{image_name} " + " ".join(str(int(v)) for v in bbox))
        rows["lm"].append(f"{image_name} {kind} {variation} " + " ".join(triples))
        rows["attr"].append(f"{image_name} " + " ".join(map(str, attribute_vector(attributes))))
        rows["part"].append(f"{image_name} {status[i]}")
    kinds = [category_type(i) for i in range(len(CATEGORY_NAMES))]
    _list_file(out / df.CATEGORY_CLOTH, "category_name  category_type",
               [f"{c} {k}" for c, k in zip(CATEGORY_NAMES, kinds, strict=True)])  # fmt: skip
    _list_file(out / df.CATEGORY_IMG, "image_name  category_label", rows["cat"])
    _list_file(out / df.BBOX, "image_name  x_1  y_1  x_2  y_2", rows["bbox"])
    columns = " ".join(f"landmark_visibility_{j} landmark_location_x_{j} landmark_location_y_{j}"
                       for j in range(1, 9))  # fmt: skip
    _list_file(out / df.LANDMARKS, f"image_name  clothes_type  variation_type  {columns}",
               rows["lm"])  # fmt: skip
    names = [f"{a} {t}" for a, t in ATTRIBUTES]
    names += [f"unused_{i:03d} {UNUSED_ATTRIBUTE_TYPE}" for i in range(len(names), NUM_ATTRIBUTES)]
    _list_file(out / df.ATTR_CLOTH, "attribute_name  attribute_type", names)
    _list_file(out / df.ATTR_IMG, "image_name  attribute_labels", rows["attr"])
    _list_file(out / df.PARTITION, "image_name  evaluation_status", rows["part"])
    return out


def ensure_synthetic(
    cache_dir: str | Path, n: int, style: str = "upright", seed: int = 0, size: int = 256
) -> Path:
    """Root of a synthetic dataset in ``cache_dir``, generated once (temp dir, then rename)."""
    cache_dir = Path(cache_dir)
    version = f"{CACHE_VERSION}"
    if style == "held" or style in MIX_CYCLES:
        version += f".{held.VERSION}"
    root = cache_dir / f"synthetic-v{version}-{style}-n{n}-seed{seed}-{size}px"
    if (root / df.PARTITION).is_file():
        return root
    cache_dir.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=".partial-", dir=cache_dir))
    try:
        generate(temp, n, style, seed, size)
        os.replace(temp, root)
    except OSError:
        if not (root / df.PARTITION).is_file():
            raise
    finally:
        if temp.exists():
            shutil.rmtree(temp, ignore_errors=True)
    return root
