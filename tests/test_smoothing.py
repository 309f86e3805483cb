import numpy as np
import pytest
import trimesh

from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother, smooth
from foldsmooth_addon.core.topology import Topology
from meshes import fan, grid, lists_to_polygons, neighbour_sets, ngon_disk, reference_step, triangulate_quads

RNG = np.random.default_rng(7)


def noisy_sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    v = (m.vertices * (1 + 0.05 * RNG.standard_normal((len(m.vertices), 1)))).astype(np.float32)
    return v, m.faces


def bumpy_grid(n=30):
    pos, fs, fz, cv = grid(n, n, z=lambda x, y: 0.02 * np.sin(25 * x) * np.cos(21 * y))
    return pos, Topology.from_polygons(len(pos), fs, fz, cv), (fs, fz, cv)


# trimesh's explicit Laplacian is our uniform Laplacian with volume_constraint off (otherwise it
# rescales the mesh to its starting volume after every step). Its Taubin counts λ and μ steps as
# separate iterations and takes ν = -μ: trimesh(iterations=2N, lamb=λ, nu=-μ) == ours(N, λ, μ).
def test_laplacian_matches_trimesh():
    v, f = noisy_sphere()
    topo = Topology.from_triangles(len(v), f)
    ours = smooth(topo, v, SmoothSettings("LAPLACIAN", iterations=12, lam=0.4))
    tm = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    trimesh.smoothing.filter_laplacian(tm, lamb=0.4, iterations=12, volume_constraint=False,
                                       implicit_time_integration=False)
    assert np.abs(ours - tm.vertices).max() < 2e-5
    assert np.abs(ours - v).max() > 1e-2  # it really smoothed


def test_taubin_matches_trimesh():
    v, f = noisy_sphere()
    topo = Topology.from_triangles(len(v), f)
    ours = smooth(topo, v, SmoothSettings("TAUBIN", iterations=7, lam=0.5, mu=-0.53))
    tm = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    trimesh.smoothing.filter_taubin(tm, lamb=0.5, nu=0.53, iterations=14)
    assert np.abs(ours - tm.vertices).max() < 2e-5


# trimesh builds its equal-weight operator from directed face edges, so on an open mesh the
# boundary edges count in one direction only: it is a reference on closed meshes alone. Open meshes
# are checked against the vertex-by-vertex reference in meshes.py below.


@pytest.mark.parametrize("kind", ["sphere", "ngon", "fan"])
def test_fujiwara_matches_direct_reference(kind):
    if kind == "sphere":
        v, f = noisy_sphere()
        faces = [list(t) for t in f]
    elif kind == "ngon":
        v, faces = ngon_disk()
        v = v + RNG.normal(0, 0.03, v.shape).astype(np.float32)
    else:
        v, faces = fan(64)
        v = v + RNG.normal(0, 0.03, v.shape).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(v), fs, fz, cv)
    ours = smooth(topo, v, SmoothSettings("FUJIWARA", iterations=6, lam=0.6))
    nb = neighbour_sets(len(v), faces)
    ref = v.astype(np.float64)
    for _ in range(6):  # weights recomputed from the current positions every iteration
        ref = reference_step(ref, nb, 0.6, fujiwara=True)
    assert np.abs(ours - ref).max() < 5e-5
    static = v.astype(np.float64)
    w0 = None
    # a version with weights frozen at the input differs: the test can tell them apart
    for _ in range(6):
        if w0 is None:
            w0 = [1 / np.linalg.norm(v[n] - v[i], axis=1) if n else None for i, n in enumerate(nb)]
        nxt = static.copy()
        for i, n in enumerate(nb):
            if n:
                nxt[i] = static[i] + 0.6 * ((w0[i][:, None] * static[n]).sum(0) / w0[i].sum() - static[i])
        static = nxt
    assert np.abs(ours - static).max() > 1e-5


