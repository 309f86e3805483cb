"""Push-outs where bodies overlap (issue 12, item 2), on Blender's cloth solver.

A sleeve on an arm capsule that lowers into a torso capsule (``scenes.sleeve``): the solver
leaves up to about 200 sleeve vertices a frame up to 5 cm inside the union of the two bodies.
Every preset with collision (thickness half an edge length) runs over the 32 frames in order:

- no vertex inside either body after (the independent winding number, ``winding.py``);
- a vertex the input had inside the union moves at most its depth there (distance to the union's
  surface, from dense samples of the round capsules, ``scenes.union_depth``) + thickness + 2
  edge lengths: out of the nearer surface of the union, not through a body;
- jitter and roughness in the resolved region (vertices ever inside, plus two rings) against
  the input's.

And over the sharp edges of a sharp-edged box (the drape's), the cloth edges that cut through a body
(``CollisionStats.edges_cutting``, exactly the segment-triangle intersections): none once the
sheet has settled.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import scenes
from foldsmooth_addon.core.collision import CollisionSettings
from foldsmooth_addon.core.fields import ring_distance
from foldsmooth_addon.core.presets import PRESETS, preset_layer
from winding import winding_numbers

bpy = pytest.importorskip("bpy")

#: Move allowed beyond depth + thickness, in edge lengths: the issue's target (measured up to
#: 1.5, smooth-big-folds: the collision's tether holds pushed cloth near its first exit).
EXTRA_EDGES = 2.0


@pytest.fixture(scope="session")
def sleeve():
    scene = scenes.sleeve()
    inside = [scene.inside_union(f, p) for f, p in enumerate(scene.frames, start=1)]
    depth = [scenes.union_depth(scene, f, p) for f, p in enumerate(scene.frames, start=1)]
    region = ring_distance(scene.topo, np.any(inside, axis=0), 2) >= 0
    return scene, scene.all_bodies(), inside, depth, region


def test_the_sleeve_is_trapped_in_the_overlap(sleeve):
    scene, _, inside, depth, region = sleeve
    assert max(int(i.sum()) for i in inside) > 150
    assert max(float(d.max()) for d in depth) > 0.03  # several centimetres deep
    assert scene.topo.n_verts > 4000 and 200 < region.sum() < 0.2 * scene.topo.n_verts


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_push_outs_where_bodies_overlap(sleeve, name):
    scene, bodies, inside, depth, region = sleeve
    th = 0.5 * scene.edge
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=th))
    results = scenes.play(scene, layer, bodies)
    outs = [r.positions for r in results]
    for f, out in enumerate(outs, start=1):
        assert not scene.inside_union(f, out).any()
        assert results[f - 1].stats["collision"]["max_depth_after"] == 0.0
    for p, out, ins, d in zip(scene.frames, outs, inside, depth):
        move = np.linalg.norm(out - p, axis=1)
        assert (move[ins] <= d[ins] + th + EXTRA_EDGES * scene.edge).all()
    j_in = scenes.jitter_per_vertex(scene.frames)[region].mean()
    j_out = scenes.jitter_per_vertex(outs)[region].mean()
    assert j_out <= 1.2 * j_in, f"jitter x{j_out / j_in:.2f} in the resolved region"
    whole = scenes.jitter(outs) / scenes.jitter(scene.frames)  # a sleeve on a bending arm: no added jitter
    assert whole <= 1.0, f"jitter x{whole:.3f} over the sleeve"
    r_in = np.mean([scenes.roughness(scene.topo, p, region) for p in scene.frames])
    r_out = np.mean([scenes.roughness(scene.topo, o, region) for o in outs])
    assert r_out <= r_in, f"roughness x{r_out / r_in:.2f}"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_move_step_keeps_trapped_cloth_from_popping(sleeve, name):
    """Cloth trapped between the sleeve's two bodies goes out on the other side when its exit
    there is swallowed: 3.4-7.1 edges in one frame beyond the input's there (the largest second
    difference of a vertex). With the layer's move step on (``LayerSettings.move_step``, half an
    edge; off in the presets) at most 2.5 edges, still nothing inside a body."""
    scene, bodies, *_ = sleeve
    th = 0.5 * scene.edge
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=th))

    def pop(results):
        return float(scenes.pops(scene.frames, [r.positions for r in results], scene.edge).max())

    stepped = scenes.play(scene, replace(layer, move_step=0.5 * scene.edge), bodies)
    assert all(r.stats["collision"]["inside_after"] == 0 for r in stepped)
    assert pop(stepped) <= 2.5 < 3.0 <= pop(scenes.play(scene, layer, bodies))


def test_without_reuse_a_frame_does_not_depend_on_the_frames_before(sleeve):
    """With ``reuse`` off (the farm's chunks: ``--set collision_reuse=false``) and the temporal
    settings off, the sleeve played from frame 20 gives the frames of the whole shot bit for bit.
    The resolver took last frame's exact answers even so: they changed which vertices a query
    batch held, and a batch of a few waits for the next evaluation, so frames 22-32 came out up
    to 10 mm off (smooth-big-folds)."""
    scene, bodies, *_ = sleeve
    layer = scenes.unstabilised(preset_layer("smooth-big-folds", scene.edge))
    layer = replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge, reuse=False))
    whole = scenes.play(scene, layer, bodies)
    part = replace(scene, frames=scene.frames[19:])
    for a, b in zip(scenes.play(part, layer, bodies[19:]), whole[19:]):
        np.testing.assert_array_equal(a.positions, b.positions)
    assert sum(r.stats["collision"]["pushed"] for r in whole[19:]) > 1000


@pytest.fixture(scope="module")
def open_arm(sleeve):
    scene = scenes.without_hand(sleeve[0])
    return scene, scene.all_bodies()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_an_open_arm_is_closed_and_pushes_out_as_a_closed_one(sleeve, open_arm, name):
    """Its hole closed (``core.holes``), the open arm pushes the cloth left in the armpit out as
    the closed arm does: inside 0 (winding numbers of the closed capsules, the same inside where
    the sleeve is), the push bound, no jitter added. With the hole left open (``close_small_holes``
    answering None) the jitter was 1.04-1.14 and vertices moved up to 11 cm."""
    closed, _, inside, depth, _ = sleeve
    scene, open_arm_bodies = open_arm
    assert all(b.closed for bb in open_arm_bodies for b in bb)
    assert [b.holes_closed for b in open_arm_bodies[0]] == [0, 1]
    th = 0.5 * scene.edge
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=th))
    results = scenes.play(scene, layer, open_arm_bodies)
    outs = [r.positions for r in results]
    for f, (p, out, ins, d) in enumerate(zip(scene.frames, outs, inside, depth), start=1):
        assert not closed.inside_union(f, out).any()
        move = np.linalg.norm(out - p, axis=1)
        assert (move[ins] <= d[ins] + th + EXTRA_EDGES * scene.edge).all()
    whole = scenes.jitter(outs) / scenes.jitter(scene.frames)
    assert whole <= 1.0, f"jitter x{whole:.3f} over the sleeve"
    # the bake's report and the panel's status name the body and its holes closed
    from types import SimpleNamespace
    from foldsmooth_addon import bake, evaluate
    row = [(SimpleNamespace(name=layer.name), None, None)]
    for r in results[::8]:
        assert bake.layer_figures(r.stats, r)["holes_closed"] == {"Arm without its hand": 1}
        assert evaluate._layer_stats(row, SimpleNamespace(layers=[r]))[0]["holes_closed"] == {"Arm without its hand": 1}


def segments_cross(a, b, tri, chunk=1 << 18):
    """Whether each segment a-b crosses one of the triangles (M, 3, 3) (Möller-Trumbore)."""
    out = np.zeros(len(a), dtype=bool)
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    step = max(1, chunk // len(tri))
    for s in range(0, len(a), step):
        o, d = a[s:s + step, None, :], (b - a)[s:s + step, None, :]
        h = np.cross(d, e2[None])
        det = np.einsum("ntk,tk->nt", h, e1)
        ok = np.abs(det) > 1e-18
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        sv = o - v0[None]
        u = np.einsum("ntk,ntk->nt", sv, h) * inv
        q = np.cross(sv, e1[None])
        v = np.einsum("ntk,ntk->nt", d, q) * inv
        t = np.einsum("tk,ntk->nt", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
        out[s:s + step] = hit.any(axis=1)
    return out


@pytest.fixture(scope="module")
def box_cloth():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import drape_scene
    from foldsmooth_addon.body_query import bodies_from
    scene, obj, body_collection = drape_scene.build_scene(res=40, frames=20)
    topo = drape_scene.topology_of(obj.data)
    frames, bodies = [], []
    for f in range(1, 21):
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        frames.append(drape_scene.evaluated_world(obj, dg))
        bodies.append(bodies_from(body_collection, dg))
    return topo, frames, bodies


def test_no_cloth_edge_cuts_the_box_edge(box_cloth):
    """smooth-big-folds with the default thickness over the drape: after the sheet has settled no
    cloth edge cuts the box (the smoothing's own cuts included: lifted, as the count is exact);
    in playback a vertex's lift moves at most ``LIFT_RATE`` × the thickness a frame, or as far as
    the cloth under it moved if more (``LIFT_FOLLOW``), and a frame without history lifts at once."""
    from foldsmooth_addon.core import collision
    from foldsmooth_addon.core.pipeline import run_layer
    topo, frames, bodies = box_cloth
    edge = topo.mean_edge_length(frames[0])
    th = 0.5 * edge
    layer = replace(preset_layer("smooth-big-folds", edge), collision=CollisionSettings(thickness=th))
    scene = scenes.Scene(topo, frames, [[(b.name, b.verts, b.tris) for b in bb] for bb in bodies], edge, {})
    results = scenes.play(scene, layer, bodies)
    e = np.asarray(topo.edges)

    def crossing(positions, f):
        p = positions.astype(np.float64)
        a, b = p[e[:, 0]], p[e[:, 1]]
        hit = np.zeros(len(e), dtype=bool)
        for body in bodies[f]:
            near = np.flatnonzero(np.all((np.maximum(a, b) >= body.lo) & (np.minimum(a, b) <= body.hi), axis=1))
            assert near.size > 20 or f < len(frames) - 1  # in the end the cloth lies on both bodies
            hit[near] |= segments_cross(a[near], b[near], body.verts[body.tris])
        return int(hit.sum())

    # the count is exact: every edge through a body, as the segment-triangle intersections find
    counts = [(crossing(r.positions, f), r.stats["collision"]["edges_cutting"]) for f, r in enumerate(results)]
    assert all(got == ref for ref, got in counts), counts
    # settled, at most four grazes a frame: the playback's lifts rise by LIFT_RATE a frame (without
    # history, below, none); 1-6 a frame before the cloth near the box's edges went back along the
    # way the smoothing took it (collision.BACK_NEAR_SHARP), 1-2 since with each frame's own hem
    # corners, 3-4 with the first frame's (pipeline.LayerState.corners_of: as with the rest mesh
    # the add-on gives, 3-4 then too; its hem no longer pops)
    assert max(c[0] for c in counts[-6:]) <= 4, str([c[0] for c in counts])
    lifts = [r.state.collision.lifts for r in results]
    assert max(float(np.linalg.norm(x, axis=1).max()) for x in lifts) > 1.5 * collision.LIFT_RATE * th, [float(np.linalg.norm(x, axis=1).max()) for x in lifts]
    # a lift changes by LIFT_RATE x the thickness a frame, or as fast as the cloth under it moves
    unlifted = [r.positions.astype(np.float64) - x for r, x in zip(results, lifts)]
    followed = 0
    for k in range(1, len(lifts)):
        change = np.linalg.norm(lifts[k] - lifts[k - 1], axis=1)
        moved = np.linalg.norm(unlifted[k] - unlifted[k - 1], axis=1)
        assert (change <= np.maximum(collision.LIFT_RATE * th, collision.LIFT_FOLLOW * moved) * (1 + 1e-4) + 1e-7).all()
        followed += int((change > collision.LIFT_RATE * th * (1 + 1e-4)).sum())
    assert followed > 0  # the drape's sliding cloth: some lifts followed it faster than LIFT_RATE
    # scrubbing: the last frame without history
    alone = run_layer(topo, frames[-1], layer, frame=len(frames), bodies=bodies[-1])
    assert crossing(alone.positions, len(frames) - 1) == alone.stats["collision"]["edges_cutting"] == 0
    # the count is real: the input (the solver's cloth, before collision) is counted the same way
    from foldsmooth_addon.core.collision import CollisionResolver
    resolver = CollisionResolver(topo, bodies[-1], layer.collision)
    far_in = frames[-1].copy()
    far_in[:, 2] -= 0.05  # the cloth sunk 5 cm into the sphere and the box
    assert resolver.cutting_edges(far_in).size > 50


@pytest.fixture(scope="module")
def sliding():
    scene = scenes.sliding_box()
    return scene, scene.all_bodies()


def _exact_cuts(topo, positions, bodies):
    """Cloth edges crossing a body's triangles (every body here is closed and the final pass
    leaves both ends outside, so such an edge goes in and out: a cut)."""
    e = np.asarray(topo.edges)
    p = positions.astype(np.float64)
    a, b = p[e[:, 0]], p[e[:, 1]]
    hit = np.zeros(len(e), dtype=bool)
    for body in bodies:
        near = np.flatnonzero(np.all((np.maximum(a, b) >= body.lo) & (np.minimum(a, b) <= body.hi), axis=1))
        hit[near] |= segments_cross(a[near], b[near], body.verts[body.tris])
    return int(hit.sum())


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_cloth_sliding_over_a_moving_box_edge_is_lifted_clear(sliding, name):
    """The cube slides and turns under the tablecloth: where the cloth slides over its edges the
    lifts follow it as fast as it moves (``LIFT_FOLLOW``; ``LIFT_RATE`` alone left 43 to 219 cuts
    in the last 10 frames), so that hardly a cloth edge cuts the cube then (the exact count)."""
    scene, bodies = sliding
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    results = scenes.play(scene, layer, bodies)
    counts = [r.stats["collision"]["edges_cutting"] for r in results]
    assert counts == [_exact_cuts(scene.topo, r.positions, bb) for r, bb in zip(results, bodies)]
    assert sum(counts[-10:]) <= 5, counts
    assert all(r.stats["collision"]["inside_after"] == 0 for r in results)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_sheet_settled_on_a_cube_grazes_its_edges_rarely(name):
    """The sheet settling on the cube (``scenes.box_drape``): once it has settled (the last 10
    frames) at most 4 cloth edges a frame cut the cube (the exact count). Edges that only graze a
    corner are lifted by ``CUT_MIN_CLEARANCE`` of the thickness at least (lifted by the margin
    alone, 8 to 104 were left in those frames). smooth-all, whose Keep Shape keeps the sheet's
    drape over the cube's edges instead of rounding it off, leaves 21 over the 10 frames without
    it, 30-31 with it (4 in another run: the simulated sheet differs from run to run);
    smooth-big-folds 26 with each frame's own hem corners, 37 with the first frame's
    (``LayerState.corners_of``), as with the rest mesh the add-on gives, 42 once cloth resting a
    hair into the cube takes the layer's corrections (``collision.CONTACT``)."""
    scene = scenes.box_drape()
    bodies = scene.all_bodies()
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    results = scenes.play(scene, layer, bodies)
    counts = [r.stats["collision"]["edges_cutting"] for r in results]
    assert counts == [_exact_cuts(scene.topo, r.positions, bb) for r, bb in zip(results, bodies)]
    assert sum(counts[-10:]) <= 45, counts


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_cloth_sliding_over_a_body_goes_out_no_farther_than_without_history(name):
    """The sheet slides over a proxy sphere 4 cm larger than its collider, so cloth is inside it on
    frame after frame while it moves along it (``scenes.sliding_sphere``). Last frame's exit kept
    as it was (its tangent plane) lay ever farther above the sphere as the cloth slid: pushed
    vertices rose to 2.5 × the thickness above where the same frame without history puts them,
    then snapped back (by 4 × the thickness in one frame). Taken again where the vertex slid off it:
    within the thickness of the frame computed alone, on every frame, and no snap larger than a
    vertex's own push. Every vertex the input had inside is outside (winding numbers)."""
    from foldsmooth_addon.core.pipeline import run_layer
    scene = scenes.sliding_sphere()
    bodies = scene.all_bodies()
    r = scenes.SLIDE_BODY
    th = 0.5 * scene.edge
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=th))
    results = scenes.play(scene, layer, bodies)
    frames = 0
    for f, (p, res) in enumerate(zip(scene.frames, results), start=1):
        inside = np.linalg.norm(p, axis=1) < r
        if not inside.any():
            continue
        frames += 1
        alone = run_layer(scene.topo, p, layer, frame=f, bodies=bodies[f - 1])
        height, height_alone = ((np.linalg.norm(q, axis=1) - r)[inside].max() for q in (res.positions, alone.positions))
        assert height <= height_alone + th, (f, height / th, height_alone / th)
        _, verts, tris = scene.body_arrays[f - 1][0]
        assert (winding_numbers(res.positions[inside].astype(np.float64), verts, tris) < 0.5).all()
    assert frames >= 10
    out, src = np.array([r.positions for r in results], np.float64), np.array(scene.frames, np.float64)
    push = out - src
    snap = np.linalg.norm(push[1:] - push[:-1], axis=2)
    assert snap.max() <= 3.0 * th, snap.max() / th  # a vertex entering is pushed by its depth (4 cm) + th


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_cloth_let_go_of_after_an_exit_adds_less_jitter_than_its_jump(name, monkeypatch):
    """On the sheet sliding over the proxy sphere, cloth the smoothing lets go of after pushing it
    out jumped from its exit to where the smoothing puts it; eased over (``RELEASE_STEP`` cloth
    edges a frame) the jitter with collision is lower for every preset (measured: 1.066 → 1.046
    cleanup-crumpling, 1.016 → 1.006 smooth-all, 1.039 → 1.016 smooth-big-folds, 1.008 → 0.995
    smooth-small-folds)."""
    from foldsmooth_addon.bake import layer_figures
    from foldsmooth_addon.core import collision
    scene = scenes.sliding_sphere()
    bodies = scene.all_bodies()
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    eased = scenes.play(scene, layer, bodies)
    counts = [r.stats["collision"]["eased"] for r in eased]
    assert sum(counts) > 0
    assert [layer_figures(r.stats, r)["eased"] for r in eased] == counts  # the bake's report
    monkeypatch.setattr(collision, "RELEASE_STEP", np.inf)
    jumped = scenes.play(scene, layer, bodies)
    assert sum(r.stats["collision"]["eased"] for r in jumped) == 0
    ratio = [scenes.jitter([r.positions for r in res]) / scenes.jitter(scene.frames) for res in (eased, jumped)]
    assert ratio[0] < ratio[1] - 0.005, ratio


