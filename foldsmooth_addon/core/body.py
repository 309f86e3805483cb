"""Collision bodies in world space: triangles, pseudo-normals and a robust inside test.

numpy only. A :class:`Body` is one triangle mesh in world space plus a *query*: an object with a
small interface that finds the nearest triangle (the Blender side builds it on
``mathutils.bvhtree.BVHTree``; :class:`BruteForceQuery` is a numpy reference for small meshes)::

    query.nearest_face(points (N, 3) float64, max_dist: float) -> (N,) int64
        index of the triangle nearest to each point, -1 where none lies within max_dist
    query.ray_count(points (N, 3) float64, direction (3,) float64) -> (N,) int64    [optional]
        number of surface crossings on the ray from each point (parity fallback; without it a
        numpy count over all triangles is used)

Only the triangle index crosses the interface: the nearest point, its distance, its *feature*
(vertex, edge or face interior, from Ericson's Voronoi regions of that triangle) and the sign are
computed here in float64, so the query stays thin and its float32 precision does not leak into
the sign. Several bodies are a list of bodies; a vertex is inside the union.

Inside test (``Body.classify``)
-------------------------------
*Closed* bodies (every edge has exactly two triangles, using it in opposite directions):

1. **Far from the surface — column grid.** The body's box is cut into cubic cells of size ``h``;
   a cell is *marked* if a triangle's bounding box touches it, so an unmarked cell holds no
   surface. Vertical lines (one per column of cells, at a jittered point of the column) are
   intersected with every triangle once per body; the signed crossings above a height give the
   winding number there. A point in an unmarked cell has the winding number of its column at its
   own height (the horizontal segment between them stays in the empty cell): exact, no query.
2. **Near the surface — nearest feature.** The query finds the nearest triangle within
   ``1.25 h``; the sign of ``(p - q) · N`` decides, with ``q`` the nearest point and ``N`` the
   angle-weighted pseudo-normal of its feature (Bærentzen & Aanæs 2005: exact for the true
   nearest point of a closed, consistently oriented manifold, unlike the face normal near edges
   and corners). No triangle within ``1.25 h``: the ball of that radius is empty, so the point
   has the sign of the column line through its cell, at its height.
3. **Unsure** — the point lies on the surface (distance below ``eps``), or ``(p - q) / |p - q|``
   is nearly perpendicular to ``N`` (|cos| < 0.05: thin parts, near-ties of the float32 query):
   parity of ray crossings, majority of three fixed directions.

A point given more than once (bit for bit) is answered once for all its copies, and a body keeps
the answers it found by query for cloth vertices (points with float32 coordinates; up to
``MEMO_SIZE``): the final pass, its edge traces and :func:`.penetration.measure` ask about the
same output positions, and a static body is asked about vertices that have not moved since the
last frame. A kept answer is given only to the same coordinates, bit for bit: it is the answer
this test gives there. A column whose signed crossings do not sum to zero (a line through an
edge, a stray hole) is not trusted: its points take the nearest-feature path without a distance
limit. Bodies with
negative volume (inward normals) are flipped. Overlapping closed parts inside one body are fine
for step 1 (winding ≠ 0) but break step 2 in the overlap: split them with
:func:`.triangles.split_components` into separate bodies (``body_query`` does).

*Open or non-manifold* bodies (boundary edges, edges with three or more triangles, inconsistent
orientation) have no inside in the strict sense. Fallback, documented: they are one-sided
shells — a point is inside when it lies *behind* its nearest feature (against the pseudo-normal)
and no farther than ``open_depth`` from it: the slab of that depth behind the surface. Beyond
``open_depth`` a point is outside, and so is a point whose nearest feature is a boundary edge
or corner (beside the slab, e.g. below an open hem or off a floor's edge: the wedge behind a
boundary edge's one face held cloth hanging straight down from an open rim, and what a
rounding put on either side of that face's plane popped by up to ``open_depth``). An inside
point near a boundary edge goes out past it where that is nearer than through the surface
(``rim_exits``: across the slab's side wall), so no push jumps from 0 to ``open_depth`` there.
Bodies without triangles contain nothing. Never NaN: zero normals (degenerate triangles) give
an unsure sign, decided by ray parity on closed bodies and "outside" on open ones.

Certificates. Every exact answer also returns a radius ``r`` such that the answer holds for any
point within ``r`` of the queried one (the distance to the surface is 1-Lipschitz): the
collision resolver reuses answers between iterations without weakening its guarantee. Empty
cells count the levels of empty cells around them, so far points get large radii. An open body
certifies only points farther than ``open_depth`` from it, but a planar one (a floor, a table
top: ``plane``) answers every point in front of its plane, or deeper than its slab, from the
plane alone, within its distance to the plane (or to the slab's floor), without a query.

API: ``Body(verts, tris, query=None, name="", like=None)``; ``classify(points, open_depth=0,
need_nearest=True, near=False) -> Classification`` (inside, radius, face, nearest, normal, depth, dist,
margin, queried); ``classify_far(points)`` (the grid part alone); ``nearest(points, max_dist)``;
``nearest_on(points, faces)``; ``in_box(points)``; of open bodies ``open_sides(points, open_depth)``
(behind, in front or neither); ``flipped()`` and ``from_behind()`` (the same, named apart). Triangle geometry (nearest points, the numpy
reference query, ray crossings, ``split_components``) is in :mod:`.triangles`, the column grid in
:mod:`.body_grid`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .body_grid import ColumnGrid
from .geometry import cross_t
from .triangles import (FEATURE_EDGE, FEATURE_VERTEX, REGION_KIND, REGION_LOCAL, BruteForceQuery, _cross, _dot, _norm,
                        _unit, closest_point_on_triangles, ray_count_numpy)

#: |cos| below which the pseudo-normal sign is not trusted and ray parity decides.
UNSURE_COS = 0.05
#: A triangle of a closed body whose height is under this fraction of its longest edge is a
#: sliver: the pseudo-normals of its corners, edges and face are not trusted (zero: ray parity
#: decides). Beside a sliver two edges nearly coincide, and which of them is nearest to a point
#: is beyond the query's float32: taking the other's pseudo-normal flipped the sign (a cape's
#: armature body, a triangle 26 nm high on 5 cm edges: a vertex 40 mm outside taken as 40 mm
#: inside and pushed 20-50 mm out).
SLIVER = 1e-3
#: Edges whose two triangles' normals differ by more than 30 degrees are sharp.
SHARP_COS = np.cos(np.radians(30.0))
#: Ray directions of the parity fallback (fixed, far from axes and from each other).
RAY_DIRECTIONS = np.array(
    [[0.26726124, 0.53452248, 0.80178373], [-0.70710678, 0.31622777, -0.63245553], [0.57735027, -0.78446454, 0.22645541]]
)
RAY_DIRECTIONS = RAY_DIRECTIONS / np.linalg.norm(RAY_DIRECTIONS, axis=1, keepdims=True)
#: Query limit near the surface, in grid cells (≥ the farthest column point of a cell, 0.96 h).
NEAR_LIMIT_CELLS = 1.25
#: Points per numpy step of ``Body.rim_exits`` (each against the boundary walls near the batch).
RIM_BATCH = 256
#: Query answers a body keeps for points given again bit for bit (see ``_Memo``; 152 bytes each with their index);
#: past this many, the older half is dropped.
MEMO_SIZE = 1 << 16
#: Rows per bucket of the memo's hash table.
MEMO_BUCKET = 8
#: The name of ``Body.from_behind``: the body's own, and this.
BEHIND_SUFFIX = " (from behind)"


@runtime_checkable
class BodyQuery(Protocol):
    """What the collision code needs from a spatial index over a body's triangles."""

    def nearest_face(self, points: np.ndarray, max_dist) -> np.ndarray:
        """Index of the nearest triangle per point (N,) int64; -1 where none within ``max_dist``
        (one limit, or one per point (N,): a tight limit makes a tree's search quicker)."""
        ...