@pytest.mark.parametrize("kind", ["tri", "quad", "ngon", "mixed", "fan"])
@pytest.mark.parametrize("method", ["LAPLACIAN", "TAUBIN"])
def test_uniform_methods_on_every_polygon_kind(kind, method):
    if kind in ("tri", "quad", "mixed"):
        pos, fs, fz, cv = grid(7, 6, z=lambda x, y: 0.1 * np.sin(9 * x + 4 * y))
        quads = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
        if kind == "tri":
            faces = [list(t) for t in triangulate_quads(fs, fz, cv)]
        elif kind == "quad":
            faces = quads
        else:  # quads, triangles and a merged hexagon
            faces = [q for q in quads[4:]] + [[*quads[0][:3]], [quads[0][0], quads[0][2], quads[0][3]]]
            a, b = quads[2], quads[3]
            faces += [[a[0], a[1], b[1], b[2], a[2], a[3]]]
    elif kind == "ngon":
        pos, faces = ngon_disk()
        pos = pos + RNG.normal(0, 0.05, pos.shape).astype(np.float32)
    else:
        pos, faces = fan(64)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    s = SmoothSettings(method, iterations=4, lam=0.5, mu=-0.53)
    ours = smooth(topo, pos, s)
    nb = neighbour_sets(len(pos), faces)
    ref = pos.astype(np.float64)
    for _ in range(4):
        ref = reference_step(ref, nb, 0.5)
        if method == "TAUBIN":
            ref = reference_step(ref, nb, -0.53)
    assert np.abs(ours - ref).max() < 2e-5
    assert ours.dtype == np.float32 and ours.shape == pos.shape


@pytest.mark.parametrize("method", ["LAPLACIAN", "FUJIWARA", "TAUBIN", "DELTA_MUSH"])
def test_loose_vertex_and_zero_area_face_give_no_nan(method):
    pos, fs, fz, cv = grid(5, 5, z=lambda x, y: 0.1 * np.sin(7 * x))
    faces = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
    pos = np.vstack([pos, [[3, 3, 3]], [[0.5, 0.5, 0.5]] * 3]).astype(np.float32)
    faces.append([26, 27, 28])  # three coincident vertices: zero-area, zero-length edges
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    assert topo.loose[25]
    out = smooth(topo, pos, SmoothSettings(method, iterations=5, mu=-0.6), rest=pos * 1.01)
    assert np.isfinite(out).all()
    assert np.array_equal(out[25], pos[25]) or method == "DELTA_MUSH"
    np.testing.assert_allclose(out[26:29], pos[26:29], atol=2e-2)


@pytest.mark.parametrize("method", ["LAPLACIAN", "FUJIWARA", "TAUBIN", "DELTA_MUSH"])
def test_blend_weight_zero_is_bit_identical_and_one_is_unblended(method):
    pos, topo, _ = bumpy_grid()
    s = SmoothSettings(method, iterations=8, boundary="FREE")
    rest = pos.copy(); rest[:, 2] *= 0.5
    full = smooth(topo, pos, s, rest=rest)
    ones = smooth(topo, pos, s, weight=np.ones(len(pos)), rest=rest)
    assert np.array_equal(full, ones)
    w = np.zeros(len(pos)); w[len(pos) // 2:] = 1.0
    mixed = smooth(topo, pos, s, weight=w, rest=rest)
    assert np.array_equal(mixed[w == 0], pos[w == 0])
    assert np.abs(mixed[w == 1] - pos[w == 1]).max() > 1e-3


def test_blend_is_applied_on_every_iteration():
    # With w = 0.5 on every vertex, each iteration is P_o + 0.5 (S(P_k) - P_o), not one final blend.
    pos, topo, (fs, fz, cv) = bumpy_grid(12)
    faces = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
    nb = neighbour_sets(len(pos), faces)
    out = smooth(topo, pos, SmoothSettings("LAPLACIAN", iterations=6), weight=np.full(len(pos), 0.5))
    ref = pos.astype(np.float64)
    for _ in range(6):
        ref = pos + 0.5 * (reference_step(ref, nb, 0.5) - pos)
    assert np.abs(out - ref).max() < 1e-5
    once = pos + 0.5 * (smooth(topo, pos, SmoothSettings("LAPLACIAN", iterations=6)) - pos)
    assert np.abs(out - once).max() > 1e-4


@pytest.mark.parametrize("method", ["LAPLACIAN", "FUJIWARA", "TAUBIN"])
def test_pinned_boundary_does_not_move(method):
    pos, topo, _ = bumpy_grid()
    out = smooth(topo, pos, SmoothSettings(method, iterations=20, boundary="PINNED"))
    assert np.array_equal(out[topo.boundary], pos[topo.boundary])
    assert np.abs(out[~topo.boundary] - pos[~topo.boundary]).max() > 1e-3


def _distance_to_polyline(points, segs_a, segs_b):
    best = np.full(len(points), np.inf)
    for a, b in zip(segs_a, segs_b):
        e = b - a
        t = np.clip(((points - a) @ e) / (e @ e), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * e), axis=1))
    return best