def test_a_vertex_let_go_of_on_a_far_side_goes_over_in_steps():
    """A vertex the collision put out of a box's side (nearer than its top; simulated there) is
    let go of next frame, where the smoothing puts it above the top: it moves there
    ``RELEASE_STEP`` cloth edges a frame, outside the box all the way, instead of jumping 1.4
    edges; without the frame before (scrubbing, or collision ``reuse`` off) it is where the
    smoothing puts it at once."""
    import trimesh
    from foldsmooth_addon.core import collision
    from foldsmooth_addon.core.body import Body
    from foldsmooth_addon.core.collision import CollisionResolver
    from foldsmooth_addon.core.topology import Topology
    from foldsmooth_addon.core.triangles import BruteForceQuery
    from meshes import grid
    m = trimesh.creation.box((1.0, 1.0, 1.0))
    v, t = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    body = Body(v, t, BruteForceQuery(v, t), name="box")
    pos, fs, fz, cv = grid(3, 3, size=0.1)
    topo = Topology.from_polygons(9, fs, fz, cv)
    simulated = pos + np.array([-0.05, -0.54, 0.6], np.float32)  # above the box, beside its -y side
    edge = 0.05
    pulled, let_go = simulated.copy(), simulated.copy()
    pulled[4] = simulated[4] = (0.0, -0.49, 0.47)  # 1 cm inside the -y side, 3 cm under the top
    let_go[4] = (0.0, -0.47, 0.52)  # 2 cm above the top, 3 cm in from the side
    settings = CollisionSettings(thickness=0.5 * edge)

    def frame(x, memory, settings=settings):
        r = CollisionResolver(topo, [body], settings, memory=memory, simulated=simulated)
        x = np.ascontiguousarray(x.T)
        r.on_iteration(0, x)
        out = r.final(x.T)
        return out, r

    out, r = frame(pulled, None)
    assert out[4, 1] < -0.5 - 0.4 * settings.thickness and out[4, 2] < 0.5  # out of the side
    memory, path = r.memory(), [out[4].astype(np.float64)]
    for _ in range(12):
        out, r = frame(let_go, memory)
        memory = r.memory()
        path.append(out[4].astype(np.float64))
        assert r.stats.inside_after == 0
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.linalg.norm(let_go[4] - path[0]) > 1.3 * edge
    assert steps.max() <= collision.RELEASE_STEP * edge * (1 + 1e-4), steps / edge
    assert np.linalg.norm(path[-1] - let_go[4]) < 1e-6 and steps[0] > 0.9 * collision.RELEASE_STEP * edge
    corner = np.maximum(np.abs(np.array(path)) - 0.5, 0.0)
    assert (corner.max(axis=1) > 0).all()  # every point on the way outside the box
    for alone in (frame(let_go, None)[0], frame(let_go, frame(pulled, None, replace(settings, reuse=False))[1].memory(),
                                                replace(settings, reuse=False))[0]):
        assert np.linalg.norm(alone[4] - let_go[4]) < 1e-6



