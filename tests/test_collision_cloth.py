"""Collision resolution on real cloth, simulated in the test with Blender's own cloth solver.

One scene, simulated once per session (``scene`` fixture): sheets draped over a sphere, a
rotated and non-uniformly scaled cube (sharp edges), a torus (concave) and a thin plate; a
sleeve (an open tube, pinned at the top) hanging around a cylinder; a sheet over an animated
sphere (keyframed, with a Subdivision modifier). The tests then smooth the cloth hard enough
to sink it into the body and resolve the collision with the body from ``body_query``. Inside
and distances are checked with the winding number and brute-force distances of
``tests/winding.py``, on body triangles read independently (``matrix_world @ co`` per vertex).
"""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from foldsmooth_addon.body_query import BVHQuery, bodies_from, body_from_arrays  # noqa: E402
from foldsmooth_addon.core.body import RAY_DIRECTIONS  # noqa: E402
from foldsmooth_addon.core.triangles import BruteForceQuery, first_hit_numpy, ray_count_numpy  # noqa: E402
from foldsmooth_addon.core.collision import CollisionResolver, CollisionSettings, resolve  # noqa: E402
from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother  # noqa: E402
from foldsmooth_addon.core.topology import Topology  # noqa: E402
from winding import nearest_points, winding_numbers  # noqa: E402

FRAMES = 24
SMOOTH = SmoothSettings("LAPLACIAN", iterations=40, lam=0.5)
THICKNESS = 0.02  # cloth edges are 5-6 cm long
SPACING = 6.0  # cases side by side along x, far enough apart not to touch


# -- scene ---------------------------------------------------------------------------------------


def mesh_object(name, verts, faces, location=(0, 0, 0)):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    bpy.context.scene.collection.objects.link(obj)
    return obj


def grid_faces(nu, nv, wrap_u=False):
    faces = []
    for j in range(nv - 1):
        for i in range(nu if wrap_u else nu - 1):
            a, b = j * nu + i, j * nu + (i + 1) % nu
            faces.append((a, b, b + nu, a + nu))
    return faces


def sheet(name, size, n, location):
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u)
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    return mesh_object(name, verts, grid_faces(n, n), location)


def tube(name, radius, height, n_around, n_rings, location):
    a = np.arange(n_around) * 2 * np.pi / n_around
    z = np.linspace(-height / 2, height / 2, n_rings)
    verts = [(radius * np.cos(t), radius * np.sin(t), h) for h in z for t in a]
    obj = mesh_object(name, verts, grid_faces(n_around, n_rings, wrap_u=True), location)
    pin = obj.vertex_groups.new(name="pin")
    pin.add(list(range((n_rings - 1) * n_around, n_rings * n_around)), 1.0, "REPLACE")
    return obj


def add_cloth(obj, pin=None):
    mod = obj.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 3
    mod.collision_settings.collision_quality = 2
    mod.collision_settings.use_self_collision = False
    if pin:
        mod.settings.vertex_group_mass = pin
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, FRAMES
    return mod


def add_body(op, location, **kw):
    op(location=location, **kw)
    body = bpy.context.active_object
    body.modifiers.new("Collision", "COLLISION")
    return body