@pytest.mark.parametrize("method", ["LAPLACIAN", "FUJIWARA", "TAUBIN"])
def test_sliding_boundary_stays_on_input_polyline(method):
    pos, faces = ngon_disk(n_outer=24, rings=4)
    pos = pos + RNG.normal(0, 0.02, pos.shape).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    out = smooth(topo, pos, SmoothSettings(method, iterations=10, boundary="SLIDE"))
    b = np.flatnonzero(topo.boundary)
    be = topo.edges[topo.edge_face_count == 1]
    d = _distance_to_polyline(out[b].astype(np.float64), pos[be[:, 0]].astype(np.float64), pos[be[:, 1]].astype(np.float64))
    assert d.max() < 1e-5
    assert np.linalg.norm(out[b] - pos[b], axis=1).max() > 1e-3  # they slid
    free = smooth(topo, pos, SmoothSettings(method, iterations=10, boundary="FREE"))
    d_free = _distance_to_polyline(free[b].astype(np.float64), pos[be[:, 0]].astype(np.float64), pos[be[:, 1]].astype(np.float64))
    assert d_free.max() > 1e-3  # without the constraint the boundary leaves the polyline


def _bend(p, radius=1.2):
    """A smooth deformation: wrap the sheet's x axis around a cylinder."""
    a = p[:, 0] / radius
    r = radius + p[:, 2]
    return np.stack([r * np.sin(a), p[:, 1], r * np.cos(a) - radius], axis=1).astype(np.float32)


def test_delta_mush_identity_rigid_and_detail_restore():
    pos, topo, _ = bumpy_grid(40)
    s = SmoothSettings("DELTA_MUSH", iterations=10, inner="LAPLACIAN")
    same = smooth(topo, pos, s, rest=pos)
    assert np.abs(same - pos).max() < 1e-5

    theta = 0.7
    rot = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
    rot = rot @ np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    shift = np.array([3.0, -2.0, 0.5])
    bent = _bend(pos)
    moved = (bent @ rot.T + shift).astype(np.float32)
    a = smooth(topo, bent, s, rest=pos)
    b = smooth(topo, moved, s, rest=pos)
    assert np.abs(b - (a @ rot.T + shift)).max() < 2e-5

    err_dm = np.linalg.norm(a - bent, axis=1)
    err_plain = np.linalg.norm(smooth(topo, bent, SmoothSettings("LAPLACIAN", iterations=10)) - bent, axis=1)
    interior = ~topo.boundary
    assert err_dm[interior].mean() < 0.2 * err_plain[interior].mean()
    assert err_dm[interior].mean() < 0.05 * 0.02  # within 5 % of the detail amplitude


@pytest.mark.parametrize("inner", ["FUJIWARA", "TAUBIN"])
def test_delta_mush_inner_methods(inner):
    pos, topo, _ = bumpy_grid(30)
    s = SmoothSettings("DELTA_MUSH", iterations=6, inner=inner, mu=-0.53)
    assert np.abs(smooth(topo, pos, s, rest=pos) - pos).max() < 1e-5
    bent = _bend(pos)
    assert np.abs(smooth(topo, bent, s, rest=pos) - bent)[~topo.boundary].mean() < 2e-3


