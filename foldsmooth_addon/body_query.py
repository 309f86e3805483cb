"""Collision bodies from Blender objects: evaluated world-space triangles and a BVH query.

``bodies_from(source, depsgraph)`` turns one object, a collection (with its child collections)
or a list of them into a list of :class:`~.core.body.Body`, one per connected part of each
object (overlapping parts of one object are then handled as a union, like separate objects):

- the evaluated geometry of this frame (``evaluated_get(depsgraph).to_mesh()``: modifiers,
  shape keys, armatures; mesh, curve, surface, metaball and text objects), in world space through
  ``matrix_world`` (location, rotation, scale; a mirroring scale flips the triangles back);
- triangles from ``loop_triangles`` with ``foreach_get``; triangles with a repeated corner dropped;
- open seams welded (vertices at the same place made one: an Edge Split modifier, a mesh split at
  its hard edges) and a part's small holes (an arm without its hand, a neck) closed by fans of
  triangles (``core.holes``); which holes decided on the mesh as modelled (``_rest``: before modifiers,
  shape keys and armature, where it has the same triangles; else on the first frame of them), so
  every frame and every farm chunk closes the same;
- a :class:`BVHQuery` on ``mathutils.bvhtree.BVHTree``: built by Blender from the object
  (``FromObject``, about 2.3 times faster to build) when the object is one part of triangles and
  quads with a similarity transform, else from the world-space triangles (``FromPolygons``). An
  object tree answers polygons, and a quad's nearer triangle costs two closest points more per
  query (its queries near the surface take 1.4 to 2 times as long): after ``WORLD_TREE_AFTER``
  queries per triangle the query switches to a world tree of the triangles, and the next frame's
  body of that object starts with one.

Bodies are cached per object name: the same world-space geometry as last time (a static or
paused body) reuses its bodies and BVH trees; the same triangles with moved vertices (a
deforming body) reuse the edge tables and the split into parts, and where they moved as a whole
(a rotation and a shift, ``geometry.rigid_motion``: a proxy on a bone) the tree of triangles too,
points mapped back into it. ``clear_cache()`` empties it.

An empty instancing a collection (a linked character) gives the bodies of the objects it places,
where it places them. Objects without faces (vertices or edges only), other instancers, cameras,
lights and other objects without geometry give no body: a collision layer whose source gives
none resolves nothing. An object the depsgraph leaves out (disabled in viewports, in an excluded
collection, of no scene) is its mesh data where it stands, unless its geometry needs evaluation
(``unevaluated``: its modifiers, armature or animation would be missing), which raises
``NotEvaluated``.
"""

from __future__ import annotations

import gc
import zlib
from collections import OrderedDict
from contextlib import contextmanager
from itertools import repeat
from operator import itemgetter

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .core import body as core_body
from .core.geometry import affine_inverse, rigid_motion
from .core.holes import close_small_holes, weld_seams
from .core.orient import consistent_winding
from .core.triangles import closest_point_on_triangles, split_components
from .mesh_io import read_polygons, read_positions

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
#: Most ray crossings counted per ray (a guard against a ray stuck on coplanar triangles).
MAX_RAY_HITS = 4096
#: Queries per triangle after which an object tree is replaced by a world tree of the triangles:
#: the world tree costs a fraction of a µs a triangle more to build and saves about half a µs a
#: query near a quad mesh (``scripts/bench_addon.py`` prints both on its body).
WORLD_TREE_AFTER = 0.5
#: Objects whose bodies are kept between frames (more when one call of ``bodies_from`` uses more:
#: a body collection of 40 objects keeps all 40, instead of rebuilding every tree every frame).
CACHE_SIZE = 16
_cache: "OrderedDict[str, _Entry]" = OrderedDict()
_in_use: set | None = None  # the names ``bodies_from`` has used so far in its call (None: outside one)