@pytest.fixture(scope="session")
def scene():
    bpy.ops.wm.read_homefile(use_empty=True)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, FRAMES
    mesh = bpy.ops.mesh
    cases = {}
    x = iter(range(0, 100))

    def at(z=0.0):
        return (next(x) * SPACING, 0.0, z)

    loc = at()
    body = add_body(mesh.primitive_uv_sphere_add, loc, segments=32, ring_count=16, radius=0.5)
    cases["sphere"] = (body, sheet("cloth_sphere", 1.6, 30, (loc[0], 0, 0.56)))
    loc = at()
    body = add_body(mesh.primitive_cube_add, loc, size=1.0)
    body.rotation_euler = (0.25, -0.15, 0.6)
    body.scale = (1.2, 0.9, 0.6)
    cases["cube"] = (body, sheet("cloth_cube", 2.0, 34, (loc[0], 0, 0.75)))
    loc = at()
    body = add_body(mesh.primitive_torus_add, loc, major_radius=0.6, minor_radius=0.2, major_segments=32,
                    minor_segments=12)
    cases["torus"] = (body, sheet("cloth_torus", 1.8, 32, (loc[0], 0, 0.25)))
    loc = at()
    body = add_body(mesh.primitive_cube_add, loc, size=1.0)
    body.scale = (0.8, 0.8, 0.02)  # a plate 2 cm thick
    cases["thin"] = (body, sheet("cloth_thin", 1.5, 30, (loc[0], 0, 0.06)))
    loc = at()
    body = add_body(mesh.primitive_cylinder_add, loc, vertices=24, radius=0.25, depth=2.0)
    cloth = tube("cloth_tube", 0.3, 1.4, 32, 24, (loc[0], 0, 0.2))
    cases["tube"] = (body, cloth)
    loc = at()
    body = add_body(mesh.primitive_uv_sphere_add, loc, segments=24, ring_count=12, radius=0.45)
    body.modifiers.new("Subdivision", "SUBSURF").levels = 1
    body.modifiers.move(1, 0)  # subdivide first, collide with the subdivided surface
    for frame, dx, rz in ((1, 0.0, 0.0), (FRAMES, 0.25, 0.5)):
        body.location.x = loc[0] + dx
        body.rotation_euler.z = rz
        body.keyframe_insert("location", frame=frame)
        body.keyframe_insert("rotation_euler", frame=frame)
    cases["animated"] = (body, sheet("cloth_animated", 1.6, 30, (loc[0], 0, 0.52)))

    for name, (_, cloth) in cases.items():
        add_cloth(cloth, pin="pin" if name == "tube" else None)
    for frame in range(1, FRAMES + 1):
        sc.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    out = {name: Case(name, body, cloth, dg) for name, (body, cloth) in cases.items()}
    # the animated body at frame 1 (the cloth cache is not re-simulated by going back)
    sc.frame_set(1)
    dg = bpy.context.evaluated_depsgraph_get()
    animated = out["animated"]
    animated.early_bodies = bodies_from(cases["animated"][0], dg)
    animated.early_verts, animated.early_tris = world_triangles(cases["animated"][0], dg)
    return out  # numpy arrays and bodies only: later resets of Blender's data do not touch them


class Case:
    """A simulated cloth and its body at the last frame, read independently of the add-on."""

    def __init__(self, name, body, cloth, dg):
        self.name = name
        self.local_verts = np.array([tuple(v.co) for v in body.data.vertices])
        self.location = np.array(body.location)
        ev = cloth.evaluated_get(dg)
        mw = ev.matrix_world
        self.positions = np.array([tuple(mw @ v.co) for v in ev.data.vertices], dtype=np.float32)
        m = cloth.data
        self.topo = Topology.from_polygons(
            len(m.vertices), [p.loop_start for p in m.polygons], [p.loop_total for p in m.polygons],
            [lp.vertex_index for lp in m.loops])
        self.verts, self.tris = world_triangles(body, dg)
        self.bodies = bodies_from(body, dg)


def world_triangles(obj, dg):
    ev = obj.evaluated_get(dg)
    mesh = ev.to_mesh()
    mesh.calc_loop_triangles()
    mw = ev.matrix_world
    verts = np.array([tuple(mw @ v.co) for v in mesh.vertices])
    tris = np.array([tuple(t.vertices) for t in mesh.loop_triangles])
    ev.to_mesh_clear()
    return verts, tris


def smooth_and_resolve(case, settings=CollisionSettings(thickness=THICKNESS), bodies=None):
    resolver = CollisionResolver(case.topo, case.bodies if bodies is None else bodies, settings)
    out = Smoother(case.topo).smooth(case.positions, SMOOTH, on_iteration=resolver.on_iteration)
    return resolver.final(out), resolver


def inside(points, verts, tris):
    return winding_numbers(points, verts, tris) > 0.5


# -- tests ---------------------------------------------------------------------------------------

CASES = ["sphere", "cube", "torus", "thin", "tube", "animated"]


@pytest.mark.parametrize("name", CASES)
def test_no_cloth_vertex_inside_after_resolution(scene, name):
    case = scene[name]
    smoothed = Smoother(case.topo).smooth(case.positions, SMOOTH)
    sunk = inside(smoothed, case.verts, case.tris)
    assert sunk.sum() >= 5  # smoothing alone sinks the cloth into the body
    out, resolver = smooth_and_resolve(case)
    assert not inside(out, case.verts, case.tris).any()
    assert np.isfinite(out).all()
    st = resolver.stats
    assert st.max_depth_after == 0.0 and st.max_depth_before > 0 and st.pushed >= 5


@pytest.mark.parametrize("name", CASES)
def test_pushed_vertices_keep_the_thickness(scene, name):
    case = scene[name]
    out, resolver = smooth_and_resolve(case)
    pushed = resolver.last_pushed & ~resolver.final_pushed
    assert pushed.sum() >= 5
    _, d = nearest_points(out[pushed], case.verts, case.tris)
    assert abs(np.median(d) - THICKNESS) <= 0.1 * THICKNESS
    # every vertex is outside or on the surface: signed distance >= 0
    assert not inside(out, case.verts, case.tris).any()


