"""smooth-big-folds on a broad, low fold beside narrow wrinkles (issue 12, item 4).

The sheet (edge length 1 cm) holds, along x: a flat part, one raised-cosine fold W = 40 edges
wide and 10 or 15 % of W tall, and wrinkles W / 10 wide. With ``fold_size`` = W and the preset's
default sensitivity the fold must keep at most half its amplitude, the wrinkles at least 85 %,
and the flat part (beyond the spread of the fold's weights, 1.5 W from the fold) must stay within
0.1 mm. Amplitudes are least-squares fits of the output's
heights against the known shapes (plus a constant), on rows away from the sheet's open sides.
"""

import numpy as np
import pytest

from foldsmooth_addon.core.pipeline import DetectionSettings, FOLD_HEIGHT_RATIO, run_layer
from foldsmooth_addon.core.presets import PRESETS, preset_layer
from sheets import sheet

H = 0.01  # edge length (m)
W = 40 * H  # the fold's width


def fold(x, height):
    u = (x - 2 * W) / W
    return np.where((u >= 0) & (u <= 1), 0.5 * height * (1 - np.cos(2 * np.pi * u)), 0.0)


def wrinkles(x):
    w = W / 10
    return np.where((x >= 4.5 * W) & (x <= 5.5 * W), 0.05 * w * np.sin(2 * np.pi * (x - 4.5 * W) / w), 0.0)


def fitted_amplitudes(z, x, rows):
    """Least-squares (fold, wrinkles) factors of z against the two shapes and a constant."""
    a = np.stack([fold(x, 1.0), wrinkles(x), np.ones_like(x)], axis=1)[rows]
    coef, *_ = np.linalg.lstsq(a, z[rows].astype(np.float64), rcond=None)
    return coef[0], coef[1]


@pytest.mark.parametrize("ratio", [0.10, 0.15])
def test_big_folds_reduce_a_broad_low_fold_and_keep_wrinkles(ratio):
    height = ratio * W
    pos, topo = sheet(241, 101, H, lambda x, y: fold(x, height) + wrinkles(x))
    x, y = pos[:, 0].astype(np.float64), pos[:, 1]
    rows = (y > 0.5 * W) & (y < 2.0 * W)
    f0, w0 = fitted_amplitudes(pos[:, 2], x, rows)
    assert f0 == pytest.approx(height, rel=1e-3) and w0 == pytest.approx(1.0, rel=1e-3)  # the fit reads the input
    layer = preset_layer("smooth-big-folds", H, fold_size=W)
    res = run_layer(topo, pos, layer)
    f1, w1 = fitted_amplitudes(res.positions[:, 2], x, rows)
    assert res.stats["seeds"] > 0
    assert f1 / f0 <= 0.5
    assert w1 / w0 >= 0.85
    flat = x < 0.5 * W  # beyond the layer's reach: the spread (one fold size) and the weight smoothing
    assert np.linalg.norm(res.positions[flat] - pos[flat], axis=1).max() < 1e-4


def test_fold_height_is_the_detection_threshold():
    pos, topo = sheet(241, 101, H, lambda x, y: fold(x, 0.1 * W))
    layer = preset_layer("smooth-big-folds", H, fold_size=W)
    assert layer.detection.fold_height == pytest.approx(PRESETS["smooth-big-folds"].fold_height * W)
    assert preset_layer("smooth-small-folds", H, fold_size=W).detection.fold_height == pytest.approx(FOLD_HEIGHT_RATIO * W)
    # today's sensitivity (FOLD_HEIGHT_RATIO) does not see this fold; the setting makes the difference
    from dataclasses import replace
    blind = replace(layer, detection=replace(layer.detection, fold_height=FOLD_HEIGHT_RATIO * W))
    assert run_layer(topo, pos, blind).stats["seeds"] == 0
    assert run_layer(topo, pos, layer).stats["seeds"] > 0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), True])
def test_fold_height_must_be_a_positive_length(bad):
    with pytest.raises(ValueError, match="fold_height"):
        DetectionSettings(fold_size=0.1, fold_height=bad)


@pytest.mark.parametrize("radius_edges", [8, 12, 20])
def test_big_folds_take_no_garment_curvature_for_a_fold(radius_edges):
    """A plain tube (a sleeve without folds): its curvature answers the band-pass at every vertex
    alike (the smoothed tube is thinner). smooth-big-folds' sensitivity is low enough to see a
    fold a tenth as tall as wide; measured against its own mean (``curvature_relief``) the
    response leaves no seed and no weight, and the tube keeps its radius. Without the relief
    every vertex is a seed up to 12 edges and the whole tube is smoothed thinner."""
    from dataclasses import replace

    from foldsmooth_addon.core.topology import topology_for
    from scenes import tube

    r = radius_edges * H
    verts, faces = tube(r, r, 0.6, int(round(2 * np.pi * r / H)), 61)
    topo = topology_for(len(verts), np.arange(len(faces)) * 4, np.full(len(faces), 4), np.ravel(faces))
    p = np.asarray(verts, np.float32)
    layer = preset_layer("smooth-big-folds", topo.mean_edge_length(p))
    assert layer.detection.curvature_relief
    res = run_layer(topo, p, layer)
    radius = np.linalg.norm(res.positions[:, 1:].astype(np.float64), axis=1)
    middle = (p[:, 0] > 0.1) & (p[:, 0] < 0.5)  # beyond the fold size's reach from the open ends
    assert res.stats["seeds"] == 0 and res.w_f[middle].max() < 0.05
    assert np.abs(radius - r)[middle].max() < 1e-5
    assert np.abs(radius - r).max() < 0.05 * H  # near the open ends the response changes: a little weight
    if radius_edges <= 12:
        plain = run_layer(topo, p, replace(layer, detection=replace(layer.detection, curvature_relief=False)))
        assert plain.state.seeds[middle].all()
        assert (np.linalg.norm(plain.positions[middle, 1:], axis=1) < r - 1e-3).all()


def test_curvature_relief_never_scores_above_the_plain_response():
    """The relief takes the response's local mean off, but never scores a vertex above its own
    response: flat cloth beside a tall fold (response 0, its mean not) stays at 0 instead of
    scoring the fold's halo."""
    from dataclasses import replace

    from foldsmooth_addon.core.pipeline import detect
    from sheets import three_region_sheet

    pos, topo, _ = three_region_sheet()
    edge = topo.mean_edge_length(pos)
    det = preset_layer("smooth-big-folds", edge).detection
    relief = detect(topo, pos, det, None, edge)
    plain = detect(topo, pos, replace(det, curvature_relief=False), None, edge)
    assert (relief <= plain * (1 + 1e-5) + 1e-6).all()
    beside = (pos[:, 0] >= 35) & (pos[:, 0] < 44)  # flat, up to 9 edges from the fold's foot
    assert relief[beside].max() < 0.01 and relief[pos[:, 0] >= 44].max() > 1.0