@contextmanager
def _no_gc():
    """The cyclic garbage collector paused: the per-point loops and the tree's input lists make
    tens of thousands of short-lived containers, which would trigger full collections over every
    object of Blender's Python (spikes of tens of milliseconds); nothing cyclic is made here."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class BVHQuery:
    """The :class:`~.core.body.BodyQuery` of a body, on Blender's BVH tree (float32 inside).

    Built from the body's world-space arrays, or (``from_object``) by Blender from the object's
    evaluated mesh in object space, several times faster for large bodies: world points are then
    mapped into object space first, which keeps the nearest triangle when the object's transform
    is a similarity (rotation, uniform scale, mirror, translation).
    """

    def __init__(self, verts: np.ndarray, tris: np.ndarray, step: float = 1e-6, tree=None, matrix=None,
                 like: "BVHQuery | None" = None):
        self._world_step = float(step)
        #: the world vertices a tree of triangles was built on (None: an object's tree)
        self._built = None
        #: the triangles as the tree's input takes them: a deforming body's next tree reuses them
        # (``like``: a query on the same triangles), half the conversion of a tree's input
        self._tri_list = None
        if tree is None:
            self._tri_list = like._tri_list if like is not None and like._tri_list is not None else _tri_list(tris)
            tree = _world_tree(verts, self._tri_list)
            self._built = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        self.tree = tree
        self._polygons = None  # (first triangle of each polygon, is a quad, verts, tris) of an object tree
        #: tree -> world (None: the tree is in world space), its inverse and its length scale
        self._matrix, self._to_tree, self._scale = matrix, None, 1.0
        if matrix is not None:
            self._to_tree = affine_inverse(matrix)
            self._scale = float(np.cbrt(abs(np.linalg.det(matrix[:3, :3]))))
        self.step = float(step) / self._scale  # how far a ray restarts past a hit, in tree space
        self.queried = 0  # points sent to nearest_face
        self.switched = False  # an object tree replaced by the world tree (see WORLD_TREE_AFTER)

    def moved(self, verts, step: float, tolerance: float) -> "BVHQuery | None":
        """This query's tree for its body now at ``verts``, when the body has moved as a whole
        since the tree was built on it (``geometry.rigid_motion`` maps those vertices within
        ``tolerance`` of these): the same tree, the points mapped back into it first; else None.
        An object's tree (in object space) takes the object's new place: a proxy on a bone, a
        character's parts, otherwise built by Blender anew every frame."""
        built = self._built if self._polygons is None else self._polygons[2]
        if built is None or built.shape != verts.shape:
            return None
        motion = rigid_motion(built, verts)
        if motion is None or motion[2] > tolerance:
            return None
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = motion[0], motion[1]
        if self._polygons is not None:
            query = BVHQuery(None, None, step, tree=self.tree, matrix=matrix @ self._matrix)
            first, quads, _, tris = self._polygons
            query._polygons = (first, quads, np.asarray(verts, dtype=np.float64).reshape(-1, 3), tris)
            return query
        query = BVHQuery(None, None, step, tree=self.tree, matrix=matrix)
        query._built, query._tri_list = self._built, self._tri_list
        return query

    @property
    def object_tree(self) -> bool:
        """Whether Blender built the tree from the object (in object space)."""
        return self._polygons is not None

    @classmethod
    def from_object(cls, obj, depsgraph, matrix, first, verts, tris, step: float = 1e-6):
        """A query on ``BVHTree.FromObject``, or None when it cannot stand for the world-space
        triangles ``tris`` of ``verts`` (``first``: the first triangle of each polygon): a
        transform that is not a similarity, an object the depsgraph does not hold, or a tree whose
        faces are not these polygons (checked on the centroids of a few triangles). That tree answers polygons: a quad's nearer triangle
        is picked here."""
        m = np.asarray(matrix, dtype=np.float64)
        gram = m[:3, :3].T @ m[:3, :3]
        s2 = np.trace(gram) / 3.0
        if s2 <= 0 or np.abs(gram - s2 * np.eye(3)).max() > 1e-6 * s2:
            return None
        try:
            tree = BVHTree.FromObject(obj, depsgraph)
        except (ValueError, RuntimeError):  # an object outside this depsgraph (excluded, not linked)
            return None
        query = cls(None, None, step, tree=tree, matrix=m)
        query._polygons = (np.asarray(first, dtype=np.int64), np.diff(np.append(first, len(tris))) == 2, verts, tris)
        probe = np.unique(np.linspace(0, len(tris) - 1, 16).astype(np.int64))
        centroid = verts[tris[probe]].mean(axis=1)
        return query if np.array_equal(query.nearest_face(centroid, np.inf), probe) else None

    def _to_world_tree(self):
        """Replace the object tree by a world tree of the body's triangles (see WORLD_TREE_AFTER)."""
        _, _, verts, tris = self._polygons
        self._tri_list = _tri_list(tris)
        self.tree = _world_tree(verts, self._tri_list)
        self._built = verts
        self._polygons, self._matrix, self._to_tree, self._scale = None, None, None, 1.0
        self.step = self._world_step
        self.switched = True

    def nearest_face(self, points: np.ndarray, max_dist) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        self.queried += len(pts)
        if self._polygons is not None and self.queried > WORLD_TREE_AFTER * len(self._polygons[3]):
            self._to_world_tree()
        find = self.tree.find_nearest
        if self._to_tree is not None:
            pts = pts @ self._to_tree[:3, :3].T + self._to_tree[:3, 3]
        with _no_gc():
            pts = zip(*pts.T.tolist())  # tuples made one at a time, not a list per point
            # map, not a list comprehension: no Python frame per point (about 10 % of a query)
            if np.ndim(max_dist):  # a limit per point
                limits = (np.asarray(max_dist, dtype=np.float64) / self._scale).tolist()
                faces = list(map(itemgetter(2), map(find, pts, limits)))
            elif np.isfinite(max_dist):
                faces = list(map(itemgetter(2), map(find, pts, repeat(float(max_dist) / self._scale))))
            else:
                faces = list(map(itemgetter(2), map(find, pts)))
        out = np.array(faces, dtype=np.float64)  # None (nothing within max_dist) -> nan
        out = np.where(np.isnan(out), -1, out).astype(np.int64)
        return out if self._polygons is None else self._triangle_of(np.asarray(points, np.float64).reshape(-1, 3), out)

    def _triangle_of(self, points, polygons):
        """The nearer triangle of each polygon the object tree answered (-1 stays -1)."""
        first, two, verts, tris = self._polygons
        hit = np.flatnonzero(polygons >= 0)
        out = np.full(len(polygons), -1, dtype=np.int64)
        tri = first[polygons[hit]]
        out[hit] = tri
        quad = np.flatnonzero(two[polygons[hit]])
        if quad.size:
            p = points[hit[quad]]
            dist = []
            for t in (tri[quad], tri[quad] + 1):
                q, _ = closest_point_on_triangles(p, verts[tris[t, 0]], verts[tris[t, 1]], verts[tris[t, 2]])
                dist.append(np.einsum("ij,ij->i", p - q, p - q))
            out[hit[quad]] = np.where(dist[1] < dist[0], tri[quad] + 1, tri[quad])
        return out

    def ray_count(self, points: np.ndarray, direction) -> np.ndarray:
        cast = self.tree.ray_cast
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        direction = np.asarray(direction, dtype=np.float64)
        if self._to_tree is not None:  # crossings are kept by any affine map
            pts = pts @ self._to_tree[:3, :3].T + self._to_tree[:3, 3]
            direction = self._to_tree[:3, :3] @ direction
        d = Vector(tuple(float(c) for c in direction)).normalized()
        advance = d * self.step
        counts = np.zeros(len(pts), dtype=np.int64)
        for i, p in enumerate(pts.tolist()):
            origin = Vector(p)
            n = 0
            while n < MAX_RAY_HITS:
                loc = cast(origin, d)[0]
                if loc is None:
                    break
                n += 1
                origin = loc + advance
            counts[i] = n
        return counts

    def first_hit(self, origins: np.ndarray, directions: np.ndarray, max_dist) -> np.ndarray:
        """Distance along each ray (unit ``directions``, at most its ``max_dist``) to the first
        triangle it meets, inf where none (the collision resolver's cut edges)."""
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        limit = np.broadcast_to(np.asarray(max_dist, dtype=np.float64), (len(o),)) / self._scale
        if len(o) == 0:
            return np.zeros(0)
        if self._to_tree is not None:  # a similarity: distances scale by 1 / _scale
            o = o @ self._to_tree[:3, :3].T + self._to_tree[:3, 3]
            d = d @ self._to_tree[:3, :3].T * self._scale
        cast = self.tree.ray_cast
        with _no_gc():
            hits = [cast(a, b, t)[3] for a, b, t in zip(o.tolist(), d.tolist(), limit.tolist())]
        out = np.array(hits, dtype=np.float64)  # None (no hit) -> nan
        return np.where(np.isnan(out), np.inf, out * self._scale)


