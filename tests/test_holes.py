"""Small holes of open bodies closed by caps (``core.holes``), and the bodies ``body_query``
makes with them from Blender objects. Checked against trimesh (watertight, winding, volume) and
against the exact volumes and areas of the meshes' polygons."""

import numpy as np
import pytest
import trimesh

import scenes
from addon_fixtures import stack_on
from cloth_scene import save_dropped_cloth
from meshes import lists_to_polygons, triangulate_quads
from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.holes import HOLE_AREA, close_small_holes
from winding import winding_numbers

bpy = pytest.importorskip("bpy")


def quads_to_tris(faces):
    return triangulate_quads(*lists_to_polygons(faces))


def open_tube(r=0.05, length=0.8, segments=24, rows=20):
    """A tube open at both ends (facing out), and the area of the regular polygon of each end."""
    v, f = scenes.tube(r, r, length, segments, rows)
    polygon = 0.5 * segments * r * r * np.sin(2 * np.pi / segments)
    return v, quads_to_tris(f), polygon


def cube_faces():
    """A unit cube about the origin as 12 outward triangles, and the normal axis of each."""
    mesh = trimesh.creation.box()
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), mesh.face_normals


def test_a_tube_is_closed_by_its_two_end_polygons():
    v, t, polygon = open_tube()
    assert not Body(v, t).closed
    caps = close_small_holes(v, t)
    assert caps is not None and caps.holes == 2
    cv = caps.verts(v)
    assert len(cv) == len(v) + 2 and np.array_equal(caps.tris[:len(t)], t)
    np.testing.assert_allclose(np.sort(cv[len(v):, 0]), [0.0, 0.8], atol=1e-12)  # the ends' centres
    np.testing.assert_allclose(cv[len(v):, 1:], 0.0, atol=1e-12)
    mesh = trimesh.Trimesh(cv, caps.tris, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(polygon * 0.8, rel=1e-9)  # the prism: outward, positive
    assert Body(cv, caps.tris).closed
    # the centres follow the vertices: the tube moved and bent
    moved = v + np.column_stack([np.zeros(len(v)), 0.3 * v[:, 0] ** 2, np.full(len(v), 2.0)])
    mc = caps.verts(moved)
    ends = [np.isclose(v[:, 0], x) for x in (0.0, 0.8)]
    expect = np.array([moved[e].mean(axis=0) for e in ends])
    got = mc[len(v):][np.argsort(mc[len(v):, 0])]
    np.testing.assert_allclose(got, expect, atol=1e-12)


def test_a_hole_closes_up_to_its_share_of_the_closed_surface():
    v, t, polygon = open_tube(length=0.2)
    side = trimesh.Trimesh(v, t, process=False).area
    share = polygon / (side + 2 * polygon)
    assert 0.05 < share < 0.5
    assert close_small_holes(v, t, hole_area=share * 1.0001) is not None
    assert close_small_holes(v, t, hole_area=share * 0.9999) is None
    assert (close_small_holes(v, t) is None) == (share > HOLE_AREA)


def test_large_holes_stay_open():
    v, t, normals = cube_faces()
    lid = normals[:, 2] > 0.5
    assert close_small_holes(v, t[~lid]) is None  # a box without its lid: a sixth
    assert close_small_holes(v, t[~lid], hole_area=0.17) is not None
    assert close_small_holes(v, t) is None  # closed already
    floor = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    assert close_small_holes(floor, np.array([[0, 1, 2], [0, 2, 3]])) is None
    bowl = trimesh.creation.icosphere(3)
    keep = bowl.triangles_center[:, 2] < 0.0
    assert close_small_holes(bowl.vertices, bowl.faces[keep]) is None
    assert close_small_holes(bowl.vertices, bowl.faces[keep], hole_area=1.0) is not None  # by its size alone
    # a sphere open at a small cap (a neck) closes; at a large one (a bowl) not
    small = bowl.triangles_center[:, 2] < 0.9
    assert close_small_holes(bowl.vertices, bowl.faces[small]) is not None


def test_holes_that_do_not_close_the_body_stay_open():
    v, t, _ = open_tube()
    flipped = t.copy()
    flipped[5] = flipped[5, [0, 2, 1]]  # one triangle wound the other way
    assert close_small_holes(v, flipped) is None
    # two holes of a sphere that meet at a vertex (each closes alone): that vertex is on two rims
    ico = trimesh.creation.icosphere(2)
    faces = np.asarray(ico.faces)
    around = np.flatnonzero((faces == 0).any(axis=1))
    pick = next([a, b] for a in around for b in around if a < b and len(set(faces[a]) & set(faces[b])) == 1)
    assert close_small_holes(ico.vertices, np.delete(faces, pick[:1], axis=0)) is not None
    assert close_small_holes(ico.vertices, np.delete(faces, pick, axis=0)) is None
    # a rim folded over itself: a tube of a C-shaped section, whose fan from its centre turns back
    theta = np.linspace(0.3, 2 * np.pi - 0.3, 24)
    outer = np.column_stack([np.cos(theta), np.sin(theta)])
    section = np.concatenate([outer, 0.6 * outer[::-1]]) * 0.05
    rows = 20
    cv = np.array([(0.8 * i / (rows - 1), y, z) for i in range(rows) for y, z in section])
    m = len(section)
    quads = [(i * m + k, i * m + (k + 1) % m, (i + 1) * m + (k + 1) % m, (i + 1) * m + k)
             for i in range(rows - 1) for k in range(m)]
    ct = quads_to_tris(quads)
    if trimesh.Trimesh(cv, ct, process=False).volume < 0:
        ct = ct[:, [0, 2, 1]]
    assert trimesh.Trimesh(cv, ct, process=False).is_winding_consistent
    assert close_small_holes(cv, ct, hole_area=1.0) is None
    # a round tube squashed to an ellipse (still a disc from its centre): closed
    assert close_small_holes(v * [1, 1, 0.4], t) is not None


def test_bodies_from_a_blender_object_close_its_small_holes():
    """A cylinder without its end caps (bpy's primitive, in object space, rotated and moved):
    closed by two caps, its inside the cylinder's (winding numbers of the polygonal prism); a box
    without its lid stays open, and a deforming tube keeps its caps from frame to frame."""
    from foldsmooth_addon.body_query import bodies_from, bodies_from_arrays, clear_cache
    bpy.ops.wm.read_homefile(use_empty=True)
    clear_cache()
    bpy.ops.mesh.primitive_cylinder_add(vertices=32, radius=0.1, depth=1.0, end_fill_type="NOTHING",
                                        location=(0.3, -0.2, 1.0), rotation=(0.4, 0.2, 0.0))
    tube = bpy.context.active_object
    dg = bpy.context.evaluated_depsgraph_get()
    (body,) = bodies_from(tube, dg)
    assert body.closed and body.holes_closed == 2
    assert not body.query.object_tree  # the tree has the caps: built from the world triangles
    n = len(tube.data.vertices)
    m = np.array(tube.matrix_world)
    world = np.array([m[:3, :3] @ v.co + m[:3, 3] for v in tube.data.vertices])
    np.testing.assert_allclose(body.verts[:n], world, atol=1e-6)
    solid = quads_to_tris([tuple(p.vertices) for p in tube.data.polygons])
    rng = np.random.default_rng(2)
    local = np.column_stack([rng.uniform(-0.12, 0.12, 3000), rng.uniform(-0.12, 0.12, 3000),
                             rng.uniform(-0.55, 0.55, 3000)])
    pts = local @ m[:3, :3].T + m[:3, 3]
    # the prism with its end polygons (the fans' plane), independent of the caps' triangles
    ends = [np.flatnonzero(np.isclose(np.array([v.co.z for v in tube.data.vertices]), z)) for z in (-0.5, 0.5)]
    bottom, top = (np.array([[e[k], e[(k + 1) % len(e)], c] for k in range(len(e))]) for e, c in zip(ends, (n, n + 1)))
    centres = np.array([[0, 0, -0.5], [0, 0, 0.5]]) @ m[:3, :3].T + m[:3, 3]
    prism = trimesh.Trimesh(np.concatenate([world, centres]), np.concatenate([solid, bottom, top[:, ::-1]]), process=False)
    assert prism.is_watertight and prism.is_winding_consistent and prism.volume > 0
    wind = winding_numbers(pts, prism.vertices, prism.faces) > 0.5
    cls = body.classify(pts)
    np.testing.assert_array_equal(cls.inside, wind)
    assert 500 < wind.sum() < 2900

    v, t, _ = open_tube()
    first = bodies_from_arrays("bending tube", v, t)[0]
    bent = v + np.column_stack([np.zeros(len(v)), 0.2 * v[:, 0] ** 2, np.zeros(len(v))])
    second = bodies_from_arrays("bending tube", bent, t)[0]
    assert first.closed and second.closed and second is not first
    assert second.tri_edges is first.tri_edges  # the same caps' triangles: the tables are shared
    np.testing.assert_allclose(second.verts[len(v):], close_small_holes(v, t).verts(bent)[len(v):], atol=1e-6)


BAKE_FRAMES = 20


@pytest.fixture(scope="module")
def pipe_blend(tmp_path_factory):
    """A 0.8 m cloth (24 × 24 vertices) dropped from 25 cm onto a horizontal pole (a closed
    cylinder, the simulation's collider), simulated and baked; "Pipe", the body given to
    FoldSmooth, is the same cylinder without its end caps (open: two small holes)."""
    path = tmp_path_factory.mktemp("pipe") / "pipe.blend"
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, BAKE_FRAMES
    bpy.ops.mesh.primitive_cylinder_add(vertices=32, radius=0.1, depth=1.2, rotation=(0.0, 1.5707963, 0.0))
    pole = bpy.context.object
    pole.name = "Pole"
    pole.modifiers.new("Collision", "COLLISION")
    bpy.ops.mesh.primitive_cylinder_add(vertices=32, radius=0.1, depth=1.2, end_fill_type="NOTHING",
                                        rotation=(0.0, 1.5707963, 0.0))
    bpy.context.object.name = "Pipe"
    save_dropped_cloth(path, scene, 23, 0.8, 0.25, BAKE_FRAMES)
    return path


def outside_pipe(points):
    """Points outside the pipe's polygonal prism (its faces' inner radius, along x within its length)."""
    inner = 0.1 * np.cos(np.pi / 32)
    return (np.hypot(points[..., 1], points[..., 2]) >= inner - 1e-6) | (np.abs(points[..., 0]) >= 0.6)


@pytest.mark.parametrize("keep", [False, True])
def test_the_bake_closes_an_open_pipe_and_says_so(pipe_blend, tmp_path, keep):
    """Through the headless bake: the report's layers name the pipe's two holes closed on every
    frame, the log tells it once, and no baked vertex is inside the pipe; with --keep-holes none
    is closed (the stack's Close Small Holes off) and the log says nothing of it."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    from foldsmooth_addon.core import pointcache as pc
    script = Path(__file__).resolve().parents[1] / "scripts" / "foldsmooth_bake.py"
    out = subprocess.run([sys.executable, str(script), "--blend", str(pipe_blend), "--setup", "Cloth",
                          "--preset", "smooth-big-folds", "--body", "Pipe", "--output", str(tmp_path / "out"),
                          "--report", str(tmp_path / "r.json")] + (["--keep-holes"] if keep else []),
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    told = [line for line in out.stdout.splitlines() if "small holes closed" in line]
    report = json.loads((tmp_path / "r.json").read_text())
    frames = report["stacks"][0]["frames"]
    assert len(frames) == BAKE_FRAMES
    if keep:
        assert told == [] and all(f["layers"][0]["holes_closed"] == {} for f in frames)
        return
    assert len(told) == 1 and "'Pipe'" in told[0] and " 2 small holes" in told[0], out.stdout[-3000:]
    assert all(f["layers"][0]["holes_closed"] == {"Pipe": 2} for f in frames)
    _, baked = pc.read(tmp_path / "out" / "Cloth FoldSmooth.pc2")
    assert (baked[:, :, 2].min(axis=1) < 0.12).sum() > BAKE_FRAMES // 3  # the cloth lies on the pipe
    assert outside_pipe(baked).all()


def test_the_panel_counts_the_pipes_holes_closed(addon, pipe_blend):
    """Played in the panel (the stack's Python API): the layer's statistics name the pipe's two
    holes closed on every frame, and none once Close Small Holes is off."""
    import json
    bpy.ops.wm.open_mainfile(filepath=str(pipe_blend))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    stack_on(cloth, bpy.data.objects["Pipe"])
    for frame in range(1, BAKE_FRAMES + 1):
        scene.frame_set(frame)
        assert cloth.foldsmooth.last_error == "", cloth.foldsmooth.last_error
        assert json.loads(cloth.foldsmooth.last_stats)["layers"][0]["holes_closed"] == {"Pipe": 2}
    cloth.foldsmooth.close_holes = False  # Close Small Holes off: the pipe is an open body again
    for frame in (BAKE_FRAMES - 1, BAKE_FRAMES):
        scene.frame_set(frame)
        assert cloth.foldsmooth.last_error == "", cloth.foldsmooth.last_error
        assert json.loads(cloth.foldsmooth.last_stats)["layers"][0]["holes_closed"] == {}


def test_a_deforming_body_closes_the_same_holes_whichever_frame_it_starts_on():
    """A tube (0.3 m across, 2 m long, its ends open) that a shape key shortens to 0.3 m by frame
    10: its holes are small for the modelled tube (each end 6 % of the closed surface), large for
    the short one (25 %). Decided on the mesh as modelled, they are closed whichever frame the
    bodies are first made on (a bake, a farm chunk, a scrub), the caps on the rims as they are."""
    from foldsmooth_addon.body_query import bodies_from, clear_cache
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_cylinder_add(vertices=32, radius=0.3, depth=2.0, end_fill_type="NOTHING")
    tube = bpy.context.active_object
    tube.shape_key_add(name="Basis")
    short = tube.shape_key_add(name="Short")
    for point in short.data:
        point.co.z *= 0.15
    for frame, value in ((1, 0.0), (10, 1.0)):
        short.value = value
        short.keyframe_insert("value", frame=frame)
    n = len(tube.data.vertices)
    for start in (10, 1):
        clear_cache()
        for frame in (start, 10):
            bpy.context.scene.frame_set(frame)
            (body,) = bodies_from(tube, bpy.context.evaluated_depsgraph_get())
            assert body.closed and body.holes_closed == 2, (start, frame)
        np.testing.assert_allclose(np.sort(body.verts[n:, 2]), [-0.15, 0.15], atol=1e-5)  # the short tube's ends
    v, t = body.verts[:n], body.tris[:-64]
    assert close_small_holes(v, t) is None  # on the short tube alone: left open


def split_cube(offset=(0.0, 0.0, 0.0)):
    """trimesh's unit cube with every face's vertices its own (a flat-shaded, edge-split cube)."""
    v, t, _ = cube_faces()
    return v[t].reshape(-1, 3) + offset, np.arange(3 * len(t)).reshape(-1, 3)


def test_open_seams_are_welded_where_that_closes_the_surface():
    from foldsmooth_addon.core.holes import weld_seams
    v, t = split_cube()
    assert not Body(v, t).closed
    w = weld_seams(v, t)
    mesh = trimesh.Trimesh(v, w, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume == pytest.approx(1.0)
    assert Body(v, w).closed
    flat = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [0, -1, 0], [1, 0, 0]])  # -0 and +0 one place
    assert np.array_equal(weld_seams(flat, np.array([[0, 1, 2], [3, 4, 5]])), [[0, 1, 2], [0, 4, 1]])
    assert weld_seams(*cube_faces()[:2]) is None  # nothing repeats
    # two open boxes (a face off each) touching at a corner only: nothing to weld
    cv, ct, normals = cube_faces()
    lid = ct[normals[:, 2] < 0.5]
    corner = np.concatenate([cv, cv + 1.0])
    assert weld_seams(corner, np.concatenate([lid, lid + len(cv)])) is None
    # the split cube and that open box touching it at its corner: the seams welded, the box apart
    sv = np.concatenate([v, cv + 1.0])
    st = np.concatenate([t, lid + len(v)])
    ws = weld_seams(sv, st)
    assert Body(sv, ws[:len(t)]).closed and np.array_equal(ws[len(t):], lid + len(v))
    # two closed cubes stacked on a shared face: welded, its edges would have four triangles
    v2, t2 = split_cube((0.0, 0.0, 1.0))
    base, top = (trimesh.Trimesh(*m) for m in ((v, t), (v2, t2)))  # trimesh merges: closed cubes
    both_v = np.concatenate([base.vertices, top.vertices])
    both_t = np.concatenate([base.faces, top.faces + len(base.vertices)])
    assert weld_seams(both_v, both_t) is None
    # a triangle two of whose corners are at one place: it would lose a corner
    tiny = v.copy()
    tiny[1] = tiny[0]
    assert weld_seams(tiny, t) is None
    assert weld_seams(np.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0]]), np.array([[0, 1, 2]])) is None  # a line


def test_an_edge_split_cube_is_one_closed_body():
    """A cube with an Edge Split modifier (flat shading: every face its own vertices) was six
    open quads, one-sided; welded, it is one closed body with the cube's inside."""
    from foldsmooth_addon.body_query import bodies_from, clear_cache
    bpy.ops.wm.read_homefile(use_empty=True)
    clear_cache()
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.2, 0.0, 0.5), rotation=(0.3, 0.0, 0.5))
    cube = bpy.context.active_object
    cube.modifiers.new("EdgeSplit", "EDGE_SPLIT")
    dg = bpy.context.evaluated_depsgraph_get()
    (body,) = bodies_from(cube, dg)
    assert body.closed and body.holes_closed == 0 and len(body.verts) == 24
    m = np.array(cube.matrix_world)
    local = np.random.default_rng(4).uniform(-0.7, 0.7, (2000, 3))
    expect = (np.abs(local) < 0.5).all(axis=1)
    np.testing.assert_array_equal(body.classify(local @ m[:3, :3].T + m[:3, 3]).inside, expect)


