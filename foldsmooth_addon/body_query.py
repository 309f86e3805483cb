"""Collision bodies from Blender objects: evaluated world-space triangles and a BVH query.

``bodies_from(source, depsgraph)`` turns one object, a collection (with its child collections)
or a list of them into a list of :class:`~.core.body.Body`, one per connected part of each
object (overlapping parts of one object are then handled as a union, like separate objects):

- the evaluated geometry of this frame (``evaluated_get(depsgraph).to_mesh()``: modifiers,
  shape keys, armatures; mesh, curve, surface, metaball and text objects), in world space through
  ``matrix_world`` (location, rotation, scale; a mirroring scale flips the triangles back);
- triangles from ``loop_triangles`` with ``foreach_get``; triangles with a repeated corner dropped;
- a :class:`BVHQuery` on ``mathutils.bvhtree.BVHTree.FromPolygons``.

Bodies are cached per object name: the same world-space geometry as last time (a static or
paused body) reuses its bodies and BVH trees; the same triangles with moved vertices (a
deforming body) reuse the edge tables and the split into parts. ``clear_cache()`` empties it.

Objects without faces (vertices or edges only), instancers, cameras, lights and other objects
without geometry give no body: a collision layer whose source gives none resolves nothing.
"""

from __future__ import annotations

import gc
import zlib
from collections import OrderedDict
from contextlib import contextmanager

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .core import body as core_body
from .core.triangles import split_components
from .mesh_io import read_polygons, read_positions

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
#: Most ray crossings counted per ray (a guard against a ray stuck on coplanar triangles).
MAX_RAY_HITS = 4096
#: Objects whose bodies are kept between frames.
CACHE_SIZE = 16
_cache: "OrderedDict[str, _Entry]" = OrderedDict()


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
    """The :class:`~.core.body.BodyQuery` of a body, on Blender's BVH tree (float32 inside)."""

    def __init__(self, verts: np.ndarray, tris: np.ndarray, step: float = 1e-6):
        v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
        with _no_gc():
            self.tree = BVHTree.FromPolygons(list(zip(*v.T.tolist())), list(zip(*t.T.tolist())), all_triangles=True)
        self.step = float(step)  # how far a ray restarts past a hit

    def nearest_face(self, points: np.ndarray, max_dist: float) -> np.ndarray:
        find = self.tree.find_nearest
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        with _no_gc():
            pts = zip(*pts.T.tolist())  # tuples made one at a time, not a list per point
            if np.isfinite(max_dist):
                d = float(max_dist)
                faces = [find(p, d)[2] for p in pts]
            else:
                faces = [find(p)[2] for p in pts]
        out = np.array(faces, dtype=np.float64)  # None (nothing within max_dist) -> nan
        return np.where(np.isnan(out), -1, out).astype(np.int64)

    def ray_count(self, points: np.ndarray, direction) -> np.ndarray:
        cast = self.tree.ray_cast
        d = Vector(tuple(float(c) for c in direction)).normalized()
        advance = d * self.step
        counts = np.zeros(len(points), dtype=np.int64)
        for i, p in enumerate(np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist()):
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


def object_triangles(obj, depsgraph):
    """World-space (verts (N, 3) float64, tris (T, 3) int64) of an object's evaluated geometry."""
    if obj.type not in GEOMETRY_TYPES:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    eval_obj = obj.evaluated_get(depsgraph)
    mesh = eval_obj.to_mesh()
    try:
        co = read_positions(mesh)
        tris = _triangles(mesh)
        matrix = np.array(eval_obj.matrix_world, dtype=np.float64)
    finally:
        eval_obj.to_mesh_clear()
    verts = co.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])]
    if np.linalg.det(matrix[:3, :3]) < 0:
        tris = tris[:, [0, 2, 1]]
    return verts, tris


def _triangles(mesh) -> np.ndarray:
    """The mesh's triangles (T, 3) int64 as Blender splits its polygons (``loop_triangles``).

    Triangles and quads are split in numpy, as Blender does (a quad 0123 into 012 and 023), which
    is several times faster than reading ``loop_triangles``; n-gons take Blender's own split.
    """
    _, start, size, corners = read_polygons(mesh)
    if size.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if size.min() >= 3 and size.max() <= 4:
        corners = corners.astype(np.int64)
        start = start.astype(np.int64)
        count = size.astype(np.int64) - 2
        first = np.cumsum(count) - count
        tris = np.empty((int(count.sum()), 3), dtype=np.int64)
        tris[first] = corners[start[:, None] + np.array([0, 1, 2])]
        quad = np.flatnonzero(size == 4)
        tris[first[quad] + 1] = corners[start[quad, None] + np.array([0, 2, 3])]
        return tris
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    if tris.size:
        mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3).astype(np.int64)


def body_from_arrays(verts, tris, name: str = "", like=None) -> core_body.Body:
    """A Body with a BVH query from world-space arrays (``like``: see :class:`~.core.body.Body`)."""
    verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(tris) == 0:
        return core_body.Body(verts, tris, name=name)
    body = core_body.Body(verts, tris, name=name, like=like)
    body.query = BVHQuery(verts, tris, step=4.0 * body.eps)  # replaces the numpy reference query
    if body.closed:
        body.grid  # built here, with the body, once per frame
    return body


def bodies_from(source, depsgraph, exclude=(), split: bool = True) -> list:
    """Bodies of an object, a collection or an iterable of them (see the module docstring)."""
    bodies = []
    skip = {o.name for o in exclude if o is not None}
    for obj in _objects(source):
        if obj.name in skip:
            continue
        verts, tris = object_triangles(obj, depsgraph)
        if len(tris) == 0:
            _cache.pop(obj.name, None)
            continue
        bodies.extend(_bodies_of(obj.name, verts, tris, split))
    return bodies


def clear_cache():
    _cache.clear()


class _Entry:
    def __init__(self, tri_key, vert_key, parts, bodies):
        self.tri_key, self.vert_key, self.parts, self.bodies = tri_key, vert_key, parts, bodies


def _bodies_of(name, verts, tris, split):
    # the vertices are rounded to float32, as the BVH tree holds them: both see the same surface
    verts = verts.astype(np.float32)
    tri_key = (split, tris.shape, zlib.crc32(tris.tobytes()))
    vert_key = (verts.shape, zlib.crc32(verts.tobytes()))
    entry = _cache.get(name)
    if entry is not None and entry.tri_key == tri_key and entry.vert_key == vert_key:
        _cache.move_to_end(name)
        return entry.bodies
    verts = verts.astype(np.float64)
    if entry is not None and entry.tri_key == tri_key:
        parts, like = entry.parts, entry.bodies
    else:
        parts, like = _split(verts, tris, split), []
    bodies = []
    for k, (used, local) in enumerate(parts):
        label = name if len(parts) == 1 else f"{name}[{k}]"
        prev = like[k] if k < len(like) else None
        bodies.append(body_from_arrays(verts if used is None else verts[used], local, name=label, like=prev))
    _cache[name] = _Entry(tri_key, vert_key, parts, bodies)
    _cache.move_to_end(name)
    while len(_cache) > CACHE_SIZE:
        _cache.popitem(last=False)
    return bodies


def _split(verts, tris, split):
    """Parts as (vertex indices or None for all, triangles in part indices)."""
    if not split:
        return [(None, tris)]
    return split_components(verts, tris, return_indices=True)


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