@dataclass
class Classification:
    """Exact inside answers for a set of points (see :meth:`Body.classify`)."""

    inside: np.ndarray  # (M,) bool
    radius: np.ndarray  # (M,) float64, the answer holds within this distance (0: not reusable)
    face: np.ndarray  # (M,) int64, nearest triangle where known (always for inside points), else -1
    nearest: np.ndarray  # (M, 3) float64, nearest surface point where face >= 0
    normal: np.ndarray  # (M, 3) float64, unit outward push direction where face >= 0
    depth: np.ndarray  # (M,) float64, distance to the surface for inside points, else 0
    dist: np.ndarray  # (M,) float64, distance to ``nearest`` where face >= 0, else inf
    margin: np.ndarray  # (M,) float64, distance of ``nearest`` from the edges of its triangle (0: on one)
    queried: int = 0  # points sent to the query (for statistics)


class Body:
    """One collision body: world-space triangles, pseudo-normals and the inside test.

    ``verts`` (N, 3) and ``tris`` (T, 3) describe the mesh the ``query`` was built from (its face
    indices refer to ``tris``). ``query=None`` uses :class:`BruteForceQuery` (small meshes only).
    ``like``: a body with the same triangles (a deforming body on another frame), whose edge
    tables are reused.
    """

    def __init__(self, verts, tris, query=None, name: str = "", like: "Body | None" = None):
        self.name = name
        self.verts = np.ascontiguousarray(verts, dtype=np.float64).reshape(-1, 3)
        self.tris = np.ascontiguousarray(tris, dtype=np.int64).reshape(-1, 3)
        if self.tris.size and (self.tris.min() < 0 or self.tris.max() >= len(self.verts)):
            raise ValueError(f"body {name!r}: triangle refers to a vertex outside 0..{len(self.verts) - 1}")
        if not np.isfinite(self.verts).all():
            raise ValueError(f"body {name!r}: vertex positions contain NaN or infinite values")
        self.query = query if query is not None else (BruteForceQuery(self.verts, self.tris) if self.n_tris else None)
        self._grid = None
        self._flipped = self._behind = None
        self._rim_cells = None  # see near_rim
        #: (a point, the unit normal) of an open body whose triangles all lie in one plane, facing
        #: one way (a floor, a table top); None otherwise
        self.plane = None
        #: holes of the mesh the body was made from that caps close (``holes.close_small_holes``)
        self.holes_closed = 0
        #: triangles of the mesh the body was made from wound against the rest, turned (``orient``)
        self.faces_turned = 0
        self._memo = _Memo()
        if self.n_tris == 0:
            self.closed = False
            self.lo = self.hi = np.zeros(3)
            self.diag = 0.0
            self.eps = 0.0
            self.mean_edge = 0.0
            return
        used = np.zeros(len(self.verts), dtype=bool)
        used[self.tris.ravel()] = True
        used = self.verts[used]
        self.lo, self.hi = used.min(axis=0), used.max(axis=0)
        self.diag = float(np.linalg.norm(self.hi - self.lo))
        scale = float(np.abs(np.concatenate([self.lo, self.hi])).max()) + self.diag
        #: Distances below eps are "on the surface"; certificates are shortened by it (float32 query).
        self.eps = max(8.0 * float(np.finfo(np.float32).eps) * scale, 1e-12)
        if like is not None and (like.tris is self.tris or (like.tris.shape == self.tris.shape
                                                            and np.array_equal(like.tris, self.tris))):
            for key in ("tri_edges", "edge_face_count", "n_edges", "edge_faces", "face_ring", "closed", "manifold"):
                setattr(self, key, getattr(like, key))
        else:
            self._topology()
        self._normals()
        if not self.closed:
            n, o = self.face_normals[0], self.verts[self.tris[0, 0]]
            if (self.face_normals @ n > 1.0 - 1e-9).all() and (np.abs((self.verts - o) @ n) <= self.eps).all():
                self.plane = (o, n)

    def flipped(self) -> "Body":
        """The same triangles wound the other way (normals reversed), on the same query (it
        answers triangle indices, which do not change); made once per body (a static body is
        the same object from frame to frame)."""
        if self._flipped is None:
            self._flipped = Body(self.verts, self.tris[:, [0, 2, 1]], query=self.query, name=self.name)
        return self._flipped

    def near_rim(self, points, reach: float) -> np.ndarray:
        """Of an open body, a mask of the points (M, 3) that may lie within ``reach`` of a boundary
        edge: every such point, and some up to ``5.5 * reach`` away (a hash of points along
        the edges, in cells of 1.5 × reach, grown by a cell; made once per body and reach)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self._walls is None or len(p) == 0 or reach <= 0:
            return np.zeros(len(p), dtype=bool)
        if self._rim_cells is None or self._rim_cells[0] != reach:
            a, d = self._walls[0], self._walls[1]
            step = 0.5 * reach  # every point of an edge is within reach / 4 of a sample
            count = np.maximum(np.ceil(np.sqrt(self._walls[2]) / step).astype(np.int64), 1) + 1
            t = np.concatenate([np.linspace(0.0, 1.0, c) for c in count])
            at = np.repeat(np.arange(len(a)), count)
            cell = 1.5 * reach  # a point within reach of an edge: within 1.25 reach of a sample, in a neighbouring cell
            c = np.unique(np.floor((a[at] + t[:, None] * d[at]) / cell).astype(np.int64), axis=0)
            keys = np.unique(_cell_keys((c[:, None, :] + _NEIGHBOUR_CELLS[None]).reshape(-1, 3)))
            self._rim_cells = (reach, cell, keys)
        _, cell, keys = self._rim_cells
        k = _cell_keys(np.floor(p / cell).astype(np.int64))
        return keys[np.minimum(np.searchsorted(keys, k), keys.size - 1)] == k

    def from_behind(self) -> "Body":
        """``flipped`` under a name of its own (``BEHIND_SUFFIX``): the body as the cloth behind it
        meets it (``collision.kept_behind``), beside the body itself."""
        if self._behind is None:
            self._behind = Body(self.verts, self.tris[:, [0, 2, 1]], query=self.query, name=self.name + BEHIND_SUFFIX,
                                like=self._flipped)  # its tables, where face_the_cloth made it
        return self._behind

    @property
    def n_tris(self) -> int:
        return int(self.tris.shape[0])

    @property
    def empty(self) -> bool:
        return self.n_tris == 0

    # -- construction -----------------------------------------------------------------------

    def _topology(self):
        t, n = self.tris, len(self.verts)
        src = t.ravel()
        dst = t[:, [1, 2, 0]].ravel()
        undirected = np.minimum(src, dst) * n + np.maximum(src, dst)
        order = np.argsort(undirected, kind="stable")
        key = undirected[order]
        first = np.concatenate([[True], key[1:] != key[:-1]])
        edge_sorted = np.cumsum(first) - 1
        inverse = np.empty_like(edge_sorted)
        inverse[order] = edge_sorted
        starts = first.nonzero()[0]
        counts = np.diff(np.append(starts, key.size))
        self.n_edges = starts.size
        self.tri_edges = inverse.reshape(-1, 3)  # edge k of a triangle joins its corners k and k+1
        self.edge_face_count = counts
        #: the (first two) triangles of each edge, -1 where it has one
        self.edge_faces = np.full((self.n_edges, 2), -1, dtype=np.int64)
        self.edge_faces[:, 0] = order[starts] // 3
        two = counts >= 2
        self.edge_faces[two, 1] = order[starts[two] + 1] // 3
        ef = self.edge_faces[self.tri_edges]  # (T, 3, 2): the triangles of each triangle's edges
        own = np.arange(len(t))[:, None]
        #: each triangle and the three across its edges (-1 where an edge has no other: open bodies)
        self.face_ring = np.concatenate([own, np.where(ef[:, :, 0] == own, ef[:, :, 1], ef[:, :, 0])], axis=1)
        # consistently oriented: an edge with two triangles is used once in each direction
        forward = np.bincount(inverse, weights=(src < dst), minlength=self.n_edges)
        consistent = (counts != 2) | (forward == 1)
        self.closed = bool((counts == 2).all() and consistent.all())
        self.manifold = bool((counts <= 2).all() and consistent.all())

    def _normals(self):
        """Face, angle-weighted vertex and edge pseudo-normals, and sharp edges; computed on
        (3, T) arrays (each component contiguous), stored as rows."""
        t = self.tris
        vt = np.ascontiguousarray(self.verts.T)
        a, b, c = self.corners = tuple(vt.take(t[:, k], axis=1) for k in range(3))
        e0, e1, e2 = b - a, c - b, a - c
        raw = cross_t(e0, c - a)
        area2 = np.sqrt(np.einsum("ij,ij->j", raw, raw))
        fn = raw * np.where(area2 > 0, 1.0 / np.where(area2 > 0, area2, 1.0), 0.0)
        sliver = None
        if self.closed:
            longest2 = np.maximum(np.maximum(np.einsum("ij,ij->j", e0, e0), np.einsum("ij,ij->j", e1, e1)),
                                  np.einsum("ij,ij->j", e2, e2))
            sliver = area2 < SLIVER * longest2  # height = area2 / longest edge
            fn[:, sliver] = 0.0
        self.mean_edge = float(np.sqrt(np.einsum("ij,ij->j", e0, e0)).mean())
        self.orientation = 1.0
        if self.closed and np.einsum("ij,ij->", a, raw) < 0:  # negative volume: inward normals
            self.orientation = -1.0
            fn = -fn
        self.face_normals = np.ascontiguousarray(fn.T)
        # angle-weighted vertex pseudo-normals (|e_i x e_j| is twice the area at every corner)
        ang = np.stack([np.arctan2(area2, -np.einsum("ij,ij->j", e0, e2)),
                        np.arctan2(area2, -np.einsum("ij,ij->j", e1, e0)),
                        np.arctan2(area2, -np.einsum("ij,ij->j", e2, e1))])  # (3 corners, T)
        corners = t.T.ravel()
        nv = len(self.verts)
        acc = np.empty((nv, 3))
        for d in range(3):
            acc[:, d] = np.bincount(corners, weights=(ang * fn[d]).ravel(), minlength=nv)
        self.vertex_normals = _unit(acc)
        # edge pseudo-normals: the sum of the incident face normals (one face on boundary edges)
        ef = self.edge_faces
        two = ef[:, 1] >= 0
        n0 = fn.take(ef[:, 0], axis=1)
        n1 = fn.take(ef[:, 1], axis=1)  # -1 (no second face) reads the last face: masked below
        n1[:, ~two] = 0.0
        if self.manifold:
            acc = (n0 + n1).T
        else:  # edges with three or more faces: every face counts
            acc = np.empty((self.n_edges, 3))
            edges = self.tri_edges.ravel()
            for d in range(3):
                acc[:, d] = np.bincount(edges, weights=np.repeat(fn[d], 3), minlength=self.n_edges)
        self.edge_normals = _unit(acc)
        if sliver is not None and sliver.any():
            self.vertex_normals[t[sliver].ravel()] = 0.0
            self.edge_normals[self.tri_edges[sliver].ravel()] = 0.0
        # sharp edges (and boundary edges) limit the tangent-plane shortcut of the resolver
        self.edge_sharp = ~two | (np.einsum("ij,ij->j", n0, n1) < SHARP_COS)
        self.any_sharp = bool(self.edge_sharp.any())
        bend = np.sqrt(np.maximum(np.einsum("ij,ij->j", *(cross_t(n0, n1),) * 2), 0.0))
        bend[self.edge_sharp] = 0.0  # sharp and boundary edges: interior_margin
        #: per triangle and edge (k: corners k, k + 1), the sine of the angle to the triangle across
        #: it (0 at sharp and boundary edges): how fast the surface leaves the triangle's plane there
        self.edge_bend = bend[self.tri_edges]
        self.face_bend = self.edge_bend.max(axis=1)  # the most over its edges: plane_reach >= tolerance / it
        self.border_edge = self.edge_face_count == 1
        self.border_vertex = np.zeros(nv, dtype=bool)
        ends = self.border_edge[self.tri_edges]  # (T, 3): edge k joins corners k and k + 1
        self.border_vertex[t[ends]] = True
        self.border_vertex[t[:, [1, 2, 0]][ends]] = True
        self._walls = self._side_walls(ends) if ends.any() else None

    def _side_walls(self, ends):
        """The slab's side walls, one per boundary edge (see ``rim_exits``): (corner a, edge b - a,
        its squared length, the face's normal, the unit in-plane direction from the edge into the face)."""
        f, k = ends.nonzero()
        t = self.tris[f]
        rows = np.arange(f.size)
        a, b, c = (self.verts[t[rows, (k + j) % 3]] for j in range(3))
        d = b - a
        n = self.face_normals[f]
        u = _unit(_cross(n, d))
        u *= np.where(_dot(c - a, u) < 0, -1.0, 1.0)[:, None]
        len2 = _dot(d, d)
        ok = (len2 > 0) & (_norm(u) > 0) & (_norm(n) > 0)
        return a[ok], d[ok], len2[ok], n[ok], u[ok]

    def rim_exits(self, points, depth, open_depth):
        """Ways out of an open body past its boundary, for points inside its slab: (distance,
        outward unit direction) of the nearest one shorter than ``depth`` (inf where none).

        A point behind a face near a boundary edge, within open_depth of that face and beside the
        edge along it, leaves the slab across the wall standing on the edge (the plane through the
        edge along the face's normal), where its nearest feature becomes the edge: a point under an
        open rim goes out past the rim, not up through the surface, so the way out shortens to 0 at
        the wall, as through the surface at the surface (no pop between a point just inside the
        wall, pushed by its depth, and one just outside it, not pushed)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.full(len(p), np.inf)
        way = np.zeros((len(p), 3))
        if self._walls is None or len(self._walls[0]) == 0 or len(p) == 0:
            return best, way
        a, d, len2, n, u = self._walls
        e_lo, e_hi = np.minimum(a, a + d) - open_depth, np.maximum(a, a + d) + open_depth
        # points in spatial order, a batch at a time against the walls near the batch's box (a
        # wall farther than open_depth from a point is no way out of it: w < depth <= open_depth)
        cell = max(4.0 * open_depth, 1e-12)
        key = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
        order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
        for lo in range(0, len(p), RIM_BATCH):
            rows = order[lo:lo + RIM_BATCH]
            q = p[rows]
            near = ((e_lo <= q.max(axis=0)) & (e_hi >= q.min(axis=0))).all(axis=1).nonzero()[0]
            if near.size == 0:
                continue
            rel = q[:, None, :] - a[near][None]  # (k, B, 3)
            along = np.einsum("kbj,bj->kb", rel, d[near]) / len2[near]
            w = np.einsum("kbj,bj->kb", rel, u[near])
            h = np.einsum("kbj,bj->kb", rel, n[near])
            ok = (along >= 0) & (along <= 1) & (w >= 0) & (h < 0) & (h >= -open_depth)
            w = np.where(ok, w, np.inf)
            j = w.argmin(axis=1)
            wk = w[np.arange(len(j)), j]
            take = wk < depth[rows]
            best[rows[take]] = wk[take]
            way[rows[take]] = -u[near[j[take]]]
        return best, way

    @property
    def grid(self):
        """The column grid of a closed body (built on first use)."""
        if self._grid is None and self.closed:
            self._grid = ColumnGrid(self)
        return self._grid

    @property
    def near_limit(self) -> float:
        """Query limit of the near-surface path of a closed body (in scene units)."""
        return NEAR_LIMIT_CELLS * self.grid.h if self.closed else 0.0

    # -- geometry ---------------------------------------------------------------------------

    def in_box(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Points inside the body's bounding box grown by ``margin`` (nothing can be inside outside it).
        Float32 points are compared in float32 with the bounds rounded inwards (``float32_bounds``):
        the same answers as in float64, quicker (best on a (3, N) array's transposed view)."""
        if self.empty:
            return np.zeros(len(points), dtype=bool)
        lo, hi = self.lo - margin, self.hi + margin
        p = points
        if p.dtype == np.float32:
            lo, hi = float32_bounds(lo, hi)
        m = (p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0])
        m &= (p[:, 1] >= lo[1]) & (p[:, 1] <= hi[1])
        m &= (p[:, 2] >= lo[2]) & (p[:, 2] <= hi[2])
        return m

    def nearest_on(self, points: np.ndarray, faces: np.ndarray, border: bool = False):
        """Nearest point on the given triangles: (q, distance, feature pseudo-normal) in float64;
        with ``border`` also whether that feature is a boundary edge or corner."""
        p = np.asarray(points, dtype=np.float64)
        t = self.tris[faces]
        corners = self.verts[t]  # one gather for the three corners
        q, region = closest_point_on_triangles(p, corners[:, 0], corners[:, 1], corners[:, 2])
        normal = self.face_normals.take(faces, axis=0)  # a new array
        on_border = np.zeros(len(p), dtype=bool)
        if region.any():  # nearest points on edges or corners take their pseudo-normals
            kind = REGION_KIND[region]
            local = REGION_LOCAL[region]
            e = (kind == FEATURE_EDGE).nonzero()[0]
            edge = self.tri_edges[faces[e], local[e]]
            normal[e] = self.edge_normals[edge]
            on_border[e] = self.border_edge[edge]
            vtx = (kind == FEATURE_VERTEX).nonzero()[0]
            if vtx.size:
                corner = t[vtx, local[vtx]]
                normal[vtx] = self.vertex_normals[corner]
                on_border[vtx] = self.border_vertex[corner]
        dist = _norm(p - q)
        return (q, dist, normal, on_border) if border else (q, dist, normal)

    def side(self, points, q, dist, normal):
        """Pseudo-normal sign: (behind the surface, sure) per point."""
        d = np.einsum("ij,ij->i", points - q, normal)
        sure = (dist > self.eps) & (np.abs(d) >= UNSURE_COS * dist)
        return d < 0, sure

    def ray_parity_inside(self, points: np.ndarray) -> np.ndarray:
        """Inside by ray parity, majority of three directions (closed bodies)."""
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        counter = getattr(self.query, "ray_count", None)
        votes = np.zeros(len(points), dtype=np.int64)
        for direction in RAY_DIRECTIONS:
            if counter is not None:
                n = np.asarray(counter(points, direction), dtype=np.int64)
            else:
                n = ray_count_numpy(self.verts, self.tris, points, direction)
            votes += n % 2
        return votes >= 2

    # -- the inside test ----------------------------------------------------------------------

    def classify(self, points, open_depth: float = 0.0, need_nearest: bool = True,
                 near: bool = False, remember: bool = True) -> Classification:
        """Exact inside answers (see the module docstring) for points (M, 3).

        Inside points always get their nearest surface point, push direction and depth when
        ``need_nearest``. ``open_depth`` is the one-sided depth of open bodies. ``near``: the
        caller knows that :meth:`classify_far` leaves every point unanswered (skips the grid test).
        ``remember``: keep the query answers for the points given again and look the points up
        among those kept (see ``_Memo``); off for points no later test will ask about and no earlier
        one kept (the iterations' moving cloth: the answers given are the same either way).
        """
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        m = len(p)
        res = Classification(
            inside=np.zeros(m, dtype=bool), radius=np.zeros(m), face=np.full(m, -1, dtype=np.int64),
            nearest=p.copy(), normal=np.zeros((m, 3)), depth=np.zeros(m), dist=np.full(m, np.inf),
            margin=np.zeros(m),
        )
        if m == 0 or self.empty:
            res.radius[:] = np.inf
            return res
        rim = None
        if self.closed:
            self._classify_closed(p, res, need_nearest, near, remember)
        else:
            rim = self._classify_open(p, res, float(open_depth))
        known = (res.face >= 0).nonzero()[0]
        if known.size and self.any_sharp:
            res.margin[known] = self.interior_margin(res.face[known], res.nearest[known])
        elif known.size:  # no sharp edge: a tangent plane holds everywhere (interior_margin's inf)
            res.margin[known] = np.inf
        if rim is not None:
            res.margin[rim] = 0.0  # a way out past the rim is no tangent plane
        return res

    def interior_margin(self, faces, q):
        """Distance from points q on triangles ``faces`` to the nearest sharp or boundary edge of
        their triangle (inf where it has none): how far its tangent plane stays a fair model. 0
        where q lies on an edge of its triangle: the triangles on either side of it are equally
        near, and which one a query returns depends on the order of the triangles."""
        if not self.any_sharp:
            return np.full(len(q), np.inf)
        d = self._edge_distances(faces, q)
        sharp = self.edge_sharp[self.tri_edges[faces]]
        out = np.where(sharp, d, np.inf).min(axis=1)
        out[(d <= self.eps).any(axis=1)] = 0.0
        return out

    def plane_reach(self, faces, q, tolerance: float):
        """How far from points q on triangles ``faces`` the surface stays within ``tolerance`` of
        their triangle's plane, as far as the triangles across its edges tell: beyond an edge at
        distance d with the angle a there, it departs by (s - d) sin a at distance s. At least
        ``tolerance / face_bend``."""
        bend = self.edge_bend[faces]
        slack = np.divide(tolerance, bend, out=np.full(bend.shape, np.inf), where=bend > 0)
        return (self._edge_distances(faces, q) + slack).min(axis=1)

    def _edge_distances(self, faces, q):
        """(M, 3): the distance from each point q to the line of each edge k (corners k, k + 1) of
        its triangle; 0 for an edge of no length."""
        a = self.verts[self.tris[faces]]  # (M, 3 corners, 3)
        e = a[:, [1, 2, 0]] - a
        r = q[:, None, :] - a
        c0 = r[..., 1] * e[..., 2] - r[..., 2] * e[..., 1]  # r x e, by components: np.cross is slower
        c1 = r[..., 2] * e[..., 0] - r[..., 0] * e[..., 2]
        c2 = r[..., 0] * e[..., 1] - r[..., 1] * e[..., 0]
        return np.sqrt((c0 * c0 + c1 * c1 + c2 * c2) / np.maximum(np.einsum("ikj,ikj->ik", e, e), 1e-300))

    def classify_far(self, points):
        """The grid part of the test alone (no query): (answered (M,) bool, inside, radius).

        Answers the points of a closed body that lie in an empty cell of a trusted column; other
        points (and every point of an open body) are left unanswered.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        far = np.zeros(len(p), dtype=bool)
        inside = np.zeros(len(p), dtype=bool)
        radius = np.zeros(len(p))
        if not self.closed or len(p) == 0:
            return far, inside, radius
        g = self.grid
        cell, col, ijk = g.cell_of(p)
        far = ~g.marked[cell] & g.col_ok[col]
        fi = far.nonzero()[0]
        if fi.size:
            pf = p[fi]
            inside[fi] = g.winding(pf, col[fi]) != 0
            radius[fi] = g.free_radius(pf, cell[fi], ijk[fi])
        return far, inside, radius

    def nearest(self, points, max_dist=np.inf):
        """Nearest surface point by the query: (face (-1: none within max_dist, one or one per
        point), q, distance, normal)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        face = np.asarray(self.query.nearest_face(p, max_dist), dtype=np.int64)
        q, dist, normal = p.copy(), np.full(len(p), np.inf), np.zeros((len(p), 3))
        hit = face >= 0
        if hit.any():
            q[hit], dist[hit], normal[hit] = self.nearest_on(p[hit], face[hit])
        return face, q, dist, normal

    def _classify_closed(self, p, res, need_nearest, all_near=False, remember=True):
        g = self.grid
        if all_near:
            deep = np.zeros(0, dtype=np.int64)
            near = np.arange(len(p))
        else:
            far, inside, radius = self.classify_far(p)
            fi = far.nonzero()[0]
            res.inside[fi] = inside[fi]
            res.radius[fi] = radius[fi]
            deep = fi[inside[fi]]  # inside, far from the surface: their nearest point comes below
            near = (~far).nonzero()[0]
        near, dup, src, keys = _distinct(p, near)  # a point given twice (an edge traced from a shared end) is asked once
        # only cloth vertices (float32 coordinates) are asked again: points between them never are
        pn = p[near]
        vertex = (pn.astype(np.float32) == pn).all(axis=1)
        if remember and vertex.any():
            known, rows = self._memo.find(pn[vertex], keys[vertex])
        else:
            known = np.zeros(0, dtype=bool)
        if known.any():  # asked before bit for bit (a vertex the final pass tested, measured again)
            hit = vertex.nonzero()[0][known]
            self._memo.fill(res, near[hit], rows[known])
            keep = np.ones(near.size, dtype=bool)
            keep[hit] = False
            near, keys, vertex, pn = near[keep], keys[keep], vertex[keep], pn[keep]
        if near.size:
            limit = self.near_limit
            face = np.asarray(self.query.nearest_face(pn, limit), dtype=np.int64)
            res.queried += near.size
            hit = face >= 0
            if hit.all():  # the usual case: no subsets to take
                self._nearest_and_sign(p, res, near, face, pn)
                miss = near[:0]
            else:
                self._nearest_and_sign(p, res, near[hit], face[hit], pn[hit])
                miss = near[~hit]
            if miss.size:  # no triangle within the limit: the ball is empty, the column line decides
                _, col, _ = g.cell_of(p[miss])
                ok = g.col_ok[col]
                mi = miss[ok]
                if mi.size:
                    res.inside[mi] = g.winding(p[mi], col[ok]) != 0
                    res.radius[mi] = limit - self.eps
                    deep = np.concatenate([deep, mi[res.inside[mi]]])
                unknown = miss[~ok]
                if unknown.size:
                    face = np.asarray(self.query.nearest_face(p[unknown], np.inf), dtype=np.int64)
                    res.queried += unknown.size
                    self._nearest_and_sign(p, res, unknown, face)
            if remember:
                keep = vertex & (res.face[near] >= 0)  # a nearest triangle: the whole answer is known
                if keep.all():
                    self._memo.add(pn, keys, res, near)
                else:
                    self._memo.add(pn[keep], keys[keep], res, near[keep])
        if need_nearest and deep.size:
            face = np.asarray(self.query.nearest_face(p[deep], np.inf), dtype=np.int64)
            res.queried += deep.size
            q, dist, normal = self.nearest_on(p[deep], face)
            self._store_inside(p, res, deep, face, q, dist, normal)
        if dup.size:
            for key in ("inside", "radius", "face", "nearest", "normal", "depth", "dist"):
                getattr(res, key)[dup] = getattr(res, key)[src]

    def _nearest_and_sign(self, p, res, idx, face, pi=None):
        """Answer rows ``idx`` of ``p`` (``pi``: those rows, when the caller has them) by their nearest triangles."""
        if idx.size == 0:
            return
        pi = p[idx] if pi is None else pi
        q, dist, normal = self.nearest_on(pi, face)
        behind, sure = self.side(pi, q, dist, normal)
        unsure = ~sure
        if unsure.any():
            behind[unsure] = self.ray_parity_inside(pi[unsure])
        res.inside[idx] = behind
        res.radius[idx] = np.maximum(dist - self.eps, 0.0)
        res.face[idx] = face
        res.nearest[idx] = q
        out = (pi - q) * np.where(behind, -1.0, 1.0)[:, None]
        res.normal[idx] = _push_direction(out, dist, normal, self.eps)
        res.depth[idx] = np.where(behind, dist, 0.0)
        res.dist[idx] = dist

    def _store_inside(self, p, res, idx, face, q, dist, normal):
        res.face[idx] = face
        res.nearest[idx] = q
        res.normal[idx] = _push_direction(q - p[idx], dist, normal, self.eps)
        res.depth[idx] = dist
        res.dist[idx] = dist

    def _classify_open(self, p, res, open_depth):
        # One-sided shell: behind the nearest feature and within open_depth. Answers are only
        # reusable (radius > 0) where the point is farther than open_depth from the surface, or,
        # on a plane, from the plane on its front or beyond the slab behind it: those answers need
        # no query (a 100k cloth resting on a floor: every vertex queried in every evaluation).
        ask = np.arange(len(p))
        if self.plane is not None:
            h = (p - self.plane[0]) @ self.plane[1]
            tau = 4.0 * self.eps
            front, deep = h >= tau, h < -open_depth - tau
            sure = (front | deep).nonzero()[0]
            res.radius[sure] = np.maximum(np.where(front[sure], h[sure], -h[sure] - open_depth) - self.eps, 0.0)
            res.dist[sure] = np.abs(h[sure])  # no more than the distance to the surface
            ask = (~(front | deep)).nonzero()[0]
        limit = 2.0 * open_depth
        face = np.full(len(p), -1, dtype=np.int64)
        if limit > 0 and ask.size:
            face[ask] = self.query.nearest_face(p[ask], limit)
            res.queried += ask.size
        hit = face >= 0
        res.radius[ask[~hit[ask]]] = max(open_depth - self.eps, 0.0)
        hi = hit.nonzero()[0]
        if hi.size == 0:
            return
        q, dist, normal, beside = self.nearest_on(p[hi], face[hit], border=True)
        behind, sure = self.side(p[hi], q, dist, normal)
        inside = behind & sure & (dist <= open_depth) & ~beside
        res.inside[hi] = inside
        res.radius[hi] = np.where(dist > open_depth, dist - open_depth - self.eps, 0.0).clip(0.0)
        res.face[hi] = face[hit]
        res.nearest[hi] = q
        out = (p[hi] - q) * np.where(inside, -1.0, 1.0)[:, None]
        res.normal[hi] = _push_direction(out, dist, normal, self.eps)
        res.depth[hi] = np.where(inside, dist, 0.0)
        res.dist[hi] = dist
        rows = hi[inside]
        w, way = self.rim_exits(p[rows], dist[inside], open_depth)
        rim = np.isfinite(w)
        if rim.any():  # nearer past the rim than through the surface
            r = rows[rim]
            res.nearest[r] = p[r] + w[rim, None] * way[rim]
            res.normal[r] = way[rim]
            res.depth[r] = res.dist[r] = w[rim]
            return r
        return None

    def open_sides(self, points, open_depth):
        """Of an open body, for points (M, 3): -1 inside its slab (see the module docstring); 0 round
        the surface from its front: behind it deeper than ``open_depth``, or past its rim (the
        nearest feature a boundary edge or corner) below the plane of the nearest triangle; 1
        elsewhere (in front, past the rim above that plane, of an unsure sign, or farther than
        ``2 * open_depth``)."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.ones(len(p), dtype=np.int8)
        limit = 2.0 * float(open_depth)
        if len(p) == 0 or self.empty or limit <= 0:
            return out
        ask = np.arange(len(p))
        if self.plane is not None:  # in front of its plane (or on it): 1 without a query
            ask = ((p - self.plane[0]) @ self.plane[1] < 0).nonzero()[0]
        face = np.full(len(p), -1, dtype=np.int64)
        if ask.size:
            face[ask] = self.query.nearest_face(p[ask], limit)
        hi = (face >= 0).nonzero()[0]
        if hi.size:
            q, dist, normal, beside = self.nearest_on(p[hi], face[hi], border=True)
            behind, sure = self.side(p[hi], q, dist, normal)
            under = _dot(p[hi] - q, self.face_normals.take(face[hi], axis=0)) < 0
            out[hi[sure & ~beside & behind]] = np.where(dist[sure & ~beside & behind] <= open_depth, -1, 0)
            out[hi[beside & under]] = 0
        return out


_NEIGHBOUR_CELLS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.int64)


def _cell_keys(c):
    """One int64 per integer cell (N, 3) (coordinates within ±2^20 cells)."""
    c = c + (1 << 20)
    return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]


def float32_bounds(lo, hi):
    """Float32 bounds (lo32, hi32) with the same comparisons for every float32 x as the float64
    ``lo``, ``hi``: x >= lo exactly when x >= lo32 (the least float32 >= lo), x <= hi exactly
    when x <= hi32 (the greatest float32 <= hi); so also x < lo when x < lo32, x > hi when x > hi32."""
    lo32, hi32 = np.asarray(lo, dtype=np.float32), np.asarray(hi, dtype=np.float32)
    lo32 = np.where(lo32 < lo, np.nextafter(lo32, np.float32(np.inf)), lo32)
    hi32 = np.where(hi32 > hi, np.nextafter(hi32, np.float32(-np.inf)), hi32)
    return lo32, hi32


def _point_keys(pts):
    """A 64-bit hash of each point's float64 bits (equal points, equal keys)."""
    bits = np.ascontiguousarray(pts, dtype=np.float64).view(np.uint64).reshape(-1, 3)
    return (bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) ^ bits[:, 2]


