"""The far-field part of the inside test: cells marked where a body's surface may be, and the
winding number along vertical lines through the columns of cells (see ``body``'s docstring)."""

from __future__ import annotations

import numpy as np

#: Grid cells per body diagonal (at most) and the largest grid.
GRID_CELLS_PER_DIAGONAL = 80
MAX_GRID_CELLS = 1 << 21
#: Levels of empty cells around the marked ones that the far-field certificates count.
FREE_LEVELS = 4
_JITTER = np.array([0.1273, -0.2191])  # column lines sit this far (× h) from cell centres


class ColumnGrid:
    """Cells marked where the surface may be, and the winding number along vertical lines."""

    def __init__(self, body):
        ext = np.maximum(body.hi - body.lo, 0.0)
        h = max(body.diag / GRID_CELLS_PER_DIAGONAL, body.mean_edge, 1e-9)
        while np.prod(np.ceil(ext / h) + 3) > MAX_GRID_CELLS:
            h *= 1.25
        self.h = h
        self.lo = body.lo - h
        self.dims = (np.ceil(ext / h).astype(np.int64) + 3)
        nx, ny, nz = (int(d) for d in self.dims)
        self.marked = np.zeros(nx * ny * nz, dtype=bool)
        a, b, c = body.corners  # (3, T) each
        pad = body.eps
        lo, top = self.lo[:, None], (self.dims - 1)[:, None]
        i0 = np.clip(np.floor((np.minimum(np.minimum(a, b), c) - pad - lo) / h).astype(np.int64), 0, top)
        i1 = np.clip(np.floor((np.maximum(np.maximum(a, b), c) + pad - lo) / h).astype(np.int64), 0, top)
        self._mark_boxes(i0, i1)
        self._levels()
        self._columns(a, b, c, body.orientation)

    def _levels(self):
        """Per cell, its distance in cells (Chebyshev) to the nearest marked cell, up to FREE_LEVELS."""
        nx, ny, nz = (int(d) for d in self.dims)
        near = self.marked.reshape(nx, ny, nz).copy()
        level = np.where(near, 0, FREE_LEVELS).astype(np.int8)
        for k in range(1, FREE_LEVELS):
            grown = near.copy()
            grown[1:] |= near[:-1]
            grown[:-1] |= near[1:]
            g2 = grown.copy()
            g2[:, 1:] |= grown[:, :-1]
            g2[:, :-1] |= grown[:, 1:]
            g3 = g2.copy()
            g3[:, :, 1:] |= g2[:, :, :-1]
            g3[:, :, :-1] |= g2[:, :, 1:]
            level[g3 & ~near] = k
            near = g3
        self.level = level.ravel()

    def _mark_boxes(self, i0, i1):
        """Mark the cells of the triangles' boxes, given as (3, T) first and last cells."""
        nx, ny, nz = (int(d) for d in self.dims)
        ext = i1 - i0 + 1
        one = ((ext[0] == 1) & (ext[1] == 1) & (ext[2] == 1)).nonzero()[0]  # most triangles of fine meshes
        self.marked[(i0[0, one] * ny + i0[1, one]) * nz + i0[2, one]] = True
        small = ((ext[0] <= 2) & (ext[1] <= 2) & (ext[2] <= 2) & (ext.prod(axis=0) > 1)).nonzero()[0]
        if small.size:  # boxes of at most 2 x 2 x 2 cells: their eight corners cover them
            a0, a1 = i0[:, small], i1[:, small]
            for dx in (0, 1):
                ix = np.minimum(a0[0] + dx, a1[0]) * ny
                for dy in (0, 1):
                    ixy = (ix + np.minimum(a0[1] + dy, a1[1])) * nz
                    for dz in (0, 1):
                        self.marked[ixy + np.minimum(a0[2] + dz, a1[2])] = True
        rest = ((ext[0] > 2) | (ext[1] > 2) | (ext[2] > 2)).nonzero()[0]
        if rest.size == 0:
            return
        count = ext[0, rest] * ext[1, rest] * ext[2, rest]
        big = count > 64
        marked3 = self.marked.reshape(nx, ny, nz)
        for k in rest[big]:  # few large triangles: slices
            marked3[i0[0, k]:i1[0, k] + 1, i0[1, k]:i1[1, k] + 1, i0[2, k]:i1[2, k] + 1] = True
        rest, cs = rest[~big], count[~big]
        total = int(cs.sum())
        if total == 0:
            return
        rep = np.repeat(rest, cs)
        off = np.arange(total) - np.repeat(np.cumsum(cs) - cs, cs)
        ey, ez = ext[1, rep], ext[2, rep]
        dx, dy, dz = off // (ey * ez), (off // ez) % ey, off % ez
        cells = ((i0[0, rep] + dx) * ny + (i0[1, rep] + dy)) * nz + (i0[2, rep] + dz)
        self.marked[cells] = True

    def _columns(self, a, b, c, orientation):
        """Signed crossings of the column lines with the triangles (corners (3, T) each)."""
        nx, ny, _ = (int(d) for d in self.dims)
        h = self.h
        base = (self.lo[:2] + (0.5 + _JITTER) * h)[:, None]  # column (i, j) is at base + (i, j) h
        mn = np.minimum(np.minimum(a[:2], b[:2]), c[:2])
        mx = np.maximum(np.maximum(a[:2], b[:2]), c[:2])
        c0 = np.clip(np.ceil((mn - base) / h).astype(np.int64), 0, np.array([[nx], [ny]]))
        c1 = np.clip(np.floor((mx - base) / h).astype(np.int64), -1, np.array([[nx - 1], [ny - 1]]))
        ext = np.maximum(c1 - c0 + 1, 0)
        count = ext[0] * ext[1]
        total = int(count.sum())
        rep = np.repeat(np.arange(a.shape[1]), count)
        off = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        ci = c0[0, rep] + off // np.maximum(ext[1, rep], 1)
        cj = c0[1, rep] + off % np.maximum(ext[1, rep], 1)
        px, py = base[0] + ci * h, base[1] + cj * h
        A, B, C = a[:, rep], b[:, rep], c[:, rep]
        area = (B[0] - A[0]) * (C[1] - A[1]) - (B[1] - A[1]) * (C[0] - A[0])
        w0 = (C[0] - B[0]) * (py - B[1]) - (C[1] - B[1]) * (px - B[0])  # weight of A
        w1 = (A[0] - C[0]) * (py - C[1]) - (A[1] - C[1]) * (px - C[0])  # weight of B
        w2 = (B[0] - A[0]) * (py - A[1]) - (B[1] - A[1]) * (px - A[0])  # weight of C
        sgn = np.sign(area)
        hit = (sgn != 0) & (w0 * sgn > 0) & (w1 * sgn > 0) & (w2 * sgn > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (w0 * A[2] + w1 * B[2] + w2 * C[2]) / area
        col = (ci * ny + cj)[hit]
        z = z[hit]
        s = (sgn[hit] * orientation).astype(np.int64)
        ncol = nx * ny
        self.col_ok = np.bincount(col, weights=s, minlength=ncol) == 0
        self.zlo = self.lo[2] - h
        self.span = float(self.dims[2] + 4) * h
        key = col * self.span + np.clip(z - self.zlo, 0.0, self.span * 0.999)
        order = np.argsort(key, kind="stable")
        self.keys = key[order]
        self.csum = np.concatenate([[0], np.cumsum(s[order])])
        self.col_end = np.cumsum(np.bincount(col, minlength=ncol))

    def ijk(self, p):
        """Each point's cell (N, 3) along the three axes, clamped to the grid."""
        # minimum/maximum, not np.clip: the same cells without clip's per-call overhead (asked per batch)
        return np.minimum(np.maximum(np.floor((p - self.lo) / self.h).astype(np.int64), 0), self.dims - 1)

    def cell_of(self, p):
        """Each point's (cell, column, (i, j, k) of the cell)."""
        ijk = self.ijk(p)
        ny, nz = int(self.dims[1]), int(self.dims[2])
        col = ijk[:, 0] * ny + ijk[:, 1]
        return col * nz + ijk[:, 2], col, ijk

    def winding(self, p, col):
        """Winding number at height p.z on the column line ``col`` (signed crossings above)."""
        kq = col * self.span + np.minimum(np.maximum(p[:, 2] - self.zlo, 0.0), self.span * 0.999)
        pos = np.searchsorted(self.keys, kq, side="right")
        return self.csum[self.col_end[col]] - self.csum[pos]

    def free_radius(self, p, cell, ijk):
        """A lower bound of the distance from points in empty cells (``cell``, ``ijk``: see
        ``cell_of``) to the surface: the distance to the faces of their cell, plus a cell per level
        of empty cells around it."""
        lo = self.lo + ijk * self.h  # the cell's lower corner
        r = np.minimum(p - lo, lo + self.h - p)
        r = np.minimum(np.minimum(r[:, 0], r[:, 1]), r[:, 2])  # pairwise: min(axis=1) is slower
        return np.maximum(r, 0.0) + np.maximum(self.level[cell] - 1, 0) * self.h
