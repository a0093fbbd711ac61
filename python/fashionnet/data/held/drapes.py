"""Drapes: a garment pattern meshed, held at its grasp points, draped, and rendered once into
a sprite (per-pixel pattern coordinates, normals, coverage) that many images then reuse.

A drape is seeded on its own (``make_drape(rng, name, scale)``), independent of the image
that shows it; ``fashionnet.data.held.compose`` textures, lights and places it in a scene.
Sprite pixels: centres at integer coordinates; the sprite's (x, y) = the draped cloth's
(x, y) * scale + offset (an orthographic view of the cloth after a small yaw and pitch).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..garments import Garment, make_garment
from ..labels import CATEGORY_INDEX, LOWER, SLOTS_BY_TYPE, category_type
from .cloth import DrapeParams, PatternMesh, drape, inside_any, mesh_pattern, vertex_normals
from .raster import interpolate, rasterize

MESH_SPACING = 1.0 / 30.0  # pattern units (garment height 1)
SLEEVE_JOINT = 0.1  # pattern units around an armpit stiffened with the sleeve
SEE_RADIUS = 2.0  # px: a landmark is visible when the cloth within this of it shows there
SUPERSAMPLE = 2  # sprite coverage is the mean of SUPERSAMPLE^2 samples per pixel
SPRITE_MARGIN = 3  # px around the draped cloth
#: Garment height in metres (the pattern is 1 unit tall; sets its size in the picture).
GARMENT_METRES = {"Tee": 0.72, "Tank": 0.68, "Sweater": 0.68, "Hoodie": 0.7, "Jacket": 0.74,
                  "Jeans": 1.02, "Skirt": 0.9, "Dress": 1.0}  # fmt: skip
#: How a garment is held: (grasp kind, probability) per clothes type. Two-arm holds at the
#: shoulders / waistband dominate (the robot lab's setting); the others add variety.
GRASPS = {
    1: (("shoulders", 0.7), ("hem", 0.08), ("one shoulder", 0.08), ("sleeves", 0.07),
        ("hem corner", 0.07)),
    2: (("waist", 0.72), ("hem", 0.12), ("one waist", 0.08), ("one hem", 0.08)),
    3: (("shoulders", 0.75), ("hem", 0.1), ("one shoulder", 0.08), ("hem corner", 0.07)),
}  # fmt: skip
#: Fabric of each category: (name, probability); the fabric sets bending stiffness here and
#: the weave in ``fabric``.
FABRICS = {
    "Tee": (("jersey", 0.8), ("rib", 0.1), ("woven", 0.1)),
    "Tank": (("jersey", 0.6), ("rib", 0.4)),
    "Sweater": (("knit", 0.6), ("rib", 0.15), ("fleece", 0.15), ("jersey", 0.1)),
    "Hoodie": (("fleece", 0.75), ("jersey", 0.25)),
    "Jacket": (("denim", 0.35), ("woven", 0.35), ("fleece", 0.15), ("nylon", 0.15)),
    "Jeans": (("denim", 0.85), ("woven", 0.15)),
    "Skirt": (("woven", 0.45), ("denim", 0.2), ("jersey", 0.2), ("knit", 0.15)),
    "Dress": (("jersey", 0.5), ("woven", 0.5)),
}
BEND_STIFFNESS = {"jersey": (0.02, 0.06), "rib": (0.03, 0.08), "knit": (0.05, 0.12),
                  "fleece": (0.08, 0.16), "woven": (0.08, 0.2), "denim": (0.15, 0.35),
                  "nylon": (0.05, 0.12)}  # fmt: skip


@dataclass
class Drape:
    """A draped garment rendered into a sprite; see the module docstring for the frames."""

    name: str  # DeepFashion category
    grasp: str  # grasp kind (GRASPS)
    fabric: str  # FABRICS
    garment: Garment  # the flat pattern (outline, landmarks, details) in pattern units
    scale: float  # sprite px per pattern unit
    alpha: np.ndarray  # (h, w) float32 coverage in [0, 1]
    uv: np.ndarray  # (h, w, 2) float32 pattern coordinates of the visible cloth
    normal: np.ndarray  # (h, w, 3) float32 unit normals facing the camera (n_z >= 0)
    inside: np.ndarray  # (h, w) bool: the cloth's back (inside) faces the camera
    cavity: np.ndarray  # (h, w) float32 in [0, 1]: 1 open, less in folds and under layers
    slots: tuple[int, ...]  # landmark slots of the clothes type (SLOTS_BY_TYPE)
    landmarks: np.ndarray  # (8, 2) sprite px; other slots hold 0
    self_visible: np.ndarray  # (8,) bool: not hidden by the cloth itself (own slots only)
    grips: np.ndarray  # (G, 2) sprite px of the grasped points (G = 1 or 2)
    back_neck: np.ndarray | None  # pattern polygon where the back panel shows in the neckline

    @property
    def shape(self) -> tuple[int, int]:
        return self.alpha.shape


def outline_path(body: np.ndarray, a, b) -> np.ndarray:
    """Indices of the outline ``body`` from its vertex nearest ``a`` to the one nearest ``b``
    the short way round."""
    ia = int(np.argmin(np.linalg.norm(body - a, axis=1)))
    ib = int(np.argmin(np.linalg.norm(body - b, axis=1)))
    n = len(body)
    forward = np.array([(ia + k) % n for k in range((ib - ia) % n + 1)])
    backward = np.array([(ia - k) % n for k in range((ia - ib) % n + 1)])
    length = [np.linalg.norm(np.diff(body[p], axis=0), axis=1).sum() for p in (forward, backward)]
    return forward if length[0] <= length[1] else backward


def outline_edge(body: np.ndarray, point) -> np.ndarray:
    """(2, 2) the outline segment that contains ``point`` (e.g. a sleeve's cuff)."""
    a, b = body, np.roll(body, -1, axis=0)
    seg = b - a
    t = np.clip(((point - a) * seg).sum(1) / np.maximum((seg**2).sum(1), 1e-18), 0, 1)
    k = int(np.argmin(np.linalg.norm(a + t[:, None] * seg - point, axis=1)))
    return np.array([a[k], b[k]])


def with_back_neckline(rng, garment: Garment) -> tuple[np.ndarray, np.ndarray]:
    """(outline, back_neck): the body outline with its neckline replaced by the back panel's
    shallow one (a held top shows its back through the front neckline), and the polygon
    between the two necklines."""
    body = garment.body
    path = outline_path(body, garment.landmarks[0], garment.landmarks[1])
    a, b = body[path[0]], body[path[-1]]
    t = np.linspace(0.0, 1.0, 9)[1:-1, None]
    depth = rng.uniform(0.008, 0.025)
    back = a + t * (b - a) + np.array([0.0, 1.0]) * depth * 4 * t * (1 - t)
    inner = set(path[1:-1].tolist())
    keep = [i for i in range(len(body)) if i not in inner]
    # rebuild the outline with the back curve where the front neckline was
    start = keep.index(int(path[0]))
    order = keep[start:] + keep[:start]  # begins at path[0]
    if order[1] == int(path[-1]):
        outline = np.concatenate([body[order[:1]], back, body[order[1:]]])
    else:
        outline = np.concatenate([body[order], back[::-1]])
    return outline, np.concatenate([body[path], back[::-1]])


def _sleeves(garment: Garment, mesh: PatternMesh) -> np.ndarray:
    """(V,) 1.0 on the sleeves (beyond the armpits, above them) and 0 elsewhere."""
    out = np.zeros(mesh.n_vertices)
    if "sleeveless" in garment.attributes or not garment.landmarks[2].any():
        return out
    body = garment.body
    for side in (0, 1):
        cuff = outline_edge(body, garment.landmarks[2 + side])
        k = int(np.argmin(np.linalg.norm(body - cuff[1], axis=1)))
        armpit = body[(k + (1 if side == 0 else -1)) % len(body)]
        x, y = mesh.rest[:, 0], mesh.rest[:, 1]
        on_side = x * np.sign(armpit[0]) > abs(armpit[0]) - 0.01
        near = np.hypot(x - armpit[0], y - armpit[1]) < SLEEVE_JOINT
        out[(on_side & (y < armpit[1] + 0.01)) | near] = 1.0
    return out


def _choose(rng, options) -> str:
    names = [n for n, _ in options]
    p = np.array([w for _, w in options], dtype=np.float64)
    return str(names[int(rng.choice(len(names), p=p / p.sum()))])


def _grasp_points(rng, garment: Garment, grasp: str) -> np.ndarray:
    """(G, 2) pattern points held by the grippers."""
    lm = garment.landmarks
    side = int(rng.integers(2))
    if grasp == "shoulders":  # on the shoulder seams, between collar and shoulder point
        t = rng.uniform(0.35, 0.8)
        return lm[[0, 1]] + t * (garment.grips - lm[[0, 1]])
    if grasp == "waist":
        return garment.grips.copy()
    if grasp == "hem":
        return lm[[6, 7]].copy()
    if grasp == "sleeves":
        return lm[[2, 3]].copy()
    if grasp == "one shoulder":
        t = rng.uniform(0.35, 0.8)
        return lm[[side]] + t * (garment.grips[[side]] - lm[[side]])
    if grasp == "one waist":
        return garment.grips[[side]].copy()
    if grasp in ("hem corner", "one hem"):
        return lm[[6 + side]].copy()
    raise ValueError(f"unknown grasp {grasp!r}")


def _hold(rng, mesh: PatternMesh, flat: np.ndarray, grasp_vertices: np.ndarray):
    """(start (V, 3), pins (P,), targets (P, 3), groups) for the grasped vertices: the flat
    cloth ``flat`` (V, 3) turned so the grasps are on top (centred on them) and rippled, its
    grasps moved together (two) and levelled."""
    rest = mesh.rest
    centre = rest.mean(axis=0)
    g = rest[grasp_vertices]
    if len(g) == 2:
        d = g[1] - g[0]
        angle = -np.arctan2(d[1], d[0])
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        if ((centre - g.mean(axis=0)) @ rot.T)[1] < 0:
            rot = -rot
    else:
        d = centre - g[0]
        angle = np.arctan2(d[0], d[1])  # turn d onto +y
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    turned = (flat[:, :2] - g.mean(axis=0)) @ rot.T
    width = max(np.ptp(turned[:, 0]), 1e-6)
    phase = rng.uniform(0, 2 * np.pi, 3)
    waves = rng.uniform(2.0, 6.0, 3) * np.pi / width
    ripple = sum(np.sin(waves[k] * turned[:, 0] + phase[k] + 0.3 * k * turned[:, 1])
                 for k in range(3))  # fmt: skip
    z = flat[:, 2] + ripple * rng.uniform(0.004, 0.012) + rng.uniform(-0.02, 0.02) * turned[:, 1]
    start = np.column_stack([turned, z])
    radius = rng.uniform(0.028, 0.05)
    pins, groups, targets = [], [], []
    squeeze = rng.uniform(0.8, 1.0) if len(g) == 2 else 1.0
    lift = rng.uniform(-0.03, 0.03)
    for k, vertex in enumerate(grasp_vertices):
        near = np.flatnonzero(np.linalg.norm(rest - rest[vertex], axis=1) < radius)
        near = np.concatenate([[vertex], near[near != vertex]])
        groups.append(np.arange(len(pins), len(pins) + len(near)))
        pins.extend(int(v) for v in near)
        shift = np.zeros(3)
        if len(g) == 2:
            shift[0] = -start[vertex, 0] * (1.0 - squeeze)
            shift[1] = (lift if k else -lift) - start[vertex, 1]
            shift[2] = rng.uniform(-0.02, 0.02)
        targets.extend(start[near] + shift)
    return start, np.array(pins), np.array(targets), groups


def _fold_hood(flat: np.ndarray, mesh: PatternMesh, body: np.ndarray) -> np.ndarray:
    """Fold the hood (the pattern above the body's top edge) down behind the body."""
    out = flat.copy()
    top = body[:, 1].min()
    hood = ~inside_any(mesh.rest, [body]) & (mesh.rest[:, 1] < top)
    rise = top - mesh.rest[hood, 1]
    out[hood, 1] = top + 0.95 * rise
    out[hood, 2] = -0.03 - 0.3 * rise
    return out


def make_drape(
    rng: np.random.Generator, name: str, scale: float, params: DrapeParams | None = None
) -> Drape:
    """A random ``name`` garment held, draped and rendered at ``scale`` sprite px per unit."""
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    garment = make_garment(rng, name)
    kind = category_type(CATEGORY_INDEX[name])
    slots = list(SLOTS_BY_TYPE[kind])
    grasp = _choose(rng, GRASPS[kind])
    if grasp == "sleeves" and "long sleeve" not in garment.attributes:
        grasp = "shoulders"
    fabric = _choose(rng, FABRICS[name])
    held = _grasp_points(rng, garment, grasp)
    outline, back_neck = garment.body, None
    if kind != LOWER and not garment.behind:
        outline, back_neck = with_back_neckline(rng, garment)
    polygons = [outline, *garment.behind]
    anchors = np.concatenate([garment.landmarks[slots], held])
    mesh, index = mesh_pattern(polygons, MESH_SPACING, anchors)
    landmark_vertices = np.zeros(8, dtype=np.int64)
    landmark_vertices[slots] = index[: len(slots)]
    grasp_vertices = index[len(slots) :]
    flat = np.column_stack([mesh.rest, np.zeros(mesh.n_vertices)])
    if garment.behind:
        flat = _fold_hood(flat, mesh, garment.body)
    start, pins, targets, groups = _hold(rng, mesh, flat, grasp_vertices)
    lo, hi = BEND_STIFFNESS[fabric]
    params = params or DrapeParams(bend=float(rng.uniform(lo, hi)))
    stiff = _sleeves(garment, mesh) * rng.uniform(0.3, 0.8)
    x = drape(mesh, start, pins, targets, groups, params, stiff)
    return render_sprite(rng, x, mesh, garment, name, grasp, fabric, scale, landmark_vertices,
                         slots, grasp_vertices, back_neck)  # fmt: skip


def render_sprite(rng, x, mesh, garment, name, grasp, fabric, scale, landmark_vertices, slots,
                  grasp_vertices, back_neck=None) -> Drape:  # fmt: skip
    """Turn the draped cloth about the vertical to face the camera (the normal of its best-fit
    plane onto +z, its front toward the camera), then by a small random yaw and pitch, and
    rasterise it into a sprite."""
    centred = x - x.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    facing = vectors[:, 0]
    if facing @ vertex_normals(x, mesh.triangles).sum(axis=0) < 0:
        facing = -facing
    yaw = -np.arctan2(facing[0], facing[2]) + np.deg2rad(rng.uniform(-12, 12))
    pitch = np.deg2rad(rng.uniform(-5, 5))
    pivot = x[grasp_vertices].mean(axis=0)
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c, s = np.cos(pitch), np.sin(pitch)
    turn = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ turn
    x = (x - pivot) @ turn.T
    normals = vertex_normals(x, mesh.triangles)
    lo = x[:, :2].min(axis=0) * scale - SPRITE_MARGIN
    hi = x[:, :2].max(axis=0) * scale + SPRITE_MARGIN
    offset = -np.floor(lo)
    width, height = (int(v) for v in np.ceil(hi + offset) + 1)
    points = x[:, :2] * scale + offset
    f = SUPERSAMPLE
    face, weights = rasterize(f * (points + 0.5) - 0.5, x[:, 2], mesh.triangles, f * height,
                              f * width)  # fmt: skip
    depth = np.where(face >= 0, interpolate(face, weights, mesh.triangles, x[:, 2])[..., 0],
                     -np.inf)  # fmt: skip
    # per pixel, the nearest of its f * f samples carries the attributes
    blocks = depth.reshape(height, f, width, f).transpose(0, 2, 1, 3).reshape(height, width, -1)
    pick = blocks.argmax(axis=2)
    row = np.arange(height)[:, None] * f + pick // f
    col = np.arange(width)[None, :] * f + pick % f
    values = np.column_stack([mesh.rest, normals, x[:, 2]])
    chosen = interpolate(face[row, col], weights[row, col], mesh.triangles, values)
    covered = (face >= 0).reshape(height, f, width, f).mean(axis=(1, 3))
    uv = chosen[..., :2].astype(np.float32)
    normal = chosen[..., 2:5]
    inside = normal[..., 2] < 0
    normal = normal * np.where(inside, -1.0, 1.0)[..., None]
    normal /= np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-12)
    z = np.where(covered > 0, chosen[..., 5], np.nan)
    cavity = _cavity(z, scale)
    landmarks = np.zeros((8, 2))
    landmarks[slots] = points[landmark_vertices[slots]]
    self_visible = np.zeros(8, dtype=bool)
    for slot in slots:
        vertex = landmark_vertices[slot]
        self_visible[slot] = _sees(landmarks[slot], mesh.rest[vertex], x[vertex, 2], uv, z,
                                   covered, scale, mesh.spacing)  # fmt: skip
    grips = points[grasp_vertices]
    return Drape(name=name, grasp=grasp, fabric=fabric, garment=garment, scale=float(scale),
                 alpha=covered.astype(np.float32), uv=uv, normal=normal.astype(np.float32),
                 inside=inside & (covered > 0), cavity=cavity, slots=tuple(slots),
                 landmarks=landmarks,
                 self_visible=self_visible, grips=grips, back_neck=back_neck)  # fmt: skip