def _tri_list(tris):
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    with _no_gc():
        return list(zip(*t.T.tolist()))


def _world_tree(verts, tri_list):
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    with _no_gc():
        return BVHTree.FromPolygons(list(zip(*v.T.tolist())), tri_list, all_triangles=True)


def object_triangles(obj, depsgraph, matrix=None):
    """World-space (verts (N, 3) float64, tris (T, 3) int64, tree source) of an object's evaluated
    geometry. The tree source, (matrix_world, first triangle of each polygon), is given when
    ``tris`` are all of a triangle-and-quad mesh's triangles in Blender's order (no degenerate one
    dropped), so that a tree Blender builds from the object can stand for them; else None.
    ``matrix``: an instance's world matrix (the object placed by an instancer), no tree source."""
    if obj.type not in GEOMETRY_TYPES:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), None
    eval_obj = obj.evaluated_get(depsgraph)
    mesh = eval_obj.to_mesh()
    try:
        co = read_positions(mesh)
        tris, first = _triangles(mesh)
        if matrix is None:
            matrix = np.array(eval_obj.matrix_world, dtype=np.float64)
        else:
            first = None
    finally:
        eval_obj.to_mesh_clear()
    verts = co.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    proper = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])
    whole = bool(proper.all()) and obj.type == "MESH" and first is not None
    tris = tris[proper]
    if np.linalg.det(matrix[:3, :3]) < 0:
        tris = tris[:, [0, 2, 1]]  # the same triangles in the other winding: indices unchanged
    return verts, tris, (matrix, first) if whole else None


