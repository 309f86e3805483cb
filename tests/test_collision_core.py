"""Collision core (numpy only): bodies, the robust inside test and the resolver.

Bodies are built with trimesh and queried with the brute-force numpy query of ``core.body``;
every inside answer is checked against the generalised winding number of ``tests/winding.py``.
"""

import dataclasses

import numpy as np
import pytest
import trimesh

from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.triangles import BruteForceQuery, closest_point_on_triangles, split_components
from foldsmooth_addon.core import collision
from foldsmooth_addon.core.collision import CollisionMemory, CollisionResolver, CollisionSettings, CollisionStats, resolve
from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother
from foldsmooth_addon.core.topology import Topology
from meshes import grid, triangulate_quads
from winding import distance_to_mesh, winding_numbers

RNG = np.random.default_rng(11)


def make(kind):
    if kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2)
    elif kind == "cube":
        m = trimesh.creation.box((1.0, 1.0, 1.0))
    elif kind == "torus":
        m = trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12)
    elif kind == "thin":
        m = trimesh.creation.box((1.0, 1.0, 0.02))
    elif kind == "tetra":  # dihedral angles of 70.5 degrees, sharp corners
        v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64) * 0.5
        return v, np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    else:
        raise KeyError(kind)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def probe_points(v, f, n_random=1500, n_surface=600):
    """Random points in the grown box, near-surface points on both sides, points near edges and corners."""
    lo, hi = v.min(0) - 0.1, v.max(0) + 0.1
    pts = [RNG.uniform(lo, hi, (n_random, 3))]
    tm = trimesh.Trimesh(v, f, process=False)
    sp, fi = trimesh.sample.sample_surface(tm, n_surface, seed=3)
    n = tm.face_normals[fi]
    for scale in (1e-2, 1e-3, 1e-5):
        pts.append(sp + n * RNG.choice([-1, 1], (n_surface, 1)) * scale)
    corners = v[RNG.integers(0, len(v), 300)]
    pts.append(corners + RNG.normal(scale=0.01, size=corners.shape))
    a, b = v[f[:, 0]], v[f[:, 1]]
    t = RNG.uniform(0, 1, (len(f), 1))
    pts.append(a + (b - a) * t + RNG.normal(scale=0.005, size=a.shape))
    return np.concatenate(pts)


# -- bodies -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["sphere", "cube", "torus", "thin", "tetra"])
def test_inside_test_agrees_with_winding_number(kind):
    v, f = make(kind)
    body = Body(v, f)
    assert body.closed and body.orientation == 1.0
    pts = probe_points(v, f)
    w = winding_numbers(pts, v, f)
    clear = np.abs(w - 0.5) > 0.25  # points on the surface itself have no side
    cls = body.classify(pts)
    assert clear.mean() > 0.99
    assert np.array_equal(cls.inside[clear], w[clear] > 0.5)
    assert np.isfinite(cls.nearest).all() and np.isfinite(cls.normal).all()
    # inside points know their nearest surface point: at the exact distance, pushing out outward
    ins = np.flatnonzero(cls.inside)
    ref = distance_to_mesh(pts[ins], v, f)
    np.testing.assert_allclose(cls.depth[ins], ref, atol=1e-9)
    out = cls.nearest[ins] + 1e-3 * cls.normal[ins]
    assert (winding_numbers(out, v, f) < 0.5).all()


def test_face_normal_of_nearest_triangle_is_not_enough():
    """The naive test (sign of the nearest triangle's face normal) fails near sharp edges and
    corners; the pseudo-normal test does not (previous test)."""
    v, f = make("tetra")
    pts = probe_points(v, f)
    w = winding_numbers(pts, v, f)
    clear = np.abs(w - 0.5) > 0.25
    face = BruteForceQuery(v, f).nearest_face(pts, np.inf)
    a, b, c = v[f[face, 0]], v[f[face, 1]], v[f[face, 2]]
    q, _ = closest_point_on_triangles(pts, a, b, c)
    n = np.cross(b - a, c - a)
    naive = np.einsum("ij,ij->i", pts - q, n) < 0
    assert np.count_nonzero(naive[clear] != (w[clear] > 0.5)) > 0


def test_pseudo_normals_of_a_cube():
    v, f = make("cube")
    body = Body(v, f)
    corner = np.argmax(v.sum(1))  # (+, +, +)
    np.testing.assert_allclose(body.vertex_normals[corner], np.ones(3) / np.sqrt(3), atol=1e-12)
    found = 0
    for slot in range(3):  # edge k of a triangle joins its corners k and k + 1
        mid = (v[body.tris[:, slot]] + v[body.tris[:, (slot + 1) % 3]]) / 2
        k = np.flatnonzero(np.isclose(mid[:, 0], 0.5) & np.isclose(mid[:, 1], 0.5) & np.isclose(mid[:, 2], 0.0))
        for t in k:  # the vertical edge at x = y = 0.5
            np.testing.assert_allclose(body.edge_normals[body.tri_edges[t, slot]], [2 ** -0.5, 2 ** -0.5, 0], atol=1e-12)
            found += 1
    assert found == 2


@pytest.mark.parametrize("kind", ["sphere", "torus", "cube"])
def test_face_ring_is_each_triangle_and_those_across_its_edges(kind):
    """``Body.face_ring`` (the support certificate's triangles): each triangle, then for its edges
    k = 0, 1, 2 (corners k, k + 1) the other triangle holding both corners; also on a body built
    ``like`` another."""
    v, f = make(kind)
    body = Body(v, f)
    for t in range(len(f)):
        assert body.face_ring[t, 0] == t
        for k in range(3):
            pair = {f[t, k], f[t, (k + 1) % 3]}
            other = [u for u in range(len(f)) if u != t and pair <= set(f[u])]
            assert [body.face_ring[t, k + 1]] == other
    assert Body(v * 1.1, f, like=body).face_ring is body.face_ring


def test_nearest_points_take_their_features_pseudo_normals():
    """Beyond a cube's corner, edge and face, the nearest point's normal is the corner's, the
    edge's and the face's pseudo-normal, asked one point at a time and all together."""
    v, f = make("cube")
    body = Body(v, f)
    pts = np.array([[0.7, 0.7, 0.7], [0.7, 0.7, 0.1], [0.1, 0.2, 0.8]])
    expect = np.array([np.ones(3) / np.sqrt(3), [2 ** -0.5, 2 ** -0.5, 0], [0, 0, 1]])
    faces = body.query.nearest_face(pts, np.inf)
    for rows in ([0], [1], [2], [0, 1, 2]):
        _, _, normal = body.nearest_on(pts[rows], faces[rows])
        np.testing.assert_allclose(normal, expect[rows], atol=1e-12)


def test_inverted_body_is_flipped_and_open_bodies_are_detected():
    v, f = make("sphere")
    inv = Body(v, f[:, [0, 2, 1]])
    assert inv.closed and inv.orientation == -1.0
    pts = RNG.uniform(-1.2, 1.2, (500, 3))
    w = winding_numbers(pts, v, f)
    clear = np.abs(w - 0.5) > 0.25
    assert np.array_equal(inv.classify(pts).inside[clear], w[clear] > 0.5)
    assert not Body(v, f[1:]).closed  # a hole
    assert not Body(v, np.concatenate([f, f[:1]])).closed  # an edge with three triangles
    mixed = f.copy()
    mixed[0] = mixed[0, [0, 2, 1]]
    assert not Body(v, mixed).closed  # inconsistent orientation


def test_far_points_need_no_query():
    v, f = make("sphere")  # radius 1, in the box [-1, 1]^3
    body = Body(v, f)
    d = RNG.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    corners = RNG.uniform(0.9, 1.0, (2000, 3)) * RNG.choice([-1, 1], (2000, 3))
    far = np.concatenate([d * RNG.uniform(0, 0.4, (2000, 1)), corners])  # deep inside, box corners
    cls = body.classify(far, need_nearest=False)
    assert cls.queried < 0.05 * len(far)
    np.testing.assert_array_equal(cls.inside, np.linalg.norm(far, axis=1) < 0.9)
    assert (cls.radius > 0).all()


@pytest.mark.parametrize("kind", ["sphere", "torus"])
def test_far_answers_hold_within_their_radius(kind):
    """The grid's answers (points in empty cells, no query) are the winding number's, and their
    radius (the distance to the cell's faces plus a cell per level of empty cells around it) is
    never more than the distance to the surface, and above 0 nearly everywhere."""
    v, f = make(kind)
    body = Body(v, f)
    pts = RNG.uniform(v.min(0) - 0.05, v.max(0) + 0.05, (4000, 3))
    far, inside, radius = body.classify_far(pts)
    assert far.mean() > 0.2
    d = distance_to_mesh(pts[far], v, f)
    assert (radius[far] <= d * (1 + 1e-9)).all()
    assert (radius[far] > 0).mean() > 0.9
    np.testing.assert_array_equal(inside[far], winding_numbers(pts[far], v, f) > 0.5)


def test_answers_hold_within_their_radius():
    v, f = make("torus")
    body = Body(v, f)
    pts = probe_points(v, f, n_random=600, n_surface=200)
    cls = body.classify(pts)
    d = RNG.normal(size=pts.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    moved = pts + d * (cls.radius * 0.999)[:, None]
    w = winding_numbers(moved, v, f)
    clear = np.abs(w - 0.5) > 0.25
    assert np.array_equal((w > 0.5)[clear], cls.inside[clear])


def test_open_body_is_one_sided_within_open_depth():
    v, f = make("cube")
    top = np.isclose(v[f].mean(axis=1)[:, 2], 0.5)
    body = Body(v, f[~top])  # a box without its lid
    assert not body.closed
    pts = np.array([[0.0, 0.0, -0.48], [0.0, 0.0, -0.3], [0.0, 0.0, -0.6], [0.2, 0.1, 0.45], [0.0, 0.0, 0.7]])
    cls = body.classify(pts, open_depth=0.05)
    # 0.02 behind the floor (its outward normal is -z): inside, pushed out through the floor;
    # 0.2 behind: deeper than open_depth; below the floor and above the open top: in front
    np.testing.assert_array_equal(cls.inside, [True, False, False, False, False])
    np.testing.assert_allclose(cls.nearest[0], [0, 0, -0.5], atol=1e-12)
    np.testing.assert_allclose(cls.normal[0], [0, 0, -1], atol=1e-12)
    assert np.isfinite(cls.nearest).all() and np.isfinite(cls.radius).all()


def test_open_body_holds_nothing_beside_its_boundary():
    """A box without its floor (an open hem): the slab behind each wall ends at the wall's lower
    edge. Points below that edge, whose nearest feature is the boundary edge or corner, are
    outside however they lean behind the wall's normal; points above it within open_depth of a
    wall are inside. Expected by hand: inside iff z > -0.5 and within 0.05 of a wall inside the box."""
    v, f = make("cube")
    bottom = np.isclose(v[f].mean(axis=1)[:, 2], -0.5)
    body = Body(v, f[~bottom])
    assert not body.closed
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0.41, 0.499, 4000), rng.uniform(-0.4, 0.4, 4000), rng.uniform(-0.6, -0.4, 4000)])
    pts = pts[np.abs(pts[:, 2] + 0.5) > 1e-3]
    cls = body.classify(pts, open_depth=0.05)
    expected = (pts[:, 2] > -0.5) & (pts[:, 0] > 0.45)
    np.testing.assert_array_equal(cls.inside, expected)
    # the wedge below the lower edge that leans behind the wall (surely, by the pseudo-normal's
    # sign test) within open_depth of the edge: it counted as inside before
    dist = np.hypot(0.5 - pts[:, 0], pts[:, 2] + 0.5)
    wedge = (pts[:, 2] < -0.5) & (dist < 0.05) & (0.5 - pts[:, 0] >= 0.05 * dist)
    assert wedge.sum() > 100 and not cls.inside[wedge].any()


