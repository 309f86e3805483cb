"""Cloth in motion, simulated by Blender's cloth solver once per test session (issue 12).

- ``skirt()``: a flared tube pinned at the waist of a hip capsule that swings and twists
  (about 3k cloth vertices, 32 frames): cloth in motion with little left inside the body.
- ``box_drape()``: a sheet dropped on a cube, its sides folding down and settling (2.5k
  vertices): folds that form once and stay.
- ``sliding_box()``: a tablecloth on a sharp cube that starts to slide and turn under it (3.6k
  vertices): cloth sliding over a body's sharp edges; ``overhanging_top()``: the body its table
  top instead, a one-sided quad larger than the cube (the cloth hangs under it).
- ``sliding_sphere()``: a sheet sliding over a sphere and off it, the body a proxy larger than
  the sphere the solver collided with (800 vertices): cloth sliding over a round body, inside it.
- ``sleeve()``: a sleeve (a tube around an arm capsule, pinned at the shoulder) on an arm that
  lowers into a torso capsule: arm and torso overlap at the armpit and the solver leaves cloth
  trapped inside them (about 4.3k cloth vertices, bodies of about 3k and 4k triangles).
- ``cape()``: a cape pinned at the shoulders of a walking, swaying, twisting torso, draping over
  the hips (2.7k vertices): folds forming all through the shot.
- ``two_bodies_sheet()``: a sheet draped over a ball and a bar (a capsule) through it that slides
  and turns, dragging the sheet; the bodies given are proxies 2 cm larger than the colliders, and
  the solver also lets cloth through the moving bar (4.6k vertices, 30 frames; up to 11 cm deep).

Each returns a :class:`Scene`: the topology, the cloth's world positions per frame, and the
bodies' world triangles per frame (plain arrays, so Blender's scene can be reset by other tests;
``bodies(f)`` makes ``core.body.Body`` objects with Blender's BVH query from them).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from winding import winding_numbers

FRAMES = 32
BOX_SETTLE = 10  # box_drape(): the first frame after the sheet hit the cube


@dataclass
class Scene:
    topo: object
    frames: list  # (V, 3) float32 world positions, frame 1 first
    body_arrays: list  # per frame: [(name, verts (N, 3) float64, tris (M, 3) int64), ...]
    edge: float  # mean edge length of the first frame
    radii: dict  # body name -> capsule radius (every body here is a capsule() mesh)
    rest: np.ndarray | None = None  # the cloth's mesh before the simulation, in world space on frame 1

    def bodies(self, f: int):
        """The bodies of frame ``f`` (1-based) as the add-on makes them from each object's
        triangles (``body_query.bodies_from_arrays``: a body that did not move since it was last
        made is the same body, one that moved shares its tables)."""
        from foldsmooth_addon.body_query import bodies_from_arrays
        return [b for n, v, t in self.body_arrays[f - 1] for b in bodies_from_arrays(n, v, t)]

    def capsules(self, f: int):
        """(a, b, radius) of each body's capsule on frame ``f``, from its two pole vertices
        (a = b, the centre, for a sphere)."""
        out = []
        for name, v, _ in self.body_arrays[f - 1]:
            r = self.radii[name]
            length = np.linalg.norm(v[-1] - v[0])
            if length < 2 * r + 1e-6:  # a sphere (``uv_sphere``): a capsule of length 0
                out.append(((v[0] + v[-1]) / 2, (v[0] + v[-1]) / 2, r))
                continue
            d = (v[-1] - v[0]) / length
            out.append((v[0] + r * d, v[-1] - r * d, r))
        return out

    def outside_capsules(self, f: int, points, margin=0.0):
        """Points farther than ``margin`` outside every (exact, round) capsule of frame ``f``: the
        polygonal bodies lie within their capsules, so these are outside the bodies too."""
        p = np.asarray(points, np.float64)
        out = np.ones(len(p), dtype=bool)
        for a, b, r in self.capsules(f):
            out &= capsule_distance(p, a, b, r) > margin
        return out

    def inside_union(self, f: int, points):
        """Winding-number inside test of the bodies of frame ``f``, on the points inside a round
        capsule only (the polygonal bodies lie within their round shapes)."""
        p = np.asarray(points, np.float64)
        ins = np.zeros(len(p), dtype=bool)
        cand = np.flatnonzero(~self.outside_capsules(f, p))
        for _, v, t in self.body_arrays[f - 1]:
            ins[cand] |= winding_numbers(p[cand], v, t) > 0.5
        return ins

    def all_bodies(self):
        return [self.bodies(f) for f in range(1, len(self.frames) + 1)]


def capsule(radius, length, segments, rings):
    """Closed capsule along +x from 0 to ``length`` (hemispherical caps of ``radius`` beyond
    both ends): (verts, faces). ``rings``: latitude rings per cap, poles excluded. The demo's
    capsule (along +z), turned."""
    from scripts.demo_scene import capsule as upright
    verts, faces = upright(radius, length, segments, rings)
    return np.array(verts)[:, [2, 0, 1]], faces


def capsule_distance(p, a, b, r):
    """Signed distance from points to the round capsule of axis a-b and radius r."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-30), 0.0, 1.0)  # a sphere: a = b
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - r


