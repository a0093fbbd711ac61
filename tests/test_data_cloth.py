"""The cloth model of the held style: pattern meshes, the PBD drape, the z-buffer raster."""

from __future__ import annotations

import numpy as np
import pytest

from fashionnet.data.held.cloth import (
    DrapeParams,
    drape,
    inside_any,
    mesh_pattern,
    pattern_distances,
    vertex_normals,
)
from fashionnet.data.held.raster import interpolate, rasterize
from fashionnet.data.labels import CATEGORY_INDEX, SLOTS_BY_TYPE, category_type
from fashionnet.data.synthetic import CATEGORIES, make_garment

SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def _area(points, triangles):
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return 0.5 * (
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    )


def _polygon_area(p):
    return 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


@pytest.mark.parametrize("name", CATEGORIES)
def test_pattern_mesh_covers_the_garment_with_landmarks_as_vertices(name):
    garment = make_garment(np.random.default_rng(7), name)
    slots = list(SLOTS_BY_TYPE[category_type(CATEGORY_INDEX[name])])
    polygons = [garment.body, *garment.behind]
    mesh, index = mesh_pattern(polygons, 1 / 30, garment.landmarks[slots])
    np.testing.assert_allclose(mesh.rest[index], garment.landmarks[slots], atol=1e-12)
    areas = _area(mesh.rest, mesh.triangles)
    assert (areas > 0).all()  # counter-clockwise, no degenerate triangles
    assert inside_any(mesh.rest[mesh.triangles].mean(axis=1), polygons).all()
    if not garment.behind:  # the mesh fills the outline (to the resampling of its curves)
        assert abs(areas.sum() / _polygon_area(garment.body) - 1) < 0.03
    lengths = np.linalg.norm(mesh.rest[mesh.edges[:, 0]] - mesh.rest[mesh.edges[:, 1]], axis=1)
    assert lengths.max() < 2.5 / 30 and np.median(lengths) == pytest.approx(1 / 30, rel=0.25)


def test_mesh_rejects_anchors_outside_and_bad_spacing():
    with pytest.raises(ValueError, match="anchor"):
        mesh_pattern([SQUARE], 0.1, [[2.0, 2.0]])
    with pytest.raises(ValueError, match="spacing"):
        mesh_pattern([SQUARE], 0.0)


def _square_hold(squeeze=1.0, lift=0.0):
    mesh, (left, right) = mesh_pattern([SQUARE], 1 / 20, [[-0.5, -0.5], [0.5, -0.5]])
    start = np.column_stack([mesh.rest, 0.01 * np.sin(9 * mesh.rest[:, 0])])
    pins = np.array([left, right])
    targets = start[pins] + np.array([[0.5 * (1 - squeeze), lift, 0], [-0.5 * (1 - squeeze),
                                                                      lift, 0]])  # fmt: skip
    return mesh, start, pins, targets


def test_pinned_points_stay_pinned_and_the_cloth_hangs_below_them():
    mesh, start, pins, targets = _square_hold(squeeze=0.8)
    x = drape(mesh, start, pins, targets, grasps=[[0], [1]])
    np.testing.assert_array_equal(x[pins], targets)
    assert x[:, 1].mean() > targets[:, 1].mean() + 0.3  # gravity pulls along +y
    # the squeezed top buckles out of the plane: folds
    assert np.ptp(x[:, 2]) > 0.05
    # edges keep their length within a few per cent (PBD cloth under gravity stretches a
    # little; measured here: median +2 %, mean |strain| 6 %)
    rest = np.linalg.norm(mesh.rest[mesh.edges[:, 0]] - mesh.rest[mesh.edges[:, 1]], axis=1)
    strain = np.linalg.norm(x[mesh.edges[:, 0]] - x[mesh.edges[:, 1]], axis=1) / rest - 1
    assert abs(np.median(strain)) < 0.03 and np.abs(strain).mean() < 0.08


def test_without_gravity_an_unmoved_cloth_stays_put():
    mesh, start, pins, _ = _square_hold()
    x = drape(mesh, start, pins, start[pins], params=DrapeParams(gravity=0.0, steps=20))
    assert np.abs(x - start).max() < 0.02


EXTREMES = [
    DrapeParams(),
    DrapeParams(stretch=0.0, bend=0.0, thickness=0.0),
    DrapeParams(stretch=1.0, bend=1.0, brace=1.0, relaxation=2.0),
    DrapeParams(damping=0.0, relaxation=2.0, dt=0.2, gravity=1000.0),
    DrapeParams(damping=1.0),
    DrapeParams(gravity=-1000.0, iterations=1, steps=5, ramp=0),
]