def _triangles(mesh):
    """The mesh's triangles (T, 3) int64 as Blender splits its polygons (``loop_triangles``), and
    the first triangle of each polygon when all are triangles or quads (else None).

    Triangles and quads are split in numpy, as Blender does (a quad 0123 into 012 and 023), which
    is several times faster than reading ``loop_triangles``; n-gons take Blender's own split.
    """
    _, start, size, corners = read_polygons(mesh)
    if size.size == 0:
        return np.zeros((0, 3), dtype=np.int64), None
    if size.min() >= 3 and size.max() <= 4:
        corners = corners.astype(np.int64)
        start = start.astype(np.int64)
        count = size.astype(np.int64) - 2
        first = np.cumsum(count) - count
        tris = np.empty((int(count.sum()), 3), dtype=np.int64)
        tris[first] = corners[start[:, None] + np.array([0, 1, 2])]
        quad = np.flatnonzero(size == 4)
        tris[first[quad] + 1] = corners[start[quad, None] + np.array([0, 2, 3])]
        return tris, first
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    if tris.size:
        mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3).astype(np.int64), None


def body_from_arrays(verts, tris, name: str = "", like=None, source=None) -> core_body.Body:
    """A Body with a BVH query from world-space arrays (``like``: see :class:`~.core.body.Body`;
    ``source``: (object, depsgraph, matrix_world, first triangle of each polygon) of an object
    whose evaluated mesh has exactly these triangles, to let Blender build the tree from it; not
    taken when ``like``'s query switched to a world tree: that frame asked enough to need one)."""
    verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(tris) == 0:
        return core_body.Body(verts, tris, name=name)
    body = core_body.Body(verts, tris, name=name, like=like)
    step = 4.0 * body.eps
    if like is not None and getattr(like.query, "switched", False):
        source = None
    query = same = None
    if (like is not None and isinstance(like.query, BVHQuery)
            and (like.tris is body.tris or np.array_equal(like.tris, body.tris))):
        same = like.query
        # moved as a whole (a proxy on a bone): the tree it had, within a quarter of its "on the
        # surface" distance of it (the tree's float32 already costs more)
        query = same.moved(verts, step, 0.25 * body.eps)
    if query is None and source is not None:
        query = BVHQuery.from_object(*source, verts, tris, step=step)
    if query is None:  # replaces the numpy reference
        query = BVHQuery(verts, tris, step=step, like=same)
    body.query = query
    if body.closed:
        body.grid  # built here, with the body, once per frame
    return body


def bodies_from(source, depsgraph, exclude=(), split: bool = True, close_holes: bool = True) -> list:
    """Bodies of an object, a collection or an iterable of them (see the module docstring;
    ``close_holes``: close a part's small holes)."""
    global _in_use
    _in_use = set()
    try:
        return _bodies_from(source, depsgraph, exclude, split, close_holes)
    finally:
        _trim(_in_use)
        _in_use = None