def test_cloth_the_smoothing_leaves_goes_out_to_the_thickness_too(scene):
    """The draped sheet sunk 2 cm into the sphere, its sunk part given weight 0 (a layer's mask,
    or folds Smooth Small Folds protects): the smoothing leaves that cloth where the input has it,
    inside the body, and the collision takes it out to the thickness like the rest. The
    accelerated smoothing set such vertices back to their input after its last iteration, undoing
    the push: the final pass left them on the surface (a tester's sheet on a torus: 23 of 1161
    vertices 0.1-6 mm out instead of 12 mm)."""
    case = scene["sphere"]
    centre = case.location
    p = (centre + (case.positions - centre) * np.float32(0.9)).astype(np.float32)  # 5 cm closer: 2 cm in
    held = inside(p, case.verts, case.tris)
    assert held.sum() >= 20
    weight = np.where(held, 0.0, 1.0).astype(np.float32)
    resolver = CollisionResolver(case.topo, case.bodies, CollisionSettings(thickness=THICKNESS))
    out = Smoother(case.topo).smooth(p, SmoothSettings("LAPLACIAN", 40, 0.5, chebyshev=True), weight=weight,
                                     on_iteration=resolver.on_iteration)
    out = resolver.final(out)
    assert not inside(out, case.verts, case.tris).any()
    _, d = nearest_points(out[held], case.verts, case.tris)
    assert abs(np.median(d) - THICKNESS) <= 0.1 * THICKNESS and d.min() > 0.5 * THICKNESS
    assert not resolver.final_pushed[held].any()


@pytest.mark.parametrize("name", ["sphere", "cube", "torus", "animated"])
def test_smoothed_offsets_are_smoother_than_a_naive_push(scene, name):
    """Naive: the same smoothing without collision, then the vertices inside pushed to their nearest
    surface point + thickness. Left out: the sleeve (smoothing sinks all of it: no rim to blend)
    and the thin plate (the smoothed sheet cuts through its middle, and nearest-point pushes send
    neighbours to opposite faces, 4 cm apart, with or without blending)."""
    case = scene[name]
    topo = case.topo
    smoothed = Smoother(topo).smooth(case.positions, SMOOTH)
    ins = np.flatnonzero(inside(smoothed, case.verts, case.tris))
    near, _ = nearest_points(smoothed[ins], case.verts, case.tris)
    direction = near - smoothed[ins]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    naive = smoothed.copy()
    naive[ins] = near + THICKNESS * direction
    ours, _ = smooth_and_resolve(case)
    region = np.unique(np.concatenate([ins, topo.neighbours_of(ins)]))
    assert mean_abs_laplacian(topo, ours, region) <= 0.7 * mean_abs_laplacian(topo, naive, region)


def mean_abs_laplacian(topo, p, verts):
    nb = topo.nbr_idx[verts]
    valid = topo.nbr_valid[verts]
    mean = (p[nb] * valid[..., None]).sum(axis=1) / valid.sum(axis=1, keepdims=True)
    return float(np.linalg.norm(mean - p[verts], axis=1).mean())


def test_body_transform_is_honoured(scene):
    case = scene["cube"]
    (body,) = case.bodies
    assert body.closed
    # the world-space triangles are those read independently, triangle for triangle
    a = np.sort(np.round(body.verts[body.tris].mean(axis=1), 5), axis=0)
    b = np.sort(np.round(case.verts[case.tris].mean(axis=1), 5), axis=0)
    np.testing.assert_allclose(a, b, atol=1e-4)
    # and the cube as it would be without its rotation and scale is not where the cloth collided
    local = case.local_verts + case.location
    assert not np.allclose(np.sort(local, axis=0), np.sort(case.verts, axis=0), atol=1e-3)


def test_animated_body_is_evaluated_at_the_current_frame(scene):
    case = scene["animated"]
    early, v1, t1 = case.early_bodies, case.early_verts, case.early_tris
    (late,) = case.bodies
    assert len(late.tris) == len(case.tris) > 24 * 12 * 2  # the subdivided mesh, not the base mesh
    assert np.linalg.norm(late.verts.mean(0) - early[0].verts.mean(0)) > 0.2
    np.testing.assert_allclose(np.sort(early[0].verts, axis=0), np.sort(v1, axis=0), atol=1e-5)
    # resolved against the frame-1 body, the cloth is outside that body
    out, resolver = smooth_and_resolve(case, bodies=early)
    assert not inside(out, v1, t1).any()
    assert resolver.stats.pushed > 0


