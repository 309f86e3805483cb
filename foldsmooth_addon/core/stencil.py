"""Sums (and ORs and maxima) over neighbour columns, read as shifted slices where the vertex order is grid-like.

A neighbour table slot ``idx`` says, for each column j of a range, which column of ``x`` to read.
On meshes made from grids (Blender's grid and plane primitives, their subdivisions) most entries
of a slot are ``j + offset`` for one fixed offset, so the slot is ``x[..., j0 + offset:j1 +
offset]``, a view, and only the other columns need a gather. That halves the time of a smoothing
step there; on other meshes every slot is gathered as before. The sums are the same sums in the
same order either way: bit for bit the same results.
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