def test_suzannes_head_is_closed_and_her_eyes_stay_apart():
    """Blender's monkey: the head (856 triangles, open at its eye sockets) and two eyes (open
    shells) that touch the head at a vertex each. The head is closed by two caps; the eyes are not
    welded to it (they only touch), and stay open shells of their own."""
    from foldsmooth_addon.body_query import bodies_from, clear_cache
    bpy.ops.wm.read_homefile(use_empty=True)
    clear_cache()
    bpy.ops.mesh.primitive_monkey_add()
    bodies = bodies_from(bpy.context.active_object, bpy.context.evaluated_depsgraph_get())
    assert sorted((len(b.tris), b.closed, b.holes_closed) for b in bodies) == [(56, False, 0), (56, False, 0),
                                                                               (856 + 2 * 13, True, 2)]


def test_a_body_with_ngons_closes_its_hole():
    """A cylinder with an n-gon end and its other end open (the n-gon's split is Blender's): one
    hole, closed; its triangles are the object's, its shape the frame's."""
    import bmesh
    from foldsmooth_addon.body_query import bodies_from, clear_cache
    bpy.ops.wm.read_homefile(use_empty=True)
    clear_cache()
    bpy.ops.mesh.primitive_cylinder_add(vertices=24, radius=0.1, depth=1.0, end_fill_type="NGON")
    obj = bpy.context.active_object
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.delete(bm, geom=[f for f in bm.faces if len(f.verts) > 4 and f.calc_center_median().z > 0], context="FACES_ONLY")
    bm.to_mesh(obj.data)
    bm.free()
    (body,) = bodies_from(obj, bpy.context.evaluated_depsgraph_get())
    assert body.closed and body.holes_closed == 1
    np.testing.assert_allclose(body.verts[-1], [0.0, 0.0, 0.5], atol=1e-6)  # the open end's centre
