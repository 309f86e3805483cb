"""Keep Shape (``LayerSettings.keep_shape``): the layer smooths the wrinkles, not the garment.

Plain Laplacian smoothing shrinks what is curved at large (a sleeve gets thinner, a dome sinks
onto its body); the correction smooths the layer's displacement again, ``SHAPE_ITERATIONS`` times
as far, and takes that part back. Checked against the uniform Laplacian's known response to a
sine on a quad grid, ``g = 1 - λ (1 - cos kh) / 2`` a step, and on plain tubes whose radius is
measured directly.
"""

from dataclasses import replace

import numpy as np
import pytest

from foldsmooth_addon.core.foldsize import iterations_to_keep
from foldsmooth_addon.core.pipeline import SHAPE_ITERATIONS, LayerSettings, _shape_kept, run_layer
from foldsmooth_addon.core.presets import preset_layer
from foldsmooth_addon.core.smoothing import SmoothSettings
from foldsmooth_addon.core.topology import topology_for

H = 0.01
NX, NY = 121, 41


def quads(nx, ny):
    idx = np.arange(nx * ny).reshape(nx, ny)
    return np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)


def sine_sheet(wavelength_edges, amplitude=0.002):
    x, y = np.meshgrid(np.arange(NX) * H, np.arange(NY) * H, indexing="ij")
    shape = np.sin(2 * np.pi * x / (wavelength_edges * H)).ravel()
    p = np.stack([x.ravel(), y.ravel(), amplitude * shape], 1).astype(np.float32)
    faces = quads(NX, NY)
    topo = topology_for(len(p), np.arange(len(faces)) * 4, np.full(len(faces), 4), faces.ravel())
    middle = ((x > 0.3) & (x < 0.9) & (y > 0.12) & (y < 0.28)).ravel()  # 12+ edges from every side
    return topo, p, amplitude * shape, middle


def kept(out, p, shape, where):
    """The least-squares factor of the output's heights against the input's sine."""
    return float(np.dot(out[where, 2].astype(np.float64), shape[where]) / np.dot(shape[where], shape[where]))


@pytest.mark.parametrize("wavelength", [6, 10, 16, 30])
def test_keep_shape_response_is_q_plus_q_squared_times_one_minus_q(wavelength):
    """N plain steps keep q = g^N of a sine; the correction's second pass (2N) keeps q² of the
    displacement's, so the layer keeps q + q² (1 - q): wide shapes nearly whole, the ones N steps
    remove still removed."""
    topo, p, shape, middle = sine_sheet(wavelength)
    n, lam = 10, 0.8
    layer = LayerSettings(target="ALL", smoothing=SmoothSettings("LAPLACIAN", n, lam, boundary="SLIDE"), keep_shape=True)
    g = 1 - lam * (1 - np.cos(2 * np.pi / wavelength)) / 2
    q = g ** n
    assert SHAPE_ITERATIONS == 2
    out = run_layer(topo, p, layer).positions
    assert kept(out, p, shape, middle) == pytest.approx(q + q ** 2 * (1 - q), abs=2e-3)
    plain = run_layer(topo, p, replace(layer, keep_shape=False)).positions
    assert kept(plain, p, shape, middle) == pytest.approx(q, abs=2e-3)


def test_keep_shape_derives_the_iterations_that_keep_the_kept_fraction():
    """With a smoothing width the iteration count solves q + q² (1 - q) = smooth_keep: a fold of
    that width keeps what it kept without the correction (the count rounded to whole steps)."""
    topo, p, shape, middle = sine_sheet(12)
    lam = 0.8
    layer = LayerSettings(target="ALL", smoothing=SmoothSettings("LAPLACIAN", 1, lam, boundary="SLIDE"),
                          smooth_width=12 * H, smooth_keep=0.1, keep_shape=True)
    q = _shape_kept(0.1)
    assert q + q ** 2 * (1 - q) == pytest.approx(0.1, abs=1e-9)
    res = run_layer(topo, p, layer)
    n = iterations_to_keep(12 * H, H, q, lam)
    assert res.stats["iterations"] == n
    assert n > iterations_to_keep(12 * H, H, 0.1, lam)
    g = 1 - lam * (1 - np.cos(2 * np.pi / 12)) / 2
    assert kept(res.positions, p, shape, middle) == pytest.approx(g ** n + g ** (2 * n) * (1 - g ** n), abs=2e-3)
    assert kept(res.positions, p, shape, middle) == pytest.approx(0.1, abs=0.03)