def test_a_body_collection_larger_than_the_cache_keeps_its_bodies_from_frame_to_frame():
    """A body collection of more objects than ``CACHE_SIZE`` (a character's parts): every body is
    kept for the next frame (it was the least recently used one each time, so every object's
    tables and tree were built again every frame); calls outside ``bodies_from`` still trim."""
    from foldsmooth_addon import body_query

    body_query.clear_cache()
    bpy.ops.wm.read_homefile(use_empty=True)
    coll = bpy.data.collections.new("Parts")
    bpy.context.scene.collection.children.link(coll)
    n = body_query.CACHE_SIZE + 8
    for k in range(n):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=1, radius=0.1, location=(0.3 * k, 0, 0))
        obj = bpy.context.active_object
        for c in obj.users_collection:
            c.objects.unlink(obj)
        coll.objects.link(obj)
    dg = bpy.context.evaluated_depsgraph_get()
    first = bodies_from(coll, dg)
    again = bodies_from(coll, dg)
    assert len(first) == n and all(a is b for a, b in zip(first, again))
    verts, tris = np.eye(3), np.array([[0, 1, 2]])
    for k in range(body_query.CACHE_SIZE + 4):  # direct calls (scripts, the core API's users)
        body_query.bodies_from_arrays(f"tri{k}", verts + k, tris)
    assert len(body_query._cache) == body_query.CACHE_SIZE
    body_query.clear_cache()


def test_cloth_trapped_between_two_overlapping_bodies():
    bpy.ops.wm.read_homefile(use_empty=True)
    coll = bpy.data.collections.new("Colliders")
    bpy.context.scene.collection.children.link(coll)
    bodies = []
    for dx in (-0.35, 0.35):
        bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, radius=0.5, location=(dx, 0, 0))
        obj = bpy.context.active_object
        for c in obj.users_collection:
            c.objects.unlink(obj)
        coll.objects.link(obj)
        bodies.append(obj)
    dg = bpy.context.evaluated_depsgraph_get()
    found = bodies_from(coll, dg)
    assert len(found) == 2
    tri_sets = [world_triangles(o, dg) for o in bodies]
    # a small sheet inside the lens where both spheres overlap
    n = 12
    u = np.linspace(-0.12, 0.12, n)
    x, y = np.meshgrid(u, u)
    pos = np.stack([x.ravel(), y.ravel(), 0.05 * np.sin(8 * x.ravel())], axis=1).astype(np.float32)
    fs = grid_faces(n, n)
    topo = Topology.from_polygons(len(pos), np.arange(len(fs)) * 4, np.full(len(fs), 4), np.ravel(fs))
    for v, t in tri_sets:
        assert inside(pos, v, t).all()
    out, stats = resolve(topo, pos, found, CollisionSettings(thickness=THICKNESS))
    for v, t in tri_sets:
        assert not inside(out, v, t).any()
    assert stats.max_depth_after == 0.0
    # out of the union, near it: within the thickness (plus a little) of one of the surfaces
    d = np.minimum(*(nearest_points(out, v, t)[1] for v, t in tri_sets))
    assert d.max() < 0.1


def test_open_faceless_and_far_bodies():
    bpy.ops.wm.read_homefile(use_empty=True)
    # an open box (a cube without its top face), a mesh without faces, a sphere far away
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0))
    box = bpy.context.active_object
    mesh = box.data
    top = [p.index for p in mesh.polygons if p.center.z > 0.4]
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(mesh)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[i] for i in top], context="FACES_ONLY")
    bm.to_mesh(mesh)
    bm.free()
    points = mesh_object("points", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [])
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(50, 0, 0))
    far = bpy.context.active_object
    dg = bpy.context.evaluated_depsgraph_get()

    (open_body,) = bodies_from(box, dg)
    assert not open_body.closed
    assert bodies_from(points, dg) == []  # no faces: no body
    assert bodies_from(None, dg) == []
    n = 16
    u = np.linspace(-0.3, 0.3, n)
    x, y = np.meshgrid(u, u)
    pos = np.stack([x.ravel(), y.ravel(), np.full(n * n, -0.48)], axis=1).astype(np.float32)  # 2 cm above the floor
    fs = grid_faces(n, n)
    topo = Topology.from_polygons(len(pos), np.arange(len(fs)) * 4, np.full(len(fs), 4), np.ravel(fs))
    settings = CollisionSettings(thickness=THICKNESS, open_depth=0.05)
    out, stats = resolve(topo, pos, [open_body], settings)
    # documented: behind the floor's outward (-z) side within open_depth counts as inside and is
    # pushed out through the floor, to the thickness below it
    assert stats.pushed == n * n and np.isfinite(out).all()
    np.testing.assert_allclose(out[:, 2], -0.5 - THICKNESS, atol=1e-4)
    for bodies in (bodies_from(points, dg), bodies_from(far, dg), bodies_from([points, far], dg)):
        res, st = resolve(topo, pos, bodies, settings)
        np.testing.assert_array_equal(res, pos)
        assert st.pushed == 0