def tube(r0, r1, length, segments, rows):
    """Open tube along +x from radius ``r0`` at 0 to ``r1`` at ``length``: (verts, faces)."""
    verts = []
    theta = 2 * np.pi * np.arange(segments) / segments
    for i in range(rows):
        s = i / (rows - 1)
        r = r0 + (r1 - r0) * s
        for t in theta:
            verts.append((length * s, r * np.cos(t), r * np.sin(t)))
    faces = []
    for i in range(rows - 1):
        for k in range(segments):
            k1 = (k + 1) % segments
            a, b = i * segments, (i + 1) * segments
            faces.append((a + k, a + k1, b + k1, b + k))
    return np.array(verts), faces


def _object(bpy, name, verts, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in verts], [], [tuple(f) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _cloth(obj, pin_count, frames, quality=5):
    group = obj.vertex_groups.new(name="pin")
    group.add(list(range(pin_count)), 1.0, "REPLACE")
    mod = obj.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = quality
    mod.settings.mass = 0.2
    mod.settings.bending_stiffness = 0.02
    mod.settings.vertex_group_mass = "pin"
    mod.collision_settings.distance_min = 0.004
    mod.collision_settings.use_self_collision = False
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames


def _collider(obj):
    obj.modifiers.new("Collision", "COLLISION").settings.thickness_outer = 0.003


def _key(obj, frames, location=None, rotation=None):
    for f in range(1, frames + 1):
        if location is not None:
            obj.location = location(f)
            obj.keyframe_insert("location", frame=f)
        if rotation is not None:
            obj.rotation_euler = rotation(f)
            obj.keyframe_insert("rotation_euler", frame=f)


def _simulate(bpy, cloth, bodies, frames, radii, first=1):
    from foldsmooth_addon.body_query import object_triangles
    from foldsmooth_addon.core.topology import topology_for
    from foldsmooth_addon.mesh_io import read_polygons, read_positions
    scene = bpy.context.scene
    topo = topology_for(*read_polygons(cloth.data))
    positions, body_arrays, rest = [], [], None
    for f in range(1, frames + 1):
        scene.frame_set(f)
        if f < first:
            continue
        dg = bpy.context.evaluated_depsgraph_get()
        co = read_positions(cloth.evaluated_get(dg).data).astype(np.float64)
        m = np.array(cloth.matrix_world, dtype=np.float64)
        positions.append((co @ m[:3, :3].T + m[:3, 3]).astype(np.float32))
        if rest is None:
            rest = (read_positions(cloth.data).astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
        row = []
        for b in bodies:
            verts, tris, _ = object_triangles(b, dg)
            row.append((b.name, np.asarray(verts, np.float64), np.asarray(tris, np.int64)))
        body_arrays.append(row)
    return Scene(topo, positions, body_arrays, topo.mean_edge_length(positions[0]), radii, rest)


def _reset(bpy, frames):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    return scene


@functools.lru_cache(maxsize=None)
def skirt(frames: int = FRAMES, preroll: int = 16, around: int = 64, rows: int = 48) -> Scene:
    """A flared skirt pinned at the waist of a hip capsule that swings sideways and twists; the
    first ``preroll`` frames (the skirt falling into its folds) are simulated, not returned.
    ``around`` × ``rows`` vertices (40 × 18: a coarse skirt of 3.2 cm edges)."""
    import bpy
    frames += preroll
    _reset(bpy, frames)
    hips = _object(bpy, "Hips", *capsule(0.15, 0.4, 48, 12))
    hips.rotation_mode = "XYZ"
    hips.data.transform(_matrix_y(-np.pi / 2))  # the capsule along +z, from z = 0 to 0.4
    _collider(hips)
    verts, faces = tube(0.158, 0.30, 0.45, around, rows)
    verts = verts @ np.array(_matrix_y(np.pi / 2))[:3, :3].T  # +x -> -z: the waist at the top
    verts[:, 2] += 0.4
    skirt_obj = _object(bpy, "Skirt", verts, faces)
    skirt_obj.parent = hips
    _cloth(skirt_obj, around, frames)

    def loc(f):
        return (0.05 * np.sin(2 * np.pi * f / 32), 0.0, 0.6)

    def rot(f):
        return (0.0, 0.1 * np.sin(2 * np.pi * f / 24), 0.5 * np.sin(2 * np.pi * f / 32))

    _key(hips, frames, loc, rot)
    return _simulate(bpy, skirt_obj, [hips], frames, {"Hips": 0.15}, first=preroll + 1)


@functools.lru_cache(maxsize=None)
def sleeve(frames: int = FRAMES) -> Scene:
    """A sleeve on an arm that lowers from 10° to 75° below horizontal into the torso: the
    underside of the sleeve ends up pinched in the armpit, inside both capsules."""
    import bpy
    _reset(bpy, frames)
    torso = _object(bpy, "Torso", *capsule(0.16, 0.45, 56, 18))
    torso.data.transform(_matrix_y(-np.pi / 2))
    torso.location = (0.0, 0.0, 0.8)
    _collider(torso)
    arm = _object(bpy, "Arm", *capsule(0.05, 0.55, 40, 18))
    arm.location = (0.17, 0.0, 1.28)
    arm.rotation_mode = "XYZ"
    _collider(arm)
    verts, faces = tube(0.07, 0.068, 0.40, 72, 62)
    verts[:, 0] += 0.07
    cloth = _object(bpy, "Sleeve", verts, faces)
    cloth.parent = arm
    _cloth(cloth, 72, frames)

    def rot(f):
        s = min(1.0, (f - 1) / (frames - 6))
        return (0.0, np.radians(10 + 65 * (3 * s * s - 2 * s ** 3)), 0.0)

    _key(arm, frames, rotation=rot)
    return _simulate(bpy, cloth, [torso, arm], frames, {"Torso": 0.16, "Arm": 0.05})


def without_hand(scene: Scene, name: str = "Arm") -> Scene:
    """The scene with its arm given without a hand: the far cap of the capsule deleted (the
    triangles within a radius of its far pole; a character's arm proxy often ends open), named
    apart ("Arm without its hand"); the other bodies and the cloth as they are."""
    from dataclasses import replace
    label = f"{name} without its hand"
    r = scene.radii[name]
    arrays = []
    for frame in scene.body_arrays:
        out = []
        for n, v, t in frame:
            if n == name:
                axis = (v[-1] - v[0]) / np.linalg.norm(v[-1] - v[0])
                along = (v[t].mean(axis=1) - v[0]) @ axis
                n, t = label, t[along < along.max() - r]
            out.append((n, v, t))
        arrays.append(out)
    return replace(scene, body_arrays=arrays, radii={**scene.radii, label: r})


@functools.lru_cache(maxsize=None)
def box_drape(frames: int = 30) -> Scene:
    """A 2 m square sheet (50 × 50 vertices) dropped on a 1 m cube: it hits the top on frame 9,
    then its sides fold down and come to rest (folds that form once and stay, unlike the
    skirt's, which travel; measure from ``BOX_SETTLE`` on)."""
    import bpy
    _reset(bpy, frames)
    verts, faces = _grid(50, 2.0)
    cube = _object(bpy, "Cube", *_cube(1.0))
    _collider(cube)
    sheet = _object(bpy, "Sheet", verts + np.array([0.0, 0.0, 0.8]), faces)
    mod = sheet.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 5
    mod.collision_settings.distance_min = 0.005
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames
    return _simulate(bpy, sheet, [cube], frames, {})


@functools.lru_cache(maxsize=None)
def sliding_box(frames: int = 36, preroll: int = 4) -> Scene:
    """A 0.6 m tablecloth (60 × 60 vertices, 1 cm edges) dropped on a sharp 0.3 m cube that stands
    for 10 frames, then accelerates sideways and turns: the cloth slides over the cube's edges
    and corners (a body's sharp edges in motion). The first ``preroll`` frames are not returned."""
    import bpy
    total = frames + preroll
    _reset(bpy, total)
    cube = _object(bpy, "Table", *_cube(0.3))
    cube.rotation_mode = "XYZ"
    _collider(cube)
    cube.modifiers["Collision"].settings.thickness_outer = 0.002
    verts, faces = _grid(60, 0.6)
    sheet = _object(bpy, "Cloth", verts + np.array([0.03, 0.0, 0.17]), faces)
    mod = sheet.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 5
    mod.settings.mass = 0.1
    mod.collision_settings.distance_min = 0.002
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, total

    def loc(f):
        return (0.0006 * max(0, f - 14) ** 2, 0.0, 0.0)

    def rot(f):
        return (0.0, 0.0, 0.012 * max(0, f - 14))

    _key(cube, total, loc, rot)
    return _simulate(bpy, sheet, [cube], total, {}, first=preroll + 1)


#: overhanging_top(): the top's size over the cube's top face
OVERHANG = 1.15


def overhanging_top(scene: Scene):
    """Per frame of ``sliding_box()``, its cube's top face grown by ``OVERHANG`` about its centre
    (a one-sided quad, normal up, counter-clockwise from above): a render mesh's table top beside the
    simulation's collider, the tablecloth hanging down the cube's sides under its overhang.
    Returns (the quads (4, 3) per frame, the bodies per frame, as the add-on makes them)."""
    from foldsmooth_addon.body_query import bodies_from_arrays
    quads, bodies = [], []
    for row in scene.body_arrays:
        v = row[0][1]
        t = v[v[:, 2] > v[:, 2].max() - 1e-6]
        c = t.mean(axis=0)
        t = t[np.argsort(np.arctan2(t[:, 1] - c[1], t[:, 0] - c[0]))]
        quads.append(c + (t - c) * OVERHANG)
        bodies.append(bodies_from_arrays("Top", quads[-1], np.array([[0, 1, 2], [0, 2, 3]])))
    return quads, bodies


#: sliding_sphere(): the collider's radius and the body's (a proxy 4 cm larger: the cloth sinks into it)
SLIDE_COLLIDER, SLIDE_BODY = 0.55, 0.59


@functools.lru_cache(maxsize=None)
def sliding_sphere(frames: int = 30) -> Scene:
    """A 2 × 1 m sheet (40 × 20 vertices, 5 cm edges) dropped with one long edge over the top of a
    sphere, so that it slides over the sphere and off it; the body given is a sphere 4 cm larger
    than the one the solver collided with (a proxy body a little larger than the collider, as
    artists make them), so cloth that slides over it is inside it by up to 4 cm, frame after frame."""
    import bpy
    _reset(bpy, frames)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=SLIDE_COLLIDER, segments=32, ring_count=16)
    collider = bpy.context.object
    collider.modifiers.new("Collision", "COLLISION").settings.thickness_outer = 0.01
    bpy.ops.mesh.primitive_uv_sphere_add(radius=SLIDE_BODY, segments=32, ring_count=16)
    proxy = bpy.context.object
    proxy.name = "Proxy"
    u, v = np.meshgrid(np.linspace(-1.0, 1.0, 40), np.linspace(0.05, 1.05, 20), indexing="ij")
    verts = np.stack([u.ravel(), v.ravel(), np.full(u.size, 0.75)], axis=1)
    i, j = np.meshgrid(np.arange(39), np.arange(19), indexing="ij")
    a = (i * 20 + j).ravel()
    sheet = _object(bpy, "Cloth", verts, np.stack([a, a + 20, a + 21, a + 1], axis=1))
    mod = sheet.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 4
    mod.collision_settings.distance_min = 0.005
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames
    return _simulate(bpy, sheet, [proxy], frames, {})



#: two_bodies_sheet(): the ball's and the bar's radii (the bodies given to the add-on); the
#: solver collides with both ``TWO_BODIES_SHRINK`` smaller (proxies a little larger than their
#: colliders, as in ``sliding_sphere``: the cloth lying on them is inside them)
TWO_BODIES_BALL, TWO_BODIES_BAR, TWO_BODIES_SHRINK = 0.3, 0.11, 0.02


@functools.lru_cache(maxsize=None)
def two_bodies_sheet(frames: int = 30, preroll: int = 6, n: int = 68, slide: float = 0.6, turn: float = 1.2,
                     shrink: float = TWO_BODIES_SHRINK) -> Scene:
    """A 1.5 m square sheet (``n`` × ``n`` vertices, 2.2 cm edges) dropped on a ball with a bar
    (a capsule) through its upper half, sticking out on one side; the bar slides sideways by
    ``slide`` (m) through the ball and turns by ``turn`` (radians) about the vertical, dragging
    the sheet over the ball and pulling it through itself (the solver lets some cloth through
    the bar: up to 11 cm deep in its 11 cm radius). The bodies (``Ball``, ``Bar``) are
    ``shrink`` larger than the colliders, so the cloth lying on them is inside them, and on
    some frames inside both at once. The first ``preroll`` frames are not returned."""
    import bpy
    total = frames + preroll
    _reset(bpy, total)
    _collider(_object(bpy, "Ball Collider", *uv_sphere(TWO_BODIES_BALL - shrink, 48, 24)))
    ball = _object(bpy, "Ball", *uv_sphere(TWO_BODIES_BALL, 48, 24))
    bar = _object(bpy, "Bar Collider", *capsule(TWO_BODIES_BAR - shrink, 0.7, 32, 10))
    bar.rotation_mode = "XYZ"
    _collider(bar)
    proxy = _object(bpy, "Bar", *capsule(TWO_BODIES_BAR, 0.7, 32, 10))
    proxy.parent = bar
    verts, faces = _grid(n, 1.5)
    sheet = _object(bpy, "Sheet", verts + np.array([0.05, 0.0, 0.36]), faces)
    mod = sheet.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 5
    mod.settings.mass = 0.2
    mod.collision_settings.distance_min = 0.004
    mod.collision_settings.use_self_collision = False
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, total

    def loc(f):
        t = max(0, f - preroll) / frames
        return (-0.35, -0.12 + slide * t, 0.1)

    def rot(f):
        t = max(0, f - preroll) / frames
        return (0.0, 0.0, turn * t)

    _key(bar, total, loc, rot)
    return _simulate(bpy, sheet, [ball, proxy], total, {"Ball": TWO_BODIES_BALL, "Bar": TWO_BODIES_BAR},
                     first=preroll + 1)


@functools.lru_cache(maxsize=None)
def cape(frames: int = FRAMES, preroll: int = 16, across: int = 40, down: int = 68) -> Scene:
    """A cape pinned at the shoulders of a torso capsule that walks forward 0.6 m, bobs, sways and
    twists (0.4 rad), draping over a hips capsule that turns against the twist: new folds form all
    through the shot. ``across`` × ``down`` vertices (0.5 × 1.1 m), the top row pinned; the first
    ``preroll`` frames (the cape falling into its folds, the torso still) are not returned."""
    import bpy
    from mathutils import Matrix
    total = frames + preroll
    _reset(bpy, total)
    torso = _object(bpy, "Torso", *capsule(0.15, 0.45, 56, 18))
    torso.data.transform(_matrix_y(-np.pi / 2))  # along +z, from z = 0 to 0.45
    torso.rotation_mode = "XYZ"
    _collider(torso)
    hips = _object(bpy, "Hips", *capsule(0.13, 0.16, 48, 12))  # across the pelvis, behind the torso's axis
    hips.data.transform(Matrix.Translation((-0.08, -0.07, 0.0)))
    hips.rotation_mode = "XYZ"
    hips.parent = torso
    hips.location = (0.0, 0.0, -0.17)
    _collider(hips)
    verts, faces = [], []
    for i in range(down):  # row i an arc behind the back (-y), flaring from the shoulders down
        s = i / (down - 1)
        r = 0.158 + (0.20 - 0.158) * s
        a = 0.5 * (np.arange(across) / (across - 1) - 0.5) / r
        verts += [(r * np.sin(t), -r * np.cos(t), 0.42 - 1.1 * s) for t in a]
    for i in range(down - 1):
        for j in range(across - 1):
            a, b = i * across + j, (i + 1) * across + j
            faces.append((a, b, b + 1, a + 1))
    cloth = _object(bpy, "Cape", np.array(verts), faces)
    cloth.parent = torso
    _cloth(cloth, across, total)

    def t_of(f):
        return max(0.0, (f - preroll) / frames)

    def loc(f):
        t = t_of(f)
        w = min(1.0, t / 0.25)  # the sway grows in with the walk, eased in over its first quarter
        walk = (t * t / 0.5 if t < 0.25 else t - 0.125) / 0.875
        return (0.03 * w * np.sin(4 * np.pi * t), 0.6 * walk, 0.8 + 0.015 * w * np.sin(8 * np.pi * t))

    def rot(f):
        t = t_of(f)
        return (0.0, 0.08 * min(1.0, t / 0.25) * np.sin(4 * np.pi * t), 0.4 * np.sin(2 * np.pi * t))

    _key(torso, total, loc, rot)
    _key(hips, total, rotation=lambda f: (0.0, 0.0, -0.6 * rot(f)[2]))
    return _simulate(bpy, cloth, [torso, hips], total, {"Torso": 0.15, "Hips": 0.13}, first=preroll + 1)


def uv_sphere(radius, segments, rings):
    """Closed UV sphere about the origin of ``rings`` latitude bands, its poles the first and
    last vertices (as a capsule's: ``Scene.capsules`` reads it as a capsule of length 0)."""
    theta = 2 * np.pi * np.arange(segments) / segments
    verts = [(0.0, 0.0, -radius)]
    for phi in np.linspace(-np.pi / 2, np.pi / 2, rings + 1)[1:-1]:
        verts += [(radius * np.cos(phi) * np.cos(t), radius * np.cos(phi) * np.sin(t), radius * np.sin(phi)) for t in theta]
    verts.append((0.0, 0.0, radius))
    last, faces = len(verts) - 1, []
    for k in range(segments):
        k1 = (k + 1) % segments
        faces.append((0, 1 + k1, 1 + k))
        for r in range(rings - 2):
            a, b = 1 + r * segments, 1 + (r + 1) * segments
            faces.append((a + k, a + k1, b + k1, b + k))
        a = 1 + (rings - 2) * segments
        faces.append((a + k, a + k1, last))
    return np.array(verts), faces


def _grid(n, size):
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    return verts, np.stack([a, a + n, a + n + 1, a + 1], axis=1)


def _cube(size):
    h = size / 2
    verts = np.array([(x, y, z) for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return verts, np.array(faces)


def _matrix_y(angle):
    from mathutils import Matrix
    return Matrix.Rotation(angle, 4, "Y")


def second_differences(frames) -> np.ndarray:
    """|x(t+1) - 2 x(t) + x(t-1)| per frame and vertex (F - 2, V)."""
    x = np.asarray(frames, np.float64)
    return np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=2)


def jitter(frames) -> float:
    """Mean over vertices and frames of |x(t+1) - 2 x(t) + x(t-1)|."""
    return float(second_differences(frames).mean())


def jitter_per_vertex(frames) -> np.ndarray:
    return second_differences(frames).mean(axis=0)


def pops(inputs, outputs, edge) -> np.ndarray:
    """Each vertex's second difference beyond the input's there, per frame, in edges (F - 2, V):
    the pops a mean jitter hides."""
    return (second_differences(outputs) - second_differences(inputs)) / edge


def play(scene: Scene, layer, bodies=None, rest=None):
    """Run one layer over the scene's frames in order, carrying its state: the LayerResults."""
    from foldsmooth_addon.core.pipeline import run_layer
    state, out = None, []
    for f, p in enumerate(scene.frames, start=1):
        res = run_layer(scene.topo, p, layer, rest=rest, state=state, frame=f,
                        bodies=None if bodies is None else bodies[f - 1])
        state = res.state
        out.append(res)
    return out


def seed_flips(results) -> float:
    """Seeds entering or leaving per frame, over the seeds (summed over the frames)."""
    return _flips(np.array([r.state.seeds for r in results]))


def kept_seed_flips(results) -> float:
    """``seed_flips`` of the seeds each kept from the frame it is first found to the end. A
    stabilisation whose seeds are seeds found on that frame or before, and that admits each seed
    the frames find by the last frame, flips at least once per seed and holds each for no more
    frames: it cannot flip less than this (``test_motion``)."""
    return _flips(np.logical_or.accumulate(np.array([r.state.seeds for r in results]), axis=0))


def _flips(s) -> float:
    return float((s[1:] ^ s[:-1]).sum() / max(1, s[1:].sum()))


def unstabilised(layer):
    """The layer with every temporal stabilisation switched off."""
    from dataclasses import replace
    return replace(layer, move_step=None,
                   weights=replace(layer.weights, hysteresis=False, score_blend=0.0, score_rise=0.0, seed_softness=0.0,
                                   temporal_blend=0.0, weight_step=1.0, weight_rise=1.0))


def ring_figures(scene: Scene, results, row: int, around: int) -> np.ndarray:
    """Per frame, for the ring of vertices ``row * around ...`` of a tube (the skirt's rows), the
    input's and the output's: mean radius about the ring's centre (in xy), the centre's height,
    the sawtooth along the ring (mean |second difference|) and the radius's spread (its folds):
    (frames, input/output, 4)."""
    at = np.arange(row * around, (row + 1) * around)
    out = []
    for p, r in zip(scene.frames, results):
        per = []
        for q in (np.asarray(p, np.float64)[at], r.positions[at].astype(np.float64)):
            c = q.mean(axis=0)
            radius = np.linalg.norm((q - c)[:, :2], axis=1)
            saw = np.linalg.norm(np.roll(q, 1, axis=0) - 2 * q + np.roll(q, -1, axis=0), axis=1).mean()
            per.append((radius.mean(), c[2], saw, radius.std()))
        out.append(per)
    return np.array(out)


def roughness(topo, p, where=None) -> float:
    """Mean |uniform Laplacian| over interior vertices (``where``: of these only), from the edge
    list (independent of the smoother's tables)."""
    p = np.asarray(p, np.float64)
    e = np.asarray(topo.edges)
    n = len(p)
    deg = np.bincount(e.ravel(), minlength=n).astype(np.float64)
    acc = np.zeros((n, 3))
    for c in range(3):
        acc[:, c] = np.bincount(e[:, 0], p[e[:, 1], c], n) + np.bincount(e[:, 1], p[e[:, 0], c], n)
    lap = acc / np.maximum(deg, 1)[:, None] - p
    keep = ~np.asarray(topo.boundary) & (deg > 0)
    if where is not None:
        keep &= where
    return float(np.linalg.norm(lap[keep], axis=1).mean())


def union_depth(scene: Scene, f: int, points, spacing=0.0015):
    """Distance from points to the surface of the union of frame ``f``'s round capsules (0 for
    points outside it): the nearest of dense samples of each capsule's surface that lie outside
    the other capsules (error below ``spacing``; the polygonal bodies are within 0.3 mm of
    their capsules)."""
    from scipy.spatial import cKDTree
    p = np.asarray(points, np.float64)
    caps = scene.capsules(f)
    dist = np.stack([capsule_distance(p, a, b, r) for a, b, r in caps])
    inside = (dist < 0).any(axis=0)
    out = np.zeros(len(p))
    if not inside.any():
        return out
    samples = []
    for k, (a, b, r) in enumerate(caps):
        s = _capsule_samples(a, b, r, spacing)
        keep = np.ones(len(s), dtype=bool)
        for j, (a2, b2, r2) in enumerate(caps):
            if j != k:
                keep &= capsule_distance(s, a2, b2, r2) > 0
        samples.append(s[keep])
    out[inside] = cKDTree(np.concatenate(samples)).query(p[inside])[0]
    return out


def _capsule_samples(a, b, r, spacing):
    axis = b - a
    length = np.linalg.norm(axis)
    d = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])  # a sphere: any axis
    u = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    n_theta = int(np.ceil(2 * np.pi * r / spacing))
    theta = 2 * np.pi * np.arange(n_theta) / n_theta
    ring = np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v
    ts = np.linspace(0, length, int(np.ceil(length / spacing)) + 1)
    pts = [a + t * d + r * ring for t in ts]
    n_phi = int(np.ceil(np.pi / 2 * r / spacing))
    for phi in np.linspace(0, np.pi / 2, n_phi + 1)[1:]:
        for end, sign in ((a, -1.0), (b, 1.0)):
            pts.append(end + sign * r * np.sin(phi) * d + r * np.cos(phi) * ring)
    return np.concatenate(pts)