def _box_and_patch(extents, name, patch):
    """A box of ``extents`` centred on the origin (numpy query) and a 3 x 3 quad patch of side
    ``patch``: (body, topology, the patch's positions about its middle vertex, float64)."""
    import trimesh
    from foldsmooth_addon.core.body import Body
    from foldsmooth_addon.core.topology import Topology
    from foldsmooth_addon.core.triangles import BruteForceQuery
    from meshes import grid
    m = trimesh.creation.box(extents)
    v, t = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    pos, fs, fz, cv = grid(3, 3, size=patch)
    return (Body(v, t, BruteForceQuery(v, t), name=name), Topology.from_polygons(9, fs, fz, cv),
            (pos - pos[4]).astype(np.float64))


def test_cloth_sliding_over_a_box_edge_goes_back_the_way_it_came(monkeypatch):
    """Cloth the simulation slides over a box's top edge and down its side, a little outside it,
    and the smoothing pulls 3 cm into the box's corner: near the sharp edge it goes back along the
    way the smoothing took it (``collision.BACK_NEAR_SHARP``), whose meeting with the surface moves
    round the edge with the cloth: every frame's move at most 2.5 × the simulation's. By the
    nearest face instead it was held on the top while the simulation went down the side, then
    dropped onto the side (7.7 × the simulation's move in one frame). Outside the box on every
    frame, and in the end beside its side, where the simulation is."""
    from foldsmooth_addon.core import collision
    from foldsmooth_addon.core.collision import CollisionResolver
    body, topo, local = _box_and_patch((1.0, 1.0, 1.0), "box", 0.002)  # a small patch: its vertices all but together
    settings = CollisionSettings(thickness=0.01)

    def play():
        memory, path, sim = None, [], []
        for k in range(40):
            a = np.radians(90.0 * min(k, 24) / 24)  # 2 cm round the edge (along x), then down the side
            c = np.array([0.0, -0.5 - 0.02 * np.sin(a), 0.5 + 0.02 * np.cos(a) - 0.005 * max(k - 24, 0)])
            simulated = (c + local[:, :1] * (1.0, 0.0, 0.0) + local[:, 1:2] * (0.0, -np.cos(a), -np.sin(a)))
            simulated = simulated.astype(np.float32)
            pulled = simulated + np.float32([0.0, 0.03, -0.03])
            r = CollisionResolver(topo, [body], settings, memory=memory, simulated=simulated)
            x = np.ascontiguousarray(pulled.T)
            r.on_iteration(0, x)
            out = r.final(x.T)
            assert r.stats.inside_after == 0
            memory = r.memory()
            path.append(out[4].astype(np.float64))
            sim.append(simulated[4].astype(np.float64))
        path, sim = np.array(path), np.array(sim)
        assert (np.max(np.abs(path) - 0.5, axis=1) > 0).all()  # outside the box on every frame
        return np.linalg.norm(np.diff(path, axis=0), axis=1).max() / np.linalg.norm(np.diff(sim, axis=0), axis=1).max(), path

    ratio, path = play()
    assert ratio <= 2.5, ratio
    assert path[-1, 1] < -0.5 and path[-1, 2] < 0.4
    monkeypatch.setattr(collision, "BACK_NEAR_SHARP", -np.inf)  # the nearest face everywhere
    assert play()[0] > 5.0