def test_smoother_is_reused_and_bad_input_rejected():
    pos, topo, _ = bumpy_grid(10)
    sm = Smoother(topo)
    with pytest.raises(ValueError, match="shape"):
        sm.smooth(pos[:-1], SmoothSettings())
    bad = pos.copy(); bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        sm.smooth(bad, SmoothSettings())
    with pytest.raises(ValueError, match="rest"):
        sm.smooth(pos, SmoothSettings("DELTA_MUSH"))
    for kwargs, word in [({"iterations": 0}, "iterations"), ({"lam": -1}, "lam"),
                         ({"method": "TAUBIN", "mu": -0.2}, "mu"), ({"boundary": "GLUE"}, "boundary")]:
        with pytest.raises(ValueError, match=word):
            SmoothSettings(**kwargs)


@pytest.mark.parametrize("method", ["LAPLACIAN", "FUJIWARA", "TAUBIN", "DELTA_MUSH"])
@pytest.mark.parametrize("boundary", ["FREE", "SLIDE"])
def test_sparse_weights_compute_only_the_weighted_region_with_identical_results(method, boundary, monkeypatch):
    import foldsmooth_addon.core.smoothing as sm
    pos, faces = fan(64)
    pos = pos + RNG.normal(0, 0.03, pos.shape).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    w = np.zeros(len(pos), np.float32)
    w[[0, 3, 4, 5, 70, 71, 72, 120]] = [1, 0.5, 1, 1, 0.7, 1, 1, 1]  # centre, inner ring, boundary
    s = SmoothSettings(method, iterations=6, boundary=boundary)
    region = Smoother(topo)
    assert region._region(w).rows is not None
    fast = region.smooth(pos, s, weight=w, rest=pos * 0.9)
    monkeypatch.setattr(sm, "REGION_FRACTION", -1.0)
    full = Smoother(topo).smooth(pos, s, weight=w, rest=pos * 0.9)
    assert Smoother(topo)._region(w).rows is None
    assert np.array_equal(fast, full)
    assert np.abs(fast - pos).max() > 1e-3


@pytest.mark.parametrize("kind", ["sphere", "fan", "grid"])
def test_vertex_normals_match_a_direct_area_weighted_sum(kind):
    from foldsmooth_addon.core.geometry import vertex_normals, vertex_normals_at
    if kind == "sphere":
        v, f = noisy_sphere()
    elif kind == "fan":  # the centre has 64 triangles: more than the table holds
        v, faces = fan(64)
        f = np.array([q for q in faces if len(q) == 3] + [[q[0], q[1], q[2]] for q in faces if len(q) == 4]
                     + [[q[0], q[2], q[3]] for q in faces if len(q) == 4])
    else:  # a quad grid: the sums are read as strided views (as the fold detection of a grid cloth does)
        v, fs, fz, cv = grid(9, 7, z=lambda x, y: 0.2 * np.sin(5 * x) * np.cos(4 * y))
        v = v + RNG.normal(0, 0.02, v.shape).astype(np.float32)
        grid_topo = Topology.from_polygons(len(v), fs, fz, cv)
        assert grid_topo.quad_grid == (7, 9)
        f = triangulate_quads(fs, fz, cv)
        ours = vertex_normals(grid_topo, v)
        # the per-vertex table's sums (vertex_normals_at), the same triangles in the same order: bit for bit
        assert np.array_equal(ours, vertex_normals_at(grid_topo, v, np.arange(len(v))))
    topo = Topology.from_triangles(len(v), f)
    if kind != "grid":
        ours = vertex_normals(topo, v)
    tm = trimesh.Trimesh(v.astype(np.float64), f, process=False)
    fn = np.cross(tm.vertices[f[:, 1]] - tm.vertices[f[:, 0]], tm.vertices[f[:, 2]] - tm.vertices[f[:, 0]])
    ref = np.zeros((len(v), 3))
    for c in range(3):
        np.add.at(ref, f[:, c], fn)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.abs(ours - ref).max() < 1e-5