def _bodies_from(source, depsgraph, exclude, split, close_holes):
    bodies = []
    skip = {o.name for o in exclude if o is not None}
    for obj in _objects(source):
        if obj.name in skip:
            continue
        if unevaluated(obj, depsgraph):
            raise NotEvaluated(obj.name)
        if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
            for name, inst, matrix in _instances(obj, depsgraph, skip):
                verts, tris, _ = object_triangles(inst, depsgraph, matrix)
                if len(tris):
                    bodies.extend(bodies_from_arrays(name, verts, tris, split, close_holes=close_holes,
                                                     rest=_rest(inst, verts, tris)))
            continue
        verts, tris, tree = object_triangles(obj, depsgraph)
        if len(tris) == 0:
            _cache.pop(obj.name, None)
            continue
        bodies.extend(bodies_from_arrays(obj.name, verts, tris, split, None if tree is None else (obj, depsgraph, *tree),
                                         close_holes, _rest(obj, verts, tris)))
    return bodies


def _rest(obj, verts, tris):
    """A function giving the object's mesh as modelled (object space, before modifiers, shape
    keys and armature) when it has these triangles, else None: the holes a deforming body's caps
    close are decided on it, the same whichever frame a bake or a farm chunk starts on."""
    def rest():
        mesh = obj.data
        if obj.type != "MESH" or len(mesh.vertices) != len(verts):
            return None
        if read_polygons(mesh)[2].max(initial=0) > 4:  # n-gons: their split would be computed on the data
            return None
        own, _ = _triangles(mesh)
        own = own[(own[:, 0] != own[:, 1]) & (own[:, 1] != own[:, 2]) & (own[:, 2] != own[:, 0])]
        if own.shape != tris.shape or not (np.array_equal(own, tris) or np.array_equal(own[:, [0, 2, 1]], tris)):
            return None
        return read_positions(mesh).astype(np.float64)
    return rest


def _instances(obj, depsgraph, skip) -> list:
    """(cache name, evaluated object, world matrix) of the objects a collection instance (an
    empty instancing a collection: a character linked into a shot) places, where it places them:
    its collection's objects stand elsewhere (the library's place)."""
    out = []
    for inst in depsgraph.object_instances:
        parent = inst.parent if inst.is_instance else None
        if parent is None or parent.original != obj or inst.object.original.name in skip:
            continue
        if inst.object.type in GEOMETRY_TYPES:
            out.append((f"{obj.name}/{inst.object.name}/{inst.persistent_id[0]}", inst.object.original,
                        np.array(inst.matrix_world, dtype=np.float64)))
    return out


class NotEvaluated(ValueError):
    """A body whose geometry needs evaluation that the depsgraph leaves out (its name)."""


#: Modifiers that leave an object's geometry as it is (a collider's Collision modifier).
KEEPING_MODIFIERS = {"COLLISION"}


def unevaluated(obj, depsgraph) -> bool:
    """Whether ``depsgraph`` leaves out ``obj``'s geometry (``evaluates_geometry``) while it needs
    evaluation: enabled modifiers (but Collision), shape keys, animation, drivers, a parent or
    constraints, or geometry that is no mesh. A still mesh out of the depsgraph (an object of no
    scene, a proxy kept in an excluded collection) is its mesh data where it stands."""
    render = depsgraph.mode == "RENDER"
    ad = obj.animation_data
    needs = (obj.type != "MESH" or obj.data.shape_keys is not None or obj.parent is not None
             or any((m.show_render if render else m.show_viewport) and m.type not in KEEPING_MODIFIERS
                    for m in obj.modifiers)
             or any(not c.mute for c in obj.constraints)
             or (ad is not None and (ad.action is not None or len(ad.drivers) > 0 or len(ad.nla_tracks) > 0)))
    return needs and not evaluates_geometry(obj, depsgraph)  # (the cheap test first: it runs every frame)


def evaluates_geometry(obj, depsgraph) -> bool:
    """Whether ``depsgraph`` evaluates ``obj``'s geometry: the object not disabled in its mode
    (viewports or renders), in a collection of its view layer that is neither excluded nor
    disabled there (the eye does not count: hidden objects are evaluated). ``is_evaluated`` does
    not tell: an object a stack points at (its body) is in the depsgraph all the same, but
    without its modifiers, armature or animation."""
    render = depsgraph.mode == "RENDER"
    if obj.hide_render if render else obj.hide_viewport:
        return False
    if not render and obj.visible_get(view_layer=depsgraph.view_layer):  # shown: evaluated
        return True

    def holds(lc):
        c = lc.collection
        if lc.exclude or (c.hide_render if render else c.hide_viewport):
            return False
        return obj.name in c.objects or any(holds(child) for child in lc.children)

    return holds(depsgraph.view_layer.layer_collection)


