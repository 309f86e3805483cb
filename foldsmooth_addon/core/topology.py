"""Mesh connectivity, built once per topology and laid out for vectorised gathers.

Every smoothing step is "mean of my neighbours", so the neighbour structure is stored as a
padded table (one column per neighbour slot) that numpy can gather column by column. Vertices
whose valence exceeds the table width (UV-sphere poles, fans) are kept in a compressed list and
handled separately, so one pole does not make the whole table wide.
"""

from __future__ import annotations

import zlib
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: Widest padded neighbour table; vertices with more neighbours use the compressed fallback.
MAX_TABLE_WIDTH = 12


@dataclass(frozen=True, eq=False)
class Topology:
    """Connectivity of a polygon mesh; constant while the mesh's topology is unchanged.

    Neighbour table: ``nbr_idx[v, j]`` is the j-th neighbour of v (padded with v itself);
    ``nbr_valid[v, j]`` says whether the slot is real. Vertices in ``high_verts`` have more
    neighbours than the table holds; their full lists are ``high_nbrs[high_ptr[i]:high_ptr[i+1]]``.
    """

    n_verts: int
    face_start: np.ndarray  # (F,) int64, first corner of each polygon
    face_size: np.ndarray  # (F,) int64
    corner_verts: np.ndarray  # (L,) int64
    corner_face: np.ndarray  # (L,) int64
    tris: np.ndarray  # (T, 3) int64, fan triangulation of the polygons
    tri_face: np.ndarray  # (T,) int64, polygon of each triangle
    edges: np.ndarray  # (E, 2) int64, u < v
    edge_face_count: np.ndarray  # (E,) int64
    interior_edges: np.ndarray  # (I,) indices of edges with exactly two faces
    interior_edge_faces: np.ndarray  # (I, 2) the two faces of each interior edge
    interior_edge_forward: np.ndarray  # (I,) bool, face 0 runs along the edge from u to v
    nonmanifold_edges: np.ndarray  # (N,) indices of edges with three or more faces
    valence: np.ndarray  # (V,) int64
    nbr_idx: np.ndarray  # (V, K) int64
    nbr_valid: np.ndarray  # (V, K) bool
    high_verts: np.ndarray  # (H,) int64
    high_ptr: np.ndarray  # (H+1,) int64
    high_nbrs: np.ndarray  # (sum of their valences,) int64
    first_nbr: np.ndarray  # (V,) int64, lowest-numbered neighbour (itself when loose): a frame axis
    boundary: np.ndarray  # (V,) bool, vertex on an open boundary edge
    boundary_nbrs: np.ndarray  # (V, 2) int64, the two boundary neighbours, -1 where not exactly two
    loose: np.ndarray  # (V,) bool, vertex in no edge
    fingerprint: tuple

    @property
    def n_faces(self) -> int:
        return int(self.face_start.shape[0])

    @cached_property
    def boundary_chain(self) -> np.ndarray:
        """Boundary vertices with exactly two boundary neighbours (they can slide)."""
        return self.boundary & (self.boundary_nbrs[:, 0] >= 0)

    @classmethod
    def from_polygons(cls, n_verts, face_start, face_size, corner_verts) -> "Topology":
        """Build from Blender-style polygon data (``loop_start``, ``loop_total``, ``corner_verts``)."""
        n_verts = int(n_verts)
        face_start = np.ascontiguousarray(face_start, dtype=np.int64).ravel()
        face_size = np.ascontiguousarray(face_size, dtype=np.int64).ravel()
        corner_verts = np.ascontiguousarray(corner_verts, dtype=np.int64).ravel()
        _check_polygons(n_verts, face_start, face_size, corner_verts)
        return _build(n_verts, face_start, face_size, corner_verts)

    @classmethod
    def from_triangles(cls, n_verts, tris) -> "Topology":
        tris = np.ascontiguousarray(tris, dtype=np.int64).reshape(-1, 3)
        n = tris.shape[0]
        return cls.from_polygons(n_verts, np.arange(n) * 3, np.full(n, 3), tris.ravel())

    def neighbour_mean(self, values: np.ndarray) -> np.ndarray:
        """Mean of a scalar field over each vertex's neighbours (loose vertices keep their value)."""
        x = np.asarray(values, dtype=np.float32).ravel()
        padded = np.concatenate([x, np.zeros(1, np.float32)])
        total = padded[self.padded_nbrs].sum(axis=1)
        count = self.nbr_valid.sum(axis=1)
        if self.high_verts.size:
            total[self.high_verts] = np.add.reduceat(x[self.high_nbrs], self.high_ptr[:-1])
            count[self.high_verts] = self.valence[self.high_verts]
        return np.where(count > 0, total / np.maximum(count, 1), x).astype(np.float32)

    @cached_property
    def padded_nbrs(self) -> np.ndarray:
        """``nbr_idx`` with padding slots pointing at index V (append a zero/False to gather)."""
        return np.where(self.nbr_valid, self.nbr_idx, self.n_verts)

    def neighbours_of(self, verts: np.ndarray) -> np.ndarray:
        """All neighbours of the given vertices (with repeats), in time proportional to their count."""
        verts = np.asarray(verts, dtype=np.int64)
        rows = self.padded_nbrs[verts]
        out = rows[rows < self.n_verts]
        if self.high_verts.size:
            pos = np.searchsorted(self.high_verts, verts)
            pos = np.minimum(pos, self.high_verts.size - 1)
            hit = pos[self.high_verts[pos] == verts]
            if hit.size:
                out = np.concatenate([out, self.high_lists(hit)[0]])
        return out

    def high_lists(self, which: np.ndarray):
        """(concatenated neighbour lists, their lengths) of the high-valence vertices
        ``high_verts[which]``, in that order."""
        starts = self.high_ptr[which]
        lengths = self.high_ptr[np.asarray(which) + 1] - starts
        offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(lengths.sum())
        return self.high_nbrs[offsets], lengths

    @cached_property
    def edge_columns(self):
        """Contiguous (u, v) vertex columns of ``edges``, for np.take gathers."""
        return np.ascontiguousarray(self.edges[:, 0]), np.ascontiguousarray(self.edges[:, 1])

    @cached_property
    def tri_columns(self):
        """Contiguous corner columns of ``tris``, for np.take gathers."""
        return tuple(np.ascontiguousarray(self.tris[:, c]) for c in range(3))

    @cached_property
    def quad_columns(self):
        """Contiguous corner columns of the polygons when every polygon is a quad."""
        return tuple(np.ascontiguousarray(self.corner_verts[self.face_start + c]) for c in range(4))

    @cached_property
    def quad_grid(self) -> tuple[int, int] | None:
        """(rows, columns) of vertices when the mesh is a row-major grid of quads whose corners
        run (v, v + 1, v + columns + 1, v + columns), as Blender's grid and plane primitives are
        numbered; else None. Such a mesh's face corners are strided views of its positions."""
        if self.tris_per_face != 2 or self.n_faces == 0:
            return None
        c0, c1, c2, c3 = self.quad_columns
        nx = int(c3[0] - c0[0])
        if nx < 2 or self.n_verts % nx or self.n_faces != (nx - 1) * (self.n_verts // nx - 1):
            return None
        ny = self.n_verts // nx
        v = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
        if not (np.array_equal(c0, v) and np.array_equal(c1, v + 1) and np.array_equal(c2, v + nx + 1)
                and np.array_equal(c3, v + nx)):
            return None
        return ny, nx

    @cached_property
    def tris_per_face(self) -> int:
        """k when every polygon has k fan triangles (all triangles, all quads, ...), else 0."""
        sizes = np.unique(self.face_size)
        return int(sizes[0]) - 2 if sizes.size == 1 else 0

    @cached_property
    def tri_face_start(self) -> np.ndarray:
        """First triangle of each polygon (triangles are grouped by polygon, in order)."""
        tf = self.tri_face
        return np.flatnonzero(np.concatenate([[True], tf[1:] != tf[:-1]])) if tf.size else np.zeros(0, np.int64)

    def mean_edge_length(self, positions: np.ndarray) -> float:
        """Mean length of the mesh's edges; 0.0 for a mesh without edges."""
        if self.edges.shape[0] == 0:
            return 0.0
        p = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).T)
        u, v = self.edge_columns
        d = np.take(p, u, axis=1, mode="clip") - np.take(p, v, axis=1, mode="clip")
        return float(np.sqrt(np.einsum("ij,ij->j", d, d)).mean(dtype=np.float64))