def test_bvh_query_agrees_with_the_numpy_reference(scene):
    case = scene["torus"]
    (body,) = case.bodies
    query = body.query
    assert isinstance(query, BVHQuery)
    rng = np.random.default_rng(5)
    pts = rng.uniform(body.lo - 0.1, body.hi + 0.1, (400, 3))
    ref = BruteForceQuery(body.verts, body.tris)
    _, dist, _ = body.nearest_on(pts, ref.nearest_face(pts, np.inf))
    for limit in (np.inf, 0.05, rng.uniform(0.0, 0.1, len(pts))):  # one limit, and one per point
        f_bvh, f_ref = query.nearest_face(pts, limit), ref.nearest_face(pts, limit)
        hit = f_ref >= 0
        assert np.array_equal(hit, dist <= limit) and 0 < hit.sum()
        assert np.array_equal(f_bvh >= 0, hit) or np.mean((f_bvh >= 0) != hit) < 0.01  # ties at the limit
        both = hit & (f_bvh >= 0)
        _, d_bvh, _ = body.nearest_on(pts[both], f_bvh[both])
        _, d_ref, _ = body.nearest_on(pts[both], f_ref[both])
        np.testing.assert_allclose(d_bvh, d_ref, atol=1e-5)
    for direction in RAY_DIRECTIONS:
        np.testing.assert_array_equal(query.ray_count(pts, direction) % 2,
                                      ray_count_numpy(body.verts, body.tris, pts, direction) % 2)


def _first_hits(verts, tris, origins, directions, limit):
    """Reference for ``first_hit``: each ray meets each triangle's plane, kept where trimesh's
    barycentric coordinates of that point are all >= 0; the nearest within the limit."""
    from trimesh.triangles import normals, points_to_barycentric
    tri = np.asarray(verts, np.float64)[tris]
    n, _ = normals(tri)
    m, k = len(origins), len(tri)
    denom = directions @ n.T  # (rays, triangles)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("tj,tj->t", n, tri[:, 0])[None, :] - origins @ n.T
        t = t / denom
    ok = np.isfinite(t) & (t >= 0) & (t <= limit[:, None])
    r, c = np.nonzero(ok)
    bary = points_to_barycentric(tri[c], origins[r] + directions[r] * t[r, c, None])
    hit = (bary >= 0).all(axis=1)
    out = np.full(m, np.inf)
    np.minimum.at(out, r[hit], t[r[hit], c[hit]])
    return out


def test_first_hit_agrees_with_plane_and_barycentric_hits(scene):
    """The cut edges' ray casts (the BVH's and the numpy reference's) against an independent test."""
    (body,) = scene["torus"].bodies
    assert isinstance(body.query, BVHQuery)
    rng = np.random.default_rng(6)
    o = rng.uniform(body.lo - 0.1, body.hi + 0.1, (400, 3))
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    limit = rng.uniform(0.0, 0.5 * body.diag, 400)
    ref = _first_hits(body.verts, body.tris, o, d, limit)
    assert 100 < np.isfinite(ref).sum() < 350
    for got in (body.query.first_hit(o, d, limit), first_hit_numpy(body.verts, body.tris, o, d, limit)):
        assert np.mean(np.isfinite(got) != np.isfinite(ref)) < 0.01  # ties at the limit or on an edge
        both = np.isfinite(got) & np.isfinite(ref)
        np.testing.assert_allclose(got[both], ref[both], atol=1e-5)


