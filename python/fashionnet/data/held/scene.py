"""The robot-lab scene around a held garment: a light wall, a wooden table, two white robot
arms standing on it with grippers at the grasp points, soft shadows, and the camera's
white balance, defocus, noise and vignetting.

Images are float32 RGB in [0, 1], (H, W, 3), pixel centres at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

LOW = 4  # the wall's light and the shadows are computed at 1/LOW resolution
SHADE_STEPS = np.linspace(-1.0, 1.0, 65)  # cylinder shading lookup over across / radius
_NOISE: dict[tuple[int, int], np.ndarray] = {}


def noise(rng, height: int, width: int) -> np.ndarray:
    """(H, W) float32 unit Gaussian noise: a random window of a fixed bank twice the size
    (drawing fresh normals for every picture costs more than the rest of the camera)."""
    bank = _NOISE.get((height, width))
    if bank is None:
        bank = np.random.default_rng(0).standard_normal((2 * height, 2 * width), np.float32)
        _NOISE[(height, width)] = bank
    y, x = int(rng.integers(height)), int(rng.integers(width))
    window = bank[y : y + height, x : x + width]
    return window if rng.random() < 0.5 else window[::-1, ::-1]


def _smooth(rng, shape, cells) -> np.ndarray:
    coarse = rng.standard_normal((max(2, cells[0]), max(2, cells[1]))).astype(np.float32)
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def wall(rng, height: int, width: int, shadow: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) a light painted wall: tinted off-white, a smooth light falloff, maybe a
    corner or panel edge, a few screw holes; ``shadow`` (low_shape) multiplies its light."""
    level = rng.uniform(0.66, 0.9)
    tint = 1.0 + rng.uniform(-0.015, 0.015, 3)
    tint[2] += rng.uniform(-0.03, 0.02)
    low_h, low_w = low_shape(height, width)  # the light varies slowly
    ys = np.linspace(-1, 1, low_h, dtype=np.float32)[:, None]
    xs = np.linspace(-1, 1, low_w, dtype=np.float32)[None, :]
    gx, gy = rng.uniform(-0.12, 0.12), rng.uniform(-0.14, 0.06)
    cx, cy = rng.uniform(-0.6, 0.6), rng.uniform(-0.8, 0.2)
    light = 1.0 + gx * xs + gy * ys - rng.uniform(0.04, 0.14) * ((xs - cx) ** 2 + (ys - cy) ** 2)
    light = light + 0.012 * _smooth(rng, (low_h, low_w), (6, 8))
    if shadow is not None:
        light = light * shadow
    light = np.dstack([level * light * np.float32(t) for t in tint])
    image = cv2.resize(light, (width, height), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.35:  # a corner or panel edge: one side a little darker
        edge = int(rng.uniform(0.05, 0.95) * width)
        part = image[:, :edge] if rng.random() < 0.5 else image[:, edge:]
        part *= np.float32(rng.uniform(0.9, 0.97))
    if rng.random() < 0.3:  # blinds or a radiator at one side: faint vertical slats
        x0 = int(rng.uniform(0.85, 0.97) * width) if rng.random() < 0.5 else 0
        x1 = width if x0 else int(rng.uniform(0.03, 0.15) * width)
        period = max(2.0, rng.uniform(0.006, 0.012) * width)
        slats = 1.0 + 0.05 * np.cos(2 * np.pi * np.arange(x0, x1) / period).astype(np.float32)
        image[:, x0:x1] *= (slats * rng.uniform(0.92, 1.04))[None, :, None]
    for _ in range(int(rng.integers(0, 6))):
        x, y = rng.uniform(0, width), rng.uniform(0, height)
        r = max(1, int(round(height * 0.004)))
        cv2.circle(image, (int(x), int(y)), r, tuple(float(c) for c in image[int(y), int(x)] *
                   0.55), -1, cv2.LINE_AA)  # fmt: skip
    return image


def low_shape(height: int, width: int) -> tuple[int, int]:
    """(h, w) of the 1/LOW resolution light and shadow maps."""
    return max(2, -(-height // LOW)), max(2, -(-width // LOW))


def shadow(coverage_low: np.ndarray, offset, sigma: float, strength: float) -> np.ndarray:
    """(h, w) light factor of a soft shadow: ``coverage_low`` (1/LOW resolution) shifted by
    ``offset`` and blurred by ``sigma`` (both in full-resolution px), darkening by up to
    ``strength``."""
    h, w = coverage_low.shape
    m = np.float32([[1, 0, offset[0] / LOW], [0, 1, offset[1] / LOW]])
    moved = cv2.warpAffine(coverage_low, m, (w, h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT)  # fmt: skip
    blurred = cv2.GaussianBlur(moved, (0, 0), max(sigma / LOW, 0.3))
    return 1.0 - np.float32(strength) * blurred


def table(rng, height: int, width: int) -> np.ndarray:
    """(H, W, 3) a wooden table top seen from the front: planks with grain, joints."""
    base = np.array([rng.uniform(0.62, 0.8), rng.uniform(0.44, 0.58), rng.uniform(0.28, 0.4)],
                    np.float32) * rng.uniform(0.8, 1.05)  # fmt: skip
    ys = np.arange(height, dtype=np.float32)[:, None]
    xs = np.arange(width, dtype=np.float32)[None, :]
    warp = 6.0 * _smooth(rng, (height, width), (3, 5)) * (height / 40.0)
    frequency = rng.uniform(0.15, 0.35) * 40.0 / max(height, 1)
    grain = np.sin(2 * np.pi * frequency * (ys + warp + 0.02 * xs)) ** 8
    streaks = _smooth(rng, (height, width), (max(2, height // 3), max(2, width // 40)))
    light = 1.0 - 0.1 * grain + 0.05 * streaks + 0.04 * _smooth(rng, (height, width), (2, 4))
    image = light[..., None] * base
    for _ in range(int(rng.integers(0, 3))):  # joints between tables / planks
        x = int(rng.uniform(0.15, 0.85) * width)
        image[:, max(0, x - 1) : x + 1] *= 0.7
        image[:, x + 1 :] *= rng.uniform(0.9, 1.1)
    return np.clip(image, 0, 1)


@dataclass
class Light:
    """A key light (unit direction toward the light, camera frame: x right, y down, z out of
    the picture) plus ambient."""

    direction: np.ndarray
    ambient: float
    strength: float

    @classmethod
    def sample(cls, rng) -> Light:
        d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.8, -0.1), rng.uniform(0.7, 1.2)])
        ambient = float(rng.uniform(0.3, 0.45))  # ambient + key <= ~1: whites keep their folds
        return cls(d / np.linalg.norm(d), ambient, float(rng.uniform(0.82, 0.98) - ambient))


def capsule(image, mask, a, b, width, colour, light: Light) -> None:
    """Draw a shaded cylinder (axis a->b, diameter ``width`` px, round ends) onto ``image``
    (H, W, 3) in place and add its coverage to ``mask`` (H, W) float32."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    r = width / 2
    h, w = mask.shape
    x0 = int(max(0, np.floor(min(a[0], b[0]) - r - 1)))
    y0 = int(max(0, np.floor(min(a[1], b[1]) - r - 1)))
    x1 = int(min(w, np.ceil(max(a[0], b[0]) + r + 2)))
    y1 = int(min(h, np.ceil(max(a[1], b[1]) + r + 2)))
    if x1 <= x0 or y1 <= y0:
        return
    axis = b - a
    length = float(np.hypot(*axis))
    u = axis / length if length > 1e-9 else np.array([1.0, 0.0])
    n = np.array([-u[1], u[0]])
    dx = np.arange(x0, x1, dtype=np.float32)[None, :] - np.float32(a[0])
    dy = np.arange(y0, y1, dtype=np.float32)[:, None] - np.float32(a[1])
    along = dx * np.float32(u[0]) + dy * np.float32(u[1])
    across = dx * np.float32(n[0]) + dy * np.float32(n[1])
    beyond = np.maximum(along - np.float32(length), 0) + np.maximum(-along, 0)
    dist = np.sqrt(beyond * beyond + across * across)
    cover = np.minimum(np.maximum(np.float32(r + 0.5) - dist, 0), 1)
    # shade across the cylinder from a lookup over s = across / r in [-1, 1]
    lx, ly, lz = light.direction
    s = SHADE_STEPS
    lambert = np.clip(s * (n[0] * lx + n[1] * ly) + np.sqrt(1 - s * s) * lz, 0, 1)
    table = (light.ambient + light.strength * lambert + 0.12 * lambert**12).astype(np.float32)
    index = (across * np.float32(32 / max(r, 1e-6)) + np.float32(32.5)).astype(np.int32)
    shade = table[np.minimum(np.maximum(index, 0), 64)]
    roi = image[y0:y1, x0:x1]
    roi += cover[..., None] * (shade[..., None] * np.asarray(colour, np.float32) - roi)
    np.maximum(mask[y0:y1, x0:x1], cover, out=mask[y0:y1, x0:x1])


def disc(image, mask, centre, radius, colour, light: Light) -> None:
    """A shaded joint cap (sphere-like disc)."""
    capsule(image, mask, centre, np.asarray(centre) + 1e-3, 2 * radius, colour, light)


def _two_link(shoulder, wrist, l1, l2, outward: float) -> np.ndarray:
    """Elbow of a planar two-link arm from ``shoulder`` to ``wrist`` bending to the
    ``outward`` side (sign of x)."""
    d = wrist - shoulder
    dist = float(np.hypot(*d))
    dist = min(max(dist, abs(l1 - l2) + 1e-6), l1 + l2 - 1e-6)
    cos_a = np.clip((l1 * l1 + dist * dist - l2 * l2) / (2 * l1 * dist), -1, 1)
    angle = np.arccos(cos_a)
    base = np.arctan2(d[1], d[0])
    options = [shoulder + l1 * np.array([np.cos(base + s * angle), np.sin(base + s * angle)])
               for s in (1, -1)]  # fmt: skip
    return max(options, key=lambda e: outward * e[0])


def robot_arm(image, mask, rng, base_x, table_y, grip, approach, size, light, holding=True):
    """A white seven-axis arm (Franka-like) on the table at ``base_x`` whose gripper tips
    close on ``grip`` coming along the unit ``approach`` direction. Draws into ``image``,
    adds coverage to ``mask``; ``size`` is the picture height in px (of ``image``)."""
    white = np.array([0.93, 0.93, 0.92], np.float32) * rng.uniform(0.92, 1.02)
    grey = np.array([0.25, 0.26, 0.28], np.float32) * rng.uniform(0.8, 1.2)
    metal = np.array([0.7, 0.71, 0.73], np.float32)
    link = size * rng.uniform(0.075, 0.09)
    grip = np.asarray(grip, np.float64)
    approach = np.asarray(approach, np.float64) / np.linalg.norm(approach)
    finger = size * 0.04
    hand_len = size * rng.uniform(0.06, 0.08)
    palm = grip - approach * finger  # the hand's front face
    wrist = palm - approach * hand_len
    flange = wrist - approach * size * 0.06
    shoulder = np.array([base_x, table_y - size * rng.uniform(0.14, 0.22)])
    foot = np.array([base_x, table_y + size * 0.02])
    reach = float(np.hypot(*(flange - shoulder)))
    l1 = size * rng.uniform(0.28, 0.38)
    l2 = max(size * rng.uniform(0.26, 0.36), reach * 1.08 - l1)
    outward = 1.0 if base_x >= grip[0] else -1.0
    elbow = _two_link(shoulder, flange, l1, l2, outward)
    capsule(image, mask, foot, shoulder, link * 1.15, white, light)
    capsule(image, mask, foot + (0, -size * 0.01), foot + (0, -size * 0.025), link * 1.2,
            grey, light)  # fmt: skip
    capsule(image, mask, shoulder, elbow, link, white, light)
    capsule(image, mask, elbow, flange, link * 0.88, white, light)
    for joint, r in ((shoulder, 0.6), (elbow, 0.56)):  # joint housings: a dark rim
        disc(image, mask, joint, link * r, grey, light)
        disc(image, mask, joint, link * r * 0.82, white, light)
    capsule(image, mask, flange, wrist, link * 0.72, white, light)
    disc(image, mask, flange, link * 0.42, grey, light)
    capsule(image, mask, wrist, wrist + approach * size * 0.012, link * 0.8, metal, light)
    side = np.array([-approach[1], approach[0]])
    box = link * 0.55
    capsule(image, mask, wrist + side * box * 0.5, palm + side * box * 0.5, box, white, light)
    capsule(image, mask, wrist - side * box * 0.5, palm - side * box * 0.5, box, white, light)
    gap = size * (0.0 if holding else 0.02)  # closed on the cloth, or open
    tip = grip + approach * size * 0.004
    for s in (1, -1):
        capsule(image, mask, palm + s * side * gap, tip + s * side * gap, size * 0.017,
                grey * 1.4, light)  # fmt: skip


def camera(rng, image: np.ndarray, size: int) -> np.ndarray:
    """The camera's response to the scene's light: vignetting, sensor noise, defocus, white
    balance and tone curve; returns uint8 RGB (``image`` is overwritten)."""
    h, w = image.shape[:2]
    ys = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    xs = np.linspace(-4 / 3, 4 / 3, w, dtype=np.float32)[None, :]
    vignette = 1.0 - np.float32(rng.uniform(0.03, 0.15) / 2) * (xs * xs + ys * ys)
    image *= vignette[..., None]
    image += (np.float32(rng.uniform(0.004, 0.018)) * noise(rng, h, w))[..., None]
    np.maximum(image, 0, out=image)
    out = cv2.convertScaleAbs(image, alpha=255.0)  # saturates at 255
    sigma = rng.uniform(0.0, 0.9) * size / 256.0
    if sigma > 0.25:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    gains = np.array([rng.uniform(0.93, 1.07), 1.0, rng.uniform(0.92, 1.07)]) * rng.uniform(
        0.9, 1.12
    )
    gamma = rng.uniform(0.88, 1.12)
    level = np.arange(256)[:, None] / 255.0
    curve = np.clip(255.0 * np.clip(level * gains, 0, 1) ** gamma + 0.5, 0, 255)
    return cv2.LUT(out, curve.astype(np.uint8).reshape(1, 256, 3))