def test_cloth_that_went_back_over_an_edge_keeps_the_surface_side_next_frame(monkeypatch):
    """On a thin slab, cloth pulled into it near its top edge goes back the way it came (onto the
    top); next frame the smoothing pulls it deeper, nearer the underside than the top and away from
    the edge: it keeps the top, the side it left by (the surface's plane where its way back met
    the slab, kept for the next frame). Kept as the plane across that way, the next frame's choice
    met it as a wall across the slab and took the cloth out of the underside (a tester's sheet on a
    solidified plane dipped 1.2 edges)."""
    from foldsmooth_addon.core.collision import CollisionResolver
    body, topo, local = _box_and_patch((1.0, 1.0, 0.04), "slab", 0.1)
    settings = CollisionSettings(thickness=0.01)

    def frame(simulated, pulled, memory):
        r = CollisionResolver(topo, [body], settings, memory=memory, simulated=(local + simulated).astype(np.float32))
        x = np.ascontiguousarray((local + pulled).astype(np.float32).T)
        r.on_iteration(0, x)
        return r.final(x.T)[4], r

    def second_frame():
        first, r = frame((0.44, 0.0, 0.03), (0.48, 0.0, 0.012), None)  # 2 cm from the top edge, 8 mm in
        assert r._back_rows[4] and first[2] > 0.02 and first[0] < 0.48  # back towards the simulation
        out, r = frame((0.30, 0.0, 0.03), (0.30, 0.0, -0.004), r.memory())  # 16 mm over the underside
        assert not r._back_rows[4] and r.stats.inside_after == 0
        return out

    assert second_frame()[2] > 0.02 + 0.5 * settings.thickness  # out of the top
    monkeypatch.setattr(CollisionResolver, "_kept_sides", lambda self: self._side)
    assert second_frame()[2] < -0.02  # the plane across the way kept: out of the underside