def _cavity(z: np.ndarray, scale: float) -> np.ndarray:
    """(h, w) float32 in [0, 1]: darker where the cloth lies below its surroundings (fold
    valleys, layers under a fold's edge); 1 on open cloth."""
    known = np.isfinite(z)
    filled = np.where(known, z, np.nanmin(z) if known.any() else 0.0).astype(np.float32)
    sigma = 0.03 * scale
    around = cv2.GaussianBlur(filled, (0, 0), sigma)
    near = cv2.dilate(filled, np.ones((3, 3), np.uint8), iterations=max(1, int(sigma / 2)))
    near = cv2.GaussianBlur(near, (0, 0), sigma)
    below = np.maximum(around - filled, 0) + 0.5 * np.maximum(near - filled, 0)
    cavity = 1.0 - np.clip(below / 0.05, 0.0, 1.0) * 0.6
    return np.where(known, cavity, 1.0).astype(np.float32)


def _sees(point, rest_point, depth, uv, z, covered, scale, spacing) -> bool:
    """Whether the cloth at a landmark (sprite ``point``, pattern ``rest_point``, ``depth``)
    shows: True unless every pixel within SEE_RADIUS px of it shows another layer of cloth
    in front of it (nearer the camera by more than half a mesh spacing, and more than
    SEE_RADIUS px away on the flat garment). A landmark on the silhouette with nothing in
    front of it is visible."""
    h, w = covered.shape
    r = SEE_RADIUS
    x0, y0 = int(np.floor(point[0] - r)), int(np.floor(point[1] - r))
    span = int(np.ceil(2 * r)) + 2
    ys, xs = np.mgrid[max(y0, 0) : min(y0 + span, h), max(x0, 0) : min(x0 + span, w)]
    near = (xs - point[0]) ** 2 + (ys - point[1]) ** 2 <= r * r
    ys, xs = ys[near], xs[near]
    hit = covered[ys, xs] > 0
    if not hit.all():
        return True  # nothing in front somewhere near: the landmark is on the silhouette
    own = np.linalg.norm(uv[ys, xs] - rest_point, axis=1) * scale < r
    behind = z[ys, xs] <= depth + 0.5 * spacing
    return bool((own | behind).any())