def test_open_body_lets_out_past_its_rim_where_that_is_nearer():
    """The bottomless box again: a point behind a wall just above its lower edge leaves the slab
    downwards across the rim's plane (z = -0.5) when that is nearer than out through the wall, so
    the way out shrinks to 0 at the rim instead of jumping from the wall depth to 0 there. By
    hand: depth = min(0.5 - x, z + 0.5), direction +x through the wall, -z past the rim."""
    v, f = make("cube")
    bottom = np.isclose(v[f].mean(axis=1)[:, 2], -0.5)
    body = Body(v, f[~bottom])
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(0.451, 0.499, 3000), rng.uniform(-0.4, 0.4, 3000), rng.uniform(-0.499, -0.45, 3000)])
    cls = body.classify(pts, open_depth=0.05)
    assert cls.inside.all()
    wall, rim = 0.5 - pts[:, 0], pts[:, 2] + 0.5
    np.testing.assert_allclose(cls.depth, np.minimum(wall, rim), atol=1e-12)
    down = rim < wall
    assert 0.2 < down.mean() < 0.8
    np.testing.assert_allclose(cls.normal[down], np.tile([0.0, 0.0, -1.0], (down.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(cls.normal[~down], np.tile([1.0, 0.0, 0.0], ((~down).sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(cls.nearest, pts + cls.depth[:, None] * cls.normal, atol=1e-12)
    assert not body.classify(cls.nearest + 1e-6 * cls.normal, open_depth=0.05).inside.any()
    # resolved: out, and moved by that way out (plus the final margin), 1 mm above the rim by ~1 mm
    _, topo = sheet_over("box", n=2, z=0.0, half=0.1)  # one quad: the probed point, the others far off
    for p in ([0.46, 0.0, -0.499], [0.48, 0.0, -0.46]):
        pos = np.array([p, [3, 0, 0], [3, 1, 0], [3, 1, 1]], dtype=np.float32)
        out, stats = resolve(topo, pos, body, CollisionSettings(thickness=0.0, open_depth=0.05, offset_iterations=0))
        assert stats.inside_after == 0
        expected = min(0.5 - p[0], p[2] + 0.5)
        assert expected <= np.linalg.norm(out[0] - pos[0]) < expected + 1e-3, (p, out[0])


def test_a_point_over_a_shared_edge_has_the_same_margin_in_either_triangle_order():
    """Points right over the diagonal of the cube's faces are as near to either triangle of the
    face: the query returns one or the other by their order, and the tangent-plane margin (the
    distance to the triangle's sharp edges) differed with it, and so did the resolver's shortcuts
    (a helper's sleeve: 7.5 mm apart with the body's triangles reversed). On an edge it is 0."""
    v, f = make("cube")
    t = np.linspace(-0.4, 0.4, 9)
    diag = []
    for tri in f:  # the diagonal of each square face: the edge shared by its two triangles
        c = v[tri]
        for k in range(3):
            a, b = c[k], c[(k + 1) % 3]
            if np.count_nonzero(np.abs(a - b) > 1e-9) == 2:
                n = np.cross(c[1] - c[0], c[2] - c[0])
                n /= np.linalg.norm(n)
                diag.append((a + b) / 2 + np.outer(t, b - a) * 0.5 + 0.01 * n)
    pts = np.concatenate(diag)
    answers = [Body(v, tris).classify(pts) for tris in (f, np.roll(f[::-1], 1, axis=1))]
    assert not answers[0].inside.any()
    np.testing.assert_array_equal(answers[0].margin, 0.0)
    np.testing.assert_array_equal(answers[1].margin, 0.0)


def test_open_plane_pushes_what_lies_just_behind_it():
    """A single quad (a floor): flat, so its box has no height; vertices up to open_depth below
    it are behind it and come out above, those deeper stay."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    floor = Body(v, np.array([[0, 1, 2], [0, 2, 3]]))
    pos, topo = sheet_over("floor", n=10, z=-0.01, half=0.5)
    pos[:5, 2] = -0.2
    out, stats = resolve(topo, pos, floor, CollisionSettings(thickness=0.0, open_depth=0.05, offset_iterations=0))
    assert stats.max_depth_after == 0.0
    assert (out[5:, 2] > 0).all() and (out[5:, 2] < 1e-3).all()
    np.testing.assert_array_equal(out[:5], pos[:5])


def test_a_sliver_in_a_deformed_body_does_not_flip_the_inside_test():
    """A character's torso as its armature deformed it on one frame (``data/armature_torso.npz``,
    a 144-vertex closed part of a tester's cape scene): one triangle is 26 nm high on 5 cm edges,
    folded back against its neighbour. Beside it two edges nearly coincide, and Blender's float32
    query cannot tell which is nearest: taking the other's pseudo-normal, 189 of these points
    took the wrong side, and a cape vertex 40 mm outside was pushed out of the body as if 40 mm
    inside. A sliver's corners, edges and face give no sign (``body.SLIVER``): ray parity decides."""
    from pathlib import Path
    from foldsmooth_addon.body_query import body_from_arrays
    from foldsmooth_addon.core.body import SLIVER
    data = np.load(Path(__file__).parent / "data" / "armature_torso.npz")
    v, f, cape = data["verts"], data["tris"].astype(np.int64), data["cape"].astype(np.float64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    longest = np.max([np.linalg.norm(e, axis=1) for e in (b - a, c - b, a - c)], axis=0)
    height = np.linalg.norm(np.cross(b - a, c - a), axis=1) / longest
    assert (height / longest).min() < 1e-6 < SLIVER  # the case: a sliver
    rng = np.random.default_rng(0)
    pts = np.concatenate([cape + rng.normal(scale=0.03, size=(3000, 3)), v.min(0) + rng.random((6000, 3)) * np.ptp(v, axis=0)])
    w = winding_numbers(pts, v, f)
    clear = np.abs(w - 0.5) > 0.25
    body = body_from_arrays(v, f)
    assert np.array_equal(body.classify(pts, need_nearest=False).inside[clear], w[clear] > 0.5)
    assert not body.classify(cape).inside[0] and winding_numbers(cape, v, f)[0] < 0.5


def test_degenerate_and_empty_bodies_give_no_nan():
    v, f = make("cube")
    vv = np.concatenate([v, v[:1]])
    ff = np.concatenate([f, [[0, 1, len(v)]]])  # a zero-area triangle (corner 0 twice)
    body = Body(vv, ff)
    pts = probe_points(v, f, n_random=300, n_surface=100)
    cls = body.classify(pts, open_depth=0.1)
    assert np.isfinite(cls.nearest).all() and np.isfinite(cls.normal).all() and np.isfinite(cls.depth).all()
    empty = Body(v, np.zeros((0, 3), dtype=np.int64))
    assert empty.empty
    assert not empty.classify(pts).inside.any()


def test_nearest_points_on_degenerate_triangles_are_finite_and_warn_nothing():
    """Triangles with a repeated corner, three equal corners or collinear corners (zero
    denominators in the Voronoi-region formulas) give a finite point of the triangle and no
    floating-point warning (errors here), beside proper triangles whose nearest points match a
    dense barycentric sampling."""
    import warnings
    rng = np.random.default_rng(5)
    n = 400
    p = rng.normal(0, 1, (n, 3))
    a, b, c = (rng.normal(0, 1, (n, 3)) for _ in range(3))
    kind = np.arange(n) % 4  # 0 proper, 1 b = a, 2 a = b = c, 3 collinear
    b[kind == 1] = a[kind == 1]
    b[kind == 2] = c[kind == 2] = a[kind == 2]
    c[kind == 3] = a[kind == 3] + 2.5 * (b[kind == 3] - a[kind == 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        q, region = closest_point_on_triangles(p, a, b, c)
    assert np.isfinite(q).all()
    # every answer lies on its (possibly flat) triangle: within the segment hull of its corners
    s = np.linspace(0, 1, 41)
    u, v = np.meshgrid(s, s, indexing="ij")
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    samples = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    gap = np.linalg.norm(samples - q[:, None], axis=2).min(axis=1)
    span = np.linalg.norm(np.stack([b - a, c - a, c - b]), axis=2).max(axis=0)
    assert (gap <= span / 40 + 1e-12).all()
    proper = kind == 0
    sampled = np.linalg.norm(samples - p[:, None], axis=2).min(axis=1)
    exact = np.linalg.norm(p - q, axis=1)
    assert (exact[proper] <= sampled[proper] + 1e-12).all()
    assert (sampled[proper] - exact[proper] <= span[proper] / 20).all()


def test_split_components():
    v1, f1 = make("sphere")
    v2, f2 = make("cube")
    v = np.concatenate([v1, v2 + 0.3])
    f = np.concatenate([f1, f2 + len(v1)])
    parts = split_components(v, f)
    assert sorted(len(t) for _, t in parts) == [len(f2), len(f1)]
    assert all(Body(pv, pt).closed for pv, pt in parts)
    assert len(split_components(v1, f1)) == 1


# -- resolver -----------------------------------------------------------------------------------------


def sheet_over(kind, n=28, z=None, half=0.8):
    """A quad grid over [-half, half]^2 at height z, and its topology."""
    pos, fs, fz, cv = grid(n, n, size=2 * half)
    pos = pos - np.array([half, half, 0], np.float32)
    pos[:, 2] = z
    return pos.astype(np.float32), Topology.from_polygons(len(pos), fs, fz, cv)


def run_layer(topo, pos, bodies, settings, iterations=20, chebyshev=False):
    resolver = CollisionResolver(topo, bodies, settings)
    out = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=iterations, lam=0.5, chebyshev=chebyshev),
                                on_iteration=resolver.on_iteration)
    return resolver.final(out), resolver


def mean_abs_laplacian(topo, p, verts):
    nb = topo.nbr_idx[verts]
    valid = topo.nbr_valid[verts]
    mean = (p[nb] * valid[..., None]).sum(axis=1) / valid.sum(axis=1, keepdims=True)
    return float(np.linalg.norm(mean - p[verts], axis=1).mean())


def test_settings_validation_names_the_setting():
    for field, bad in (("thickness", -1.0), ("every", 0), ("offset_iterations", -1), ("offset_lambda", 0.0),
                       ("final_margin", float("nan")), ("open_depth", -0.1), ("every", 1.5)):
        with pytest.raises(ValueError, match=field):
            CollisionSettings(**{field: bad})
    with pytest.raises(dataclasses.FrozenInstanceError):
        CollisionSettings().thickness = 1.0


def test_sheet_sunk_into_a_sphere_is_resolved():
    v, f = make("sphere")  # radius 1
    body = Body(v, f)
    pos, topo = sheet_over("sphere", z=0.85)  # the sheet cuts the sphere's cap
    assert (winding_numbers(pos, v, f) > 0.5).sum() > 50
    thickness = 0.02
    out, resolver = run_layer(topo, pos, body, CollisionSettings(thickness=thickness))
    w = winding_numbers(out, v, f)
    assert not (w > 0.5).any()
    st = resolver.stats
    assert isinstance(st, CollisionStats) and st.max_depth_after == 0.0 and st.max_depth_before > 0.05
    assert st.pushed > 50 and st.evaluations == 20 and st.ms > 0
    assert set(st.as_dict()) >= {"pushed", "max_depth_before", "max_depth_after", "ms"}
    d = distance_to_mesh(out[resolver.last_pushed & ~resolver.final_pushed], v, f)
    assert abs(np.median(d) - thickness) < 0.1 * thickness
    assert np.isfinite(out).all()


def test_deep_inside_vertices_keep_their_nearest_triangle_for_the_exits_certificate():
    """A vertex deep inside (the grid answers it, with no triangle) gets its nearest triangle from
    the exact search for its push, kept for it: the support-plane certificate then vouches for
    an exit by its nearest surface point (outside, farther than the exits' ``close``) without a
    query (as every frame after the first, with last frame's exits)."""
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = sheet_over("sphere", z=0.0)  # through the centre
    resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.02))
    p = pos.astype(np.float64)
    far, inside, _ = body.classify_far(p)
    deep = np.flatnonzero(far & inside)
    assert deep.size > 20
    resolver.on_iteration(0, np.ascontiguousarray(pos.T))
    face = resolver._states[0].face[deep]
    assert (face >= 0).all()
    q, dist, _ = body.nearest_on(p[deep], face)
    np.testing.assert_allclose(dist, distance_to_mesh(p[deep], v, f), rtol=1e-9, atol=1e-12)
    assert resolver._side[0][deep].all()
    exits = resolver._side[1][deep].astype(np.float64)
    own = np.linalg.norm(exits - q, axis=1) < 0.1 * resolver._edge  # by the vertex's nearest point
    assert own.mean() > 0.5
    assert resolver._beyond_support(0, deep[own], exits[own]).all()


def test_pushed_cloth_stays_near_its_first_exit_of_the_frame():
    """Smoothing that drags pushed cloth along the surface between evaluations (here: the pushed
    vertices moved 3 edges sideways, back into the sphere) does not carry it along: each stays
    within the tether of its first exit along the surface (+ the thickness offset and a push),
    not 3 edges off; dragged off the surface, it goes."""
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    thickness = 0.02
    resolver = CollisionResolver(topo, Body(v, f), CollisionSettings(thickness=thickness))
    x = np.ascontiguousarray(pos.T)
    resolver.on_iteration(0, x)
    pushed = np.flatnonzero(resolver.last_pushed)
    assert pushed.size > 50
    first = x[:, pushed].T.copy()  # the first exits, plus the offsets
    edge = resolver._edge
    x[0, pushed] += 3 * edge
    x[:, pushed] *= 0.97  # back in
    resolver.on_iteration(1, x)
    drift = np.linalg.norm(x[:, pushed].T - first, axis=1)
    assert drift.max() < collision.TETHER_EDGES * edge + 2 * thickness + 0.25 * edge
    assert np.median(drift) > 0.5 * edge  # they did follow the drag, up to the tether
    assert not (winding_numbers(resolver.final(x.T), v, f) > 0.5).any()
    rows, _, normal = resolver._first
    order = np.argsort(rows)
    assert np.array_equal(rows[order], pushed)
    lifted = x[:, pushed] + 0.3 * normal[order].T  # straight off the sphere: free to go
    x[:, pushed] = lifted
    resolver.on_iteration(2, x)
    assert np.linalg.norm(x[:, pushed] - lifted, axis=0).max() <= 1.001 * thickness  # the offsets' change only


def test_cloth_dragged_through_the_body_goes_back_to_its_exit_side():
    """Pushed cloth that the smoothing drags through the body to its far side (a tester's sleeve
    on a thin arm, 3 edges deep: pushed out on top, dragged underneath by the cloth going out
    there, left under it as outside, then on top again: 8-edge pops) goes back to the side of its
    exit this frame, not left where the smoothing took it."""
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    resolver = CollisionResolver(topo, Body(v, f), CollisionSettings(thickness=0.02))
    x = np.ascontiguousarray(pos.T)
    resolver.on_iteration(0, x)
    pushed = np.flatnonzero(resolver.last_pushed)
    assert pushed.size > 50 and (x[2, pushed] > 0.85).all()  # out on top
    x[2, pushed] = -1.3  # through the sphere, outside under it
    resolver.on_iteration(1, x)
    assert (x[2, pushed] > 0.5).all(), np.sort(x[2, pushed])[:5]  # back on top (from the cap: round its rim)
    assert not (winding_numbers(resolver.final(x.T), v, f) > 0.5).any()


def test_cloth_slid_round_a_box_edge_is_not_dragged_back_on_top():
    """The counterpart: cloth pushed out on a box's top by its edge and moved down its side
    (behind the top's plane, its way from its exit through the box's corner) is outside where the
    box faces sideways, not away from its exit: it stays on the side (dragged back on top, the
    sliding tablecloth of the motion benchmark cut its cube)."""
    v, f = make("cube")  # top at z = 0.5
    pos, topo = sheet_over("cube", z=0.45)
    resolver = CollisionResolver(topo, Body(v, f), CollisionSettings(thickness=0.02))
    x = np.ascontiguousarray(pos.T)
    resolver.on_iteration(0, x)
    pushed = np.flatnonzero(resolver.last_pushed)
    side = pushed[(x[0, pushed] > 0.4) & (np.abs(x[1, pushed]) < 0.4)]  # the row along the edge
    assert side.size > 5 and (x[2, side] > 0.5).all()
    x[0, side], x[2, side] = 0.6, 0.2
    resolver.on_iteration(1, x)
    assert (x[2, side] < 0.25).all() and (x[0, side] > 0.5).all(), x[:, side].T


def draped_sheet(n=30, half=1.6, radius=1.0, gap=0.01):
    """A sheet over the unit sphere: hugging its cap 1 cm off, then falling away along the tangent."""
    pos, fs, fz, cv = grid(n, n, size=2 * half)
    pos = pos.astype(np.float64) - [half, half, 0]
    r = np.hypot(pos[:, 0], pos[:, 1])
    r0 = 0.8 * radius
    cap = np.sqrt(np.maximum(radius ** 2 - np.minimum(r, r0) ** 2, 0))
    z = np.where(r <= r0, cap, cap - r0 / np.sqrt(radius ** 2 - r0 ** 2) * (r - r0))
    pos[:, 2] = np.maximum(z, -1.2) + gap
    return pos.astype(np.float32), Topology.from_polygons(len(pos), fs, fz, cv)


@pytest.mark.parametrize("chebyshev", [False, True])
def test_offset_smoothing_is_smoother_than_a_naive_push(chebyshev):
    """Smoothing sinks the draped cap into the sphere. Naive: the same smoothing without collision,
    then the vertices inside pushed to the surface + thickness. Ours is smoother there, with plain
    or with Chebyshev steps (the resolver runs on each of their fewer steps)."""
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = draped_sheet()
    thickness, iterations = 0.02, 30
    smoothed = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=iterations, lam=0.5,
                                                         chebyshev=chebyshev))
    cls = body.classify(smoothed)
    ins = np.flatnonzero(cls.inside)
    assert ins.size > 100
    naive = smoothed.copy()
    naive[ins] = cls.nearest[ins] + thickness * cls.normal[ins]
    ours, resolver = run_layer(topo, pos, body, CollisionSettings(thickness=thickness), iterations=iterations,
                               chebyshev=chebyshev)
    assert resolver.stats.evaluations == SmoothSettings(iterations=iterations, chebyshev=chebyshev).steps
    region = np.unique(np.concatenate([ins, topo.neighbours_of(ins)]))
    assert mean_abs_laplacian(topo, ours, region) <= 0.7 * mean_abs_laplacian(topo, naive, region)
    assert not (winding_numbers(ours, v, f) > 0.5).any()
    d = distance_to_mesh(ours[resolver.last_pushed & ~resolver.final_pushed], v, f)
    assert abs(np.median(d) - thickness) < 0.1 * thickness


def test_every_nth_iteration_and_no_reuse_keep_the_guarantee():
    v, f = make("torus")
    body = Body(v, f)
    pos, topo = sheet_over("torus", n=30, z=0.1, half=1.4)
    assert (winding_numbers(pos, v, f) > 0.5).sum() > 20
    for settings in (CollisionSettings(thickness=0.01, every=3), CollisionSettings(thickness=0.01, reuse=False),
                     CollisionSettings(thickness=0.0, offset_iterations=0)):
        out, resolver = run_layer(topo, pos, body, settings, iterations=10)
        assert not (winding_numbers(out, v, f) > 0.5).any()
        assert resolver.stats.max_depth_after == 0.0
    assert resolver.stats.evaluations == 10


def test_resolve_without_smoothing():
    v, f = make("cube")
    body = Body(v, f)
    pos, topo = sheet_over("cube", n=36, z=0.3, half=1.5)  # a sheet through the cube
    out, stats = resolve(topo, pos, [body], CollisionSettings(thickness=0.02))
    assert not (winding_numbers(out, v, f) > 0.5).any()
    assert stats.pushed > 0 and stats.max_depth_after == 0.0
    # vertices farther than the offset smoothing reaches (8 rings) did not move
    spacing = 3.0 / 35
    reach = 0.5 + 9.5 * spacing
    far = (np.abs(pos[:, 0]) > reach) | (np.abs(pos[:, 1]) > reach)
    assert far.any()
    np.testing.assert_array_equal(out[far], pos[far])


def test_two_overlapping_bodies_leave_no_vertex_in_either():
    v, f = make("sphere")
    a = Body(v + [-0.6, 0, 0], f)
    b = Body(v + [0.6, 0, 0], f)
    # a small sheet trapped in the lens where the two spheres overlap
    pos, topo = sheet_over("lens", n=12, z=0.0, half=0.3)
    assert (winding_numbers(pos, a.verts, f) > 0.5).all() and (winding_numbers(pos, b.verts, f) > 0.5).all()
    out, resolver = run_layer(topo, pos, [a, b], CollisionSettings(thickness=0.01), iterations=5)
    for body in (a, b):
        assert not (winding_numbers(out, body.verts, f) > 0.5).any()
    assert resolver.stats.max_depth_after == 0.0
    # they went to the outside of the union, not far away
    r = np.minimum(np.linalg.norm(out - [-0.6, 0, 0], axis=1), np.linalg.norm(out - [0.6, 0, 0], axis=1))
    assert r.max() < 1.1


def test_exits_chosen_during_the_iterations_keep_no_answers():
    """The exits' inside tests while choosing during the iterations (``loose``: the smoothing moves
    on from their targets) keep nothing in the bodies' memos; the final pass's do (its targets
    are the output, asked again when it is measured)."""
    v, f = make("sphere")
    bodies = [Body(v + [-0.6, 0, 0], f), Body(v + [0.6, 0, 0], f)]
    pos, topo = sheet_over("lens", n=12, z=0.0, half=0.3)
    resolver = CollisionResolver(topo, bodies, CollisionSettings(thickness=0.01))
    exits = resolver._exits
    p = pos.astype(np.float64)
    idx, per_body = resolver._group(exits.inside_points(p))
    kept = [b._memo.n for b in bodies]
    assert idx.size == len(p) and min(kept) > 0
    none = (np.zeros(idx.size, dtype=bool),) + (np.zeros((idx.size, 3)),) * 3  # no preferred side
    loose = exits.choose(idx, p[idx], per_body, 1e-4, 0.05, none, loose=True)
    assert [b._memo.n for b in bodies] == kept and exits.remember
    strict = exits.choose(idx, p[idx], per_body, 1e-4, 0.05, none)
    assert all(b._memo.n > n for b, n in zip(bodies, kept))
    assert loose.found.all() and strict.found.all()
    plain = exits.choose(idx, p[idx], per_body, 1e-4, 0.05)  # no preferred sides given at all: the same
    assert np.array_equal(plain.target, strict.target) and np.array_equal(plain.found, strict.found)


def test_no_bodies_empty_body_and_far_body_change_nothing():
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    expected = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=20, lam=0.5))
    empty = Body(v, np.zeros((0, 3), dtype=np.int64))
    far = Body(v + 100.0, f)
    for bodies in ([], empty, [empty], far):
        out, resolver = run_layer(topo, pos, bodies, CollisionSettings())
        np.testing.assert_array_equal(out, expected)
        assert resolver.stats.pushed == 0 and resolver.stats.max_depth_after == 0.0


# -- the resolver's shortcuts give the answers of the plain computation ------------------------------


def test_cover_answers_are_exact_and_their_radii_hold():
    """The seeded test with answers spread along cloth edges: every inside answer is the exact one,
    and every answer holds within its radius (no surface nearer than it)."""
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = draped_sheet(n=40, gap=0.004)
    # some vertices inside (a generator of its own: the answers do not depend on the tests before)
    pos = pos + np.random.default_rng(3).normal(scale=0.01, size=pos.shape).astype(np.float32)
    resolver = CollisionResolver(topo, body)
    idx = np.flatnonzero(body.in_box(pos.astype(np.float64)))
    p = pos[idx].astype(np.float64)
    c = resolver._cover(body, resolver._states[0], idx, p, resolver._reuse_radius[0])
    assert resolver.stats.queries < idx.size  # some answers came through neighbours
    truth = winding_numbers(p, v, f) > 0.5
    assert truth.sum() > 20 and (~truth).sum() > 20
    np.testing.assert_array_equal(c["inside"], truth)
    d = distance_to_mesh(p, v, f)
    assert (c["radius"] <= d * (1 + 1e-9) + 1e-12).all()
    assert (c["radius"] > 0).mean() > 0.5


def test_classify_near_flag_changes_nothing():
    v, f = make("torus")
    body = Body(v, f)
    pts = probe_points(v, f)
    far, _, _ = body.classify_far(pts)
    near = pts[~far]
    a, b = body.classify(near), body.classify(near, near=True)
    for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist", "margin"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_offset_smoothing_reuses_its_region_with_the_same_result():
    """The offsets smoothed on a region kept from a larger held set equal a fresh computation, and
    both equal plain Jacobi steps over the whole mesh (held vertices fixed)."""
    pos, topo = draped_sheet(n=30)
    settings = CollisionSettings(thickness=0.01, offset_iterations=4, offset_lambda=0.5)
    rng = np.random.default_rng(5)
    big = np.unique(rng.integers(0, topo.n_verts, 60))
    small = big[::3]
    vec_big = rng.normal(size=(big.size, 3)).astype(np.float32)
    vec_small = rng.normal(size=(small.size, 3)).astype(np.float32)
    reused = CollisionResolver(topo, [], settings)
    reused._smooth_offsets(big, vec_big)
    plan = reused._plan
    region_r, disp_r = reused._smooth_offsets(small, vec_small)
    assert reused._plan is plan  # the region was kept
    region_f, disp_f = CollisionResolver(topo, [], settings)._smooth_offsets(small, vec_small)
    full_r = np.zeros((topo.n_verts, 3), np.float32)
    full_r[region_r] = disp_r
    full_f = np.zeros((topo.n_verts, 3), np.float32)
    full_f[region_f] = disp_f
    np.testing.assert_array_equal(full_r, full_f)
    ref = np.zeros((topo.n_verts, 3), np.float64)
    ref[small] = vec_small
    free = np.ones(topo.n_verts, dtype=bool)
    free[small] = False
    for _ in range(settings.offset_iterations):
        mean = np.stack([topo.neighbour_mean(ref[:, k]) for k in range(3)], axis=1)
        ref[free] += settings.offset_lambda * (mean[free] - ref[free])
    np.testing.assert_allclose(full_r, ref, rtol=1e-5, atol=1e-6)
    # a held vertex outside the kept region: a new region
    outside = np.setdiff1d(np.arange(topo.n_verts), region_r)[:1]
    reused._smooth_offsets(np.concatenate([small, outside]), np.ones((small.size + 1, 3), np.float32))
    assert reused._plan is not plan


def test_offset_region_is_kept_within_its_rings_and_across_frames():
    """The offsets' region is kept while the held vertices stay within ``PLAN_RINGS`` rings of
    those it was built for and are not far fewer (``PLAN_SHRINK``); the next frame on the same
    topology takes it over from the memory, with the same output bit for bit as without it."""
    from foldsmooth_addon.core.collision import PLAN_RINGS, PLAN_SHRINK
    from foldsmooth_addon.core.fields import ring_distance
    pos, topo = draped_sheet(n=30)
    settings = CollisionSettings(thickness=0.01)
    rng = np.random.default_rng(6)
    held = np.unique(rng.integers(0, topo.n_verts, 40))
    mark = np.zeros(topo.n_verts, dtype=bool)
    mark[held] = True
    dist = ring_distance(topo, mark, PLAN_RINGS + 1)
    resolver = CollisionResolver(topo, [], settings)
    resolver._smooth_offsets(held, np.ones((held.size, 3), np.float32))
    plan = resolver._plan
    for ring, kept in ((PLAN_RINGS, True), (PLAN_RINGS + 1, False)):
        moved = np.concatenate([held[3:], np.flatnonzero(dist == ring)[:3]])
        vec = rng.normal(size=(moved.size, 3)).astype(np.float32)
        region, disp = resolver._smooth_offsets(moved, vec)
        assert (resolver._plan is plan) == kept
        fresh = CollisionResolver(topo, [], settings)._smooth_offsets(moved, vec)
        full = [np.zeros((topo.n_verts, 3), np.float32) for _ in range(2)]
        full[0][region], full[1][fresh[0]] = disp, fresh[1]
        np.testing.assert_array_equal(full[0], full[1])
        resolver._plan, resolver._plan_held, resolver._plan_built = plan, dist <= PLAN_RINGS, held.size
    resolver._smooth_offsets(held[:held.size // PLAN_SHRINK - 1], np.ones((held.size // PLAN_SHRINK - 1, 3), np.float32))
    assert resolver._plan is not plan  # far fewer held: built again
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    body = Body(v, f)
    _, first = _frame(topo, pos, body)
    memory = first.memory()
    assert memory.plan is not None and memory.plan[-1] is first._plan
    moved = pos + np.float32(0.004)
    out, second = _frame(topo, moved, body, memory)
    assert second._plan is first._plan
    alone, third = _frame(topo, moved, body, dataclasses.replace(memory, plan=None))
    assert third._plan is not first._plan
    np.testing.assert_array_equal(out, alone)
    other = CollisionResolver(topo, body, CollisionSettings(thickness=0.02, offset_iterations=2), memory=memory)
    assert other._plan is None  # another reach: not taken over


def test_a_memory_is_only_read_by_the_next_frame():
    """The memory shares the finished resolver's arrays; a next frame computed from it changes
    none of them, so the same frame computed again from it (a frame evaluated twice) gives the
    same output bit for bit."""
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    body = Body(v, f)
    _, first = _frame(topo, pos, body)
    memory = first.memory()
    assert memory.exits[0].any() and memory.offsets is not None

    def arrays(m):
        out = [a.copy() for a in m.exits] + [m.offsets.copy()]
        for entry in m.bodies.values():
            out += [entry[2].copy(), entry[3].copy()]
        return out + [a.copy() for a in m.faces.values()]

    before = arrays(memory)
    moved = pos + np.float32(0.004)
    out, _ = _frame(topo, moved, body, memory)
    for a, b in zip(before, arrays(memory)):
        np.testing.assert_array_equal(a, b)
    again, _ = _frame(topo, moved, body, memory)
    np.testing.assert_array_equal(out, again)


def test_wedge_is_the_nearest_point_outside_its_planes():
    """``exits.wedge`` on a batch mixing one-plane rows (g1 = g2) and two-plane rows: each row's
    point is the nearest to p outside both planes (margin beyond them), checked against scipy's
    constrained minimiser, the one-plane rows exactly p moved onto the plane where behind it; a
    batch of one kind gives the same rows."""
    from scipy.optimize import minimize
    from foldsmooth_addon.core.exits import wedge
    rng = np.random.default_rng(8)
    m, margin = 60, 0.01
    p = rng.normal(size=(m, 3))
    y = rng.normal(size=(m, 3)) * 0.3
    g1 = rng.normal(size=(m, 3))
    g1 /= np.linalg.norm(g1, axis=1, keepdims=True)
    g2 = rng.normal(size=(m, 3))
    g2 /= np.linalg.norm(g2, axis=1, keepdims=True)
    one = np.arange(m) % 3 == 0
    g2[one] = g1[one]
    out = wedge(p, y, g1, g2, margin)
    d1 = np.einsum("ij,ij->i", p - y, g1) - margin
    np.testing.assert_array_equal(out[one], p[one] - np.minimum(d1[one], 0.0)[:, None] * g1[one])
    for i in np.flatnonzero(~one):
        cons = [{"type": "ineq", "fun": lambda x, g=g: (x - y[i]) @ g - margin} for g in (g1[i], g2[i])]
        ref = minimize(lambda x: np.sum((x - p[i]) ** 2), p[i], constraints=cons, method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 200}).x
        np.testing.assert_allclose(out[i], ref, atol=1e-6)
    for rows in (np.flatnonzero(one), np.flatnonzero(~one)):
        np.testing.assert_array_equal(wedge(p[rows], y[rows], g1[rows], g2[rows], margin), out[rows])


def test_carried_offsets_fall_alike_in_and_out_of_the_region():
    """Last frame's offsets fall by ``OFFSET_STEP`` × the thickness bit for bit the same whether
    this evaluation's region holds their vertices with offset 0 or leaves them out (so a larger
    region, kept from other evaluations or frames, changes no result), and by that step exactly."""
    from foldsmooth_addon.core.collision import OFFSET_STEP
    pos, topo = draped_sheet(n=30)
    thickness = 0.01
    settings = CollisionSettings(thickness=thickness)
    rng = np.random.default_rng(11)
    rows = rng.choice(topo.n_verts, 200, replace=False)
    field = np.zeros((topo.n_verts, 3), np.float32)
    field[rows] = (rng.normal(size=(rows.size, 3)) * thickness).astype(np.float32)
    pushed, zero = rows[:40], rows[40:]  # a region: the pushed ones (a new offset) and more with 0
    disp = rng.normal(size=(pushed.size, 3)).astype(np.float32) * np.float32(thickness)

    def follow(region_rows, region_disp):
        resolver = CollisionResolver(topo, [], settings, memory=CollisionMemory({}, offsets=field))
        region, out = resolver._follow_carried(region_rows, region_disp)
        full = np.zeros((topo.n_verts, 3), np.float32)
        full[region] = out
        return full

    held = follow(np.concatenate([pushed, zero]), np.concatenate([disp, np.zeros((zero.size, 3), np.float32)]))
    left = follow(pushed, disp)
    np.testing.assert_array_equal(held, left)
    old = np.linalg.norm(field[zero].astype(np.float64), axis=1)
    np.testing.assert_allclose(np.linalg.norm(left[zero].astype(np.float64), axis=1),
                               np.maximum(old - OFFSET_STEP * thickness, 0.0), rtol=1e-5, atol=1e-9)


def _frame(topo, pos, body, memory=None, iterations=8):
    resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.02), memory=memory)
    out = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=iterations, lam=0.5),
                                on_iteration=resolver.on_iteration)
    return resolver.final(out), resolver


