"""Sums (and ORs and maxima) over neighbour columns, read as shifted slices where the vertex order is grid-like.

A neighbour table slot ``idx`` says, for each column j of a range, which column of ``x`` to read.
On meshes made from grids (Blender's grid and plane primitives, their subdivisions) most entries
of a slot are ``j + offset`` for one fixed offset, so the slot is ``x[..., j0 + offset:j1 +
offset]``, a view, and only the other columns need a gather. That halves the time of a smoothing
step there; on other meshes every slot is gathered as before. The sums are the same sums in the
same order either way: bit for bit the same results. On a ``quad_grid`` mesh, :class:`GridStencil`
reads every slot of whole rows as 2-D views, with no column gathered at all.
"""

from __future__ import annotations

import numpy as np

#: A slot whose entries sit at one fixed offset for at least this fraction of its columns is read
#: as a shifted slice; the others are gathered.
SHIFT_FRACTION = 0.75


def _plan(idx: np.ndarray, lo: int, sources: int):
    """(offset, a, b, other columns) for a slot of columns lo, lo + 1, ... reading from
    ``sources`` columns, or None when it is better gathered."""
    size = idx.size
    if size == 0:
        return None
    off = idx - np.arange(lo, lo + size)
    guess = int(np.median(off[::max(1, size // 255)]))  # a sample's median: the offset most take
    a, b = max(0, -guess - lo), min(size, sources - guess - lo)
    match = off == guess
    if a >= b or np.count_nonzero(match) < SHIFT_FRACTION * size:
        return None
    match[:a] = False
    match[b:] = False
    return guess, a, b, np.flatnonzero(~match)


class Stencil:
    """The slots (index arrays, one entry per column) of the columns ``lo:lo + n`` of a field with
    ``sources`` columns (the last axis of the arrays passed in)."""

    def __init__(self, slots, lo: int, sources: int):
        self.slots = slots
        self.lo = lo
        self.plans = [_plan(idx, lo, sources) for idx in slots]

    def sum(self, x: np.ndarray, acc: np.ndarray, tmp: np.ndarray) -> np.ndarray:
        """acc = Σ over the slots of x[..., slot], slot by slot in order (tmp: scratch of acc's shape)."""
        for k, (idx, plan) in enumerate(zip(self.slots, self.plans)):
            if plan is None:
                np.take(x, idx, axis=-1, out=acc if k == 0 else tmp, mode="clip")
                if k:
                    np.add(acc, tmp, out=acc)
                continue
            off, a, b, other = plan
            src = x[..., self.lo + a + off:self.lo + b + off]
            if k == 0:
                acc[..., a:b] = src
                if other.size:
                    acc[..., other] = np.take(x, idx[other], axis=-1, mode="clip")
                continue
            saved = acc[..., other] if other.size else None  # these columns add their own neighbour
            np.add(acc[..., a:b], src, out=acc[..., a:b])
            if other.size:
                acc[..., other] = saved + np.take(x, idx[other], axis=-1, mode="clip")
        return acc

    def max(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = max(out, x[slot]) for every slot."""
        for idx, plan in zip(self.slots, self.plans):
            if plan is None:
                np.maximum(out, np.take(x, idx, mode="clip"), out=out)
                continue
            off, a, b, other = plan
            saved = out[other]  # the slice brings a wrong neighbour into these
            np.maximum(out[a:b], x[self.lo + a + off:self.lo + b + off], out=out[a:b])
            out[other] = np.maximum(saved, np.take(x, idx[other], mode="clip"))
        return out

    def any(self, mask: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out |= mask[slot] for every slot (boolean)."""
        for idx, plan in zip(self.slots, self.plans):
            if plan is None:
                out |= np.take(mask, idx, mode="clip")
                continue
            off, a, b, other = plan
            saved = out[other]  # the slice ORs a wrong neighbour into these
            out[a:b] |= mask[self.lo + a + off:self.lo + b + off]
            out[other] = saved | np.take(mask, idx[other], mode="clip")
        return out


def stencil_for(slots, lo: int, sources: int, grid=None):
    """A :class:`GridStencil` when the slots are the whole four-wide neighbour table of the
    ``quad_grid`` ``grid`` (its columns ``lo:lo + n`` whole rows, padding at column V), else a
    :class:`Stencil`."""
    if grid is not None and len(slots) == 4 and min(grid) >= 3 and sources == grid[0] * grid[1] + 1:
        hi = lo + slots[0].size
        if lo % grid[1] == 0 and (hi % grid[1] == 0 or hi == sources):
            return GridStencil(grid, lo, hi)
    return Stencil(slots, lo, sources)


class GridStencil:
    """``Stencil`` of the whole neighbour table of a ``Topology.quad_grid`` mesh (rows, columns;
    at least 3 each, so the table is four wide), for the columns ``lo:hi`` (``lo`` and ``hi``
    whole rows; ``hi`` may be V + 1, the padding column). A grid vertex's neighbours, sorted by
    index as the table holds them, are up (v - nx), left, right and down (v + nx), and its
    padding slots (column V; 4 - valence of them) come after them: so the sums
    are four shifted 2-D views of whole rows and an add of the padding column on the border rows
    and columns, in the table's order. The same values as the gathers (a border vertex's sum
    starts from 0, and 0 + a = a)."""

    def __init__(self, grid, lo: int, hi: int):
        ny, nx = grid
        v = ny * nx
        if min(ny, nx) < 3 or lo % nx or not (hi % nx == 0 or hi == v + 1) or not 0 <= lo <= hi <= v + 1:
            raise ValueError(f"grid stencil columns {lo}:{hi} are not whole rows of a {ny} x {nx} grid")
        self.ny, self.nx, self.v = ny, nx, v
        self.r0, self.r1 = lo // nx, min(hi, v) // nx
        self.pad_column = hi == v + 1

    def _views(self, x, out):
        """(x's first V columns, out's rows as (..., rows, nx), the padding value (..., 1))."""
        n = (self.r1 - self.r0) * self.nx
        return x[..., :self.v], out[..., :n].reshape(*out.shape[:-1], self.r1 - self.r0, self.nx), x[..., self.v:self.v + 1]

    def _apply(self, op, x, a, pad):
        """a = op(a, neighbour) for the left, right and down neighbours, then the padding of the
        border rows and columns (the up neighbours are the caller's first operand). Flat shifted
        slices (strided 2-D ones run several times slower); the columns at the ends of the rows,
        which a flat shift gives the next or previous row's vertex, are put back after it."""
        nx, lo, hi = self.nx, self.r0 * self.nx, self.r1 * self.nx
        flat = a.reshape(*a.shape[:-2], hi - lo)  # a view: out's columns are contiguous
        for edge, (out, src) in ((0, (slice(1, None), slice(lo, hi - 1))), (-1, (slice(None, -1), slice(lo + 1, hi)))):
            saved = a[..., :, edge].copy()
            op(flat[..., out], x[..., src], out=flat[..., out])
            a[..., :, edge] = saved
        down = (min(self.r1, self.ny - 1) - self.r0) * nx  # columns with a neighbour below
        if down > 0:
            op(flat[..., :down], x[..., lo + nx:lo + nx + down], out=flat[..., :down])
        for edge in ([0] if self.r0 == 0 else []) + ([-1] if self.r1 == self.ny else []):
            op(a[..., edge, :], pad, out=a[..., edge, :])
        op(a[..., :, 0], pad, out=a[..., :, 0])
        op(a[..., :, -1], pad, out=a[..., :, -1])

    def sum(self, x: np.ndarray, acc: np.ndarray, tmp: np.ndarray = None) -> np.ndarray:
        """acc = Σ over the slots of x[..., slot] (``Stencil.sum``; no scratch needed)."""
        g, a, pad = self._views(x, acc)
        nx, lo, hi = self.nx, self.r0 * self.nx, self.r1 * self.nx
        if hi > lo:
            first = max(lo, nx)  # columns with a neighbour above
            acc[..., :first - lo] = 0.0
            acc[..., first - lo:hi - lo] = g[..., first - nx:hi - nx]
            self._apply(np.add, g, a, pad)
        if self.pad_column:  # its four slots are all padding
            acc[..., -1:] = ((pad + pad) + pad) + pad
        return acc

    def max(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = max(out, x[slot]) for every slot."""
        self._combine(np.maximum, x, out)
        return out

    def any(self, mask: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out |= mask[slot] for every slot (boolean)."""
        self._combine(np.logical_or, mask, out)
        return out

    def _combine(self, op, x, out):
        g, a, pad = self._views(x, out)
        nx, lo, hi = self.nx, self.r0 * self.nx, self.r1 * self.nx
        if hi > lo:
            first = max(lo, nx)
            op(out[..., first - lo:hi - lo], g[..., first - nx:hi - nx], out=out[..., first - lo:hi - lo])
            self._apply(op, g, a, pad)
        if self.pad_column:
            op(out[..., -1:], pad, out=out[..., -1:])
