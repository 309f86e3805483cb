"""Cloth the simulation has behind an open body, having come round its rim, stays there and meets
the body from behind (``collision.kept_behind``); cloth that sank into it from the front is still
pushed out.

Blender's cloth collides with both sides of a plane, and a render mesh's table top overhangs the
simulation's collider: the tablecloth hanging down the sides of the table is under the top,
inside the slab FoldSmooth's one-sided open bodies count as inside. Pushed out through the top or
past its rim, anew every frame, it popped.
"""

import importlib
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

import scenes
from meshes import grid
from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.collision import CollisionSettings, kept_behind
from foldsmooth_addon.core.triangles import component_labels
from foldsmooth_addon.core.pipeline import run_layer
from foldsmooth_addon.core.presets import PRESETS, preset_layer
from foldsmooth_addon.core.topology import topology_for

bpy = pytest.importorskip("bpy")

OPEN_DEPTH = CollisionSettings().open_depth


def _under(quad, p):
    """Independent of ``Body``: points behind the quad (below its plane by more than a micron, the
    inside test's float tolerance, at most OPEN_DEPTH) whose projection falls inside it (their
    nearest feature is its face), and points above it."""
    n = np.cross(quad[1] - quad[0], quad[2] - quad[0])
    n /= np.linalg.norm(n)
    h = (p - quad[0]) @ n
    inside = np.ones(len(p), dtype=bool)
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        inside &= np.cross(b - a, p - a) @ n >= 0
    return inside & (h < -1e-6) & (h >= -OPEN_DEPTH), inside & (h > 0)


@pytest.fixture(scope="module")
def overhang():
    scene = scenes.sliding_box()
    return (scene, *scenes.overhanging_top(scene))


def test_the_simulated_tablecloth_hangs_under_the_overhang(overhang):
    """The scene is the case: on every frame after the drop, hundreds of vertices under the top."""
    scene, quads, _ = overhang
    under = [int(_under(q, p.astype(np.float64))[0].sum()) for q, p in zip(quads, scene.frames)]
    assert min(under[4:]) > 300, under


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_cloth_under_an_overhanging_top_stays_there_and_does_not_pop(overhang, name):
    scene, quads, bodies = overhang
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    results = scenes.play(scene, layer, bodies)
    stayed = went_up = total = kept = 0
    for q, p, r in zip(quads, scene.frames, results):
        was_under, was_above = _under(q, p.astype(np.float64))
        now_under, now_above = _under(q, r.positions.astype(np.float64))
        stayed += int((was_under & now_under).sum())
        went_up += int((was_under & now_above).sum())
        total += int(was_under.sum())
        assert not (was_above & now_under).any()  # the smoothing's crossings are undone
        assert r.stats["collision"]["inside_after"] == 0
        kept += r.stats["collision"]["kept_behind"]
    assert 0.99 * total <= kept <= total  # a vertex on the rim may count as beside it
    # the rest went below the slab or out past the rim with the smoothing (pushed out: none
    # stayed); measured 0.99, smooth-big-folds 0.95
    assert stayed > (0.93 if name == "smooth-big-folds" else 0.97) * total, (stayed, total)
    # through the top (the cloth behind meets the top from behind): measured 0.05 %, 0.07-0.35 %
    # with that cloth not tested at all, 52 % when pushed out (the rest past the rim)
    assert went_up < 0.002 * total, (went_up, total)
    jitter = scenes.jitter([r.positions for r in results]) / scenes.jitter(scene.frames)
    # measured 0.989, 0.976, 1.020, 0.978 (crumpling, all, big, small folds); 1.15-1.19 when
    # pushed out; 1.016 and 1.172 (crumpling, big folds) with the cloth past the rim below the
    # top still meeting it from the front (pushed where the smoothing took it under the top)
    assert jitter < (1.05 if name == "smooth-big-folds" else 1.01), jitter


def _sheet(n=21, size=1.0):
    """A flat n × n quad grid at z = 0 from 0 to ``size`` (float64 positions) and its topology."""
    pos, *polygons = grid(n, n, size)
    return pos.astype(np.float64), topology_for(n * n, *polygons)