def test_only_the_last_evaluation_keeps_its_answers_for_the_final_pass():
    """Told how many iterations the smoothing reports (``steps``), the resolver lets the bodies keep
    the query answers of its last evaluation only: the same output bit for bit as keeping every
    evaluation's answers, or none (a kept answer is the one the test gives), and no more points
    sent to the body's query in all (the final pass and the classification of the output ask
    about the last evaluation's positions, never the earlier ones')."""
    import foldsmooth_addon.core.body as body_module
    v, f = make("sphere")
    pos, topo = draped_sheet(n=40, gap=0.004)
    pos = pos - np.array([0.0, 0.0, 0.03], np.float32)  # into the body: pushes on every evaluation
    classify = body_module.Body.classify

    def run(steps, keep_evaluations=True):
        body = Body(v, f)
        asked = [0]
        nearest_face = body.query.nearest_face
        body.query.nearest_face = lambda p, d: (asked.__setitem__(0, asked[0] + len(p)), nearest_face(p, d))[1]
        resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.02), steps=steps)
        hook = resolver.on_iteration
        if not keep_evaluations:  # as if no evaluation kept its answers
            def hook(k, x):
                body_module.Body.classify = lambda self, *a, **kw: classify(self, *a, **{**kw, "remember": False})
                try:
                    resolver.on_iteration(k, x)
                finally:
                    body_module.Body.classify = classify
        out = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=8, lam=0.5), on_iteration=hook)
        return resolver.final(out), resolver.stats, asked[0]

    every, last, none = run(None), run(8), run(8, keep_evaluations=False)
    assert np.array_equal(every[0], last[0]) and np.array_equal(every[0], none[0])
    assert last[1].pushed > 100 and last[1].inside_after == 0
    assert none[2] >= last[2] <= every[2]