@pytest.mark.parametrize("preset", ["smooth-small-folds", "smooth-all"])
@pytest.mark.parametrize("radius_edges", [8, 12, 20])
def test_presets_that_smooth_the_cloth_keep_a_tube_round(preset, radius_edges):
    """A plain tube (a sleeve without folds): without the correction the preset's smoothing
    thins it by 0.3-2.2 mm at 1 cm edges; with it (the presets' default) by under a sixth of that."""
    from scenes import tube

    r = radius_edges * H
    verts, faces = tube(r, r, 0.6, int(round(2 * np.pi * r / H)), 61)
    topo = topology_for(len(verts), np.arange(len(faces)) * 4, np.full(len(faces), 4), np.ravel(faces))
    p = np.asarray(verts, np.float32)
    layer = preset_layer(preset, topo.mean_edge_length(p))
    assert layer.keep_shape
    middle = (p[:, 0] > 0.15) & (p[:, 0] < 0.45)

    def thinning(out):
        return r - np.linalg.norm(out[middle, 1:].astype(np.float64), axis=1).mean()

    kept_round = thinning(run_layer(topo, p, layer).positions)
    plain = thinning(run_layer(topo, p, replace(layer, keep_shape=False)).positions)
    assert plain > 0.2e-3
    assert abs(kept_round) < plain / 6


def test_keep_shape_leaves_what_the_layer_leaves_bit_for_bit():
    """A vertex the painted mask leaves keeps its input, and a sliding border the smoothing's own
    answer (it stays on the input's border): the correction takes nothing back there."""
    topo, p, shape, middle = sine_sheet(8)
    layer = LayerSettings(target="ALL", smoothing=SmoothSettings("LAPLACIAN", 10, 0.8, boundary="SLIDE"), keep_shape=True)
    mask = (p[:, 0] < 0.6).astype(np.float32)
    out = run_layer(topo, p, layer, mask=mask).positions
    plain = run_layer(topo, p, replace(layer, keep_shape=False), mask=mask).positions
    assert np.array_equal(out[mask == 0], p[mask == 0])
    assert np.array_equal(out[topo.boundary], plain[topo.boundary])
    inner = (mask == 1) & ~topo.boundary
    assert np.abs(out[inner] - plain[inner]).max() > 1e-5  # and the correction did act inside


@pytest.mark.parametrize("preset", ["smooth-small-folds", "smooth-all"])
def test_a_cap_over_a_ball_does_not_sink_onto_it(preset):
    """Cloth draped 2 cm over a ball of radius 1 m (a sheet over a shoulder): plain smoothing
    sinks the cap's top towards the ball's centre, the presets' Keep Shape moves it a quarter as
    far or less (measured: small folds 10.3 → 0.8 mm, smooth all 4.6 → -0.8 mm)."""
    from sheets import sheet

    def z(x, y):
        return np.sqrt(np.maximum(1.0 - (x - 1.0) ** 2 - (y - 1.0) ** 2, 0.0)) * 1.02

    pos, topo = sheet(41, 41, 0.05, z)
    pos[:, :2] -= 1.0
    layer = preset_layer(preset, topo.mean_edge_length(pos))
    top = pos[:, 2] > 0.5

    def sink(out):
        return float(np.mean(np.linalg.norm(pos[top].astype(np.float64), axis=1)
                             - np.linalg.norm(out[top].astype(np.float64), axis=1)))

    plain = sink(run_layer(topo, pos, replace(layer, keep_shape=False)).positions)
    kept = sink(run_layer(topo, pos, layer).positions)
    assert plain > 2e-3
    assert abs(kept) < plain / 4