@pytest.mark.parametrize("ngons", [False, True])
def test_body_triangles_are_blenders_loop_triangles(ngons):
    from foldsmooth_addon.body_query import _triangles
    verts = [(0, 0, 0), (1, 0, 0), (1, 1, 0.3), (0, 1, 0), (2, 0, 0.1), (2, 1, 0), (3, 0.5, 0.2), (1.5, 2, 0), (0.5, 2.2, 0.4)]
    faces = [(0, 1, 2, 3), (1, 4, 5, 2), (4, 6, 5)]
    if ngons:
        faces.append((3, 2, 5, 7, 8))
    obj = mesh_object("FS_tris_" + str(ngons), verts, faces)
    mesh = obj.data
    mesh.calc_loop_triangles()
    ref = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", ref)
    tris, first = _triangles(mesh)
    np.testing.assert_array_equal(tris, ref.reshape(-1, 3))
    if ngons:
        assert first is None  # an n-gon: no object tree stands for these triangles
    else:
        owner = np.empty(len(mesh.loop_triangles), np.int32)
        mesh.loop_triangles.foreach_get("polygon_index", owner)
        np.testing.assert_array_equal(first, np.searchsorted(owner, np.arange(len(faces))))
    bpy.data.objects.remove(obj)


@pytest.mark.parametrize("transform", ["similarity", "mirrored", "non-uniform", "degenerate"])
def test_object_space_tree_stands_for_the_world_triangles(transform):
    """Blender builds the tree from the object when its transform keeps distances' ratios and no
    triangle was dropped; its answers are the world-space tree's. Otherwise the world tree is used."""
    import mathutils
    bpy.ops.mesh.primitive_torus_add(major_segments=24, minor_segments=10, location=(40, 0, 0))
    obj = bpy.context.object
    obj.name = "FS_tree_" + transform
    obj.rotation_euler = (0.3, -0.7, 1.1)
    obj.scale = {"similarity": (1.7,) * 3, "mirrored": (-1.3, 1.3, 1.3), "non-uniform": (1.0, 2.0, 0.5),
                 "degenerate": (1.2,) * 3}[transform]
    if transform == "degenerate":  # one triangle collapsed to a line: it is dropped, indices shift
        mesh = obj.data
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        loop = mesh.polygons[0].vertices
        co[loop[1]] = co[loop[0]]
        co[loop[2]] = co[loop[0]]
        mesh.vertices.foreach_set("co", co.ravel())
        mesh.update()
    dg = bpy.context.evaluated_depsgraph_get()
    (body,) = bodies_from(obj, dg)
    query = body.query
    assert query.object_tree == (transform in ("similarity", "mirrored"))
    world = BVHQuery(body.verts, body.tris, step=4.0 * body.eps)
    rng = np.random.default_rng(8)
    pts = rng.uniform(body.lo - 0.2, body.hi + 0.2, (500, 3))
    dirs = rng.normal(size=pts.shape)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    a, b = query.first_hit(pts, dirs, body.diag), world.first_hit(pts, dirs, body.diag)  # before any switch
    assert np.isfinite(b).sum() > 40 and np.mean(np.isfinite(a) != np.isfinite(b)) < 0.01
    both = np.isfinite(a) & np.isfinite(b)
    np.testing.assert_allclose(a[both], b[both], atol=1e-4)  # float32 trees 40 m from the origin
    for limit in (np.inf, 0.1, rng.uniform(0.0, 0.2, len(pts))):  # one limit, and one per point
        a, b = query.nearest_face(pts, limit), world.nearest_face(pts, limit)
        both = (a >= 0) & (b >= 0)
        assert np.mean((a >= 0) != (b >= 0)) < 0.01  # ties at the limit
        _, da, _ = body.nearest_on(pts[both], a[both])
        _, db, _ = body.nearest_on(pts[both], b[both])
        np.testing.assert_allclose(da, db, atol=1e-5)
    for direction in RAY_DIRECTIONS:
        np.testing.assert_array_equal(query.ray_count(pts, direction) % 2, world.ray_count(pts, direction) % 2)
    cls = body.classify(pts)
    assert np.array_equal(cls.inside, winding_numbers(pts, body.verts, body.tris) > 0.5)
    bpy.data.objects.remove(obj)


