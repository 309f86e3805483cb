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
