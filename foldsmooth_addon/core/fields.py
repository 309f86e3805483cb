"""Ring distances, and Laplacian smoothing of a per-vertex field on part of the mesh with some
vertices held.

Fold weights (held at 1 on the seeds) and collision offsets (held on the pushed vertices) are
zero away from a set of vertices, so k smoothing steps change only the vertices within k rings of
it. Computing those alone gives the whole-mesh result, at the cost of the region, not the mesh.
"""

from __future__ import annotations

import weakref

import numpy as np

from .stencil import stencil_for
from .topology import Topology

#: Seed sets larger than this fraction of the mesh are grown and smoothed by whole-mesh passes,
#: which then cost less than working through the region's vertex lists.
DENSE_FRACTION = 0.2


def ring_distance(topo: Topology, seeds: np.ndarray, rings: int) -> np.ndarray:
    """Ring distance (0 at seeds, 1 for their neighbours, ...) up to ``rings``; -1 beyond.
    A breadth-first front: the cost follows the grown region, not the mesh (large seed sets
    take whole-mesh passes instead)."""
    seeds = np.asarray(seeds, bool)
    dist = np.full(topo.n_verts, -1, dtype=np.int64)
    front = np.flatnonzero(seeds)
    dist[front] = 0
    if front.size > DENSE_FRACTION * topo.n_verts:
        return _ring_distance_dense(topo, seeds, rings, dist)
    mark = np.zeros(topo.n_verts, dtype=bool)
    for r in range(1, rings + 1):
        if front.size == 0:
            break
        nb = topo.neighbours_of(front)
        mark[nb[dist[nb] < 0]] = True  # a mask, not np.unique: no sort of the front
        front = np.flatnonzero(mark)
        mark[front] = False
        dist[front] = r
    return dist


def _ring_distance_dense(topo: Topology, seeds, rings, dist):
    """ring_distance by whole-mesh passes (on the whole-mesh region's tables): a vertex is reached
    when one of its neighbours was."""
    n = topo.n_verts
    whole = RegionSmoother.whole(topo)
    reached = np.zeros(n + 1, dtype=bool)  # entry n: the padding of the neighbour columns
    reached[:n] = seeds
    for r in range(1, rings + 1):
        grown = whole.stencil.any(reached, reached[:n].copy())
        if whole._high.size:
            grown[whole._high] |= np.logical_or.reduceat(reached[whole._high_lists], whole._high_starts)
        new = grown & (dist < 0)
        if not new.any():
            break
        dist[new] = r
        reached[:n] = grown
    return dist


_whole: "weakref.WeakKeyDictionary[Topology, RegionSmoother]" = weakref.WeakKeyDictionary()


class RegionSmoother:
    """Uniform Laplacian steps on the vertices ``rows`` only; every other vertex counts as 0.

    Exact for k steps when the field is 0 outside ``rows`` and ``rows`` holds every vertex within
    k rings of its non-zero values. Vertices without neighbours keep their values.
    """

    def __init__(self, topo: Topology, rows: np.ndarray):
        self.topo = topo
        self.rows = rows = np.asarray(rows, dtype=np.int64)
        r = rows.size
        slot = np.full(topo.n_verts + 1, -1, dtype=np.int64)  # entry V: the padding of padded_nbrs
        slot[rows] = np.arange(r)
        self.slot = slot[:topo.n_verts]  # row of each vertex in the region, -1 outside
        table = slot[topo.padded_nbrs[rows]]
        table = np.where(table >= 0, table, r)  # column r of the field holds zero
        self._cols = [np.ascontiguousarray(table[:, j]) for j in range(table.shape[1])]
        whole = r == topo.n_verts and np.array_equal(rows, np.arange(r))
        self.index = slice(None) if whole else rows  # ``rows`` as an index: no gather for the whole mesh
        self.stencil = stencil_for(self._cols, 0, r + 1, topo.quad_grid if whole else None)
        # high-valence rows have no table entries: their full neighbour lists, concatenated
        high = np.flatnonzero(np.isin(rows, topo.high_verts))
        nbrs, lengths = topo.high_lists(np.searchsorted(topo.high_verts, rows[high]))
        lists = slot[nbrs]
        self._high = high
        self._high_lists = np.where(lists >= 0, lists, r)
        self._high_starts = np.cumsum(lengths) - lengths
        valence = topo.valence[rows]
        self._inv = np.where(valence > 0, 1.0 / np.maximum(valence, 1), 0.0).astype(np.float32)
        self._moves = (valence > 0).astype(np.float32)

    @classmethod
    def whole(cls, topo: Topology) -> "RegionSmoother":
        """The region of every vertex, kept per topology (for fields non-zero on most of the mesh)."""
        smoother = _whole.get(topo)
        if smoother is None:
            smoother = _whole[topo] = cls(topo, np.arange(topo.n_verts))
        return smoother

    def neighbour_max(self, f: np.ndarray) -> np.ndarray:
        """Per row, the largest of its own value and its neighbours' in ``f`` (R + 1,): the region's
        rows, then the padding value read for missing neighbours."""
        r = self.rows.size
        best = self.stencil.max(f, f[:r].copy())
        if self._high.size:
            best[self._high] = np.maximum(best[self._high], np.maximum.reduceat(f[self._high_lists], self._high_starts))
        return best

    def smooth(self, field: np.ndarray, held: np.ndarray, held_values: np.ndarray, iterations: int,
               lam: float) -> np.ndarray:
        """``iterations`` steps of ``f += lam (mean of neighbours - f)`` on a (C, R) float32 field
        of the region's rows, with rows ``held`` (region indices) kept at ``held_values`` (C, H)."""
        c, r = field.shape
        f = np.zeros((c, r + 1), dtype=np.float32)
        cur = f[:, :r]
        cur[:] = field
        # the held entries as indices of f's flat view: that scatter is about 3x faster than f[:, held]
        held = np.asarray(held, dtype=np.int64)
        flat = (np.where(held < 0, held + r + 1, held) + (np.arange(c) * (r + 1))[:, None]).ravel()
        values = np.broadcast_to(np.asarray(held_values, dtype=np.float32), (c, held.size)).ravel()
        f_flat = f.reshape(-1)
        f_flat[flat] = values
        step = (np.float32(lam) * self._moves).astype(np.float32)
        a = np.empty((c, r), dtype=np.float32)
        t = np.empty((c, r), dtype=np.float32)
        for _ in range(iterations):
            self.stencil.sum(f, a, t)
            if self._high.size:
                a[:, self._high] = np.add.reduceat(f[:, self._high_lists], self._high_starts, axis=1)
            a *= self._inv
            a -= cur
            a *= step
            cur += a
            f_flat[flat] = values
        return cur.copy()