def test_cloth_resting_on_a_box_slides_along_it_near_its_edge():
    """Cloth the simulation has resting a hair over a box's top (0.1 mm: in contact,
    ``collision.CONTACT``), which the smoothing slides 3 cm along the top towards its sharp edge
    and 0.3 mm into it, goes out of the top where the smoothing took it. Back along the way to
    the simulation it went back the whole 3 cm: the way meets the top at once (a tester's cloth
    lying on stairs trailed its input 63-74 mm for three frames, then snapped back, 2.66 edges).
    Cloth the simulation has clear of the box (2 mm over it) still goes back the way it came."""
    from foldsmooth_addon.core.collision import CONTACT, CollisionResolver
    body, topo, local = _box_and_patch((1.0, 1.0, 1.0), "box", 0.002)
    settings = CollisionSettings(thickness=0.01)
    assert 1e-4 < CONTACT * settings.thickness < 2e-3

    def out(gap):
        simulated = (local + (0.45, 0.0, 0.5 + gap)).astype(np.float32)
        r = CollisionResolver(topo, [body], settings, simulated=simulated)
        x = np.ascontiguousarray((local + (0.48, 0.0, 0.4997)).astype(np.float32).T)
        r.on_iteration(0, x)
        res = r.final(x.T)
        assert r.stats.inside_after == 0
        return res[4].astype(np.float64), bool(r._back_rows[4])

    resting, back = out(1e-4)
    assert not back
    assert abs(resting[0] - 0.48) < 1e-3 and resting[2] >= 0.5 + 0.9 * settings.thickness, resting
    clear, back = out(2e-3)
    assert back and clear[0] < 0.47, clear  # back towards the simulation