@pytest.mark.parametrize("method,chebyshev", [("LAPLACIAN", False), ("LAPLACIAN", True), ("FUJIWARA", False), ("TAUBIN", False)])
def test_blocks_and_threads_give_bit_identical_results(method, chebyshev, monkeypatch):
    import foldsmooth_addon.core.smoothing as sm
    pos, faces = fan(64)
    pos = pos + RNG.normal(0, 0.03, pos.shape).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    s = SmoothSettings(method, iterations=12, boundary="SLIDE", chebyshev=chebyshev)
    w = np.linspace(0, 1, len(pos)).astype(np.float32)
    single = Smoother(topo)
    assert len(single._all.blocks) == 1
    monkeypatch.setattr(sm, "THREADS", 3)
    monkeypatch.setattr(sm, "BLOCK_COLUMNS", 20)
    threaded = Smoother(topo)
    assert len(threaded._all.blocks) == 7 and len(threaded._all.groups) == 3
    for weight in (None, w):
        assert np.array_equal(threaded.smooth(pos, s, weight=weight), single.smooth(pos, s, weight=weight))


@pytest.mark.parametrize("chebyshev", [False, True])
@pytest.mark.parametrize("boundary", ["FREE", "SLIDE"])
def test_grid_blocks_of_whole_rows_give_bit_identical_results(chebyshev, boundary, monkeypatch):
    """A quad grid's blocks are cut at whole rows and sum their neighbours as shifted slices
    (GridStencil): the one-block gathered sums' results bit for bit (a free boundary too: a
    sliding one recomputes the border vertices apart)."""
    import foldsmooth_addon.core.smoothing as sm
    from foldsmooth_addon.core import stencil
    pos, topo, _ = bumpy_grid(13)
    pos = pos + RNG.normal(0, 0.003, pos.shape).astype(np.float32)
    s = SmoothSettings("LAPLACIAN", iterations=9, boundary=boundary, chebyshev=chebyshev)
    w = np.linspace(0.2, 1, len(pos)).astype(np.float32)
    monkeypatch.setattr(stencil, "SHIFT_FRACTION", 1.01)  # Stencil gathers every slot
    gathered = Smoother(topo)
    gathered._all = gathered._make_region(None)
    for blk in gathered._all.blocks:  # the plain table's sums, no grid
        blk.stencil = stencil.Stencil(blk.slots, blk.lo, gathered.n + 1)
    monkeypatch.setattr(sm, "THREADS", 3)
    monkeypatch.setattr(sm, "BLOCK_COLUMNS", 20)
    rows = Smoother(topo)
    blocks = rows._all.blocks
    assert len(blocks) == 9 and all(b.lo % 13 == 0 and isinstance(b.stencil, stencil.GridStencil) for b in blocks)
    for weight in (None, w):
        assert np.array_equal(rows.smooth(pos, s, weight=weight), gathered.smooth(pos, s, weight=weight))


def test_blending_only_the_partial_weights_gives_the_same_result(monkeypatch):
    import foldsmooth_addon.core.smoothing as sm
    pos, topo, _ = bumpy_grid(40)
    w = np.ones(len(pos), np.float32)
    w[RNG.choice(len(pos), 60, replace=False)] = RNG.uniform(0, 1, 60).astype(np.float32)
    w[:5] = 0.0
    s = SmoothSettings("LAPLACIAN", iterations=7, boundary="SLIDE")
    partial = Smoother(topo).smooth(pos, s, weight=w)
    monkeypatch.setattr(sm, "PARTIAL_FRACTION", 0.0)
    full = Smoother(topo).smooth(pos, s, weight=w)  # every vertex blended (in the step's coefficients)
    exact = w == 0  # others differ by rounding, which spreads over the iterations
    assert np.array_equal(partial[exact], full[exact])
    np.testing.assert_allclose(partial, full, atol=1e-6)
    assert np.array_equal(partial[:5], pos[:5]) and np.abs(partial - pos).max() > 1e-3


