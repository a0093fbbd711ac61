"""Cloth: a garment's flat pattern as a triangle mesh, draped under gravity by position-based
dynamics (PBD) with pinned grasp points.

Units and axes: the canonical garment frame of ``fashionnet.data.synthetic`` (pattern height
1, x to the image right, y down). Draped positions are 3-D (x, y, z): gravity pulls along +y,
+z points toward the camera. Time in seconds; the default gravity (14 units/s^2) is 9.81
m/s^2 for a 0.7 m garment.

The solver (Mueller et al. 2007, "Position based dynamics", with Jacobi averaging as in
Macklin et al. 2014) projects per step: stretch constraints on the mesh edges, bending
constraints between the two vertices opposite each interior edge, long-range attachments to
every grasp (Kim et al. 2012: no vertex drifts further from a grasp than its distance along
the pattern, which also bounds every position), and vertex-vertex repulsion between parts of
the cloth that are far apart on the pattern (a cheap self-collision that keeps folded layers
apart). Pinned vertices have infinite mass and follow their grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay, cKDTree

BOUNDARY_KEEP = 0.35  # outline vertices closer than this many spacings to a kept one merge
LATTICE_CLEARANCE = 0.55  # interior lattice points keep this many spacings from the outline
REST_NEIGHBOUR = 2.5  # self-collision ignores pairs this close on the pattern (radii)
BRACE_REACH = (2.0, 3.0)  # braces join vertices this many spacings apart on the pattern
ATTACHMENT_PASSES = 2  # alternating projections onto the attachment bounds of all grasps
MIDPOINT_NUDGE = 0.05  # triangle kept when its nudged edge midpoints are inside
MAX_SPEED = 20.0  # units/s; a velocity clamp (never reached by a settling drape)


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(P,) bool: even-odd test of ``points`` (P, 2) against a closed ``polygon`` (N, 2)."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    x, y = points[:, :1], points[:, 1:]
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (y - a[None, :, 1]) / (b[None, :, 1] - a[None, :, 1])
    x_at = a[None, :, 0] + t * (b[None, :, 0] - a[None, :, 0])
    return (crosses & (x < x_at)).sum(axis=1) % 2 == 1


def inside_any(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """(P,) bool: ``points`` inside the union of ``polygons``."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(points), dtype=bool)
    for polygon in polygons:
        out |= _inside(points, polygon)
    return out


def _resample_outline(polygon: np.ndarray, spacing: float, anchors: np.ndarray) -> np.ndarray:
    """Points along a closed outline: its corners (closer ones merged), the ``anchors`` that
    lie on it, and evenly spaced points between them at most ``spacing`` apart."""
    n = len(polygon)
    a, b = polygon, np.roll(polygon, -1, axis=0)
    seg = b - a
    length = np.linalg.norm(seg, axis=1)
    # (edge, t) of each fixed point: corners at t = 0, anchors projected onto their edge
    fixed = [(i, 0.0, False) for i in range(n)]
    for anchor in anchors:
        t = np.clip(((anchor - a) * seg).sum(1) / np.maximum(length**2, 1e-18), 0.0, 1.0)
        dist = np.linalg.norm(a + t[:, None] * seg - anchor, axis=1)
        edge = int(np.argmin(dist))
        if dist[edge] < 1e-9:
            fixed.append((edge, float(t[edge]), True))
    fixed.sort(key=lambda f: (f[0], f[1]))
    arc = np.concatenate([[0.0], np.cumsum(length)])
    position = np.array([arc[e] + t * length[e] for e, t, _ in fixed])
    keep = []
    for k, (_, _, is_anchor) in enumerate(fixed):
        if is_anchor or not keep or position[k] - position[keep[-1]] > BOUNDARY_KEEP * spacing:
            if keep and not is_anchor and arc[-1] - position[k] < BOUNDARY_KEEP * spacing:
                continue  # too close to the first point across the seam
            if keep and position[k] - position[keep[-1]] < 1e-12:
                keep[-1] = k if is_anchor else keep[-1]
                continue
            keep.append(k)
        elif is_anchor:
            keep[-1] = k  # an anchor replaces a nearby corner
    position = position[keep]
    out = []
    for k in range(len(position)):
        start = position[k]
        end = position[k + 1] if k + 1 < len(position) else position[0] + arc[-1]
        pieces = max(1, int(np.ceil((end - start) / spacing - 1e-9)))
        out.extend(start + (end - start) * np.arange(pieces) / pieces)
    out = np.mod(np.array(out), arc[-1])
    edge = np.clip(np.searchsorted(arc, out, side="right") - 1, 0, n - 1)
    t = (out - arc[edge]) / np.maximum(length[edge], 1e-18)
    return a[edge] + t[:, None] * seg[edge]