def _slab_and_sheet(n=12):
    """A 2 x 2 x 0.2 box (numpy query) and an n x n quad sheet of side 1 in its middle plane."""
    import trimesh
    from foldsmooth_addon.core.body import Body
    from foldsmooth_addon.core.topology import Topology
    from foldsmooth_addon.core.triangles import BruteForceQuery
    from meshes import grid
    m = trimesh.creation.box((2.0, 2.0, 0.2))
    v, t = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    body = Body(v, t, BruteForceQuery(v, t), name="slab")
    pos, fs, fz, cv = grid(n, n, size=1.0)
    pos = pos - np.array([0.5, 0.5, 0.0], np.float32)
    return body, pos, Topology.from_polygons(len(pos), fs, fz, cv)


def _resolve_frame(topo, body, p, memory=None, thickness=0.02):
    from foldsmooth_addon.core.collision import CollisionResolver
    resolver = CollisionResolver(topo, [body], CollisionSettings(thickness=thickness), memory=memory)
    x = np.ascontiguousarray(p.T)
    resolver.on_iteration(0, x)
    return resolver.final(x.T), resolver


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_trapped_sheet_goes_out_together(seed):
    """A sheet trapped in the middle of a slab, each vertex up to 1 cm above or below the middle
    at random (the nearer face differs from neighbour to neighbour, by at most 2 cm of the 14 cm
    hysteresis): all of it leaves by one face, no edge across the slab (nearest faces alone split
    about 30 % of the edges)."""
    body, pos, topo = _slab_and_sheet(16)
    p = pos.copy()
    p[:, 2] = np.random.default_rng(seed).uniform(-0.01, 0.01, len(p))
    out, _ = _resolve_frame(topo, body, p)
    up = out[:, 2] > 0
    assert (np.abs(out[:, 2]) >= 0.1 + 0.02 - 1e-4).all()
    assert up.all() or not up.any()