@pytest.mark.parametrize("kind", ["grid", "quads", "mixed"])
def test_face_normals_are_the_sums_of_the_fan_triangle_normals(kind):
    from foldsmooth_addon.core.geometry import face_normals_t
    if kind in ("grid", "quads"):
        pos, fs, fz, cv = grid(9, 7, z=lambda x, y: np.sin(5 * x) * y)
        faces = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
        if kind == "quads":  # the same quads, not in grid order: corner gathers
            faces = [f[1:] + f[:1] for f in faces[::-1]]
            fs, fz, cv = lists_to_polygons(faces)
    else:
        pos, faces = ngon_disk()
        pos[:, 2] = RNG.normal(0, 0.1, len(pos))
        fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    p = pos.astype(np.float64)
    ref = np.array([sum(np.cross(p[f[k]] - p[f[0]], p[f[k + 1]] - p[f[0]]) for k in range(1, len(f) - 1)) for f in faces])
    ours = face_normals_t(topo, np.ascontiguousarray(pos.T)).T
    assert np.abs(ours - ref).max() < 1e-5 * np.abs(ref).max()
    assert (topo.quad_grid == (7, 9)) if kind == "grid" else topo.quad_grid is None
    if kind == "grid":  # the strided views give the gathers' numbers bit for bit
        c0, c1, c2, c3 = topo.quad_columns
        p_t = np.ascontiguousarray(pos.T)
        from foldsmooth_addon.core.geometry import cross_t
        gathered = cross_t(p_t[:, c2] - p_t[:, c0], p_t[:, c3] - p_t[:, c1])
        assert np.array_equal(face_normals_t(topo, p_t), gathered)


def test_thread_choice_keeps_the_faster_way_and_looks_again():
    from foldsmooth_addon.core.smoothing import _ThreadChoice

    choice = _ThreadChoice()
    kind = ("LAPLACIAN", False)
    cost = {True: 2.0, False: 1.0}  # threads lose here (busy cores)
    picks = []
    for _ in range(128):
        way = choice.use_threads(kind)
        picks.append(way)
        choice.record(kind, way, cost[way])
    assert picks[:4] == [False, False, True, True]  # one thread first, then both ways timed
    looks = [r for r in range(5, 129) if r % _ThreadChoice.TRY_EVERY == 0]
    assert picks[4:].count(True) == len(looks)  # afterwards threads only to look again
    cost = {True: 0.95, False: 1.0}  # barely faster: not worth it
    for _ in range(128):
        way = choice.use_threads(kind)
        choice.record(kind, way, cost[way])
    assert not any(choice.use_threads(kind) for _ in range(20))
    cost = {True: 0.5, False: 1.0}  # the cores free up: threads win from the next looks on
    for _ in range(256):
        way = choice.use_threads(kind)
        choice.record(kind, way, cost[way])
    assert sum(choice.use_threads(kind) for _ in range(31)) >= 30
    assert choice.use_threads(("FUJIWARA", False)) is False  # another kind of step starts on one thread


@pytest.mark.parametrize("border", ["SLIDE", "ALONG"])
@pytest.mark.parametrize("chebyshev", [False, True])
def test_sliding_keeps_the_corners_of_a_sheet(chebyshev, border):
    """A sheet's corners stay (a slide along one edge would cut the corner off); the rest of the
    boundary slides along it; a gentle bend of the boundary is no corner."""
    pos, fs, fz, cv = grid(25, 19, z=lambda x, y: 0.04 * np.sin(40 * x) * np.cos(37 * y))
    pos = pos + RNG.normal(0, 0.004, pos.shape).astype(np.float32)
    pos[:25, 1] += 0.05 * np.sin(np.linspace(0, np.pi, 25))  # the first row's edge bows gently
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    corners = [0, 24, 25 * 18, 25 * 19 - 1]
    s = SmoothSettings("LAPLACIAN", iterations=30, boundary=border, chebyshev=chebyshev)
    out = smooth(topo, pos, s)
    assert np.array_equal(out[corners], pos[corners])
    edge = np.setdiff1d(np.flatnonzero(topo.boundary), corners)
    assert np.linalg.norm(out[edge] - pos[edge], axis=1).max() > 0.01  # the other boundary vertices slid
    weighted = smooth(topo, pos, s, weight=np.full(len(pos), 0.7, np.float32))
    assert np.array_equal(weighted[corners], pos[corners])


