"""Garment patterns of the synthetic data: the outline, landmarks and attributes of one drawn
garment in the canonical frame (garment height 1, centred at 0, +x = the wearer's left, i.e. the
image right for a front view, as in DeepFashion and the in-lab set).

Shared by the flat styles (``fashionnet.data.synthetic``) and the draped one
(``fashionnet.data.held``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CATEGORIES = ("Tee", "Tank", "Sweater", "Hoodie", "Jacket", "Jeans", "Skirt", "Dress")


@dataclass
class Garment:
    """A garment in the canonical frame: polygons to draw and its 8 landmark slots."""

    body: np.ndarray  # (N, 2) outline, filled with the texture
    landmarks: np.ndarray  # (8, 2); rows outside SLOTS_BY_TYPE[kind] are unused
    grips: np.ndarray  # (2, 2) points a robot holds (shoulders or waist corners)
    trims: list[np.ndarray] = field(default_factory=list)  # filled with a darker shade
    behind: list[np.ndarray] = field(default_factory=list)  # drawn before the body (hood)
    lines: list[np.ndarray] = field(default_factory=list)  # open polylines (zip, seams)
    dots: list[np.ndarray] = field(default_factory=list)  # buttons
    attributes: set[str] = field(default_factory=set)


def _mirror(points) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) * np.array([-1.0, 1.0])


def _bezier(p0, control, p1, n: int = 8) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * np.asarray(p0) + 2 * (1 - t) * t * np.asarray(control) + t**2 * p1


def _symmetric(left: list, neck: np.ndarray) -> np.ndarray:
    """Closed outline from the left half (collar -> ... -> hem), its mirror and the neckline."""
    left = np.asarray(left, dtype=np.float64)
    return np.concatenate([left, _mirror(left[::-1]), neck[1:-1]])


def _sleeve(rng, shoulder, armpit, kind: str):
    """(outer end, inner end) of a sleeve hanging from shoulder/armpit."""
    angle = np.deg2rad(rng.uniform(25, 65) if kind == "long sleeve" else rng.uniform(40, 75))
    length = rng.uniform(0.5, 0.65) if kind == "long sleeve" else rng.uniform(0.14, 0.22)
    u = np.array([np.sin(angle), np.cos(angle)])
    n = np.array([-np.cos(angle), np.sin(angle)])
    width = np.linalg.norm(armpit - shoulder) * rng.uniform(0.55, 0.85)
    outer = shoulder + length * u
    return outer, outer + width * n


def _top(rng, sleeve: str, hem_y: float, waist=None):
    """Left half of an upper body (collar -> hem or waist), neckline, sleeve landmark, extras."""
    top = -0.5
    neck_w, neck_d = rng.uniform(0.07, 0.11), rng.uniform(0.04, 0.12)
    shoulder_w = rng.uniform(0.26, 0.34)
    body_w = shoulder_w * rng.uniform(0.88, 1.0)
    drop = rng.uniform(0.03, 0.07)
    collar = np.array([neck_w, top])
    neck = _bezier(collar, (0.0, top + 2 * neck_d), (-neck_w, top))[::-1]
    armhole = rng.uniform(0.2, 0.27)
    left = [collar]
    cuffs = []
    if sleeve == "sleeveless":
        strap = np.array([neck_w + (shoulder_w - neck_w) * rng.uniform(0.3, 0.6), top + drop])
        armpit = np.array([body_w, top + drop + armhole])
        curve = _bezier(strap, (strap[0], armpit[1]), armpit)
        sleeve_point = curve[len(curve) // 2]
        left += [strap, *curve[1:]]
    else:
        shoulder = np.array([shoulder_w, top + drop])
        armpit = np.array([body_w, top + drop + armhole])
        outer, inner = _sleeve(rng, shoulder, armpit, sleeve)
        sleeve_point = (outer + inner) / 2
        left += [shoulder, outer, inner, armpit]
        cuffs.append(np.array([outer, inner, inner + 0.12 * (shoulder - outer),
                               outer + 0.12 * (shoulder - outer)]))  # fmt: skip
    hem_w = body_w * rng.uniform(0.95, 1.08)
    if waist is not None:
        left.append(np.array([waist[0], waist[1]]))
    else:
        left.append(np.array([hem_w, hem_y]))
    return left, neck, sleeve_point, left[1], cuffs, (hem_w, neck_d)


def _upper(rng, name: str) -> Garment:
    sleeve = {"Tank": "sleeveless", "Tee": "short sleeve"}.get(name, "long sleeve")
    left, neck, sleeve_point, shoulder, cuffs, (hem_w, neck_d) = _top(rng, sleeve, 0.5)
    g = Garment(body=_symmetric(left, neck), landmarks=np.zeros((8, 2)),
                grips=np.array([shoulder, _mirror(shoulder)]))  # fmt: skip
    g.landmarks[[0, 1]] = [left[0], _mirror(left[0])]
    g.landmarks[[2, 3]] = [sleeve_point, _mirror(sleeve_point)]
    g.landmarks[[6, 7]] = [left[-1], _mirror(left[-1])]
    g.attributes.add(sleeve)
    centre_top = np.array([0.0, -0.5 + neck_d])
    if name == "Hoodie":
        theta = np.linspace(0, 2 * np.pi, 24, endpoint=False)[:, None]
        radii = np.array([1.9 * left[0][0], 0.14])
        g.behind.append(np.hstack([np.cos(theta), np.sin(theta)]) * radii + (0.0, -0.47))
        g.trims.append(np.array([[-0.15, 0.12], [0.15, 0.12], [0.2, 0.35], [-0.2, 0.35]]))
        g.lines += [np.array([centre_top + (0.03, 0), centre_top + (0.03, 0.15)]),
                    np.array([centre_top - (0.03, 0), centre_top + (-0.03, 0.15)])]  # fmt: skip
        g.attributes |= {"hood", "pocket"}
    if name == "Jacket":
        if rng.random() < 0.5:
            g.lines.append(np.array([centre_top, (0.0, 0.5)]))
            g.attributes.add("zipper")
        else:
            ys = np.linspace(centre_top[1] + 0.06, 0.42, int(rng.integers(4, 7)))
            g.dots += [np.array([0.0, y]) for y in ys]
            g.attributes.add("buttons")
    if name == "Tee" and rng.random() < 0.4:
        g.lines.append(np.array([[0.08, -0.2], [0.2, -0.2], [0.2, -0.06], [0.08, -0.06],
                                 [0.08, -0.2]]))  # fmt: skip
        g.attributes.add("pocket")
    if name in ("Sweater", "Hoodie") or (name == "Jacket" and rng.random() < 0.5):
        band = rng.uniform(0.04, 0.07)
        g.trims.append(np.array([[hem_w, 0.5 - band], [hem_w, 0.5], [-hem_w, 0.5],
                                 [-hem_w, 0.5 - band]]))  # fmt: skip
        g.trims += cuffs + [_mirror(c) for c in cuffs]
        g.attributes.add("ribbed trim")
    return g


def _jeans(rng) -> Garment:
    waist_w = rng.uniform(0.17, 0.22)
    hip = np.array([waist_w * rng.uniform(1.0, 1.12), -0.35])
    crotch_y = -0.5 + rng.uniform(0.28, 0.34)
    outer_x = hip[0] * rng.uniform(0.7, 0.98)
    inner_x = max(outer_x - rng.uniform(0.09, 0.14), 0.02)
    waist = np.array([waist_w, -0.5])
    left = [waist, hip, (outer_x, 0.5), (inner_x, 0.5)]
    body = np.concatenate([np.array(left), [(0.0, crotch_y)], _mirror(np.array(left))[::-1]])
    g = Garment(body=body, landmarks=np.zeros((8, 2)), grips=np.array([waist, _mirror(waist)]))
    hem = np.array([(outer_x + inner_x) / 2, 0.5])
    g.landmarks[[4, 5, 6, 7]] = [waist, _mirror(waist), hem, _mirror(hem)]
    g.trims.append(np.array([[waist_w, -0.5], [waist_w * 1.01, -0.46], [-waist_w * 1.01, -0.46],
                             [-waist_w, -0.5]]))  # fmt: skip
    g.attributes.add("long length")
    if rng.random() < 0.6:
        g.lines += [_bezier((waist_w * 0.4, -0.46), (waist_w * 0.5, -0.36), (hip[0], -0.38)),
                    _mirror(_bezier((waist_w * 0.4, -0.46), (waist_w * 0.5, -0.36),
                                    (hip[0], -0.38)))]  # fmt: skip
        g.attributes.add("pocket")
    return g


def _skirt(rng) -> Garment:
    length = rng.uniform(0.45, 1.0)
    waist_w = rng.uniform(0.18, 0.26)
    hem_w = waist_w * rng.uniform(1.2, 1.9)
    waist, hem = np.array([waist_w, -length / 2]), np.array([hem_w, length / 2])
    bottom = _bezier(hem, (0.0, length / 2 + 0.05), _mirror(hem))
    g = Garment(body=np.concatenate([[waist], bottom, [_mirror(waist)]]),
                landmarks=np.zeros((8, 2)), grips=np.array([waist, _mirror(waist)]))  # fmt: skip
    g.landmarks[[4, 5, 6, 7]] = [waist, _mirror(waist), hem, _mirror(hem)]
    g.trims.append(np.array([waist, waist + (0.005, 0.05), _mirror(waist + (0.005, 0.05)),
                             _mirror(waist)]))  # fmt: skip
    g.attributes.add("short length" if length < 0.7 else "long length")
    return g


def _dress(rng) -> Garment:
    sleeve = "sleeveless" if rng.random() < 0.6 else "short sleeve"
    waist_y = -0.5 + rng.uniform(0.3, 0.38)
    waist = np.array([rng.uniform(0.17, 0.24), waist_y])
    left, neck, sleeve_point, shoulder, _, _ = _top(rng, sleeve, 0.5, waist=waist)
    hem = np.array([waist[0] * rng.uniform(1.3, 2.0), 0.5])
    bottom = _bezier(hem, (0.0, 0.55), _mirror(hem))
    body = np.concatenate([np.array(left), bottom, _mirror(np.array(left))[::-1], neck[1:-1]])
    g = Garment(body=body, landmarks=np.zeros((8, 2)),
                grips=np.array([shoulder, _mirror(shoulder)]))  # fmt: skip
    g.landmarks[:] = [left[0], _mirror(left[0]), sleeve_point, _mirror(sleeve_point),
                      waist, _mirror(waist), hem, _mirror(hem)]  # fmt: skip
    g.attributes |= {sleeve, "long length" if hem[0] > 0.38 else "short length"}
    return g


def make_garment(rng: np.random.Generator, name: str) -> Garment:
    """A random garment of category ``name`` (one of CATEGORIES) in the canonical frame."""
    if name not in CATEGORIES:
        raise ValueError(f"name must be one of {CATEGORIES}, got {name!r}")
    if name == "Jeans":
        return _jeans(rng)
    if name == "Skirt":
        return _skirt(rng)
    if name == "Dress":
        return _dress(rng)
    return _upper(rng, name)
