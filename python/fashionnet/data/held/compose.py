"""One picture of a held garment: a drape textured, lit and placed in the robot-lab scene.

Pictures are 4:3 (height ``size``, width round(4 * size / 3)). The sprite is mapped into the
picture by a homography (placement, scale, a small roll and perspective, optionally a
mirror), so its landmarks map exactly with it. Visibility codes follow what the picture
shows: 2 outside the frame, 1 hidden by the cloth itself (the drape's z-buffer) or by a
robot arm (its drawn coverage > 0.5 at the landmark), else 0. The bbox is the extent of the
garment's coverage (> 0.25, including the parts behind the grippers), clipped to the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..labels import LEFT_RIGHT_PAIRS, VIS_CUT_OFF, VIS_OCCLUDED, VIS_VISIBLE
from . import scene
from .drapes import GARMENT_METRES, Drape
from .fabric import garment_texture

ASPECT = 4.0 / 3.0
BASE_SCENE_METRES = 1.25  # picture height at the garment, in metres, of a drape's sprite
ARM_OCCLUDES = 0.5  # arm coverage above which a landmark counts as hidden
BBOX_COVERAGE = 0.25  # garment coverage above which a pixel is in the bbox (thin edge-on
# folds cover less than half a pixel; anti-aliased rims less than a quarter)


def frame_shape(size: int) -> tuple[int, int]:
    """(height, width) of a held picture of ``size`` px height."""
    return size, int(round(size * ASPECT))


def sprite_scale(name: str, size: int) -> float:
    """Sprite px per pattern unit of a ``name`` drape for pictures ``size`` px high."""
    return size / BASE_SCENE_METRES * GARMENT_METRES[name]


@dataclass
class HeldPicture:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    landmarks: np.ndarray  # (8, 2) px
    codes: np.ndarray  # (8,) DeepFashion visibility codes; 2 for slots the type lacks
    bbox: np.ndarray  # (4,) x1, y1, x2, y2 px
    attributes: set[str]
    garment_alpha: np.ndarray  # (H, W) float32 garment coverage (before the arms)
    arm_alpha: np.ndarray  # (H, W) float32 arm coverage
    mirrored: bool  # the drape was mirrored (its left/right slots swapped)


def _homography(rng, drape: Drape, size: int, mirror: bool):
    """3x3 sprite -> picture map."""
    height, width = frame_shape(size)
    metres = rng.uniform(1.0, 1.4)
    k = BASE_SCENE_METRES / metres
    pivot = drape.grips.mean(axis=0)
    top = rng.uniform(0.1, 0.26) * height
    centre_x = width / 2 + rng.uniform(-0.07, 0.07) * width
    roll = np.deg2rad(rng.uniform(-3, 3))
    c, s = np.cos(roll), np.sin(roll)
    h, w = drape.shape
    extent = max(h, w)
    perspective = np.array([[1, 0, 0], [0, 1, 0],
                            [rng.uniform(-0.12, 0.12) / extent, rng.uniform(-0.12, 0.12) / extent,
                             1]])  # fmt: skip
    flip = np.diag([-1.0 if mirror else 1.0, 1.0, 1.0])
    to_pivot = np.array([[1, 0, -pivot[0]], [0, 1, -pivot[1]], [0, 0, 1]])
    place = np.array([[k * c, -k * s, centre_x], [k * s, k * c, top], [0, 0, 1]])
    return place @ perspective @ flip @ to_pivot


def _apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.column_stack([points, np.ones(len(points))]) @ matrix.T
    return p[:, :2] / p[:, 2:3]


def _shade(drape: Drape, rgb: np.ndarray, weave: np.ndarray, light: scene.Light):
    """(h, w, 3) lit cloth colour."""
    lambert = np.clip(drape.normal @ light.direction.astype(np.float32), 0, 1)
    shade = (light.ambient + light.strength * lambert) * drape.cavity * weave
    shade = np.where(drape.inside, shade * np.float32(0.78), shade)
    lit = rgb * shade[..., None]
    if drape.fabric == "nylon":
        half = light.direction + np.array([0, 0, 1.0])
        half = (half / np.linalg.norm(half)).astype(np.float32)
        sheen = np.clip(drape.normal @ half, 0, 1) ** 24
        lit = lit + (0.25 * sheen)[..., None]
    return lit


def compose(
    rng: np.random.Generator,
    drape: Drape,
    size: int,
    texture=None,
    *,
    effects: bool = True,
) -> HeldPicture:
    """A picture of ``drape`` (see the module docstring).

    ``texture`` = (texture (h, w, 4) float32, origin (2,), attributes) replaces the random
    look (e.g. a flat texture with marks, in tests); ``effects=False`` skips the camera
    (white balance, vignetting, defocus, noise, JPEG) for exact checks.
    """
    height, width = frame_shape(size)
    mirror = bool(rng.random() < 0.5)
    matrix = _homography(rng, drape, size, mirror)
    px = drape.scale
    tex, origin, attributes = texture if texture is not None else garment_texture(rng, drape, px)
    map_x = (drape.uv[..., 0] - np.float32(origin[0])) * np.float32(px)
    map_y = (drape.uv[..., 1] - np.float32(origin[1])) * np.float32(px)
    sampled = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    light = scene.Light.sample(rng)
    if mirror:
        light_for_cloth = scene.Light(light.direction * np.array([-1, 1, 1]), light.ambient,
                                      light.strength)  # fmt: skip
    else:
        light_for_cloth = light
    lit = _shade(drape, sampled[..., :3], sampled[..., 3], light_for_cloth)
    alpha = drape.alpha
    sprite = np.dstack([lit * alpha[..., None], alpha]).astype(np.float32)
    # warp into the picture region the sprite covers
    h, w = drape.shape
    corners = _apply(matrix, np.array([[-1, -1], [w, -1], [w, h], [-1, h]], np.float64))
    x0, y0 = np.maximum(np.floor(corners.min(axis=0)), 0).astype(int)
    x1 = int(min(np.ceil(corners[:, 0].max()) + 1, width))
    y1 = int(min(np.ceil(corners[:, 1].max()) + 1, height))
    garment_alpha = np.zeros((height, width), np.float32)
    garment_rgb = np.zeros((height, width, 3), np.float32)
    if x1 > x0 and y1 > y0:
        shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], np.float64)
        warped = cv2.warpPerspective(
            sprite,
            shift @ matrix,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
        )
        garment_rgb[y0:y1, x0:x1] = warped[..., :3]
        garment_alpha[y0:y1, x0:x1] = np.clip(warped[..., 3], 0, 1)
    landmarks = _apply(matrix, drape.landmarks)
    self_visible = drape.self_visible.copy()
    if mirror:
        for a, b in LEFT_RIGHT_PAIRS:
            landmarks[[a, b]] = landmarks[[b, a]]
            self_visible[[a, b]] = self_visible[[b, a]]
    grips = _apply(matrix, drape.grips)

    # scene: wall, table, robot bases; arms drawn at half resolution (smooth, large shapes)
    table_y = int(rng.uniform(0.76, 0.9) * height)
    low = (height + 1) // 2, (width + 1) // 2
    arms = np.zeros((*low, 3), np.float32)
    arm_alpha = np.zeros(low, np.float32)
    centre_x = float(np.mean(grips[:, 0]))
    holds, bases = [], []
    for grip in grips:
        side = np.sign(grip[0] - centre_x) if len(grips) == 2 else 0.0
        side = side or (1.0 if grip[0] >= width / 2 else -1.0)
        holds.append((grip, side, True))
    if len(grips) == 1:  # the free arm waits beside the garment
        side = -holds[0][1]
        spare = np.array([centre_x + side * rng.uniform(0.2, 0.3) * width,
                          rng.uniform(0.3, 0.55) * height])  # fmt: skip
        holds.append((spare, side, False))
    for grip, side, holding in holds:
        base_x = centre_x + side * rng.uniform(0.28, 0.42) * width
        dip = np.deg2rad(rng.uniform(-10, 70) if holding else rng.uniform(30, 90))
        approach = np.array([-side * np.cos(dip), np.sin(dip)])
        bases.append(base_x)
        scene.robot_arm(arms, arm_alpha, rng, (base_x - 0.5) / 2, (table_y + 0.04 * height - 0.5)
                        / 2, (grip - 0.5) / 2, approach, height / 2, light, holding)  # fmt: skip
    # soft shadows of garment and arms on the wall (computed at low resolution)
    low_h, low_w = scene.low_shape(height, width)
    cover = np.maximum(
        cv2.resize(garment_alpha, (low_w, low_h), interpolation=cv2.INTER_AREA),
        cv2.resize(arm_alpha, (low_w, low_h), interpolation=cv2.INTER_AREA),
    )
    offset = -light.direction[:2] / max(light.direction[2], 0.3) * rng.uniform(0.02, 0.05)
    shadow = scene.shadow(cover, offset * height, rng.uniform(0.012, 0.03) * height,
                          rng.uniform(0.12, 0.3))  # fmt: skip
    background = scene.wall(rng, height, width, shadow)
    background[table_y:] = scene.table(rng, height - table_y, width)
    background[max(0, table_y - 1) : table_y + 1] *= np.float32(0.8)
    for base_x in bases:
        cv2.ellipse(background, (int(base_x), int(table_y + 0.05 * height)),
                    (int(0.12 * height), int(0.025 * height)), 0, 0, 360,
                    (0.22, 0.22, 0.24), -1, cv2.LINE_AA)  # fmt: skip
    arms = cv2.resize(arms, (width, height), interpolation=cv2.INTER_LINEAR)
    arm_alpha = cv2.resize(arm_alpha, (width, height), interpolation=cv2.INTER_LINEAR)
    if x1 > x0 and y1 > y0:
        roi = background[y0:y1, x0:x1]
        roi *= 1.0 - garment_alpha[y0:y1, x0:x1, None]
        roi += garment_rgb[y0:y1, x0:x1]
    image = background
    image *= 1.0 - arm_alpha[..., None]
    image += arms
    if effects:
        picture = scene.camera(rng, image, size)
        if rng.random() < 0.5:
            quality = int(rng.integers(55, 90))
            ok, buffer = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, quality])
            picture = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    else:
        picture = cv2.convertScaleAbs(np.clip(image, 0, 1), alpha=255.0)

    codes = np.full(8, VIS_CUT_OFF, dtype=np.int64)
    for slot in drape.slots:
        x, y = landmarks[slot]
        if not (0 <= x <= width - 1 and 0 <= y <= height - 1):
            continue
        covered = arm_alpha[int(round(y)), int(round(x))] > ARM_OCCLUDES
        codes[slot] = VIS_VISIBLE if self_visible[slot] and not covered else VIS_OCCLUDED
    mask = (garment_alpha > BBOX_COVERAGE).astype(np.uint8)
    bx, by, bw, bh = cv2.boundingRect(mask)
    bbox = np.array([bx, by, bx + max(bw, 1) - 1, by + max(bh, 1) - 1], dtype=np.float64)
    return HeldPicture(picture, landmarks, codes, bbox, attributes, garment_alpha, arm_alpha,
                       mirror)  # fmt: skip