def test_sliding_corners_come_from_the_rest_shape():
    """A tube's hem is a smooth circle at rest; on a frame of the simulation it zigzags. With the
    rest shape the zigzags are no corners (the hem slides as a whole, no pinned spikes); without
    it, they are pinned where they turn."""
    around, rows = 32, 12
    t = np.linspace(0, 2 * np.pi, around, endpoint=False)
    rest = np.array([(np.cos(a), np.sin(a), -0.2 * r) for r in range(rows) for a in t], np.float32)
    faces = [(r * around + i, r * around + (i + 1) % around, (r + 1) * around + (i + 1) % around, (r + 1) * around + i)
             for r in range(rows - 1) for i in range(around)]
    topo = Topology.from_polygons(len(rest), *lists_to_polygons(faces))
    pos = rest.copy()
    hem = np.arange((rows - 1) * around, rows * around)
    pos[hem[::2], 2] += 0.25  # a zigzag: every other hem vertex lifted by more than an edge's length
    s = SmoothSettings("LAPLACIAN", iterations=20, boundary="SLIDE")
    with_rest = smooth(topo, pos, s, rest=rest)
    without = smooth(topo, pos, s)
    moved = lambda out: np.linalg.norm(out[hem] - pos[hem], axis=1)  # noqa: E731
    assert moved(with_rest).min() > 1e-3  # every hem vertex slid
    assert (moved(without) == 0).sum() >= around // 2  # the zigzag's corners stayed


@pytest.mark.parametrize("mode", ["SLIDE", "ALONG"])
def test_chebyshev_blended_sliding_steps_match_the_recurrence_written_out(mode):
    """Chebyshev steps of the blended step on a sheet with a sliding boundary, against the
    recurrence in float64 with independent neighbour lists: an interior vertex averages its
    neighbours, a boundary vertex its two boundary neighbours and then (SLIDE) goes back to the
    nearest point of its two input boundary edges, or (ALONG) moves half as far, as if the sheet
    went on mirrored beyond it, and stays there; the corners and weight-0 vertices stay."""
    from foldsmooth_addon.core import chebyshev
    nx, ny, lam = 14, 11, 0.8
    pos, fs, fz, cv = grid(nx, ny, z=lambda x, y: 0.05 * np.sin(11 * x) * np.cos(9 * y))
    pos = pos + RNG.normal(0, 0.004, pos.shape).astype(np.float32)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    w = RNG.uniform(0.3, 1.0, len(pos)).astype(np.float32)
    w[RNG.choice(len(pos), 8, replace=False)] = 0.0
    ours = smooth(topo, pos, SmoothSettings("LAPLACIAN", iterations=20, lam=lam, boundary=mode, chebyshev=True),
                  weight=w)
    nb = neighbour_sets(len(pos), [list(cv[s:s + 4]) for s in fs])
    idx = np.arange(nx * ny).reshape(ny, nx)
    corners = [idx[0, 0], idx[0, -1], idx[-1, 0], idx[-1, -1]]
    border = set(np.concatenate([idx[0], idx[-1], idx[:, 0], idx[:, -1]]).tolist())
    # a border vertex's boundary neighbours: along its side (an edge between two border vertices
    # that is not a corner's shortcut: on a grid, every border-border edge is a boundary edge)
    chain = {i: [j for j in nb[i] if j in border] for i in sorted(border - set(corners))}
    p0 = pos.astype(np.float64)
    keep = w.astype(np.float64)
    keep[corners] = 0.0
    x, d = p0.copy(), np.zeros_like(p0)
    for c_r, c_d in chebyshev.plan(20, lam)[0]:
        s = np.array([x[i] + lam * (x[nb[i]].mean(axis=0) - x[i]) for i in range(len(x))])
        for i, (a, b) in chain.items():
            s[i] = x[i] + lam * ((x[a] + x[b]) / 2 - x[i]) * (1.0 if mode == "SLIDE" else 0.5)
        d = c_r * (p0 + keep[:, None] * (s - p0) - x) + c_d * d
        x = x + d
        for i, ends in chain.items():
            if mode == "ALONG":
                break
            best = None
            for j in ends:  # the nearest point of the edge (p0[i], p0[j]); the first one on a tie
                e = p0[j] - p0[i]
                q = p0[i] + np.clip((x[i] - p0[i]) @ e / (e @ e), 0.0, 1.0) * e
                if best is None or np.sum((x[i] - q) ** 2) < np.sum((x[i] - best) ** 2):
                    best = q
            x[i] = best
    x[keep == 0] = p0[keep == 0]
    assert np.abs(ours - x).max() < 2e-5
    assert np.abs(x - p0).max() > 1e-2 and np.abs(x[list(chain)] - p0[list(chain)]).max() > 1e-3