def clear_cache():
    _cache.clear()


class _Entry:
    def __init__(self, tri_key, vert_key, parts, bodies):
        self.tri_key, self.vert_key, self.parts, self.bodies = tri_key, vert_key, parts, bodies


def bodies_from_arrays(name, verts, tris, split: bool = True, source=None, close_holes: bool = True,
                       rest=None) -> list:
    """The bodies of one object's world-space triangles (verts (N, 3), tris (M, 3)) as
    ``bodies_from`` makes them: split into parts and cached under ``name`` (the same geometry as
    last time gives the same bodies; the same triangles reuse the edge tables and the split);
    ``source``: see ``body_from_arrays``; ``close_holes``: close each part's small holes (``core.holes``),
    decided on the vertices ``rest()`` gives (None: on these)."""
    # the vertices are rounded to float32, as the BVH tree holds them: both see the same surface
    verts = verts.astype(np.float32)
    tri_key = (split, close_holes, tris.shape, zlib.crc32(tris.tobytes()))
    vert_key = (verts.shape, zlib.crc32(verts.tobytes()))
    entry = _cache.get(name)
    if entry is not None and entry.tri_key == tri_key and entry.vert_key == vert_key:
        _cache.move_to_end(name)
        if _in_use is not None:
            _in_use.add(name)
        return entry.bodies
    verts = verts.astype(np.float64)
    if entry is not None and entry.tri_key == tri_key:
        parts, like = entry.parts, entry.bodies
    else:
        wound = consistent_winding(tris)  # faces flipped against the rest turned back (core.orient)
        turned = None if wound is None else (wound != tris).any(axis=1)
        tris = tris if wound is None else wound
        welded = shape = None
        if close_holes:
            welded, shape = weld_seams(verts, tris), rest() if rest is not None else None
            shape = verts if shape is None else shape
        parts, like = _split(verts, tris if welded is None else welded, split, shape, turned), []
    bodies = []
    for k, (used, local, caps, faces_turned) in enumerate(parts):
        label = name if len(parts) == 1 else f"{name}[{k}]"
        prev = like[k] if k < len(like) else None
        part = verts if used is None else verts[used]
        if caps is not None:
            part, local = caps.verts(part), caps.tris
        body = body_from_arrays(part, local, name=label, like=prev,
                                source=source if used is None and caps is None else None)  # the object's triangles
        body.holes_closed = 0 if caps is None else caps.holes
        body.faces_turned = faces_turned
        bodies.append(body)
    _cache[name] = _Entry(tri_key, vert_key, parts, bodies)
    _cache.move_to_end(name)
    if _in_use is None:
        _trim(())
    else:
        _in_use.add(name)
    return bodies


def _trim(keep) -> None:
    """Drop the least recently used entries beyond ``CACHE_SIZE``, but none of ``keep``."""
    for name in list(_cache):
        if len(_cache) <= CACHE_SIZE:
            return
        if name not in keep:
            del _cache[name]


def _split(verts, tris, split, shape, turned=None):
    """Parts as (vertex indices or None for all, triangles in part indices, the caps of its small
    holes or None, decided on the vertices ``shape``; None: no caps, how many of its triangles
    ``turned`` (T,) bool marks): made once for these triangles, kept while they stay."""
    parts = split_components(verts, tris, return_indices=True) if split else [(None, tris)]
    part_of = np.zeros(len(verts), dtype=np.int64)
    for k, (used, _) in enumerate(parts):
        if used is not None:
            part_of[used] = k
    count = (np.zeros(len(parts), dtype=np.int64) if turned is None else
             np.bincount(part_of[tris[turned, 0]], minlength=len(parts)))
    return [(used, local, None if shape is None else close_small_holes(shape if used is None else shape[used], local),
             int(c)) for (used, local), c in zip(parts, count)]


def _objects(source):
    if source is None:
        return []
    if isinstance(source, bpy.types.Collection):
        return list(source.all_objects)
    if isinstance(source, bpy.types.Object):
        return [source]
    out, seen = [], set()
    for item in source:
        for obj in _objects(item):
            if obj.name not in seen:
                seen.add(obj.name)
                out.append(obj)
    return out