_CACHE: "OrderedDict[tuple, Topology]" = OrderedDict()
CACHE_SIZE = 8


def topology_for(n_verts, face_start, face_size, corner_verts) -> Topology:
    """The Topology of this polygon data, built once and reused while the data is unchanged
    (a small LRU keyed by :func:`fingerprint`, so per-frame callers pay a checksum, not a build)."""
    key = fingerprint(n_verts, face_start, face_size, corner_verts)
    topo = _CACHE.get(key)
    if topo is None:
        topo = Topology.from_polygons(n_verts, face_start, face_size, corner_verts)
        _CACHE[key] = topo
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return topo


def fingerprint(n_verts, face_start, face_size, corner_verts) -> tuple:
    """Cheap identity of a topology, to decide whether a cached Topology is still valid."""
    crc = zlib.crc32(np.ascontiguousarray(corner_verts, dtype=np.int64).tobytes())
    crc = zlib.crc32(np.ascontiguousarray(face_start, dtype=np.int64).tobytes(), crc)
    crc = zlib.crc32(np.ascontiguousarray(face_size, dtype=np.int64).tobytes(), crc)
    return (int(n_verts), int(len(face_size)), int(len(corner_verts)), crc)


def _check_polygons(n_verts, face_start, face_size, corner_verts):
    if n_verts < 0:
        raise ValueError("topology: vertex count must not be negative")
    if face_start.shape != face_size.shape:
        raise ValueError("topology: loop_start and loop_total differ in length")
    if face_size.size and face_size.min() < 3:
        raise ValueError("topology: every polygon needs at least 3 corners")
    if face_start.size and (face_start.min() < 0 or (face_start + face_size).max() > corner_verts.size):
        raise ValueError("topology: polygon corners run past the corner list")
    if corner_verts.size and (corner_verts.min() < 0 or corner_verts.max() >= n_verts):
        raise ValueError(f"topology: corner refers to a vertex outside 0..{n_verts - 1}")