@pytest.mark.parametrize("chebyshev", [False, True])
def test_along_smooths_a_wave_at_the_border_as_beside_it(chebyshev):
    """Waves running along a sheet's straight border: ALONG smooths the border row as the rows
    beside it and inside are (0.40 of the wave each), and keeps it on the border's line (a flat
    border is not pulled into the sheet, as FREE pulls it, 2.4 cm); SLIDE keeps 0.94 of the
    border's wave (its outline) and 0.61 of the row beside it: the lip."""
    nx, ny = 61, 21
    pos, fs, fz, cv = grid(nx, ny, z=lambda x, y: 0.02 * np.sin(2 * np.pi * x * 6))
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    idx = np.arange(nx * ny).reshape(ny, nx)
    row0, row1 = idx[0, 10:-10], idx[1, 10:-10]  # the border and the row beside it, away from the corners

    def kept(out, row):
        return float(np.dot(out[row, 2], pos[row, 2]) / np.dot(pos[row, 2], pos[row, 2]))

    runs = {b: smooth(topo, pos, SmoothSettings("LAPLACIAN", iterations=12, lam=0.8, boundary=b, chebyshev=chebyshev))
            for b in ("ALONG", "SLIDE", "FREE")}
    along, slide, free = runs["ALONG"], runs["SLIDE"], runs["FREE"]
    inside = kept(along, idx[5, 10:-10])
    assert inside < 0.8
    assert abs(kept(along, row0) - inside) < 0.02 and abs(kept(along, row1) - inside) < 0.02
    assert np.abs(along[idx[0], 1] - pos[idx[0], 1]).max() < 1e-6  # on the border's line
    assert np.abs(free[row0, 1] - pos[row0, 1]).max() > 1e-3  # FREE pulls it in
    assert kept(slide, row0) > 0.9 and kept(slide, row1) > inside + 0.1


@pytest.mark.parametrize("chebyshev", [False, True])
def test_a_hook_sees_the_vertices_the_smoothing_leaves_at_their_input_and_its_changes_to_them_stay(chebyshev):
    """``Smoother.left``: the vertices of weight 0 and those the border rule holds (the corners of a
    sheet sliding along its border). Before each call the hook sees them where the input has them
    (what it did to them the call before undone, as the collision's offsets expect), and what the
    last call does to them is the output (the accelerated loop set them back after it: a push
    out of a body undone)."""
    pos, fs, fz, cv = grid(12, 12, 1.0)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    rng = np.random.default_rng(2)
    p = (pos + rng.normal(scale=0.01, size=pos.shape)).astype(np.float32)
    weight = np.ones(len(p), np.float32)
    weight[40:50] = 0.0
    settings = SmoothSettings("LAPLACIAN", 12, 0.5, boundary="ALONG", chebyshev=chebyshev)
    sm = Smoother(topo)
    left = sm.left(p, settings, weight)
    corners = [0, 11, 132, 143]
    assert left[40:50].all() and left[corners].all() and left.sum() < 30
    seen = []

    def hook(k, x):
        seen.append(np.array(x[:, left]))
        x[2, left] += np.float32(0.1)  # a push

    out = sm.smooth(p, settings, weight=weight, on_iteration=hook)
    assert len(seen) == settings.steps > 1
    for x in seen:
        np.testing.assert_array_equal(x, p[left].T)
    np.testing.assert_allclose(out[left], p[left] + [0.0, 0.0, 0.1], atol=1e-6)