@pytest.mark.parametrize("params", EXTREMES)
@pytest.mark.parametrize("squeeze", [0.2, 1.0, 1.8])
def test_no_blow_ups_even_with_extreme_parameters(params, squeeze):
    mesh, start, pins, targets = _square_hold(squeeze=squeeze, lift=0.1)
    x = drape(mesh, start, pins, targets, grasps=[[0], [1]], params=params,
              stiff=np.ones(mesh.n_vertices))  # fmt: skip
    assert np.isfinite(x).all()
    np.testing.assert_array_equal(x[pins], targets)
    # long-range attachments bound every vertex: within its distance through the cloth of
    # the last grasp (projected last) and, where the grasps leave room, of every grasp
    reach = pattern_distances(mesh, pins) * (1 + params.attachment_slack)
    free = np.setdiff1d(np.arange(mesh.n_vertices), pins)
    far = np.stack([np.linalg.norm(x[free] - x[pin], axis=1) for pin in pins])
    assert (far[-1] <= reach[-1, free] + 1e-9).all()
    if squeeze <= 1.0:
        assert (far <= reach[:, free] * 1.2 + 1e-9).all()


@pytest.mark.parametrize("seed", range(12))
def test_random_garment_drapes_are_finite_and_bounded(seed):
    from fashionnet.data.held.drapes import make_drape

    name = CATEGORIES[seed % len(CATEGORIES)]
    d = make_drape(np.random.default_rng([99, seed]), name, 60.0)
    assert d.alpha.shape == d.uv.shape[:2] == d.normal.shape[:2]
    assert np.isfinite(d.uv).all() and np.isfinite(d.normal).all()
    assert max(d.shape) < 60.0 * 2.5  # the sprite stays within the garment's reach
    lo, hi = d.garment.body.min(axis=0) - 0.1, d.garment.body.max(axis=0) + 0.1
    covered = d.alpha > 0
    assert ((d.uv[covered] >= lo) & (d.uv[covered] <= hi)).all()
    assert d.alpha.max() == pytest.approx(1.0)


def test_drape_rejects_bad_arguments():
    mesh, start, pins, targets = _square_hold()
    with pytest.raises(ValueError, match="start"):
        drape(mesh, start[:-1], pins, targets)
    with pytest.raises(ValueError, match="pins"):
        drape(mesh, start, [], np.zeros((0, 3)))
    with pytest.raises(ValueError, match="pins"):
        drape(mesh, start, [pins[0], pins[0]], np.vstack([targets[0], targets[0]]))
    with pytest.raises(ValueError, match="damping"):
        DrapeParams(damping=1.5)
    with pytest.raises(ValueError, match="steps"):
        DrapeParams(steps=0)


def test_normals_of_the_flat_pattern_face_the_camera():
    mesh, start, _, _ = _square_hold()
    flat = np.column_stack([mesh.rest, np.zeros(mesh.n_vertices)])
    np.testing.assert_allclose(vertex_normals(flat, mesh.triangles), [[0, 0, 1]] * len(flat),
                               atol=1e-12)  # fmt: skip


def test_raster_keeps_the_nearest_surface_and_matches_a_brute_force_test():
    points = np.array([[2.1, 2.3], [17.2, 3.1], [6.3, 15.2], [1.1, 9.3], [18.2, 16.1]])
    triangles = np.array([[0, 1, 2], [3, 1, 4]])
    depth = np.array([0.0, 0.0, 0.0, 1.0, 1.0])  # the second triangle is nearer
    face, weights = rasterize(points, depth, triangles, 20, 20)
    ys, xs = np.mgrid[0:20, 0:20]
    q = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)

    def inside(t):
        a, b, c = points[triangles[t]]

        def cross(u, v):
            return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

        edges = [cross(b - a, q - a), cross(c - b, q - b), cross(a - c, q - c)]
        s = np.sign(cross(b - a, c - a))
        return np.all([s * v >= -1e-9 for v in edges], axis=0).reshape(20, 20)

    expected = np.where(inside(1), 1, np.where(inside(0), 0, -1))
    np.testing.assert_array_equal(face, expected)
    hit = face >= 0
    np.testing.assert_allclose(weights[hit].sum(axis=1), 1.0)
    # barycentric interpolation of the vertex positions gives back the pixel centres
    back = interpolate(face, weights, triangles, points)
    np.testing.assert_allclose(back[hit], q.reshape(20, 20, 2)[hit], atol=1e-9)