def test_a_patch_sunk_from_the_front_is_pushed_and_cloth_round_the_rim_meets_the_top_from_behind():
    """A plane top (x, y in [0, 0.6], z = 0, normal up) with a sheet 1 cm over it: a patch in the
    middle pressed 1 cm into it has front cloth all round (pushed out, as before); the sheet's
    part past x = 0.6 turned down and back in under the top, 2 cm below it, came round the rim.
    That part, and all the cloth past the rim below the top's plane, meets the top from behind;
    only what is inside the slab counts as kept."""
    top = Body(np.array([[0, 0, 0], [0.6, 0, 0], [0.6, 0.6, 0], [0, 0.6, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    p, topo = _sheet()
    p[:, 2] = 0.01
    sunk = (np.abs(p[:, 0] - 0.3) < 0.12) & (np.abs(p[:, 1] - 0.3) < 0.12)
    p[sunk, 2] = -0.01
    fold = p[:, 0] > 0.62  # past the rim: down at x = 0.63, then back in under the top
    d = p[fold, 0] - 0.62
    down = np.minimum(d, 0.1)
    p[fold, 0] = np.where(d <= 0.1, 0.63, 0.63 - (d - 0.1) * 2.0)
    p[fold, 2] = np.where(d <= 0.1, 0.01 - down * 0.3, -0.02)
    under = fold & (p[:, 0] < 0.6) & (p[:, 1] > 0) & (p[:, 1] < 0.6)  # at y = 0 or beyond 0.6: past the rim
    assert under.sum() > 10 and sunk.sum() > 10
    gap = np.maximum(np.maximum(p[:, :2] - 0.6, -p[:, :2]), 0.0)
    near = np.sqrt((gap ** 2).sum(axis=1) + p[:, 2] ** 2) <= 2 * OPEN_DEPTH  # farther: taken as in front
    bent = Body(top.verts + [0, 0, 1e-3] * (np.arange(4) == 3)[:, None], top.tris)  # not a plane: no shortcut
    assert top.plane is not None and bent.plane is None
    back, kept = kept_behind(topo, [top], p, OPEN_DEPTH)[0]
    np.testing.assert_array_equal(back, fold & (p[:, 2] < 0) & near)
    assert kept == under.sum()
    back, kept = kept_behind(topo, [bent], p, OPEN_DEPTH)[0]
    away = p[:, 1] < 0.55  # from the raised corner's edges (y = 0.6 is the bent top's face there)
    np.testing.assert_array_equal(back[away], (fold & (p[:, 2] < 0) & near)[away])
    assert under.sum() <= kept <= under.sum() + np.count_nonzero(fold & np.isclose(p[:, 1], 0.6))
    layer = replace(preset_layer("smooth-all", 0.05), collision=CollisionSettings(thickness=0.005))
    out = run_layer(topo, p.astype(np.float32), layer, bodies=[top]).positions.astype(np.float64)
    assert (out[sunk, 2] > 0).all()  # out through the top
    assert (out[under, 2] < 0).all() and (out[under, 0] < 0.6).sum() > 0.9 * under.sum()


def test_cloth_far_from_the_rim_of_a_curved_top_is_found_from_the_rim():
    """On a body that is not one plane, only the cloth near its rim is classified, and the cloth
    inside its slab connected to it ring by ring (``_sides_from_the_rim``): a 2 m sheet 2 cm under
    a 3 m top bent by a raised corner, hanging from its rim along x = 0, is found behind as a
    whole (its middle 1 m from the rim), as ``Body.open_sides`` answers for every vertex; a second
    sheet, 2 cm over the top, is in front and not behind."""
    top = Body(np.array([[0, -0.5, 0], [3, -0.5, 0], [3, 2.5, 0], [0, 2.5, 0.03]]), np.array([[0, 1, 2], [0, 2, 3]]))
    assert top.plane is None
    under, topo = _sheet(41, 2.0)
    under[:, 2] = -0.02
    rim = under[:, 0] == 0  # the edge at x = 0: past the top's rim, below it (round)
    under[rim, 0] = -0.01
    full = top.open_sides(under, OPEN_DEPTH)
    back, kept = kept_behind(topo, [top], under, OPEN_DEPTH)[0]
    assert (full[~rim] == -1).all() and (full[rim] == 0).all()
    np.testing.assert_array_equal(back, full <= 0)
    assert kept == np.count_nonzero(~rim)
    over = under.copy()
    over[:, 2] = 0.04
    over[rim, 0] = 0.0
    assert kept_behind(topo, [top], over, OPEN_DEPTH)[0] == (None, 0)
    assert top.near_rim(under, 2 * OPEN_DEPTH).sum() < 0.5 * len(under)  # the rest was found ring by ring


def test_near_rim_flags_every_point_within_reach_of_a_boundary_edge():
    """Against the exact distances to the boundary edges (trimesh's outline of an open mesh): every
    point within ``reach`` is flagged, none beyond 5.5 × reach."""
    import trimesh
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    mesh.update_faces(mesh.triangles_center[:, 2] < 0.2)  # a bowl: open at the top
    body = Body(mesh.vertices, mesh.faces)
    outline = mesh.outline()
    seg = np.concatenate([outline.vertices[e.points[[0, -1]] if len(e.points) == 2 else
                                            np.stack([e.points[:-1], e.points[1:]], 1)].reshape(-1, 2, 3)
                          for e in outline.entities])
    rng = np.random.default_rng(3)
    a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    k = rng.integers(0, len(seg), 20000)
    along = a[k] + rng.uniform(0, 1, (20000, 1)) * d[k]
    pts = np.concatenate([rng.uniform(-0.8, 0.8, size=(20000, 3)), along + rng.normal(0, 0.1, (20000, 3))])
    t = np.clip(((pts[:, None, :] - a[None]) * d[None]).sum(-1) / (d * d).sum(-1)[None], 0, 1)
    dist = np.linalg.norm(pts[:, None, :] - (a[None] + t[..., None] * d[None]), axis=-1).min(axis=1)
    for reach in (0.02, 0.1):
        got = body.near_rim(pts, reach)
        assert got[dist <= reach].all() and (dist <= reach).sum() > 50
        assert not got[dist > 5.5 * reach].any()


def test_a_plane_answers_as_the_query_does_and_its_certificates_hold():
    """A planar open body (a tilted 5 × 5 grid of triangles) answers points in front of its plane
    or beyond its slab from the plane alone: the same inside answers as the nearest-triangle
    path (the body with ``plane`` switched off), no query for them, and each "outside" holds
    within its radius (tested at points on the radius's sphere)."""
    g, topo = _sheet(6, 0.5)
    tris = topo.tris
    turn = np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    verts = g @ turn.T + [0.1, 0.2, 0.3]
    body, plain = Body(verts, tris), Body(verts, tris)
    plain.plane = None
    assert body.plane is not None
    rng = np.random.default_rng(5)
    pts = verts.mean(axis=0) + rng.uniform(-0.45, 0.45, size=(4000, 3))
    a = body.classify(pts, open_depth=OPEN_DEPTH)
    b = plain.classify(pts, open_depth=OPEN_DEPTH)
    np.testing.assert_array_equal(a.inside, b.inside)
    assert a.inside.sum() > 50 and a.queried < 0.5 * b.queried
    assert (a.dist <= b.dist + 1e-12).all()  # a lower bound where the plane answered
    big = (~a.inside & (a.radius > 1e-3)).nonzero()[0]
    assert big.size > 1000
    d = rng.normal(size=(big.size, 3))
    probe = pts[big] + 0.999 * a.radius[big, None] * d / np.linalg.norm(d, axis=1)[:, None]
    assert not plain.classify(probe, open_depth=OPEN_DEPTH).inside.any()


def test_components_are_the_graphs_connected_components():
    rng = np.random.default_rng(7)
    n = 400
    edges = rng.integers(0, n, size=(300, 2))
    label = component_labels(n, edges)
    count, ref = connected_components(coo_matrix((np.ones(len(edges)), edges.T), shape=(n, n)), directed=False)
    assert len(np.unique(label)) == count
    for c in range(count):  # one label per reference component, and a different one per component
        assert len(np.unique(label[ref == c])) == 1
    first = {c: label[ref == c][0] for c in range(count)}
    assert len(set(first.values())) == count
    assert all(label[v] <= v for v in range(n))


def test_the_bake_report_and_the_panel_count_the_cloth_left_under_the_top(addon, overhang):
    """``kept_behind`` reaches the bake's report (per layer) and the panel's status, and counts the
    cloth the simulation has under the top (the independent quad test: the same but for a vertex
    on the rim now and then)."""
    bake = importlib.import_module(addon.__name__ + ".bake")
    evaluate = importlib.import_module(addon.__name__ + ".evaluate")
    scene, quads, bodies = overhang
    layer = replace(preset_layer("smooth-small-folds", scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    results = scenes.play(scene, layer, bodies)
    under = [int(_under(q, p.astype(np.float64))[0].sum()) for q, p in zip(quads, scene.frames)]
    report = [bake.layer_figures(r.stats, r)["kept_behind"] for r in results]
    row = [(SimpleNamespace(name=layer.name), None, None)]
    panel = [evaluate._layer_stats(row, SimpleNamespace(layers=[r]))[0]["kept_behind"] for r in results]
    assert report == panel
    assert all(u - 2 <= k <= u for k, u in zip(report, under)) and sum(report) > 0.99 * sum(under), (report, under)