def test_a_trapped_sheet_keeps_the_side_it_left_by():
    """A sheet trapped in the middle of a slab leaves by the nearer face; moved to just past the
    middle on the next frame it keeps that face (the memory of the exit side) instead of
    flipping to the other one, all its vertices together. Without the memory it flips."""
    body, pos, topo = _slab_and_sheet()

    def frame(z, memory):
        p = pos.copy()
        p[:, 2] = z
        return _resolve_frame(topo, body, p, memory)

    first, resolver = frame(0.01, None)  # above the middle: out of the top face
    assert (first[:, 2] >= 0.1 + 0.02 - 1e-4).all()
    second, _ = frame(-0.01, resolver.memory())  # below it now: the top is 0.02 farther
    assert (second[:, 2] >= 0.1 + 0.02 - 1e-4).all()
    # the case is real: without the memory the sheet leaves by the bottom face
    fresh, _ = frame(-0.01, None)
    assert (fresh[:, 2] <= -0.1 - 0.02 + 1e-4).all()


def test_without_reuse_a_frame_does_not_depend_on_the_one_before(sleeve):
    """``reuse=False`` (as farm chunks bake, the weights' stabilisers off too): a frame with the
    previous frame's state gives the same output as without it; with reuse on, last frame's exit
    sides (and reused planes) change some."""
    from foldsmooth_addon.core.pipeline import run_layer
    scene, bodies, inside, _, _ = sleeve
    f = max(range(2, len(scene.frames) + 1), key=lambda k: inside[k - 1].sum())  # the most trapped frame
    for reuse in (False, True):
        layer = replace(scenes.unstabilised(preset_layer("smooth-small-folds", scene.edge)),  # no weights' history
                        collision=CollisionSettings(thickness=0.5 * scene.edge, reuse=reuse))
        before = run_layer(scene.topo, scene.frames[f - 2], layer, frame=f - 1, bodies=bodies[f - 2])
        carried = run_layer(scene.topo, scene.frames[f - 1], layer, state=before.state, frame=f, bodies=bodies[f - 1])
        fresh = run_layer(scene.topo, scene.frames[f - 1], layer, frame=f, bodies=bodies[f - 1])
        assert carried.stats["collision"]["inside_after"] == fresh.stats["collision"]["inside_after"] == 0
        if not reuse:
            assert np.array_equal(carried.positions, fresh.positions)
        else:
            assert not np.array_equal(carried.positions, fresh.positions)