def test_last_frames_exits_follow_the_nearest_moved_body():
    """Two overlapping spheres that moved since last frame: each exit carried in the memory goes
    onto the surface, as it is now, of the body nearest it (the margin off it, along its
    normal), whichever body's surface that is and however far both are (brute-force distances;
    some exits lie far above the gap between them, nearly as far from both)."""
    from winding import nearest_points
    v, f = make("sphere")
    shift = np.array([0.004, -0.003, 0.002])
    olds = [Body(v + [-0.8, 0, 0], f, name="a"), Body(v + [0.8, 0, 0], f, name="b")]
    bodies = [Body(b.verts + shift, f, name=b.name, like=b) for b in olds]
    _, topo = draped_sheet(n=12)
    n = topo.n_verts
    # exit points around both spheres, from on a surface to half a radius off, near one or the other
    d = RNG.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    y = np.where((np.arange(n) % 2 == 0)[:, None], [-0.8, 0, 0], [0.8, 0, 0]) + d * RNG.uniform(1.0, 1.5, (n, 1))
    # and some far above the gap between them, a little nearer one than the other
    far = np.arange(n) % 5 == 0
    y[far] = np.stack([RNG.uniform(-0.1, 0.1, far.sum()), RNG.uniform(-0.2, 0.2, far.sum()),
                       RNG.uniform(1.5, 2.5, far.sum())], axis=1)
    has = np.ones(n, dtype=bool)
    memory = collision.CollisionMemory(bodies={}, exits=(has, y, d, d))
    resolver = CollisionResolver(topo, bodies, CollisionSettings(thickness=0.02), memory=memory)
    got, moved, g1, g2 = resolver._side_mem
    near = [nearest_points(y, b.verts, b.tris) for b in bodies]
    which = np.argmin([dist for _, dist in near], axis=0)
    assert 0.3 < which.mean() < 0.7 and got.all()
    q = np.where((which == 0)[:, None], near[0][0], near[1][0])
    margin = resolver._margin
    np.testing.assert_allclose(moved, q + margin * g1, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(moved - q, axis=1), margin, rtol=1e-6)
    np.testing.assert_array_equal(g1, g2)