def _build(n_verts, face_start, face_size, corner_verts) -> Topology:
    n_faces = face_start.size
    # Corners in polygon order (polygons may reference the corner list out of order).
    corner_face = np.repeat(np.arange(n_faces, dtype=np.int64), face_size)
    first = np.repeat(face_start, face_size)
    offset = np.arange(corner_face.size, dtype=np.int64) - np.repeat(np.cumsum(face_size) - face_size, face_size)
    corner_index = first + offset
    nxt_offset = (offset + 1) % np.repeat(face_size, face_size)
    cv = corner_verts[corner_index]
    cv_next = corner_verts[first + nxt_offset]

    # Fan triangulation: (first, c, c+1) for the corners 1..n-2 of each polygon.
    inner = (offset >= 1) & (offset <= np.repeat(face_size, face_size) - 2)
    tris = np.stack([corner_verts[first[inner]], cv[inner], cv_next[inner]], axis=1)
    tri_face = corner_face[inner]

    # Edges: one per unordered vertex pair on polygon sides.
    lo = np.minimum(cv, cv_next)
    hi = np.maximum(cv, cv_next)
    keys = lo * max(n_verts, 1) + hi
    uniq, corner_edge = np.unique(keys, return_inverse=True)
    corner_edge = corner_edge.ravel()
    edges = np.stack([uniq // max(n_verts, 1), uniq % max(n_verts, 1)], axis=1).astype(np.int64)
    edges = edges.reshape(-1, 2)
    face_count = np.bincount(corner_edge, minlength=edges.shape[0]).astype(np.int64)

    interior = np.flatnonzero(face_count == 2)
    order = np.argsort(corner_edge, kind="stable")
    group_start = np.concatenate([[0], np.cumsum(face_count)[:-1]]).astype(np.int64)
    if interior.size:
        s = group_start[interior]
        interior_faces = np.stack([corner_face[order[s]], corner_face[order[s + 1]]], axis=1)
        interior_forward = cv[order[s]] == lo[order[s]]
    else:
        interior_faces = np.zeros((0, 2), dtype=np.int64)
        interior_forward = np.zeros(0, dtype=bool)
    nonmanifold = np.flatnonzero(face_count >= 3)

    valence, nbr_idx, nbr_valid, high_verts, high_ptr, high_nbrs, first_nbr = _neighbour_table(n_verts, edges)

    boundary_edges = edges[face_count == 1]
    boundary = np.zeros(n_verts, dtype=bool)
    boundary[boundary_edges.ravel()] = True
    boundary_nbrs = _boundary_neighbours(n_verts, boundary_edges)

    return Topology(
        n_verts=n_verts,
        face_start=face_start,
        face_size=face_size,
        corner_verts=corner_verts,
        corner_face=corner_face,
        tris=tris.reshape(-1, 3),
        tri_face=tri_face,
        edges=edges,
        edge_face_count=face_count,
        interior_edges=interior,
        interior_edge_faces=interior_faces,
        interior_edge_forward=interior_forward,
        nonmanifold_edges=nonmanifold,
        valence=valence,
        nbr_idx=nbr_idx,
        nbr_valid=nbr_valid,
        high_verts=high_verts,
        high_ptr=high_ptr,
        high_nbrs=high_nbrs,
        first_nbr=first_nbr,
        boundary=boundary,
        boundary_nbrs=boundary_nbrs,
        loose=valence == 0,
        fingerprint=fingerprint(n_verts, face_start, face_size, corner_verts),
    )


def _neighbour_table(n_verts, edges):
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    valence = np.bincount(src, minlength=n_verts).astype(np.int64)
    ptr = np.concatenate([[0], np.cumsum(valence)]).astype(np.int64)
    width = int(min(valence.max(initial=0), MAX_TABLE_WIDTH))
    width = max(width, 1)
    slot = np.arange(src.size, dtype=np.int64) - ptr[src]

    nbr_idx = np.repeat(np.arange(n_verts, dtype=np.int64)[:, None], width, axis=1)
    nbr_valid = np.zeros((n_verts, width), dtype=bool)
    in_table = (slot < width) & (valence[src] <= width)
    nbr_idx[src[in_table], slot[in_table]] = dst[in_table]
    nbr_valid[src[in_table], slot[in_table]] = True

    high_verts = np.flatnonzero(valence > width).astype(np.int64)
    high_sizes = valence[high_verts]
    high_ptr = np.concatenate([[0], np.cumsum(high_sizes)]).astype(np.int64)
    high_nbrs = dst[valence[src] > width]  # grouped by vertex, since src is sorted
    first_nbr = np.arange(n_verts, dtype=np.int64)
    has = valence > 0
    first_nbr[has] = dst[ptr[:-1][has]]
    return valence, nbr_idx, nbr_valid, high_verts, high_ptr, high_nbrs.astype(np.int64), first_nbr


def _boundary_neighbours(n_verts, boundary_edges):
    """The two neighbours of each boundary vertex along the boundary; -1 where it has not two."""
    result = np.full((n_verts, 2), -1, dtype=np.int64)
    if boundary_edges.size == 0:
        return result
    src = np.concatenate([boundary_edges[:, 0], boundary_edges[:, 1]])
    dst = np.concatenate([boundary_edges[:, 1], boundary_edges[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    count = np.bincount(src, minlength=n_verts)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    chain = np.flatnonzero(count == 2)
    result[chain, 0] = dst[first[chain]]
    result[chain, 1] = dst[first[chain] + 1]
    return result
