"""Fabric: the flat garment's texture in pattern coordinates (colour, weave, print, seams,
trims, pockets, buttons, zips, drawstrings), drawn per picture.

``garment_texture(rng, drape, px_per_unit)`` returns (texture (h, w, 4) float32, origin (2,),
attributes): channels 0-2 are RGB in [0, 1], channel 3 the weave's brightness factor (knit
stitches, ribs, twill; applied with the lighting). Texture pixel (i, j) shows pattern point
origin + (j, i) / px_per_unit, so details move with the cloth. Periodic weaves fade out where
their period approaches 2 px (no aliasing).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..garments import Garment
from .drapes import Drape, outline_edge, outline_path

SUBPIXEL_SHIFT = 3
SUBPIXEL = 1 << SUBPIXEL_SHIFT
TEXTURE_MARGIN = 2  # px of texture beyond the pattern's extent
#: (attribute colour, sRGB 0-255, weight): neutrals first, as garments in a lab wardrobe.
PALETTE: tuple[tuple[str, tuple[int, int, int], float], ...] = (
    ("white", (238, 238, 233), 1.6), ("white", (228, 222, 205), 0.6),
    ("grey", (196, 196, 194), 1.0), ("grey", (150, 151, 153), 1.2),
    ("grey", (96, 97, 101), 0.9), ("black", (52, 53, 57), 0.8), ("black", (27, 27, 30), 1.2),
    ("navy", (30, 38, 68), 1.2), ("navy", (44, 55, 88), 0.6), ("blue", (62, 92, 150), 0.6),
    ("blue", (140, 168, 200), 0.5), ("green", (92, 98, 62), 0.5), ("green", (42, 76, 58), 0.4),
    ("green", (140, 156, 132), 0.3), ("red", (104, 32, 42), 0.5), ("red", (168, 52, 52), 0.4),
    ("orange", (164, 84, 48), 0.3), ("yellow", (206, 166, 70), 0.3),
    ("brown", (192, 172, 138), 0.6), ("brown", (168, 128, 86), 0.4),
    ("brown", (98, 70, 52), 0.4), ("pink", (212, 162, 164), 0.4),
    ("purple", (160, 146, 186), 0.2), ("purple", (88, 52, 82), 0.3),
)  # fmt: skip
DENIM: tuple[tuple[str, tuple[int, int, int], float], ...] = (
    ("navy", (28, 40, 70), 1.2), ("blue", (48, 72, 116), 1.5), ("blue", (92, 122, 162), 0.8),
    ("black", (34, 35, 40), 0.5), ("grey", (96, 100, 108), 0.3),
)  # fmt: skip
#: Pattern (attribute) probabilities per category; "print" is drawn as a chest graphic and
#: counts as "solid" (the attribute list has no print).
PATTERNS = {
    "Tee": (("solid", 0.55), ("striped", 0.2), ("print", 0.2), ("dotted", 0.05)),
    "Tank": (("solid", 0.7), ("striped", 0.15), ("print", 0.15)),
    "Sweater": (("solid", 0.7), ("striped", 0.2), ("plaid", 0.1)),
    "Hoodie": (("solid", 0.7), ("print", 0.3)),
    "Jacket": (("solid", 0.8), ("plaid", 0.2)),
    "Jeans": (("solid", 1.0),),
    "Skirt": (("solid", 0.55), ("plaid", 0.2), ("dotted", 0.1), ("striped", 0.15)),
    "Dress": (("solid", 0.5), ("dotted", 0.25), ("striped", 0.15), ("plaid", 0.1)),
}
STITCH = {"denim": (196, 140, 62)}  # contrast top-stitching thread


def _choose(rng, options):
    p = np.array([w for *_, w in options], dtype=np.float64)
    return options[int(rng.choice(len(options), p=p / p.sum()))]


def _fade(period_px: float) -> float:
    """Amplitude factor of a periodic weave with this period in px (0 below ~2 px)."""
    return float(np.clip((period_px - 2.0) / 2.0, 0.0, 1.0))


def _smooth_noise(rng, shape, cells: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 noise with unit-ish amplitude varying over ``cells`` (rows, cols)."""
    coarse = rng.standard_normal((max(cells[0], 2), max(cells[1], 2))).astype(np.float32)
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _weave(rng, fabric: str, u: np.ndarray, v: np.ndarray, px: float) -> np.ndarray:
    """(h, w) float32 brightness factor of the fabric's structure (1 = flat)."""
    shape = u.shape
    out = np.ones(shape, np.float32)
    if fabric == "knit":
        pu = rng.uniform(0.012, 0.03)
        pv = pu * rng.uniform(0.55, 0.75)
        a = 0.22 * _fade(pv * px)
        wale = np.abs(np.mod(u / pu, 1.0) - 0.5)
        out += a * np.cos(2 * np.pi * (v / pv + 1.2 * wale)) - 0.5 * a * np.cos(2 * np.pi * u / pu)
    elif fabric == "rib":
        p = rng.uniform(0.01, 0.022)
        out += 0.2 * _fade(p * px) * np.cos(2 * np.pi * u / p)
    elif fabric == "jersey":
        p = rng.uniform(0.004, 0.008)
        out += 0.06 * _fade(p * px) * np.cos(2 * np.pi * u / p)
    elif fabric == "denim":
        p = rng.uniform(0.005, 0.009)
        out += 0.12 * _fade(p * px) * np.cos(2 * np.pi * (u + 0.6 * v) / p)
        slub = _smooth_noise(rng, shape, (max(2, shape[0] // 10), max(2, shape[1] // 2)))
        out += 0.05 * slub
    elif fabric == "woven":
        p = rng.uniform(0.004, 0.01)
        a = 0.05 * _fade(p * px)
        out += a * (np.cos(2 * np.pi * u / p) + np.cos(2 * np.pi * v / p))
    elif fabric == "fleece":
        out += 0.04 * _smooth_noise(rng, shape, (max(2, shape[0] // 3), max(2, shape[1] // 3)))
    # every fabric: a little fine grain and slow mottling
    out += rng.uniform(0.01, 0.035) * rng.standard_normal(shape).astype(np.float32)
    out += 0.025 * _smooth_noise(rng, shape, (5, 5))
    return out


def _base_colour(rng, fabric: str):
    name, rgb, _ = _choose(rng, DENIM if fabric == "denim" else PALETTE)
    rgb = np.clip(np.array(rgb, np.float32) + rng.uniform(-8, 8, 3), 0, 255) / 255.0
    return name, rgb.astype(np.float32)


def _second_colour(rng, first: np.ndarray) -> np.ndarray:
    """A colour that contrasts with ``first`` (lighter on dark, darker on light)."""
    for _ in range(8):
        _, rgb, _ = _choose(rng, PALETTE)
        rgb = np.array(rgb, np.float32) / 255.0
        if abs(rgb.mean() - first.mean()) > 0.22:
            return rgb
    return np.float32(1.0) - first


def _pattern_weight(rng, pattern: str, u, v, px):
    """(h, w) float32 in [0, 1]: where the second colour shows."""
    edge = 2.0  # px over which stripe edges blend
    if pattern == "striped":
        p = rng.uniform(0.025, 0.09)
        duty = rng.uniform(0.25, 0.55)
        coord = v if rng.random() < 0.8 else u
        phase = np.mod(coord / p, 1.0)
        dist = np.minimum(phase, 1.0 - phase) * p * px  # px to the stripe centre line
        return np.clip((duty * p * px / 2 - dist) / edge + 0.5, 0, 1)
    if pattern == "dotted":
        p = rng.uniform(0.03, 0.07)
        r = p * rng.uniform(0.15, 0.3)
        du = np.mod(u / p, 1.0) - 0.5
        dv = np.mod(v / p + 0.5 * (np.floor(u / p) % 2), 1.0) - 0.5
        dist = np.sqrt(du * du + dv * dv) * p * px
        return np.clip((r * px - dist) / edge + 0.5, 0, 1)
    if pattern == "plaid":
        p = rng.uniform(0.06, 0.14)
        w = rng.uniform(0.15, 0.35)

        def band(c):
            phase = np.mod(c / p, 1.0)
            dist = np.minimum(phase, 1.0 - phase) * p * px
            return np.clip((w * p * px / 2 - dist) / edge + 0.5, 0, 1)

        fine = band(u + p / 2) * band(v + p / 2)
        return np.clip(0.55 * band(u) + 0.55 * band(v) + 0.4 * fine, 0, 1)
    return None


def _point(points, origin, px):
    return np.round((np.asarray(points, np.float64).reshape(-1, 2) - origin) * px * SUBPIXEL)


class _Canvas:
    """cv2 drawing in pattern units on a uint8 RGB texture (anti-aliased, 1/8 px)."""

    def __init__(self, image: np.ndarray, origin: np.ndarray, px: float):
        self.image, self.origin, self.px = image, origin, px

    def _pts(self, points):
        return _point(points, self.origin, self.px).astype(np.int32)

    def line(self, points, colour, width_units: float, closed: bool = False):
        t = max(1, int(round(width_units * self.px)))
        cv2.polylines(self.image, [self._pts(points)], closed, _rgb(colour), t, cv2.LINE_AA,
                      SUBPIXEL_SHIFT)  # fmt: skip

    def dashed(self, points, colour, width_units: float, dash_units: float):
        points = np.asarray(points, np.float64)
        seg_len = np.linalg.norm(np.diff(points, axis=0), axis=1)
        total = seg_len.sum()
        if total <= 0:
            return
        n = max(2, int(total / dash_units))
        s = np.linspace(0, total, 2 * n + 1)
        arc = np.concatenate([[0], np.cumsum(seg_len)])
        xs = np.interp(s, arc, points[:, 0])
        ys = np.interp(s, arc, points[:, 1])
        pts = self._pts(np.column_stack([xs, ys]))
        t = max(1, int(round(width_units * self.px)))
        dashes = [pts[k : k + 2] for k in range(0, 2 * n, 2)]
        cv2.polylines(self.image, dashes, False, _rgb(colour), t, cv2.LINE_AA, SUBPIXEL_SHIFT)

    def fill(self, polygons, colour):
        cv2.fillPoly(self.image, [self._pts(p) for p in polygons], _rgb(colour), cv2.LINE_AA,
                     SUBPIXEL_SHIFT)  # fmt: skip

    def dot(self, centre, radius_units: float, colour):
        c = self._pts(centre)[0]
        r = max(1, int(round(radius_units * self.px * SUBPIXEL)))
        cv2.circle(self.image, (int(c[0]), int(c[1])), r, _rgb(colour), -1, cv2.LINE_AA,
                   SUBPIXEL_SHIFT)  # fmt: skip


def _rgb(colour) -> tuple[float, float, float]:
    c = np.clip(np.asarray(colour, np.float64) * 255.0, 0, 255)
    return (float(c[0]), float(c[1]), float(c[2]))


def _shade(colour, factor):
    return np.clip(np.asarray(colour, np.float32) * factor, 0, 1)


def _details(rng, canvas: _Canvas, garment: Garment, name: str, fabric: str, base, attributes):
    """Seams, trims, pockets, closures of the category, drawn on ``canvas``."""
    body, lm = garment.body, garment.landmarks
    dark, light = _shade(base, 0.72), _shade(base, 1.12) + 0.04
    thread = np.array(STITCH.get(fabric, (0, 0, 0)), np.float32) / 255.0
    if fabric not in STITCH:
        thread = _shade(base, 0.8 if base.mean() > 0.3 else 1.5)
    seam = 0.004
    upper = name not in ("Jeans", "Skirt")
    if upper:
        neck = body[outline_path(body, lm[0], lm[1])]
        band = rng.uniform(0.012, 0.03)
        canvas.line(neck, dark if rng.random() < 0.5 else light, 2 * band)
        canvas.line(neck, _shade(base, 0.6), seam)
        hem = body[outline_path(body, lm[6], lm[7])]
        hem_band = rng.uniform(0.02, 0.05) if "ribbed trim" in attributes else 0.0
        if hem_band:
            canvas.line(hem, _shade(base, 0.85), 2 * hem_band)
        inset = hem + np.array([0.0, -max(hem_band, 0.015)])
        canvas.dashed(inset, thread, seam, 0.008)
        for side in (0, 1):
            collar = lm[side]
            shoulder = garment.grips[side]
            canvas.line([collar, shoulder], _shade(base, 0.75), seam)  # shoulder seam
            if "sleeveless" not in attributes:
                cuff = outline_edge(body, lm[2 + side])
                armpit_index = int(np.argmin(np.linalg.norm(body - cuff[1], axis=1)))
                armpit = body[(armpit_index + (1 if side == 0 else -1)) % len(body)]
                canvas.line([shoulder, armpit], _shade(base, 0.72), seam)  # armhole seam
                width = rng.uniform(0.02, 0.05) if "ribbed trim" in attributes else 0.015
                canvas.line(cuff, _shade(base, 0.86), 2 * width)
    if name == "Hoodie" and garment.behind:
        # the hood: its lining shows where it is not behind the body (neck opening, folds),
        # and its double-layered front edge frames the neckline
        lining = np.zeros(canvas.image.shape[:2], np.uint8)
        cv2.fillPoly(lining, [canvas._pts(garment.behind[0])], 255, cv2.LINE_8, SUBPIXEL_SHIFT)
        cv2.fillPoly(lining, [canvas._pts(body)], 0, cv2.LINE_8, SUBPIXEL_SHIFT)
        canvas.image[lining > 0] = (_shade(base, 0.62) * 255).astype(np.uint8)
        neck = body[outline_path(body, lm[0], lm[1])]
        canvas.line(neck, _shade(base, 0.85), rng.uniform(0.05, 0.08))
        canvas.line(neck, _shade(base, 0.6), 0.006)
    if name == "Hoodie":
        pocket = garment.trims[0] if garment.trims else None
        if pocket is not None:
            canvas.fill([pocket], _shade(base, 0.97))
            canvas.line(pocket, _shade(base, 0.7), 0.005, closed=True)
        for x in (-0.035, 0.035):
            top = np.array([x, lm[0][1] + 0.06])
            end = top + np.array([rng.uniform(-0.02, 0.02), rng.uniform(0.12, 0.2)])
            cord = _shade(base, 1.3) if base.mean() < 0.5 else _shade(base, 0.55)
            canvas.line([top, end], cord, 0.008)
            canvas.dot(end, 0.008, cord * 0.8)
    if name == "Jacket":
        centre_top = np.array([0.0, min(lm[0][1], lm[1][1]) + 0.05])
        placket = np.array([centre_top, [0.0, 0.5]])
        if "zipper" in attributes:
            canvas.line(placket, _shade(base, 0.55), 0.012)
            canvas.line(placket, (0.62, 0.62, 0.6), 0.004)
            canvas.dot(centre_top + (0.008, 0.02), 0.01, (0.7, 0.7, 0.68))
        else:
            canvas.line(placket, _shade(base, 0.7), 0.004)
            canvas.dashed(placket + (0.012, 0), thread, 0.003, 0.008)
            ys = np.linspace(centre_top[1] + 0.04, 0.44, int(rng.integers(5, 8)))
            button = (0.9, 0.88, 0.82) if base.mean() < 0.4 else _shade(base, 0.5)
            for y in ys:
                canvas.dot((0.0, y), 0.011, button)
        if rng.random() < 0.7:  # chest pockets with flaps
            w, h = rng.uniform(0.08, 0.12), rng.uniform(0.08, 0.12)
            for x in (0.14, -0.14):
                box = np.array([[x - w / 2, -0.3], [x + w / 2, -0.3], [x + w / 2, -0.3 + h],
                                [x, -0.3 + h * 1.15], [x - w / 2, -0.3 + h]])  # fmt: skip
                canvas.line(box, _shade(base, 0.72), 0.004, closed=True)
                canvas.line(box[:2] + (0, 0.035), _shade(base, 0.65), 0.004)
                canvas.dashed(box[:3] + (0, 0.006), thread, 0.003, 0.008)
            attributes.add("pocket")
        collar_pts = np.array([lm[1] + (0.0, -0.005), (0.0, lm[1][1] + 0.1),
                               lm[0] + (0.0, -0.005)])  # fmt: skip
        canvas.line(collar_pts, _shade(base, 0.8), 0.03)
    if name == "Tee" and "pocket" in attributes:
        box = np.array([[0.08, -0.28], [0.2, -0.28], [0.2, -0.14], [0.14, -0.12], [0.08, -0.14]])
        canvas.line(box, _shade(base, 0.75), 0.004, closed=True)
    if name == "Jeans":
        _jeans_details(rng, canvas, garment, base, thread)
    if name == "Skirt":
        waist = body[outline_path(body, lm[4], lm[5])]
        canvas.line(waist, _shade(base, 0.85), 0.07)
        canvas.line(waist + (0, 0.035), _shade(base, 0.7), seam)
        if rng.random() < 0.4:  # pleats
            for t in np.linspace(-0.8, 0.8, int(rng.integers(5, 10))):
                a = (lm[4] + lm[5]) / 2 + t * (lm[4] - lm[5]) / 2 + (0, 0.04)
                b = (lm[6] + lm[7]) / 2 + t * (lm[6] - lm[7]) / 2
                canvas.line([a, b], _shade(base, 0.8), seam)
        canvas.dashed(body[outline_path(body, lm[6], lm[7])] + (0, -0.015), thread, 0.003, 0.008)
    if name == "Dress":
        canvas.line([lm[4], lm[5]], _shade(base, 0.75), seam * 1.5)


def _jeans_details(rng, canvas, garment, base, thread):
    body, lm = garment.body, garment.landmarks
    waist_l, waist_r = lm[4], lm[5]
    band = 0.045
    canvas.line([waist_r + (0, band / 2), waist_l + (0, band / 2)], _shade(base, 1.05), band)
    canvas.dashed([waist_r + (0, band), waist_l + (0, band)], thread, 0.003, 0.007)
    canvas.dashed([waist_r + (0, 0.006), waist_l + (0, 0.006)], thread, 0.003, 0.007)
    for t in (-0.8, -0.3, 0.3, 0.8):  # belt loops
        x = t * waist_l[0]
        canvas.line([(x, -0.5), (x, -0.5 + band + 0.012)], _shade(base, 1.12), 0.012)
    canvas.dot((0.0, -0.5 + band / 2), 0.012, (0.72, 0.7, 0.64))  # button
    crotch = body[int(np.argmax(np.where(np.abs(body[:, 0]) < 1e-9, body[:, 1], -9)))]
    fly = np.array([[0.0, -0.5 + band], [0.0, crotch[1] - 0.06], [0.035, crotch[1] - 0.03]])
    fly_stitch = np.array([[0.035, -0.5 + band], [0.035, crotch[1] - 0.07],
                           [0.0, crotch[1] - 0.02]])  # fmt: skip
    canvas.line(fly, _shade(base, 0.7), 0.004)
    canvas.dashed(fly_stitch, thread, 0.003, 0.007)
    for sign in (1, -1):  # front pockets and coin pocket
        start = np.array([sign * 0.08, -0.5 + band])
        end = np.array([sign * waist_l[0] * 1.02, -0.5 + 0.15])
        ctrl = np.array([sign * 0.1, -0.5 + 0.13])
        t = np.linspace(0, 1, 8)[:, None]
        curve = (1 - t) ** 2 * start + 2 * (1 - t) * t * ctrl + t**2 * end
        canvas.line(curve, _shade(base, 0.6), 0.005)
        canvas.dashed(curve + (sign * 0.008, 0.006), thread, 0.003, 0.007)
    if rng.random() < 0.7:
        coin = np.array([[0.1, -0.5 + band + 0.01], [0.16, -0.5 + band + 0.01],
                         [0.16, -0.5 + band + 0.06], [0.1, -0.5 + band + 0.06]])  # fmt: skip
        canvas.dashed(coin, thread, 0.003, 0.007)
    for side in (6, 7):  # leg hems and side seams
        hem = outline_edge(body, lm[side])
        canvas.line(hem, _shade(base, 0.82), 0.035)
        canvas.dashed(hem + (0, -0.02), thread, 0.003, 0.007)
    hip = body[1]
    for sign in (1, -1):
        side = np.array([[sign * hip[0], hip[1]], [sign * body[2][0], 0.49]])
        canvas.line(side - (sign * 0.006, 0), _shade(base, 0.7), 0.004)


def _print(rng, canvas: _Canvas, garment: Garment, base):
    """A chest graphic: a badge, a few bold shapes or lines of 'text'."""
    lm = garment.landmarks
    colour = _second_colour(rng, base)
    centre = np.array([0.0, min(lm[0][1], lm[1][1]) + rng.uniform(0.17, 0.3)])
    size = rng.uniform(0.1, 0.22)
    kind = rng.integers(3)
    if kind == 0:
        canvas.dot(centre, size / 2, colour)
        canvas.dot(centre, size / 3.2, base if rng.random() < 0.5 else _second_colour(rng, colour))
    elif kind == 1:
        for _ in range(int(rng.integers(2, 5))):
            offset = rng.uniform(-size / 2, size / 2, 2)
            w, h = rng.uniform(0.03, size / 1.5, 2)
            box = centre + offset + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
            canvas.fill([box], colour if rng.random() < 0.7 else _second_colour(rng, base))
    else:
        rows = int(rng.integers(1, 4))
        for r in range(rows):
            y = centre[1] - size / 3 + r * size / 3
            x, width = -size / 2, size * rng.uniform(0.6, 1.0)
            while x < -size / 2 + width:
                word = rng.uniform(0.02, 0.06)
                canvas.line([(x, y), (min(x + word, -size / 2 + width), y)], colour,
                            size / 6 / rows + 0.01)  # fmt: skip
                x += word + 0.015


def garment_texture(rng: np.random.Generator, drape: Drape, px_per_unit: float):
    """(texture (h, w, 4) float32, origin (2,) pattern units, attribute names) of a random
    look (colour, pattern, weave, details) for ``drape``'s garment; see the module docstring."""
    garment = drape.garment
    outline = np.concatenate([garment.body, *garment.behind])
    origin = outline.min(axis=0) - TEXTURE_MARGIN / px_per_unit
    extent = outline.max(axis=0) + TEXTURE_MARGIN / px_per_unit - origin
    width, height = (int(np.ceil(e * px_per_unit)) + 1 for e in extent)
    u = (origin[0] + np.arange(width, dtype=np.float32) / px_per_unit)[None, :]
    v = (origin[1] + np.arange(height, dtype=np.float32) / px_per_unit)[:, None]
    u, v = np.broadcast_to(u, (height, width)), np.broadcast_to(v, (height, width))
    colour_name, base = _base_colour(rng, drape.fabric)
    pattern = str(_choose(rng, PATTERNS[drape.name])[0])
    colour = np.empty((height, width, 3), np.float32)
    colour[:] = base
    weight = _pattern_weight(rng, pattern, u, v, px_per_unit)
    if weight is not None:
        colour = colour + weight[..., None] * (_second_colour(rng, base) - base)
    if base.std() < 0.03 and drape.fabric in ("knit", "jersey", "fleece") and rng.random() < 0.6:
        speckle = rng.standard_normal((height, width)).astype(np.float32)  # heather / melange
        colour = colour * (1.0 + rng.uniform(0.04, 0.1) * speckle[..., None])
    if drape.fabric == "denim":  # worn, lighter areas and vertical streaks
        wear = _smooth_noise(rng, (height, width), (4, 6))
        streak = _smooth_noise(rng, (height, width), (max(2, height // 12), max(2, width // 2)))
        colour = colour * (1.0 + 0.12 * wear + 0.05 * streak)[..., None]
    image = np.ascontiguousarray(cv2.convertScaleAbs(np.clip(colour, 0, 1), alpha=255.0))
    canvas = _Canvas(image, origin, px_per_unit)
    attributes = set(garment.attributes) | {f"{colour_name} colour"}
    attributes.add("solid" if pattern == "print" else pattern)
    if pattern == "print":
        _print(rng, canvas, garment, base)
    if drape.back_neck is not None:  # the back panel's inside, seen through the neckline
        canvas.fill([drape.back_neck], _shade(base, 0.8))
    _details(rng, canvas, garment, drape.name, drape.fabric, base, attributes)
    weave = _weave(rng, drape.fabric, u, v, px_per_unit)
    texture = np.dstack([image.astype(np.float32) * np.float32(1 / 255), weave])
    return texture, origin, attributes