def _turn(angle, axis=0):
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(3)
    i, j = [k for k in range(3) if k != axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


@pytest.mark.parametrize("move", ["static", "toward", "swell", "turn", "retriangulated"])
def test_answers_carried_to_the_next_frame_keep_the_guarantee(move):
    """Frame 2 with frame 1's answers: no vertex inside, the same pushes as without them, and far
    fewer queries when the body stood still. A body that moved as a whole (3 cm into the cloth,
    or turned with the cloth on it) carries every answer, its tangent planes and last frame's
    exits moved with it; one that changed shape (3 % larger) shrinks every carried answer by its
    largest move (the vertices it reached are tested again) and carries no plane; other
    triangles drop them."""
    v, f = make("sphere")
    pos, topo = draped_sheet(n=40, gap=0.004)
    body1 = Body(v, f)
    _, first = _frame(topo, pos, body1)
    memory = first.memory()
    moved = pos + np.random.default_rng(3).normal(0, 0.002, pos.shape).astype(np.float32)  # the cloth moved a little too
    if move == "static":
        body2, v2, f2 = body1, v, f
    elif move == "retriangulated":
        v2, f2 = v, f[:, [0, 2, 1]][::-1][:, [0, 2, 1]]  # the same surface, triangles in another order
        body2 = Body(v2, f2)
    else:
        if move == "toward":  # 3 cm up, into the cloth that lay 1.5 cm above it
            rot, shift = np.eye(3), np.array([0.0, 0.0, 0.03])
        elif move == "swell":
            rot, shift = 1.03 * np.eye(3), np.zeros(3)
        else:  # 12 degrees about a line 0.4 off the centre, the cloth turning with it (as a sleeve on an arm)
            pivot = np.array([0.0, 0.4, 0.0])
            rot = _turn(np.radians(12.0))
            shift = pivot - rot @ pivot
            moved = (moved.astype(np.float64) @ rot.T + shift).astype(np.float32)
        v2, f2 = v @ rot.T + shift, f
        body2 = Body(v2, f2, like=body1)
    # the answers alone: both frames in playback after a frame without offsets (the offsets
    # carried over are test_offsets_come_down_gradually_in_playback's)
    with_memory, carried = _frame(topo, moved, body2, dataclasses.replace(memory, offsets=None))
    fresh, alone = _frame(topo, moved, Body(v2, f2), CollisionMemory({}))
    assert not (winding_numbers(with_memory, v2, f2) > 0.5).any()
    assert carried.stats.max_depth_after == 0.0
    # the exact tests agree; pushes onto a neighbour's tangent plane during the iterations differ a
    # little, and so do the later iterations
    differ = (carried.pushed | carried.final_pushed) != (alone.pushed | alone.final_pushed)
    assert alone.stats.pushed > 50 and differ.sum() <= 0.1 * alone.stats.pushed
    assert np.abs(with_memory - fresh).max() < 0.02
    offered = int(np.count_nonzero(memory.bodies[body1.name][3] > 0))
    # the tangent planes the iterations test against come along where the body kept its shape
    st = CollisionResolver(topo, body2, CollisionSettings(thickness=0.02), memory=memory)._states[0]
    planes = np.flatnonzero(st.has_plane)
    if move in ("static", "toward", "turn"):
        assert planes.size == np.count_nonzero(memory.planes[body1.name][0]) > 50
        assert distance_to_mesh(st.plane_q[planes].astype(np.float64), v2, f2).max() < 1e-6
    else:
        assert planes.size == 0
    if move in ("static", "turn"):
        assert carried.stats.carried == offered > 0.25 * topo.n_verts
        assert carried.stats.queries < 0.8 * alone.stats.queries, (carried.stats.queries, alone.stats.queries)
    elif move == "toward":
        assert carried.stats.carried == offered  # moved up with the body: they hold where it is now
        assert alone.stats.pushed > first.stats.pushed  # the body really came into the cloth
    elif move == "swell":
        assert 0 < carried.stats.carried < offered
    else:
        assert carried.stats.carried == 0


@pytest.mark.parametrize("kind", ["sphere", "torus"])
def test_exits_beyond_a_triangles_support_need_no_query(kind):
    """The resolver certifies a point offered as a vertex's exit outside a body, without a query,
    when it lies beyond the body's extent along the normal of the triangle last found nearest the
    vertex (or a neighbour of it) by more than the exits' "close" distance: every certified point
    is outside (winding number) and at least that far (exact distance), on a torus (concave)
    too; just outside a convex body nearly every point is certified."""
    v, f = make(kind)
    pos, topo = draped_sheet(n=20)
    resolver = CollisionResolver(topo, Body(v, f), CollisionSettings(thickness=0.02))
    close = resolver._exits.close
    tm = trimesh.Trimesh(v, f, process=False)
    sp, fi = trimesh.sample.sample_surface(tm, topo.n_verts, seed=5)
    n = tm.face_normals[fi]
    off = RNG.choice([-1.0, 1.0], (len(sp), 1)) * RNG.choice([0.2, 1.0, 3.0, 50.0], (len(sp), 1)) * close
    pts = sp + n * off + RNG.normal(0, 0.02, sp.shape) * (RNG.uniform(size=(len(sp), 1)) < 0.3)
    resolver._states[0].face[:] = fi  # the vertices' nearest triangles, as an inside test leaves them
    vertices = np.arange(topo.n_verts)
    ok = resolver._beyond_support(0, vertices, pts)
    assert ok.any()
    assert not (winding_numbers(pts[ok], v, f) > 0.5).any()
    assert (distance_to_mesh(pts[ok], v, f) > close).all()
    if kind == "sphere":
        clear = (off[:, 0] >= 3.0 * close) & (np.linalg.norm(pts - sp, axis=1) <= np.abs(off[:, 0]) + 1e-12)
        assert ok[clear].mean() > 0.9
    # exactly the points beyond one of the four planes (the triangle's and its three edge
    # neighbours', found here from the triangle list), each plane at the body's farthest vertex
    by_edge = {}
    for t, tri in enumerate(f):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            by_edge.setdefault(tuple(sorted((tri[a], tri[b]))), []).append(t)
    normals = resolver.bodies[0].face_normals
    lift = np.full(len(pts), -np.inf)
    for i, t in enumerate(fi):
        tri = f[t]
        faces = {t} | {u for a, b in ((0, 1), (1, 2), (2, 0)) for u in by_edge[tuple(sorted((tri[a], tri[b])))]}
        for u in faces:
            lift[i] = max(lift[i], pts[i] @ normals[u] - (v @ normals[u]).max())
    limit = resolver.bodies[0].eps + close
    sure = np.abs(lift - limit) > 1e-9
    np.testing.assert_array_equal(ok[sure], (lift > limit)[sure])
    # and the exits' inside tests take the certified points' answers from it, the others' from queries
    blocked = resolver._exits.inside_any(pts, vertices=vertices)
    np.testing.assert_array_equal(blocked, resolver._exits.inside_any(pts))


@pytest.mark.parametrize("rings", [1, 2])
def test_seeds_are_the_largest_within_their_rings(rings):
    """The inside tests' seeds (``_is_local_max`` on the batch's neighbour table): exactly the
    vertices with a value >= 0 that no vertex within ``rings`` rings of the batch (walked here
    along the cloth's edges) exceeds, on a triangulated cloth (up to 6 neighbours) and a
    shuffled batch without some of its vertices."""
    pos, fs, fz, cv = grid(9, 7)
    topo = Topology.from_triangles(len(pos), np.asarray(cv).reshape(-1, 4)[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3))
    resolver = CollisionResolver(topo, Body(*make("sphere")))
    idx = RNG.permutation(topo.n_verts)[:50]
    values = RNG.permutation(idx.size) - 8  # a few -1 and below: not candidates
    got = collision._is_local_max(values, resolver._local_table(idx), rings)
    slot = {int(v): i for i, v in enumerate(idx)}
    nbrs = {i: set() for i in range(topo.n_verts)}
    for a, b in topo.edges:
        nbrs[int(a)].add(int(b))
        nbrs[int(b)].add(int(a))
    for i, v in enumerate(idx):
        seen, ring = {int(v)}, {int(v)}
        for _ in range(rings):  # within the batch: the walk goes through batch vertices only
            ring = {u for w in ring for u in nbrs[w] if u in slot} - seen
            seen |= ring
        expect = values[i] >= 0 and all(values[slot[u]] <= values[i] for u in seen)
        assert got[i] == expect, (i, v)
    assert got.any() and not got.all()


def test_offsets_come_down_gradually_in_playback():
    """Frame 1 pushes the sunk cap out by the thickness; on frames 2 and 3 the sphere has dropped
    away: the offsets come down by ``OFFSET_STEP`` × the thickness a frame (no pop), and a
    resolver without reuse carries nothing (the frame alone)."""
    from foldsmooth_addon.core.collision import OFFSET_STEP
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    thickness = 0.02
    _, first = _frame(topo, pos, Body(v, f))
    held = np.linalg.norm(first.memory().offsets, axis=1)
    full = held >= thickness * (1 - 1e-4)
    assert full.sum() > 50
    away = Body(v - [0.0, 0.0, 1.0], f)  # far below the sheet: nothing inside
    fresh, alone = _frame(topo, pos, away)
    assert alone.stats.pushed == 0 and alone.memory().offsets is None
    memory = first.memory()
    for k in (1, 2):
        out, res = _frame(topo, pos, away, memory)
        memory = res.memory()
        left = np.linalg.norm(memory.offsets, axis=1)
        assert np.allclose(left[full], thickness * (1 - k * OFFSET_STEP), rtol=1e-3)
        assert (left <= np.maximum(held - k * OFFSET_STEP * thickness, 0) + 1e-6).all()
        lift = np.einsum("ij,ij->i", out - fresh, first.memory().offsets / np.maximum(held, 1e-12)[:, None])
        assert np.median(lift[full]) > 0.5 * thickness * (1 - k * OFFSET_STEP)  # the cloth is still up there
    plain = CollisionResolver(topo, away, CollisionSettings(thickness=thickness, reuse=False), memory=first.memory())
    out = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", iterations=8, lam=0.5), on_iteration=plain.on_iteration)
    assert np.array_equal(plain.final(out), fresh)


def test_offsets_go_up_gradually_in_playback():
    """Frame 1 the sphere lies far below the sheet (nothing pushed); on frames 2 and 3 it has risen
    into it: the sunk cap goes out of the sphere at once (nothing inside), and out to the thickness
    by ``OFFSET_STEP`` × the thickness a frame (no pop); a frame alone pushes it out to the whole
    thickness."""
    from foldsmooth_addon.core.collision import OFFSET_STEP
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    thickness = 0.02
    _, before = _frame(topo, pos, Body(v - [0.0, 0.0, 1.0], f))
    memory = before.memory()
    assert before.stats.pushed == 0 and memory.offsets is None
    _, alone = _frame(topo, pos, Body(v, f))
    full = np.linalg.norm(alone.memory().offsets, axis=1)
    assert (full >= thickness * (1 - 1e-4)).sum() > 50
    for k in (1, 2):
        out, res = _frame(topo, pos, Body(v, f), memory)
        memory = res.memory()
        got = np.linalg.norm(memory.offsets, axis=1)
        assert got.max() <= k * OFFSET_STEP * thickness * (1 + 1e-4)
        assert np.isclose(got, k * OFFSET_STEP * thickness, rtol=1e-3).sum() > 50
        assert res.stats.inside_after == 0 and not (winding_numbers(out, v, f) > 0.5).any()


def test_last_frames_exits_follow_a_moving_body():
    """The sheet sunk into the sphere's cap, then the sphere 2 cm lower: the vertices still inside
    leave by last frame's side but onto the surface where it is now, not onto the tangent planes
    where it was (which would hold the cloth up in the air)."""
    v, f = make("sphere")
    pos, topo = sheet_over("sphere", z=0.85)
    thickness = 0.02
    _, first = _frame(topo, pos, Body(v, f))
    moved = v - [0.0, 0.0, 0.02]
    body2 = Body(moved, f, like=Body(v, f))
    out, res = _frame(topo, pos, body2, first.memory())
    pushed = res.last_pushed & ~res.final_pushed
    assert pushed.sum() > 50
    assert not (winding_numbers(out, moved, f) > 0.5).any()
    d = distance_to_mesh(out[pushed], moved, f)
    fresh, alone = _frame(topo, pos, Body(moved, f))
    d_fresh = distance_to_mesh(fresh[alone.last_pushed & ~alone.final_pushed], moved, f)
    assert abs(np.median(d) - thickness) < 0.1 * thickness
    assert np.percentile(d, 95) < np.percentile(d_fresh, 95) + 0.25 * thickness


def test_layer_state_carries_the_answers_only_to_the_next_frame():
    from foldsmooth_addon.core.pipeline import LayerSettings
    from foldsmooth_addon.core.pipeline import run_layer as layer_run
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = draped_sheet(n=30, gap=0.004)
    layer = LayerSettings(target="ALL", smoothing=SmoothSettings("LAPLACIAN", 6, 0.5),
                          collision=CollisionSettings(thickness=0.02))
    r1 = layer_run(topo, pos, layer, frame=1, bodies=body)
    assert r1.state.collision is not None and r1.stats["collision"]["carried"] == 0
    moved = pos + np.float32([0.0, 0.0, 2e-3])  # (the same cloth again would be frame 1's, held)
    r2 = layer_run(topo, moved, layer, state=r1.state, frame=2, bodies=body)
    assert r2.stats["collision"]["carried"] > 0
    r4 = layer_run(topo, pos, layer, state=r2.state, frame=4, bodies=body)  # a jump: no history
    assert r4.stats["collision"]["carried"] == 0
    for r in (r1, r2, r4):
        assert not (winding_numbers(r.positions, v, f) > 0.5).any()


def test_repeated_points_are_asked_once_with_the_same_answers():
    """A point given several times (cloth edges traced from a shared end) is sent to the query
    once; every copy gets its answer. Points that only share a hash of their bits stay apart."""
    from foldsmooth_addon.core.body import _distinct
    v, f = make("torus")
    body = Body(v, f)
    pts = probe_points(v, f, n_random=300, n_surface=200)
    near = pts[~body.classify_far(pts)[0]]
    order = RNG.permutation(np.concatenate([np.arange(len(near))] * 3 + [np.arange(0, len(near), 7)]))
    rep = near[order]
    a, b = body.classify(near), Body(v, f).classify(rep)  # a body of its own: nothing asked before
    assert b.queried == a.queried == len(near)
    for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist", "margin"):
        np.testing.assert_array_equal(getattr(b, field), getattr(a, field)[order])
    w = winding_numbers(rep, v, f)
    clear = np.abs(w - 0.5) > 0.25
    np.testing.assert_array_equal(b.inside[clear], w[clear] > 0.5)
    # two different points whose bits hash alike (z chosen to cancel the hash of x and y)
    p1, p2 = colliding_points(0.3, 0.2, 0.25)
    both = np.concatenate([p1, p2, p1])
    kept, repeat, src, _ = _distinct(both, np.arange(3))
    np.testing.assert_array_equal(kept, [0, 1])
    np.testing.assert_array_equal(repeat, [2])
    np.testing.assert_array_equal(src, [0])
    np.testing.assert_array_equal(body.classify(both).inside, winding_numbers(both, v, f) > 0.5)


def test_points_not_remembered_are_not_looked_up_and_get_the_same_answers():
    """``remember=False`` (the iterations' points): nothing is kept and nothing looked up, every
    point goes to the query, with the answers of a lookup bit for bit."""
    v, f = make("torus")
    body = Body(v, f)
    pts = probe_points(v, f, n_random=300, n_surface=200).astype(np.float32).astype(np.float64)
    near = pts[~body.classify_far(pts)[0]]
    first = body.classify(near)  # kept
    looked_up = body.classify(near)
    asked = body.classify(near, remember=False)
    # only answers with a nearest triangle are kept (none within the query's limit: asked again)
    assert first.queried == len(near) and asked.queried == len(near)
    assert looked_up.queried == np.count_nonzero(first.face < 0) < 0.01 * len(near)
    for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist", "margin"):
        np.testing.assert_array_equal(getattr(asked, field), getattr(looked_up, field))
    fresh = Body(v, f)
    fresh.classify(near, remember=False)
    assert fresh.classify(near).queried == len(near)  # nothing was kept


def colliding_points(x, y, z, accept=lambda p: True):
    """Two different points (1, 3) whose float64 bits have the same key in ``body._point_keys``:
    the second's z cancels the key of its x and y (``accept`` picks among the candidates)."""
    k1, k2, mask = 0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, (1 << 64) - 1

    def bits(v):
        return int(np.array([v], dtype=np.float64).view(np.uint64)[0])

    def key(a, b, c):
        return ((bits(a) * k1) & mask) ^ ((bits(b) * k2) & mask) ^ bits(c)

    for step in range(1, 2000):
        y2 = y + step * 1e-3
        z2 = key(x, y, z) ^ ((bits(x) * k1) & mask) ^ ((bits(y2) * k2) & mask)
        z2 = float(np.array([z2], dtype=np.uint64).view(np.float64)[0])
        p2 = np.array([[x, y2, z2]])
        if np.isfinite(z2) and abs(z2) < 2.0 and accept(p2):
            assert key(x, y2, z2) == key(x, y, z)
            return np.array([[x, y, z]]), p2
    pytest.fail("no colliding point found")


def test_answers_asked_again_bit_for_bit_are_the_bodys_own():
    """A body keeps its query answers for cloth vertices (float32 coordinates) by exact point: the
    same points asked again (in another order, among new ones) are not queried again and get the
    answers a fresh body gives; a vertex one float32 step away, and points between vertices
    (float64 coordinates), are queried; past MEMO_SIZE the older half is dropped and the answers
    stay exact."""
    import foldsmooth_addon.core.body as body_module
    v, f = make("torus")
    pts = probe_points(v, f, n_random=400, n_surface=300).astype(np.float32).astype(np.float64)
    body = Body(v, f)
    near = pts[~body.classify_far(pts)[0]]
    first = body.classify(near)
    assert first.queried == len(near)
    missed = int(np.count_nonzero(first.face < 0))  # no triangle within the limit: not kept
    assert missed < 0.05 * len(near)
    nudged = near[:50].copy()
    nudged[:, 0] = np.nextafter(nudged[:, 0].astype(np.float32), np.float32(np.inf))
    between = near[50:80] + 1e-9  # not float32: never kept
    again = np.concatenate([near[::-1], nudged, between])
    got, ref = body.classify(again), Body(v, f).classify(again)
    assert got.queried == 80 + missed and ref.queried == len(again)
    assert body.classify(between).queried == 30
    for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist", "margin"):
        np.testing.assert_array_equal(getattr(got, field), getattr(ref, field))
    w = winding_numbers(again, v, f)
    clear = np.abs(w - 0.5) > 0.25
    np.testing.assert_array_equal(got.inside[clear], w[clear] > 0.5)
    # overflow: the newest half stays
    small = 256
    old_size, body_module.MEMO_SIZE = body_module.MEMO_SIZE, small
    try:
        b = Body(v, f)
        batches = [near[i:i + 100] for i in range(0, 500, 100)]
        assert len(near) >= 500
        for batch in batches:
            b.classify(batch)
        assert b._memo.n <= small
        last = b.classify(batches[-1])
        assert last.queried == np.count_nonzero(last.face < 0)  # the newest batch is kept (but its misses)
        assert b.classify(batches[0]).queried == 100  # the oldest was dropped
        mixed = np.concatenate(batches)
        got, ref = b.classify(mixed), Body(v, f).classify(mixed)
        for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist"):
            np.testing.assert_array_equal(getattr(got, field), getattr(ref, field))
    finally:
        body_module.MEMO_SIZE = old_size


@pytest.mark.parametrize("bucket", [1, 2, 8])
@pytest.mark.parametrize("batch", [150, 3])
def test_memo_finds_every_kept_point_and_no_other(bucket, batch, monkeypatch):
    """The memo's hash table, with buckets small enough to overflow into the next ones (and
    through a drop of the older half): each kept point is found at its own row (its coordinates
    in the table are its own), points never kept are not found, compared with a plain set.
    Batches of 3 points mostly take ``_index``'s path for rows of different free buckets."""
    import foldsmooth_addon.core.body as body_module
    from foldsmooth_addon.core.body import Classification, _Memo, _point_keys
    monkeypatch.setattr(body_module, "MEMO_BUCKET", bucket)
    monkeypatch.setattr(body_module, "MEMO_SIZE", 512)
    rng = np.random.default_rng(3)
    grid_pts = (np.stack(np.meshgrid(np.arange(20), np.arange(20), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
                * 0.01).astype(np.float32).astype(np.float64)  # nearby points: related keys
    if batch < 150:
        grid_pts = grid_pts[:240]
    memo, kept = _Memo(), []
    for start in range(0, len(grid_pts), batch):
        pts = grid_pts[start:start + batch]
        m = len(pts)
        res = Classification(inside=np.zeros(m, bool), radius=np.full(m, 0.5), face=np.arange(m), nearest=pts,
                             normal=pts, depth=np.zeros(m), dist=np.ones(m), margin=np.zeros(m))
        memo.add(pts, _point_keys(pts), res, np.arange(m))
        kept = (kept + [tuple(q) for q in pts])[-memo.n:]
        asked = np.concatenate([grid_pts, rng.normal(0, 1, (200, 3)).astype(np.float32)])
        found, rows = memo.find(asked, _point_keys(asked))
        kept_set = set(kept)
        expect = np.array([tuple(q) in kept_set for q in asked])
        np.testing.assert_array_equal(found, expect)
        np.testing.assert_array_equal(memo.table[rows[found], :3], asked[found])
    assert batch < 150 or memo.n < len(grid_pts)  # the older half was dropped on the way


@pytest.mark.parametrize("shape", [(7, 5), (4, 3)])  # 58 and 17 grid edges
def test_the_exits_edge_scale_is_the_median_edge_length(shape):
    """The resolver's cloth edge length (the exits' hysteresis scale) is the median of the edge
    lengths at the positions it is given, on a grid (read as strided views) and on the same cloth
    as triangles (gathered), for an odd and an even number of edges."""
    nx, ny = shape
    pos, fs, fz, cv = grid(nx, ny)
    pos = pos + RNG.normal(0, 0.05, pos.shape).astype(np.float32)
    body = Body(*make("sphere"))
    quads = Topology.from_polygons(len(pos), fs, fz, cv)
    assert quads.quad_grid == (ny, nx)
    tris = Topology.from_triangles(len(pos), np.asarray(cv).reshape(-1, 4)[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3))
    for topo in (quads, tris):
        e = topo.edges
        expect = float(np.median(np.linalg.norm(pos[e[:, 1]] - pos[e[:, 0]], axis=1)))
        resolver = CollisionResolver(topo, body)
        resolver._measure_edge(np.ascontiguousarray(pos.T).T)  # as the iterations give it
        assert resolver._edge == expect
        resolver = CollisionResolver(topo, body)
        resolver._measure_edge(pos)  # as the final pass gives it
        assert resolver._edge == expect


@pytest.mark.parametrize("n", [1, 2, 5, 16383, 16384, 50001, 199080])
def test_the_middle_values_are_the_sorted_middle(n):
    """``_middle`` (the median edge's sampled bounds) gives the middle one or two values of the
    sorted values bit for bit: uniform, sorted, heavy-tailed, with many ties, with NaN (sorted
    last), and with a sample that misses the middle (every sampled value the smallest: the bounds
    hold too few values, the whole array is partitioned)."""
    values = RNG.random(n).astype(np.float32)
    ties = np.round(values * 3)
    nan, few_nan = values.copy(), values.copy()
    nan[::3] = np.nan
    few_nan[::10007] = np.nan
    missed = values + np.float32(1.0)
    missed[::max(1, n // collision.MEDIAN_SAMPLE)] = 0.0
    for v in (values, np.sort(values), values ** 8, ties, nan, few_nan, missed):
        expect = np.sort(v)[(n - 1) // 2:n // 2 + 1]
        got = collision._middle(v)
        assert got.dtype == v.dtype
        np.testing.assert_array_equal(got, expect)


def test_memo_tells_points_of_the_same_key_apart():
    """Two different points with the same key: the kept answer of one is not the other's."""
    from foldsmooth_addon.core.body import Classification, _Memo, _point_keys
    p1, p2 = colliding_points(0.3, 0.2, 0.25)
    assert _point_keys(p1)[0] == _point_keys(p2)[0]
    res = Classification(inside=np.ones(1, bool), radius=np.full(1, 0.5), face=np.full(1, 7), nearest=p1 + 0.1,
                         normal=np.array([[0.0, 0.0, 1.0]]), depth=np.full(1, 0.2), dist=np.full(1, 0.2),
                         margin=np.zeros(1))
    memo = _Memo()
    memo.add(p1, _point_keys(p1), res, np.arange(1))
    found, rows = memo.find(np.concatenate([p2, p1]), _point_keys(np.concatenate([p2, p1])))
    np.testing.assert_array_equal(found, [False, True])
    out = Classification(inside=np.zeros(1, bool), radius=np.zeros(1), face=np.full(1, -1), nearest=np.zeros((1, 3)),
                         normal=np.zeros((1, 3)), depth=np.zeros(1), dist=np.zeros(1), margin=np.zeros(1))
    memo.fill(out, np.arange(1), rows[1:])
    for field in ("inside", "radius", "face", "nearest", "normal", "depth", "dist"):
        np.testing.assert_array_equal(getattr(out, field), getattr(res, field))


@pytest.mark.parametrize("layout", ["quads", "triangles"])
def test_the_cut_edges_search_looks_at_the_edges_whose_box_meets_a_body_box(layout):
    """The cut edges' first round looks at exactly the cloth edges whose bounding box meets a
    closed body's box (checked against every edge's box in float64; ends on the box's faces too),
    the long ones among them: a row of the sheet moved across the sphere's box along y (long edges
    between it and the next row) and a column along x; none of a corner that ramps up out of the
    box. On quads and on the same cloth as triangles (their diagonals too)."""
    pos, fs, fz, cv = grid(30, 30, size=3.0)
    pos = pos - np.float32([1.5, 1.5, -0.5])  # through the unit sphere's box at z = 0.5
    pos[:, 2] += 2.0 * np.maximum(pos[:, 0] + pos[:, 1] - 1.0, 0.0)  # one corner ramps up, out of the box
    rows = pos.reshape(30, 30, 3)
    rows[0, :, 1] = 1.2  # the first row (y = -1.5) beyond the far side: its edges to row 1 cross the box
    rows[:, 0, 0] = 1.2  # the first column likewise along x
    v, f = make("sphere")
    body = Body(v + 0.011, f)  # box faces between float32 values: hi[0] rounds up, lo[2] down
    assert np.float32(body.hi[0]) > body.hi[0] and np.float32(body.lo[2]) < body.lo[2]
    rows[5, 5:20, 0] = np.float32(body.hi[0])  # ends on the box's faces, as near as float32 goes
    rows[6, 5:20, 2] = np.float32(body.lo[2])
    rows[7, 5:20, 0] = np.nextafter(np.float32(body.hi[0]), np.float32(np.inf))  # and one float32 step off them
    rows[8, 5:20, 2] = np.nextafter(np.float32(body.lo[2]), np.float32(-np.inf))
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    if layout == "triangles":
        topo = Topology.from_triangles(len(pos), triangulate_quads(fs, fz, cv))
    e = np.asarray(topo.edges)
    a, b = pos[e[:, 0]].astype(np.float64), pos[e[:, 1]].astype(np.float64)
    meets = np.all((np.maximum(a, b) >= body.lo) & (np.minimum(a, b) <= body.hi), axis=1)
    long_y = np.flatnonzero(meets & (np.abs(b - a)[:, 1] > 2.0) & (np.abs(b - a)[:, 0] < 0.2))
    long_x = np.flatnonzero(meets & (np.abs(b - a)[:, 0] > 2.0) & (np.abs(b - a)[:, 1] < 0.2))
    assert long_y.size > 10 and long_x.size > 10 and 0.3 * len(e) < meets.sum() < 0.9 * len(e)
    got, _ = CollisionResolver(topo, body)._edges_near_bodies(np.ascontiguousarray(pos.T))
    np.testing.assert_array_equal(got, np.flatnonzero(meets))


def test_float32_box_tests_answer_as_float64_ones():
    """``Body.in_box`` compares float32 points in float32 with bounds rounded by
    ``float32_bounds``: the same answers as the float64 comparison, for points on every float32
    step around the box's faces (bounds between float32 values, rounded up and down), with and
    without a margin, on rows and on a (3, N) array's transposed view."""
    v, f = make("sphere")
    body = Body(v + 0.011, f)
    steps = np.arange(-3, 4)
    pts = []
    for bound in (body.lo, body.hi, body.lo - 0.0123, body.hi + 0.0123):
        for axis in range(3):
            x = np.float32(bound[axis])
            col = x + steps * np.spacing(x)  # float32 steps around the bound
            p = np.zeros((col.size, 3), dtype=np.float32)
            p[:, axis] = col
            pts.append(p)
    pts = np.concatenate(pts)
    assert pts.dtype == np.float32
    for margin in (0.0, 0.0123):
        want = body.in_box(pts.astype(np.float64), margin)
        assert 0 < want.sum() < len(want)
        np.testing.assert_array_equal(body.in_box(pts, margin), want)
        np.testing.assert_array_equal(body.in_box(np.ascontiguousarray(pts.T).T, margin), want)


def test_body_extents_carry_over_to_a_frame_with_the_same_body_only():
    """The cut edges' certificate uses each body triangle's extent along its normal (the largest
    n · v over the body's vertices, ``_support``), kept per triangle asked about: the next frame's
    resolver takes them over with the memory where its body has the same vertices and triangles;
    a body that moved gets its own. Each is checked against every vertex of its body."""
    v, f = make("cube")
    pos, topo = draped_sheet(n=12)
    body1 = Body(v, f, name="box")
    faces = np.arange(body1.n_tris)

    def extents(body):
        return np.array([max(float(np.dot(body.face_normals[t], x)) for x in body.verts) for t in faces])

    first = CollisionResolver(topo, body1)
    np.testing.assert_allclose(first._support(0, faces[:5]), extents(body1)[:5], rtol=0, atol=1e-12)
    memory = first.memory()
    same = CollisionResolver(topo, Body(v.copy(), f.copy(), name="box"), memory=memory)
    assert same._supports[0] is first._supports[0]
    moved = Body(v + [0.1, 0.2, 0.3], f, name="box")
    other = CollisionResolver(topo, moved, memory=memory)
    assert np.isnan(other._supports[0]).all()
    for resolver, body in ((same, body1), (other, moved)):
        np.testing.assert_allclose(resolver._support(0, faces), extents(body), rtol=0, atol=1e-12)


def _sheet_over_cube_edge(n=8, spacing=0.05, gap=0.005):
    """A strip bent over the unit cube's top edge at x = z = 0.5: rows on the top 5 mm up and down
    the side 5 mm out, the two rows nearest the edge joined by edges that cut across its corner."""
    s = (np.arange(n) - (n - 1) / 2) * spacing  # half a spacing either side of the edge
    y = (np.arange(n) - (n - 1) / 2) * spacing
    S, Y = np.meshgrid(s, y, indexing="xy")
    x = np.where(S < 0, 0.5 + S, 0.5 + gap)
    z = np.where(S < 0, 0.5 + gap, 0.5 - S)
    pos = np.stack([x.ravel(), Y.ravel(), z.ravel()], axis=1).astype(np.float32)
    _, fs, fz, cv = grid(n, n)
    return pos, Topology.from_polygons(len(pos), fs, fz, cv)


def test_a_lift_that_is_no_longer_needed_comes_down_gradually():
    """Frame 1 lifts the strip's edges off the cube's corner; on frame 2 the cube has moved away
    from the still strip: with frame 1's memory each vertex's lift comes down by ``LIFT_RATE`` ×
    the thickness (no pop), without it there is none. Had the strip itself moved that far, its
    lifts would come down at once (``LIFT_FOLLOW``: its motion hides the change). Nothing is
    inside on any frame."""
    from foldsmooth_addon.core.collision import LIFT_FOLLOW, LIFT_RATE
    v, f = make("cube")
    body = Body(v, f)
    pos, topo = _sheet_over_cube_edge()
    settings = CollisionSettings(thickness=0.01)
    first = CollisionResolver(topo, body, settings)
    out1 = first.final(pos)
    lift1 = (out1 - pos).astype(np.float64)
    lifted = np.flatnonzero(np.linalg.norm(lift1, axis=1) > 2 * LIFT_RATE * settings.thickness)
    assert lifted.size >= 8 and first.stats.edges_cutting == 0
    shift = np.float32([0.1, 0.0, 0.1])  # up and out: the strip clear of the cube
    away = Body(v - shift, f)
    later = CollisionResolver(topo, away, settings, memory=first.memory())
    out2 = later.final(pos)
    lift2 = (out2 - pos).astype(np.float64)
    rate = LIFT_RATE * settings.thickness
    step = np.linalg.norm(lift2 - lift1, axis=1)
    assert step.max() <= rate * (1 + 1e-4)
    np.testing.assert_allclose(step[lifted], rate, rtol=1e-3)  # each comes down by the rate
    assert np.array_equal(CollisionResolver(topo, away, settings).final(pos), pos)
    moved = pos + shift  # the strip moved instead, as far as its lifts: they come down at once
    assert LIFT_FOLLOW * np.linalg.norm(shift) > np.linalg.norm(lift1, axis=1).max()
    fast = CollisionResolver(topo, body, settings, memory=first.memory())
    out3 = fast.final(moved)
    assert np.array_equal(out3, moved)
    for resolver, out, cube in ((first, out1, v), (later, out2, v - shift), (fast, out3, v)):
        assert resolver.stats.inside_after == 0 and not (winding_numbers(out, cube, f) > 0.5).any()


def test_nonzero_rows_are_the_rows_with_any_nonzero_entry():
    """The memory's offsets and lifts are read back by their nonzero rows: a nonzero in any one
    column counts (the tiniest too), -0.0 does not; as ``np.any(a != 0, axis=1)`` finds them."""
    from foldsmooth_addon.core.collision import _nonzero_rows
    a = np.zeros((7, 3), np.float32)
    a[1, 0], a[3, 1], a[4, 2], a[5] = 1.0, -2.0, 1e-45, -0.0
    a[6] = [0.5, 0.0, -0.5]
    np.testing.assert_array_equal(_nonzero_rows(a), [1, 3, 4, 6])
    b = RNG.normal(size=(500, 3)).astype(np.float32) * (RNG.random((500, 3)) < 0.3)
    np.testing.assert_array_equal(_nonzero_rows(b), np.flatnonzero(np.any(b != 0, axis=1)))


@pytest.mark.parametrize("kind", ["torus", "cube"])
def test_segments_in_empty_grid_cells_meet_no_triangle(kind):
    """The cut edges' grid certificate: a segment it clears lies in cells of the body's grid that
    no triangle reaches, so no triangle's bounding box meets the segment's (checked against every
    triangle); it clears most short segments away from the surface and none longer than two cells
    along an axis."""
    from foldsmooth_addon.core.collision import _in_empty_cells
    m = (trimesh.creation.torus(1.0, 0.3, major_sections=64, minor_sections=24) if kind == "torus"
         else trimesh.creation.box((1.0, 1.0, 1.0)).subdivide().subdivide().subdivide())  # fine enough for a grid
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    body = Body(v, f)
    g = body.grid
    h = g.h
    a = RNG.uniform(body.lo - 2 * h, body.hi + 2 * h, (4000, 3))
    b = a + RNG.normal(size=a.shape) * RNG.uniform(0.0, 1.5 * h, (len(a), 1))
    a[:500] = RNG.uniform(g.lo + 2.5 * h, g.lo + (g.dims - 2.5) * h, (500, 3))  # in the grid, and
    b[:500] = a[:500] + RNG.choice([-1, 1], (500, 3)) * 2.5 * h  # three cells along every axis
    got = _in_empty_cells(body.grid, a, b)
    assert not got[:500].any()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    tri = v[f]
    tlo, thi = tri.min(axis=1), tri.max(axis=1)
    meets = np.zeros(len(a), dtype=bool)
    for s in range(0, len(a), 500):
        sl = slice(s, s + 500)
        meets[sl] = np.all((hi[sl, None] >= tlo[None]) & (lo[sl, None] <= thi[None]), axis=2).any(axis=1)
    assert not (got & meets).any()
    # most short segments whose box is a cell away from every triangle's are cleared
    far = np.zeros(len(a), dtype=bool)
    for s in range(0, len(a), 500):
        sl = slice(s, s + 500)
        far[sl] = ~np.all((hi[sl, None] + h >= tlo[None]) & (lo[sl, None] - h <= thi[None]), axis=2).any(axis=1)
    far[:500] = False
    assert far.sum() > 500 and got[far].mean() > 0.5, (far.sum(), got[far].mean())


@pytest.mark.parametrize("moved", [3, collision.DEFER_BATCH])
def test_a_few_vertices_wait_for_their_exact_test_until_the_last_evaluation(moved):
    """Between the first and the last evaluation of a frame, a body's few vertices that need an
    exact test (fewer than ``DEFER_BATCH``) wait for the next evaluation, at most ``DEFER_EVALS``
    in a row, and the last evaluation tests every one; a larger batch is tested at once. Here
    vertices of a sheet resting on a sphere are moved into it, far from where they were tested."""
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = draped_sheet(n=20, gap=0.002)  # near enough to be looked at on every evaluation
    steps = 2 + collision.DEFER_EVALS + 2
    resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.0, reuse=False), steps=steps)
    x = np.ascontiguousarray(pos.T)
    resolver.on_iteration(0, x)  # the first evaluation: nothing inside
    assert not resolver.pushed.any()
    top = np.argsort(-pos[:, 2])[:moved]  # the cap's vertices, moved 10 cm into the sphere
    sunk = (pos[top] * np.float32(0.9 / np.linalg.norm(pos[top], axis=1))[:, None]).T
    waits = collision.DEFER_EVALS if moved < collision.DEFER_BATCH else 0
    for k in range(1, steps):
        if k in (1, steps - 1):  # sunk after the first evaluation, and again before the last
            x[:, top] = sunk
        queries = resolver.stats.queries
        resolver.on_iteration(k, x)
        if k <= waits:  # not even tested
            assert resolver.stats.queries == queries, k
        if k in (1 + waits, steps - 1):
            assert resolver.last_pushed[top].all(), k
            assert not body.classify(x[:, top].T.astype(np.float64)).inside.any()  # out again
        else:  # waiting (left where they are), or out already
            assert not resolver.last_pushed[top].any(), k
            assert k > waits or np.array_equal(x[:, top], sunk)
    assert resolver.stats.evaluations == steps


def test_a_few_vertices_found_inside_wait_for_their_exits():
    """The same for exits: a few vertices that the tangent-plane shortcut finds inside (no exact
    test left to wait for) are pushed an evaluation later; the evaluation after one that left some
    leaves none."""
    v, f = make("sphere")
    body = Body(v, f)
    pos, topo = draped_sheet(n=20, gap=0.002)
    resolver = CollisionResolver(topo, body, CollisionSettings(thickness=0.0), steps=6)
    x = np.ascontiguousarray(pos.T)
    resolver.on_iteration(0, x)
    st = resolver._states[0]
    top = np.argsort(-pos[:, 2])[:3]
    assert st.has_plane[top].all()  # tested exactly, near the surface: each keeps its tangent plane
    n, q = st.plane_n[top].astype(np.float64), st.plane_q[top].astype(np.float64)
    p = pos[top].astype(np.float64)
    sunk = (p - (np.einsum("ij,ij->i", p - q, n) + 0.003)[:, None] * n).astype(np.float32).T  # 3 mm behind it
    x[:, top] = sunk
    queries = resolver.stats.queries
    resolver.on_iteration(1, x)
    assert not resolver.last_pushed[top].any() and np.array_equal(x[:, top], sunk)
    assert resolver.stats.queries == queries  # found by the planes, no exit looked for
    resolver.on_iteration(2, x)
    assert resolver.last_pushed[top].all()
    assert not body.classify(x[:, top].T.astype(np.float64)).inside.any()


def test_an_open_floor_with_its_normals_down_is_taken_the_way_the_cloth_lies():
    """A wrinkled sheet resting 5-25 mm above a floor (one quad, open) whose normals point down:
    one-sided, the floor had the sheet behind it and every vertex was pushed through it. The
    pipeline turns an open body the simulated cloth lies behind (``face_the_cloth``): the same
    output as with the normals up, and the stats name the floor."""
    from dataclasses import replace
    from foldsmooth_addon.core.pipeline import run_layer as pipeline_layer
    from foldsmooth_addon.core.presets import preset_layer
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    pos, topo = sheet_over("floor", n=30, z=0.0, half=0.5)
    pos[:, 2] = 0.015 + 0.01 * np.sin(40 * pos[:, 0]) * np.cos(30 * pos[:, 1])
    edge = topo.mean_edge_length(pos)
    layer = replace(preset_layer("smooth-small-folds", edge),
                    collision=CollisionSettings(thickness=0.5 * edge, open_depth=3 * edge))
    up = pipeline_layer(topo, pos, layer, bodies=[Body(v, np.array([[0, 1, 2], [0, 2, 3]]), name="Floor")])
    floor = Body(v, np.array([[0, 2, 1], [0, 3, 2]]), name="Floor")
    down = pipeline_layer(topo, pos, layer, bodies=[floor])
    assert floor.flipped() is floor.flipped()  # a static floor is turned once, not on every frame
    np.testing.assert_array_equal(floor.flipped().face_normals, -floor.face_normals)
    assert up.stats["collision"]["bodies_turned"] == [] and down.stats["collision"]["bodies_turned"] == ["Floor"]
    assert down.positions[:, 2].min() > 0.0
    np.testing.assert_array_equal(down.positions, up.positions)
    # the same floor under a sheet that lies behind only in part (a fifth of it sank 1 cm in): kept
    sunk = pos.copy()
    sunk[: len(pos) // 5, 2] = -0.01
    part = pipeline_layer(topo, sunk, layer, bodies=[Body(v, np.array([[0, 1, 2], [0, 2, 3]]), name="Floor")])
    assert part.stats["collision"]["bodies_turned"] == [] and part.positions[:, 2].min() > 0.0
    # three fifths sunk: about as much on either side, not twice as much behind (FACING_MAJORITY):
    # kept as it is, so that the vote does not turn it back and forth
    sunk[: 3 * len(pos) // 5, 2] = -0.01
    part = pipeline_layer(topo, sunk, layer, bodies=[Body(v, np.array([[0, 1, 2], [0, 2, 3]]), name="Floor")])
    assert part.stats["collision"]["bodies_turned"] == [] and part.positions[:, 2].min() > 0.0


def test_cloth_resting_a_hair_into_a_floor_does_not_turn_it():
    """A sheet resting on a floor whose normals point up, its vertices 0.2-0.8 mm into it (as a
    solver leaves resting cloth): that is contact (``collision.CONTACT``), not cloth behind the
    floor, so it does not vote on the floor's side. Counted as behind, the floor was turned and
    every vertex went under it."""
    from dataclasses import replace
    from foldsmooth_addon.core.pipeline import run_layer as pipeline_layer
    from foldsmooth_addon.core.presets import preset_layer
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    pos, topo = sheet_over("floor", n=30, z=0.0, half=0.5)
    pos[:, 2] = -0.0005 + 0.0003 * np.sin(40 * pos[:, 0]) * np.cos(30 * pos[:, 1])
    edge = topo.mean_edge_length(pos)
    assert collision.CONTACT * 0.5 * edge > 0.0008
    layer = replace(preset_layer("smooth-small-folds", edge),
                    collision=CollisionSettings(thickness=0.5 * edge, open_depth=3 * edge))
    res = pipeline_layer(topo, pos, layer, bodies=[Body(v, np.array([[0, 1, 2], [0, 2, 3]]), name="Floor")])
    assert res.stats["collision"]["bodies_turned"] == []
    assert res.positions[:, 2].min() > 0.0


@pytest.mark.parametrize("reverse", [False, True])
def test_plane_reach_is_each_bent_edges_distance_plus_the_tolerance_over_its_sine(reverse):
    """``Body.plane_reach`` against a direct computation: per edge of the point's triangle, the
    distance to the edge's line plus the tolerance over the sine of the angle to the triangle
    across it (trimesh's face adjacency angles), the least of the three; an icosphere, wound
    either way (a body wound inside out is turned round). A cube's faces have only sharp edges
    (and a flat diagonal): no reach limit from them (the sharp ones are ``interior_margin``'s)."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    tris = np.asarray(mesh.faces)[:, [0, 2, 1]] if reverse else np.asarray(mesh.faces)
    body = Body(np.asarray(mesh.vertices), tris)
    faces = RNG.integers(0, len(tris), 400)
    q = np.einsum("ik,ikj->ij", RNG.dirichlet([1, 1, 1], 400), body.verts[body.tris[faces]])
    sine = {tuple(sorted(e)): np.sin(a) for e, a in zip(mesh.face_adjacency_edges, mesh.face_adjacency_angles)}
    want = np.full(400, np.inf)
    for k in range(3):
        a, b = body.verts[body.tris[faces, k]], body.verts[body.tris[faces, (k + 1) % 3]]
        d = np.linalg.norm(np.cross(q - a, b - a), axis=1) / np.linalg.norm(b - a, axis=1)
        s = np.array([sine[tuple(sorted(e))] for e in body.tris[faces][:, [k, (k + 1) % 3]]])
        want = np.minimum(want, d + 0.01 / s)
    np.testing.assert_allclose(body.plane_reach(faces, q, 0.01), want, rtol=1e-9)
    v, f = make("cube")
    cube = Body(v, f)
    assert np.isinf(cube.plane_reach(np.arange(len(f)), v[f].mean(axis=1), 0.01)).all()


def test_a_kept_tangent_plane_is_not_used_where_the_facets_beyond_it_leave_it():
    """In playback, a vertex tested against the tangent plane kept from last frame is pushed onto
    that plane when behind it. On a coarse body (an icosphere of 320 facets, 12 degrees between
    neighbours) the plane of one facet lies above the next: cloth that slid over the facets into
    the body was pushed up to 19 mm too far out (a fifth of its edge). The plane is used only as
    far as the surface stays within ``PLANE_TOLERANCE`` of it: each vertex the cloth has inside
    ends within that of the surface (exact distance, brute force), 8 mm at most here."""
    v, f = make("sphere")
    body = Body(v, f)
    above, topo = draped_sheet(n=40, gap=0.02)  # last frame: 2 cm over the cap, tested exactly
    settings = CollisionSettings(thickness=0.0)
    first = CollisionResolver(topo, body, settings, steps=1)
    first.on_iteration(0, np.ascontiguousarray(above.T))
    first.final(above)
    assert not first.pushed.any() and first._states[0].has_plane.sum() > 300
    below, _ = draped_sheet(n=40, gap=-0.03)  # now 3 cm inside, turned: slid up to 7 cm
    turn = 0.1
    c, s = np.cos(turn), np.sin(turn)
    moved = (below.astype(np.float64) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])).astype(np.float32)
    second = CollisionResolver(topo, body, settings, memory=first.memory(), steps=1)
    x = np.ascontiguousarray(moved.T)
    second.on_iteration(0, x)
    out = second.final(x.T)
    sunk = winding_numbers(moved.astype(np.float64), v, f) > 0.5
    assert sunk.sum() > 300
    gap = distance_to_mesh(out[sunk], v, f)
    tolerance = collision.PLANE_TOLERANCE * second._edge
    assert gap.max() <= tolerance and gap.max() < 0.0096, (gap.max(), tolerance)  # 19.2 mm without the limit


def test_cloth_resting_a_hair_into_the_floor_is_not_held():
    """A wrinkled tube lying on a floor (an open body), its bottom row 0.3 mm into it, as a solver
    leaves resting cloth: that is contact, not cloth trapped in a body (``collision.CONTACT``),
    so it takes the layer's corrections (Keep Shape) as the cloth around it does, and with
    collision the layer gives what it gives without (held, those vertices went 0.24 × the
    thickness off it with smooth-all, 0.14 with smooth-small-folds; a bag's bottom rose 98 mm).
    The simulated depth the resolver measures is the floor's own (independent: -z)."""
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import preset_layer
    from foldsmooth_addon.core.topology import topology_for
    from meshes import flared_tube
    pos, fs, fz, cv = flared_tube(48, 40, r0=0.2, r1=0.2, height=1.2)
    p = pos.astype(np.float64)[:, ::-1].copy()  # lying along x
    a = np.arctan2(p[:, 1], p[:, 2])
    p[:, 1:] *= (1 + 0.04 * np.sin(6 * a) * np.sin(9 * p[:, 0]))[:, None]  # wrinkles
    p[:, 2] -= p[:, 2].min() + 3e-4
    topo = topology_for(len(p), fs, fz, cv)
    edge = topo.mean_edge_length(p)
    floor = Body(np.array([[-2, -2, 0], [2, -2, 0], [-2, 2, 0], [2, 2, 0.0]]), np.array([[0, 1, 3], [0, 3, 2]]))
    th = 0.5 * edge
    contact = p[:, 2] < 0
    assert 5 < contact.sum() < 50 and 3e-4 < collision.CONTACT * th
    settings = CollisionSettings(thickness=th, open_depth=3 * edge)
    resolver = CollisionResolver(topo, [floor], settings, simulated=p)
    np.testing.assert_allclose(resolver.simulated_depth()[contact], -p[contact, 2], atol=1e-6)
    assert (resolver.simulated_depth()[~contact] == 0).all()
    for name in ("smooth-all", "smooth-small-folds"):
        layer = dataclasses.replace(preset_layer(name, edge), move_step=None)
        free = run_layer(topo, p, layer).positions
        res = run_layer(topo, p, dataclasses.replace(layer, collision=settings), bodies=[floor])
        assert res.stats["collision"]["inside_after"] == 0
        off = np.linalg.norm(res.positions.astype(np.float64) - free, axis=1)
        assert off[contact].max() < 0.02 * th, (name, off[contact].max() / th)