def test_object_tree_switches_to_the_world_tree_after_many_queries():
    """An object tree (quads answered as polygons) is replaced by a world tree of the triangles once
    the body was asked WORLD_TREE_AFTER queries per triangle; its answers, and the inside test,
    stay those of the world triangles; the object's next body (moved vertices) starts with one."""
    from foldsmooth_addon import body_query
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=16, ring_count=8, location=(70, 0, 0))
    obj = bpy.context.object
    obj.name = "FS_switch"
    obj.rotation_euler = (0.4, 0.2, -0.9)
    obj.scale = (1.3,) * 3
    dg = bpy.context.evaluated_depsgraph_get()
    (body,) = bodies_from(obj, dg)
    query = body.query
    assert query.object_tree and not query.switched
    world = BVHQuery(body.verts, body.tris, step=4.0 * body.eps)
    rng = np.random.default_rng(11)
    # near the surface (across quads' diagonals) and far from it
    d = rng.normal(size=(400, 3))
    pts = np.array(obj.location) + 1.3 * d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.9, 1.1, (400, 1))
    pts = np.concatenate([pts, rng.uniform(body.lo - 0.5, body.hi + 0.5, (100, 3))])
    before = query.nearest_face(pts, np.inf)
    assert len(pts) > body_query.WORLD_TREE_AFTER * body.n_tris  # the next call switches
    for limit in (np.inf, 0.05):
        after, ref = query.nearest_face(pts, limit), world.nearest_face(pts, limit)
        assert query.switched and not query.object_tree
        np.testing.assert_array_equal(after, ref)
    _, d0, _ = body.nearest_on(pts, before)
    _, d1, _ = body.nearest_on(pts, world.nearest_face(pts, np.inf))
    np.testing.assert_allclose(d0, d1, atol=1e-5)  # the object tree told the same nearest triangles
    for direction in RAY_DIRECTIONS:
        np.testing.assert_array_equal(query.ray_count(pts, direction), world.ray_count(pts, direction))
    ref_inside = winding_numbers(pts, body.verts, body.tris) > 0.5
    assert ref_inside.sum() > 100 and (~ref_inside).sum() > 100
    np.testing.assert_array_equal(body.classify(pts).inside, ref_inside)
    obj.location.x += 0.25  # moved: a new body with the same triangles
    dg = bpy.context.evaluated_depsgraph_get()
    (moved,) = bodies_from(obj, dg)
    assert moved is not body and not moved.query.object_tree
    np.testing.assert_array_equal(moved.classify(pts).inside, winding_numbers(pts, moved.verts, moved.tris) > 0.5)
    bpy.data.objects.remove(obj)


@pytest.mark.parametrize("switched", [False, True], ids=["object-tree", "world-tree"])
def test_a_body_moved_as_a_whole_keeps_its_tree(switched):
    """An object turned and moved (its mesh unchanged: a collision proxy on a bone) gives a body
    on the tree it had, the points mapped back into it: the nearest triangles' distances, the
    ray parities and the inside test are the world triangles' own; a deformed mesh gets a new tree.
    So does the object's own tree (Blender's, in object space, its quads answered as polygons)
    when it was not asked enough to become a tree of triangles: it was built anew every frame."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=24, ring_count=12, location=(0, 50, 0))
    obj = bpy.context.object
    obj.name = "FS_proxy"
    if not switched:
        obj.scale = (1.2,) * 3  # a similarity: the tree's new matrix keeps the scale
    frames = []
    for step in range(3):
        obj.rotation_euler = (0.3 * step, 0.1, -0.2 * step)
        obj.location.z = 0.2 * step
        dg = bpy.context.evaluated_depsgraph_get()
        (body,) = bodies_from(obj, dg, split=False)
        frames.append(body)
        if step == 0 and switched:  # an object tree answers polygons: asked enough, it becomes a tree of triangles
            rng = np.random.default_rng(2)
            body.query.nearest_face(body.verts[rng.integers(0, len(body.verts), 2 * body.n_tris)], np.inf)
            assert body.query.switched
    first, second, third = frames
    assert second.query.tree is first.query.tree and third.query.tree is first.query.tree
    assert third.query.object_tree != switched
    rng = np.random.default_rng(9)
    # (an object tree is asked fewer points than make it a tree of triangles: its own answers)
    n = 100 if not switched else 600
    pts = third.verts[rng.integers(0, len(third.verts), n)] + rng.normal(0, 0.05, (n, 3))
    world = BVHQuery(third.verts, third.tris, step=4.0 * third.eps)
    for limit in (np.inf, 0.04):
        a, b = third.query.nearest_face(pts, limit), world.nearest_face(pts, limit)
        assert third.query.object_tree != switched
        assert np.mean((a >= 0) != (b >= 0)) < 0.01  # ties at the limit
        both = (a >= 0) & (b >= 0)
        np.testing.assert_allclose(third.nearest_on(pts[both], a[both])[1], third.nearest_on(pts[both], b[both])[1],
                                   atol=1e-6)
    for direction in RAY_DIRECTIONS:
        np.testing.assert_array_equal(third.query.ray_count(pts, direction) % 2, world.ray_count(pts, direction) % 2)
    np.testing.assert_array_equal(third.classify(pts).inside, winding_numbers(pts, third.verts, third.tris) > 0.5)
    obj.data.vertices[0].co.z += 0.1  # deformed: another shape, another tree
    obj.data.update()
    dg = bpy.context.evaluated_depsgraph_get()
    (bent,) = bodies_from(obj, dg, split=False)
    assert bent.query.tree is not first.query.tree
    bpy.data.objects.remove(obj)


def test_a_deforming_body_gets_a_tree_of_its_new_shape():
    """A body on another frame with the same triangles and moved vertices (not as a whole) gets a
    new tree, built on the triangles' input it kept: the nearest triangles are those of its new
    shape; a body with other triangles builds its own."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=24, ring_count=12)
    obj = bpy.context.object
    v = np.array([tuple(x.co) for x in obj.data.vertices])
    obj.data.calc_loop_triangles()
    t = np.array([tuple(x.vertices) for x in obj.data.loop_triangles], dtype=np.int64)
    bpy.data.objects.remove(obj)
    rng = np.random.default_rng(4)
    first = body_from_arrays(v, t)
    bent = v * np.array([1.3, 0.8, 1.0]) + 0.05 * np.sin(3.0 * v[:, [1, 2, 0]])
    other = t[:, [0, 2, 1]][rng.permutation(len(t))]  # the same sphere's triangles, turned and shuffled
    for verts, tris in ((bent, t), (bent, other)):
        body = body_from_arrays(verts, tris, like=first)
        assert body.query.tree is not first.query.tree
        assert (body.query._tri_list is first.query._tri_list) == (tris is t)
        pts = verts[rng.integers(0, len(verts), 400)] + rng.normal(0, 0.1, (400, 3))
        fresh = BVHQuery(verts, tris, step=4.0 * body.eps)
        for limit in (np.inf, 0.1):
            a, b = body.query.nearest_face(pts, limit), fresh.nearest_face(pts, limit)
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(body.classify(pts).inside, np.abs(winding_numbers(pts, verts, tris)) > 0.5)