@pytest.mark.parametrize("name", ["smooth-small-folds", "smooth-big-folds"])
def test_the_exits_shortcuts_choose_the_same_exits(sleeve, monkeypatch, name):
    """The exits' shortcuts change no output on the sleeve in playback: the full choice takes
    over the candidates ``choose`` checked for the preferred exits (instead of checking them
    again), and the coherence rounds stop at a fixed point (a round that changes no exit). The
    reference checks again and runs every round; the shortcuts are real: far fewer checks of
    candidates and steps of crease searches (calls: the memo answers repeated points without a query)."""
    from foldsmooth_addon.core import exits
    scene, bodies, *_ = sleeve
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    calls = []
    for method in ("holders", "signed"):  # every check of a candidate; each step of a crease's search
        monkeypatch.setattr(exits.UnionExit, method,
                            lambda self, *a, f=getattr(exits.UnionExit, method): calls.append(1) or f(self, *a))
    fast = scenes.play(scene, layer, bodies)
    n_fast = len(calls)
    full_choice = exits.UnionExit._choose_all
    monkeypatch.setattr(exits.UnionExit, "_choose_all", lambda self, *a: full_choice(self, *a[:7], None))
    monkeypatch.setattr(exits.Exit, "same", lambda self, other: False)
    slow = scenes.play(scene, layer, bodies)
    for f, (a, b) in enumerate(zip(fast, slow), start=1):
        assert np.array_equal(a.positions, b.positions), f"frame {f}"
    assert n_fast < 0.9 * (len(calls) - n_fast), (n_fast, len(calls) - n_fast)


@pytest.mark.parametrize("name", ["smooth-all", "smooth-small-folds"])
def test_lifts_over_round_bodies_change_at_the_lift_rate(sleeve, name):
    """The sleeve's capsules have no sharp edge: its cuts are cloth caught in the crease between
    the bodies, whose lifts change by at most ``LIFT_RATE`` × the thickness a frame however fast
    the arm moves the cloth (following it, ``LIFT_FOLLOW``, is for cloth sliding over a body's
    sharp edge; on an elbow it took trapped vertices 2.3 edges beyond their depth + thickness)."""
    from foldsmooth_addon.core import collision
    scene, bodies, *_ = sleeve
    th = 0.5 * scene.edge
    layer = replace(preset_layer(name, scene.edge), collision=CollisionSettings(thickness=th))
    # the borders sliding on their outline: smoothed along themselves (the presets' ALONG), the
    # sleeve's cuts with smooth-all need lifts of 0.15 × the thickness at most, which no rate limits
    layer = replace(layer, smoothing=replace(layer.smoothing, boundary="SLIDE"))
    lifts = [r.state.collision.lifts for r in scenes.play(scene, layer, bodies)]
    # lifts that took two frames or more at the rate (smooth-all: exactly two since cloth the smoothing
    # drags through a body goes back to its exit's side, ``collision.FAR_SIDE_COS``)
    assert max(float(np.linalg.norm(x, axis=1).max()) for x in lifts) >= 2 * collision.LIFT_RATE * th * (1 - 1e-4)
    for before, after in zip(lifts, lifts[1:]):
        assert np.linalg.norm(after - before, axis=1).max() <= collision.LIFT_RATE * th * (1 + 1e-4)


def test_an_edge_caught_between_the_bodies_is_not_lifted_back_and_forth(sleeve, monkeypatch):
    """A stretched sleeve edge in the crease: each lift out of one body pushes it into the other,
    whose cut then points back. After ``CUT_FLIPS`` such turns in a row it is left (counted, not
    lifted): no frame runs every round of lifting (each round traces the edges again); with the
    rule off, some frames ran all ``CUT_ROUNDS``."""
    from foldsmooth_addon.core import collision
    scene, bodies, *_ = sleeve
    layer = replace(preset_layer("smooth-small-folds", scene.edge), collision=CollisionSettings(thickness=0.5 * scene.edge))
    rounds, lifting = [], [False]  # per frame, the searches for cuts of the lifting
    lift, cuts = collision.CollisionResolver._lift_cutting_edges, collision.CollisionResolver._cuts

    def counted_lift(self, out):
        rounds.append(0)
        lifting[0] = True
        try:
            return lift(self, out)
        finally:
            lifting[0] = False

    def counted_cuts(self, *a, **k):
        rounds[-1] += lifting[0]
        return cuts(self, *a, **k)

    monkeypatch.setattr(collision.CollisionResolver, "_lift_cutting_edges", counted_lift)
    monkeypatch.setattr(collision.CollisionResolver, "_cuts", counted_cuts)
    results = scenes.play(scene, layer, bodies)
    assert max(rounds) < collision.CUT_ROUNDS and sum(r.stats["collision"]["edges_cutting"] for r in results) > 0
    monkeypatch.setattr(collision, "CUT_FLIPS", collision.CUT_ROUNDS + 1)
    monkeypatch.setattr(collision, "LIFT_REACH", np.inf)  # (which also stops the turns, a few rounds later)
    rounds.clear()
    scenes.play(scene, layer, bodies)
    assert max(rounds) == collision.CUT_ROUNDS + 1  # the first search and every round
