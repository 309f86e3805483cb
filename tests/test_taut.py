"""Cloth the simulation stretched far past its rest (pins pulled faster than the solver follows)
is taut: it has no fold to smooth, and the smoothing leaves it as simulated (``weights.taut_share``)
instead of dragging the cloth beside the stretched edges along them."""

import numpy as np
import pytest

from meshes import grid
from foldsmooth_addon.core import weights
from foldsmooth_addon.core.pipeline import run_layer
from foldsmooth_addon.core.presets import preset_layer
from foldsmooth_addon.core.topology import topology_for

N = 31
EDGE = 0.8 / (N - 1)


def _pulled(stretch_edges):
    """A wrinkled sheet whose last row (pinned) is pulled ``stretch_edges`` edges away: its edges
    to the next row stretched to ``1 + stretch_edges`` times their rest length."""
    pos, starts, sizes, corners = grid(N, N, 0.8)
    topo = topology_for(N * N, starts, sizes, corners)
    rest = pos.astype(np.float32)
    p = rest.astype(np.float64)
    p[:, 2] += 0.3 * EDGE * np.sin(p[:, 0] * 60) * np.cos(p[:, 1] * 50)
    row = np.arange(N * (N - 1), N * N)
    p[row, 1] += stretch_edges * EDGE
    pins = np.zeros(N * N, np.float32)
    pins[row] = 1.0
    return topo, rest, p.astype(np.float32), pins


def _moves(topo, rest, p, pins, name, monkeypatch=None, off=False):
    if off:
        monkeypatch.setattr(weights, "TAUT_FROM", np.inf)
    res = run_layer(topo, p, preset_layer(name, EDGE), rest=rest, pinned=pins)
    return np.linalg.norm(res.positions - p, axis=1) / EDGE, res.stats


@pytest.mark.parametrize("name", ["smooth-small-folds", "cleanup-crumpling", "smooth-all"])
def test_cloth_stretched_far_past_its_rest_is_not_dragged_along(name, monkeypatch):
    """A tester's tablecloth pulled off a table by hooked pins: edges beside the pins 34 times
    their rest length, and the smoothing took the vertex beside them 15 edges off the simulation."""
    topo, rest, p, pins = _pulled(12)
    moved, stats = _moves(topo, rest, p, pins, name)
    assert moved.max() < 0.5 and stats["taut"] == 2 * N  # the row beside the pins and the pins (measured 0.13-0.31)
    dragged, stats = _moves(topo, rest, p, pins, name, monkeypatch, off=True)
    assert dragged.max() > 1.5 and "taut" not in stats  # the case (measured 1.6-4.9)
    assert np.median(moved[: N * (N - 3)]) > 0.5 * np.median(dragged[: N * (N - 3)])  # the wrinkles still smoothed


def test_cloth_stretched_less_than_twice_is_smoothed_as_before(monkeypatch):
    topo, rest, p, pins = _pulled(0.9)
    moved, stats = _moves(topo, rest, p, pins, "smooth-small-folds")
    before, _ = _moves(topo, rest, p, pins, "smooth-small-folds", monkeypatch, off=True)
    np.testing.assert_array_equal(moved, before)
    assert "taut" not in stats


def test_without_a_rest_nothing_is_taut():
    """No reference is taken from another frame (the first's): a frame computed from scratch would
    differ from the same frame in playback (tests/test_overlap.py's frames without reuse)."""
    topo, rest, p, pins = _pulled(12)
    layer = preset_layer("smooth-small-folds", EDGE)
    first = run_layer(topo, rest, layer, pinned=pins, frame=1)
    res = run_layer(topo, p, layer, pinned=pins, frame=2, state=first.state)
    assert "taut" not in res.stats


@pytest.mark.parametrize("name", ["cleanup-crumpling", "smooth-all"])
def test_a_spike_is_smoothed_back_as_before(name, monkeypatch):
    """A single vertex the solver threw 4 edges out stretches every edge of its own alike: no taut
    cloth (faded by its longest edge alone it stayed 4 edges out; tester D). Its neighbours, each
    pulled along one edge, stay: the spike comes down as far as without the fade or further."""
    topo, rest, p, pins = _pulled(0.0)
    k = (N // 2) * N + N // 2
    p = p.copy()
    base = float(p[k, 2])
    p[k, 2] += 4 * EDGE
    left = run_layer(topo, p, preset_layer(name, EDGE), rest=rest).positions[k, 2] - base
    monkeypatch.setattr(weights, "TAUT_FROM", np.inf)
    before = run_layer(topo, p, preset_layer(name, EDGE), rest=rest).positions[k, 2] - base
    assert left < 0.4 * EDGE and left <= before + 1e-6 * EDGE  # (measured 0.19-0.30 edges; 0.35-0.56 before)