def test_bodies_outside_the_depsgraph_still_collide():
    """An object of no scene, or in an excluded collection, has no evaluated mesh for Blender's
    own tree: its world-space triangles are used, as for any other body."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, location=(60, 0, 0))
    shown = bpy.context.object
    orphan = bpy.data.objects.new("FS_orphan", shown.data.copy())
    orphan.matrix_world = shown.matrix_world  # no depsgraph updates it
    coll = bpy.data.collections.new("FS_excluded")
    bpy.context.scene.collection.children.link(coll)
    hidden = bpy.data.objects.new("FS_in_excluded", shown.data.copy())
    hidden.matrix_world = shown.matrix_world
    coll.objects.link(hidden)
    bpy.context.view_layer.layer_collection.children[coll.name].exclude = True
    dg = bpy.context.evaluated_depsgraph_get()
    pts = np.array([[60.0, 0, 0.5], [60.0, 0, 1.5]])
    for source in (orphan, coll):
        (body,) = bodies_from(source, dg)
        assert not body.query.object_tree
        np.testing.assert_array_equal(body.classify(pts).inside, [True, False])
    for obj in (shown, orphan, hidden):
        bpy.data.objects.remove(obj)
    bpy.data.collections.remove(coll)


@pytest.mark.parametrize("name", ["torus", "cube", "sphere"])
def test_cutting_edges_are_the_segments_through_the_body(scene, name):
    """``cutting_edges`` (the balls at the ends, the body's extent along a nearby triangle's normal,
    rays) finds exactly the cloth edges that an independent segment-triangle test finds, on the
    solver's cloth lowered into the body by 0 to 8 cm, from a fresh resolver and after a final pass
    (its answers kept); the torus is not convex."""
    from test_overlap import segments_cross
    case = scene[name]
    e = np.asarray(case.topo.edges)
    for dz in (0.0, 0.03, 0.08):
        pos = case.positions - np.float32([0, 0, dz])
        for settled in (False, True):
            resolver = CollisionResolver(case.topo, case.bodies, CollisionSettings(thickness=0.01))
            p = resolver.final(pos) if settled else pos
            a, b = p[e[:, 0]].astype(np.float64), p[e[:, 1]].astype(np.float64)
            inside_end = (winding_numbers(a, case.verts, case.tris) > 0.5) | (winding_numbers(b, case.verts, case.tris) > 0.5)
            ref = np.flatnonzero(segments_cross(a, b, case.verts[case.tris]) | inside_end)
            got = resolver.cutting_edges(p)
            assert np.array_equal(got, ref), (dz, settled, np.setdiff1d(ref, got), np.setdiff1d(got, ref))
            assert ref.size > 20 or settled or dz < 0.05