@dataclass(frozen=True)
class PatternMesh:
    """A flat garment pattern triangulated; vertex i sits at ``rest[i]`` on the pattern."""

    rest: np.ndarray  # (V, 2) float64 pattern coordinates
    triangles: np.ndarray  # (T, 3) int64, counter-clockwise in (x, y)
    edges: np.ndarray  # (E, 2) int64 mesh edges (stretch constraints)
    bends: np.ndarray  # (B, 2) int64 vertices opposite an interior edge (bending constraints)
    braces: np.ndarray  # (R, 2) int64 pairs BRACE_REACH spacings apart (large-scale bending)
    spacing: float  # target edge length

    @property
    def n_vertices(self) -> int:
        return len(self.rest)


def mesh_pattern(
    polygons: list[np.ndarray], spacing: float, anchors=None
) -> tuple[PatternMesh, np.ndarray]:
    """Triangulate the union of closed ``polygons`` with edges about ``spacing`` long.

    ``anchors`` (K, 2) are points on or inside the outline (landmarks, grasp points) that
    become mesh vertices exactly. Returns (mesh, (K,) vertex index of each anchor).
    """
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing!r}")
    polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polygons]
    if not polygons or any(len(p) < 3 for p in polygons):
        raise ValueError("polygons must be a non-empty list of (N >= 3, 2) outlines")
    anchors = np.zeros((0, 2)) if anchors is None else np.asarray(anchors, np.float64)
    anchors = anchors.reshape(-1, 2)
    boundary = []
    for k, polygon in enumerate(polygons):
        points = _resample_outline(polygon, spacing, anchors)
        others = [p for j, p in enumerate(polygons) if j != k]
        if others:
            points = points[~inside_any(points, others)]
        boundary.append(points)
    boundary = np.concatenate(boundary)
    if len(anchors):
        gap, _ = cKDTree(boundary).query(anchors)
        interior = anchors[gap > 1e-9]
        if len(interior) and not inside_any(interior, polygons).all():
            raise ValueError("every anchor must lie on or inside the outline of polygons")
        boundary = np.concatenate([boundary, interior])
    lo, hi = boundary.min(axis=0), boundary.max(axis=0)
    row = spacing * np.sqrt(3) / 2
    ys = np.arange(lo[1], hi[1] + row, row)
    xs = np.arange(lo[0], hi[0] + spacing, spacing)
    gx, gy = np.meshgrid(xs, ys)
    gx = gx + (np.arange(len(ys)) % 2)[:, None] * spacing / 2
    lattice = np.column_stack([gx.ravel(), gy.ravel()])
    lattice = lattice[inside_any(lattice, polygons)]
    clearance, _ = cKDTree(boundary).query(lattice)
    lattice = lattice[clearance > LATTICE_CLEARANCE * spacing]
    points = np.concatenate([boundary, lattice])
    triangles = Delaunay(points).simplices.astype(np.int64)
    corners = points[triangles]
    centroid = corners.mean(axis=1)
    keep = inside_any(centroid, polygons)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        # an edge's midpoint nudged toward the centroid (outline edges lie on the outline)
        midpoint = 0.5 * (corners[:, a] + corners[:, b])
        keep &= inside_any(midpoint + MIDPOINT_NUDGE * (centroid - midpoint), polygons)
    triangles = triangles[keep]
    used = np.unique(triangles)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    points, triangles = points[used], remap[triangles]
    e1 = points[triangles[:, 1]] - points[triangles[:, 0]]
    e2 = points[triangles[:, 2]] - points[triangles[:, 0]]
    flip = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    triangles[flip] = triangles[flip][:, [0, 2, 1]]
    half = np.concatenate([triangles[:, [0, 1, 2]], triangles[:, [1, 2, 0]],
                           triangles[:, [2, 0, 1]]])  # fmt: skip
    key = np.sort(half[:, :2], axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, opposite = key[order], half[order, 2]
    same = (key[1:] == key[:-1]).all(axis=1)
    edges = np.unique(key, axis=0)
    bends = np.column_stack([opposite[:-1][same], opposite[1:][same]])
    index = np.array([int(np.argmin(np.linalg.norm(points - a, axis=1))) for a in anchors],
                     dtype=np.int64)  # fmt: skip
    if len(anchors) and np.linalg.norm(points[index] - anchors, axis=1).max() > 1e-9:
        raise ValueError("an anchor was lost in the triangulation; this is a bug")
    pairs = cKDTree(points).query_pairs(BRACE_REACH[1] * spacing, output_type="ndarray")
    gap = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    pairs = pairs[gap > BRACE_REACH[0] * spacing]
    thirds = [(1 - t) * points[pairs[:, 0]] + t * points[pairs[:, 1]] for t in (1 / 3, 2 / 3)]
    braces = pairs[inside_any(thirds[0], polygons) & inside_any(thirds[1], polygons)]
    braces = braces.astype(np.int64)  # only pairs joined through the cloth
    mesh = PatternMesh(points, triangles, edges, bends, braces, float(spacing))
    return mesh, index


def pattern_distances(mesh: PatternMesh, sources) -> np.ndarray:
    """(S, V) shortest distances from each source vertex through the cloth, along the mesh's
    edges, bending pairs and braces (many directions, so within a few per cent of the
    straight distance inside the pattern; used as long-range attachment bounds)."""
    pairs = np.concatenate([mesh.edges, mesh.bends, mesh.braces]).reshape(-1, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    length = np.linalg.norm(mesh.rest[i] - mesh.rest[j], axis=1)
    n = mesh.n_vertices
    graph = coo_matrix((length, (i, j)), shape=(n, n)).tocsr()
    return dijkstra(graph, directed=False, indices=np.asarray(sources, dtype=np.int64))


@dataclass(frozen=True)
class DrapeParams:
    """Solver settings. Stiffnesses are PBD factors in [0, 1] per iteration."""

    steps: int = 70
    iterations: int = 5
    dt: float = 1.0 / 60.0  # s
    gravity: float = 14.0  # units / s^2 along +y
    damping: float = 0.06  # fraction of the velocity lost per step
    stretch: float = 1.0
    bend: float = 0.08
    brace: float = 0.0  # stiffness of the braces (resist folds wider than a few spacings)
    relaxation: float = 1.5  # Jacobi over-relaxation (1 = plain averaging)
    attachment_slack: float = 0.02  # long-range attachments allow this relative stretch
    thickness: float = 0.6  # self-collision distance in mesh spacings (0 disables)
    collide_every: int = 5  # iterations between self-collision passes
    ramp: int = 20  # steps over which the grasps travel from start to target

    def __post_init__(self):
        for name in ("steps", "iterations", "collide_every"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.ramp, int | np.integer) or self.ramp < 0:
            raise ValueError(f"ramp must be a non-negative integer, got {self.ramp!r}")
        for name, lo, hi in (("dt", 0.0, 1.0), ("gravity", -1e3, 1e3), ("damping", 0.0, 1.0),
                             ("stretch", 0.0, 1.0), ("bend", 0.0, 1.0), ("brace", 0.0, 1.0),
                             ("relaxation", 0.0, 2.0), ("attachment_slack", 0.0, 10.0),
                             ("thickness", 0.0, 5.0)):  # fmt: skip
            value = getattr(self, name)
            if not (np.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value!r}")
        if self.dt <= 0:
            raise ValueError(f"dt must be > 0, got {self.dt!r}")


class _Constraints:
    """Distance constraints (i, j, rest length, stiffness) projected together: one Jacobi
    step moves each free vertex by ``relaxation`` times the mean of its corrections."""

    def __init__(self, pairs, stiffness, rest, inv_mass, relaxation):
        n = len(rest)
        self.i, self.j = pairs[:, 0], pairs[:, 1]
        self.rest = np.linalg.norm(rest[self.j] - rest[self.i], axis=1)
        self.stiffness = np.asarray(stiffness, dtype=np.float64)
        wi, wj = inv_mass[self.i], inv_mass[self.j]
        total = np.where(wi + wj > 0, wi + wj, 1.0)
        count = np.bincount(np.concatenate([self.i, self.j]), minlength=n).astype(np.float64)
        scale = relaxation / np.maximum(count, 1.0)
        m = len(self.i)
        rows = np.concatenate([self.i, self.j])
        cols = np.concatenate([np.arange(m), np.arange(m)])
        values = np.concatenate([wi / total * scale[self.i], -wj / total * scale[self.j]])
        # (V, E): vertex move = sum over its constraints of share * correction
        self.gather = csr_matrix((values, (rows, cols)), shape=(n, m))
        signs = np.concatenate([-np.ones(m), np.ones(m)])
        self.diff = csr_matrix((signs, (cols, rows)), shape=(m, n))  # (E, V): p_j - p_i

    def project(self, p: np.ndarray) -> None:
        """One Jacobi pass over all constraints, in place."""
        d = self.diff @ p
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        c = self.stiffness * (length - self.rest) / np.maximum(length, 1e-12)
        p += self.gather @ (d * c[:, None])


def drape(
    mesh: PatternMesh,
    start: np.ndarray,
    pins: np.ndarray,
    targets: np.ndarray,
    grasps: list[np.ndarray] | None = None,
    params: DrapeParams | None = None,
    stiff: np.ndarray | None = None,
) -> np.ndarray:
    """Drape ``mesh`` from the 3-D positions ``start`` (V, 3) with the vertices ``pins`` (P,)
    moving linearly to ``targets`` (P, 3) over ``params.ramp`` steps and held there.

    ``grasps``: for each grasp, the indices (into ``pins``) of its vertices; the first of
    each is the attachment source (default: every pin is its own grasp). ``stiff`` (V,) in
    [0, 1]: braces touching such vertices get stiffness max(brace, stiff) (e.g. sleeves,
    which are tubes of two layers). Returns (V, 3) float64 positions, finite, pins exactly
    at ``targets``.
    """
    params = params or DrapeParams()
    n = mesh.n_vertices
    x = np.array(start, dtype=np.float64)
    pins = np.asarray(pins, dtype=np.int64).reshape(-1)
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if x.shape != (n, 3) or not np.isfinite(x).all():
        raise ValueError(f"start must be finite ({n}, 3), got shape {x.shape}")
    if len(pins) == 0 or len(targets) != len(pins) or not np.isfinite(targets).all():
        raise ValueError(f"pins and targets must be non-empty and match, got {len(pins)} pins "
                         f"and targets of shape {targets.shape}")  # fmt: skip
    if pins.min() < 0 or pins.max() >= n or len(np.unique(pins)) != len(pins):
        raise ValueError(f"pins must be distinct vertex indices in [0, {n}), got {pins}")
    grasps = [np.arange(len(pins))] if grasps is None else [np.asarray(g) for g in grasps]
    inv_mass = np.ones(n)
    inv_mass[pins] = 0.0
    free = inv_mass[:, None]
    movable = inv_mass > 0
    brace = np.full(len(mesh.braces), params.brace)
    if stiff is not None:
        stiff = np.clip(np.asarray(stiff, dtype=np.float64).reshape(n), 0.0, 1.0)
        brace = np.maximum(brace, np.maximum(stiff[mesh.braces[:, 0]], stiff[mesh.braces[:, 1]]))
    # each family is averaged on its own (Jacobi within, Gauss-Seidel between families), so
    # many soft bending pairs do not dilute the stretch constraints
    braced = brace > 0
    families = [
        _Constraints(pairs, np.broadcast_to(k, len(pairs)), mesh.rest, inv_mass,
                     params.relaxation)
        for pairs, k in ((mesh.edges, params.stretch), (mesh.bends, params.bend),
                         (mesh.braces[braced], brace[braced]))
        if len(pairs) and np.max(k) > 0
    ]  # fmt: skip
    sources = np.array([pins[g[0]] for g in grasps])
    reach = pattern_distances(mesh, sources) * (1.0 + params.attachment_slack)
    origin = x[pins].copy()
    v = np.zeros_like(x)
    radius = params.thickness * mesh.spacing
    gravity = np.array([0.0, params.gravity * params.dt, 0.0])
    counter = 0
    for step in range(params.steps):
        fraction = 1.0 if params.ramp == 0 else min(1.0, (step + 1) / params.ramp)
        held = origin + fraction * (targets - origin)
        v = (v + gravity * free) * (1.0 - params.damping)
        p = x + v * params.dt
        p[pins] = held
        for _ in range(params.iterations):
            for family in families:
                family.project(p)
            counter += 1
            if radius > 0 and counter % params.collide_every == 0:
                _repel(p, mesh.rest, radius, free)
        for _ in range(ATTACHMENT_PASSES):  # long-range attachments, once per step
            for g, source in enumerate(sources):
                d = p - p[source]
                dist = np.sqrt(np.einsum("ij,ij->i", d, d))
                over = (dist > reach[g]) & movable
                if over.any():
                    p[over] = p[source] + d[over] * (reach[g][over] / dist[over])[:, None]
        p[pins] = held
        v = (p - x) / params.dt
        speed = np.sqrt((v * v).sum(axis=1))
        fast = speed > MAX_SPEED
        if fast.any():
            v[fast] *= (MAX_SPEED / speed[fast])[:, None]
        x = p
    x[pins] = targets
    if not np.isfinite(x).all():
        raise RuntimeError("drape diverged (non-finite positions); this is a bug")
    return x


def _repel(p: np.ndarray, rest: np.ndarray, radius: float, free: np.ndarray) -> None:
    """Push apart (in place) vertex pairs closer than ``radius`` in space that are more than
    REST_NEIGHBOUR * radius apart on the pattern (closer ones are held by the mesh)."""
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
    if not len(pairs):
        return
    gap = rest[pairs[:, 1]] - rest[pairs[:, 0]]
    pairs = pairs[(gap * gap).sum(axis=1) > (REST_NEIGHBOUR * radius) ** 2]
    if not len(pairs):
        return
    i, j = pairs[:, 0], pairs[:, 1]
    d = p[j] - p[i]
    length = np.sqrt((d * d).sum(axis=1))
    push = d * (0.5 * (length - radius) / np.maximum(length, 1e-12))[:, None]
    n = len(p)
    index = np.concatenate([i, j])
    count = np.maximum(np.bincount(index, minlength=n), 1).astype(np.float64)
    for axis in range(3):
        moves = np.bincount(index, np.concatenate([push[:, axis], -push[:, axis]]), minlength=n)
        p[:, axis] += free[:, 0] * moves / count


def vertex_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals (area-weighted triangle normals; +z for the flat pattern)."""
    a, b, c = (positions[triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(positions)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.maximum(length, 1e-12)