def _distinct(p, idx):
    """Rows ``idx`` of ``p`` split into (distinct points, repeats, the row each repeat equals,
    the distinct points' keys).

    Rows are grouped by :func:`_point_keys` and a repeat is one whose coordinates equal its
    group's first row exactly; rows that only share a key stay distinct.
    """
    none = np.zeros(0, dtype=np.int64)
    pts = p[idx]
    key = _point_keys(pts)
    if idx.size < 2:
        return idx, none, none, key
    ordered = np.sort(key)  # a quick check first: most batches repeat no point (nor a key)
    if (ordered[1:] != ordered[:-1]).all():
        return idx, none, none, key
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    if first.size == idx.size:
        return idx, none, none, key
    src = first[inverse.ravel()]
    repeat = (src != np.arange(idx.size)) & (pts == pts[src]).all(axis=1)
    return idx[~repeat], idx[repeat], idx[src[repeat]], key[~repeat]


class _Memo:
    """A body's query answers by exact point: a point asked again bit for bit (the final pass's
    vertices, traced again from their ends, then classified again by ``penetration.measure``)
    gets the answer the body's test gave it, instead of the same test again. Only answers with a
    nearest triangle are kept (inside, radius, face, nearest point, push direction, depth,
    distance: the whole answer), and only for points with float32 coordinates (the classifier
    keeps and looks up cloth vertices only). A lookup matches keys, then all three coordinates.

    The rows are found through a hash table of their keys: buckets of ``MEMO_BUCKET`` rows, at
    most half full on average, a full bucket's overflow in the next ones (rows are only added, or
    all dropped but the newer half, which rebuilds it): a batch costs what its own size does, not
    the memo's, and nearly every key is settled by its first bucket."""

    # columns of the table: point (3), nearest (3), normal (3), radius, depth, dist, face, inside
    def __init__(self):
        self.table = np.zeros((0, 14))
        self.n = 0
        self.row_keys = np.zeros(0, dtype=np.uint64)  # the key of each row
        self.buckets = np.zeros((0, MEMO_BUCKET), dtype=np.int64)  # rows, -1: empty (filled from the left)
        self.bucket_keys = np.zeros((0, MEMO_BUCKET), dtype=np.uint64)  # their keys, side by side
        self.used = np.zeros(0, dtype=np.int64)  # rows in each bucket

    def _home(self, keys):
        """Each key's first bucket: the top bits of the keys mixed again (splitmix64's finaliser;
        the keys' low bits are 0 for float32 points, and nearby points have related keys)."""
        bits = int(len(self.buckets)).bit_length() - 1
        z = keys ^ (keys >> np.uint64(30))
        z *= np.uint64(0xBF58476D1CE4E5B9)
        z ^= z >> np.uint64(27)
        z *= np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
        return (z >> np.uint64(64 - bits)).astype(np.int64) if bits else np.zeros(len(keys), dtype=np.int64)

    def find(self, pts, keys):
        """(found (K,) bool, table row where found) for points with their keys."""
        found = np.zeros(len(keys), dtype=bool)
        rows = np.zeros(len(keys), dtype=np.int64)
        if self.n == 0 or len(keys) == 0:
            return found, rows
        mask = len(self.buckets) - 1
        pending = np.arange(len(keys))
        at = self._home(keys)
        while pending.size:  # a key's bucket, and the next ones while they are full
            i, j = np.nonzero(self.bucket_keys[at] == keys[pending, None])
            rr = self.buckets[at[i], j]
            i, j, rr = i[rr >= 0], j[rr >= 0], rr[rr >= 0]  # an empty place's key reads 0
            ok = (self.table[rr, :3] == pts[pending[i]]).all(axis=1)
            hit = np.zeros(pending.size, dtype=bool)
            hit[i[ok]] = True
            found[pending[i[ok]]] = True
            rows[pending[i[ok]]] = rr[ok]
            go = ~hit & (self.used[at] == MEMO_BUCKET)
            pending, at = pending[go], (at[go] + 1) & mask
        return found, rows

    def fill(self, res, idx, rows):
        t = self.table[rows]
        res.nearest[idx], res.normal[idx] = t[:, 3:6], t[:, 6:9]
        res.radius[idx], res.depth[idx], res.dist[idx] = t[:, 9], t[:, 10], t[:, 11]
        res.face[idx] = t[:, 12].astype(np.int64)
        res.inside[idx] = t[:, 13] > 0

    def _index(self, rows):
        """Enter the rows into their buckets (the next free place from the left; a full bucket's
        rows go on to the next)."""
        mask = len(self.buckets) - 1
        pending = np.asarray(rows, dtype=np.int64)
        at = self._home(self.row_keys[pending])
        if 0 < at.size <= MEMO_BUCKET * 4:  # a small batch: its rows' buckets are nearly always all different
            home = np.sort(at)
            pos = self.used[at]
            if (home[1:] != home[:-1]).all() and (pos < MEMO_BUCKET).all():  # one free place each: take it
                self.buckets[at, pos] = pending
                self.bucket_keys[at, pos] = self.row_keys[pending]
                self.used[at] = pos + 1
                return
        while pending.size:
            order = np.argsort(at, kind="stable")
            pending, at = pending[order], at[order]
            first = np.concatenate([[True], at[1:] != at[:-1]]).nonzero()[0]
            count = np.diff(np.append(first, at.size))
            rank = np.arange(at.size) - np.repeat(first, count)  # place among this batch's rows of the bucket
            pos = self.used[at] + rank
            ok = pos < MEMO_BUCKET
            self.buckets[at[ok], pos[ok]] = pending[ok]
            self.bucket_keys[at[ok], pos[ok]] = self.row_keys[pending[ok]]
            self.used[at[first]] = np.minimum(self.used[at[first]] + count, MEMO_BUCKET)
            pending, at = pending[~ok], (at[~ok] + 1) & mask

    def add(self, pts, keys, res, idx):
        """Keep the answers ``res[idx]`` of points ``pts`` (a batch over half the memo is not kept)."""
        k = len(keys)
        if k == 0 or k > MEMO_SIZE // 2:
            return
        rebuild = False
        if self.n + k > MEMO_SIZE:  # keep the newer half
            keep = MEMO_SIZE // 2
            self.table[:keep] = self.table[self.n - keep:self.n]
            self.row_keys[:keep] = self.row_keys[self.n - keep:self.n]
            self.n = keep
            rebuild = True
        if self.n + k > len(self.table):
            cap = min(max(2 * len(self.table), self.n + k, 1024), MEMO_SIZE)
            grown = np.zeros((cap, 14))
            grown[:self.n] = self.table[:self.n]
            self.table = grown
            grown_keys = np.zeros(cap, dtype=np.uint64)
            grown_keys[:self.n] = self.row_keys[:self.n]
            self.row_keys = grown_keys
        # twice as many places as the table has rows (a body asked about a few thousand points
        # allocates for those, not for MEMO_SIZE); the table doubles, so re-entering rows is rare
        n_buckets = 1 << max(int(-(-2 * len(self.table) // MEMO_BUCKET) - 1).bit_length(), 0)
        if rebuild or len(self.buckets) != n_buckets:
            self.buckets = np.full((n_buckets, MEMO_BUCKET), -1, dtype=np.int64)
            self.bucket_keys = np.zeros((n_buckets, MEMO_BUCKET), dtype=np.uint64)
            self.used = np.zeros(n_buckets, dtype=np.int64)
            self._index(np.arange(self.n))
        t = self.table[self.n:self.n + k]
        t[:, :3], t[:, 3:6], t[:, 6:9] = pts, res.nearest[idx], res.normal[idx]
        t[:, 9], t[:, 10], t[:, 11] = res.radius[idx], res.depth[idx], res.dist[idx]
        t[:, 12], t[:, 13] = res.face[idx], res.inside[idx]
        self.row_keys[self.n:self.n + k] = keys
        rows = np.arange(self.n, self.n + k)
        self.n += k
        self._index(rows)


def _push_direction(out, dist, normal, eps):
    """Unit vector from the point to the outside: along ``out`` unless the point is on the surface."""
    use = dist > eps
    d = out / np.maximum(dist, eps)[:, None]
    return _unit(d if use.all() else np.where(use[:, None], d, normal))
