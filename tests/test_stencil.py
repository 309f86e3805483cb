"""Shifted-slice neighbour sums (ORs, maxima): the gathers' results, bit for bit, whatever the offsets."""

import numpy as np
import pytest

from foldsmooth_addon.core import stencil
from foldsmooth_addon.core.stencil import Stencil

RNG = np.random.default_rng(21)


def _slots(lo, size, sources, offsets, noise):
    """Index slots of columns lo.. that mostly read column + offset, with ``noise`` of them random
    and the ones that would fall outside the sources sent to the last (padding) column."""
    slots = []
    for off in offsets:
        idx = np.arange(lo, lo + size) + off
        odd = RNG.random(size) < noise
        idx[odd] = RNG.integers(0, sources, odd.sum())
        idx[(idx < 0) | (idx >= sources)] = sources - 1
        slots.append(idx.astype(np.int64))
    return slots


@pytest.mark.parametrize("lo,noise", [(0, 0.0), (0, 0.1), (37, 0.2), (120, 0.6)])
def test_sum_any_and_max_are_the_gathers(lo, noise):
    sources, size = 400, 250
    slots = _slots(lo, size, sources, (-31, -1, 1, 31, 0), noise)
    st = Stencil(slots, lo, sources)
    if noise <= 0.2:
        assert all(plan is not None for plan in st.plans)  # read as slices
    else:
        assert all(plan is None for plan in st.plans)  # too irregular: gathered
    x = RNG.normal(size=(3, sources)).astype(np.float32)
    acc, tmp = np.empty((3, size), np.float32), np.empty((3, size), np.float32)
    expected = np.take(x, slots[0], axis=1)
    for idx in slots[1:]:
        expected = expected + np.take(x, idx, axis=1)
    assert np.array_equal(st.sum(x, acc, tmp), expected)
    mask = RNG.random(sources) < 0.3
    start = RNG.random(size) < 0.2
    want = start.copy()
    for idx in slots:
        want |= mask[idx]
    assert np.array_equal(st.any(mask, start.copy()), want)
    y = RNG.random(sources).astype(np.float32)
    base = RNG.random(size).astype(np.float32)
    want = base.copy()
    for idx in slots:
        want = np.maximum(want, y[idx])
    assert np.array_equal(st.max(y, base.copy()), want)


def test_one_dimensional_fields_and_no_shift_below_the_fraction(monkeypatch):
    sources, size = 300, 300
    slots = _slots(0, size, sources, (-1, 1), 0.05)
    x = RNG.normal(size=(1, sources)).astype(np.float32)
    acc, tmp = np.empty((1, size), np.float32), np.empty((1, size), np.float32)
    shifted = Stencil(slots, 0, sources).sum(x, acc, tmp).copy()
    monkeypatch.setattr(stencil, "SHIFT_FRACTION", 1.01)
    gathered = Stencil(slots, 0, sources)
    assert all(plan is None for plan in gathered.plans)
    assert np.array_equal(gathered.sum(x, acc, tmp), shifted)


@pytest.mark.parametrize("ny,nx", [(3, 3), (4, 7), (9, 5)])
def test_grid_stencil_is_the_table_bit_for_bit(ny, nx):
    """Whole rows of a quad grid's neighbour table (and the padding column) as 2-D views: the
    gathers' sums, ORs and maxima, signed zeros included, with any padding value."""
    from foldsmooth_addon.core.stencil import GridStencil, stencil_for
    from foldsmooth_addon.core.topology import Topology
    v = ny * nx
    q = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
    topo = Topology.from_polygons(v, np.arange(q.size) * 4, np.full(q.size, 4),
                                  np.stack([q, q + 1, q + nx + 1, q + nx], 1).ravel())
    assert topo.quad_grid == (ny, nx)
    slots = [np.append(s, v) for s in topo.padded_nbrs.T]  # the padding column's slots are padding
    for lo, hi in [(0, v + 1), (0, v), (nx, v + 1), ((ny - 1) * nx, v + 1), (nx, (ny - 1) * nx), (0, nx)]:
        part = [s[lo:hi] for s in slots]
        grid, gathered = stencil_for(part, lo, v + 1, topo.quad_grid), Stencil(part, lo, v + 1)
        assert isinstance(grid, GridStencil)
        for pad in (0.0, -0.0, 0.5):
            x = RNG.normal(size=(3, v + 1)).astype(np.float32)
            x[:, RNG.random(v + 1) < 0.2] = -0.0
            x[:, v] = pad
            want = gathered.sum(x, np.empty((3, hi - lo), np.float32), np.empty((3, hi - lo), np.float32)).copy()
            got = grid.sum(x, np.full((3, hi - lo), np.nan, np.float32), None)
            assert np.array_equal(got.view(np.int32), want.view(np.int32))
            y, base = x[0].copy(), RNG.normal(size=hi - lo).astype(np.float32)
            assert np.array_equal(grid.max(y, base.copy()), gathered.max(y, base.copy()))
            mask, start = RNG.random(v + 1) < 0.2, RNG.random(hi - lo) < 0.1
            mask[v] = pad != 0.0
            assert np.array_equal(grid.any(mask, start.copy()), gathered.any(mask, start.copy()))
    assert isinstance(stencil_for(slots, 0, v + 1, None), Stencil)
    assert isinstance(stencil_for([s[1:] for s in slots], 1, v + 1, topo.quad_grid), Stencil)  # not whole rows
