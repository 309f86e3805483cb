"""A skirt's hem under the presets' borders (``ALONG``): it loses its folds with the cloth above it.

The skirt of ``scenes.skirt`` (a tube of 64 × 48 vertices, row 0 pinned at the waist, row 47 the
hem), every frame in order. Its borders sliding on their outline (``SLIDE``) and without Keep
Shape (the presets before), smooth-big-folds left the hem where the simulation had it while the
cloth above shrank by 19 mm of radius: a lip 12 mm out from the row two above, and the hem's
vertices, pulled along an outline they could not leave, in a sawtooth 3 × the input's (still
there with Keep Shape, which keeps the skirt's radius).
"""

from dataclasses import replace

import numpy as np
import pytest

import scenes
from foldsmooth_addon.core.presets import PRESETS, preset_layer

pytest.importorskip("bpy")
AROUND, ROWS = 64, 48


def ring_figures(scene, results, row):
    return scenes.ring_figures(scene, results, row, AROUND)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_the_hem_follows_the_cloth_above_it(name):
    scene = scenes.skirt()
    hem = np.flatnonzero(scene.topo.boundary)
    assert set(hem // AROUND) == {0, ROWS - 1}
    layer = preset_layer(name, scene.edge)
    assert layer.smoothing.boundary == "ALONG"
    results = scenes.play(scene, layer)
    last, above = ring_figures(scene, results, ROWS - 1), ring_figures(scene, results, ROWS - 3)
    shrink_hem = (last[:, 1, 0] - last[:, 0, 0]).mean()
    shrink_above = (above[:, 1, 0] - above[:, 0, 0]).mean()
    assert abs(shrink_hem - shrink_above) < 0.5 * scene.edge, (shrink_hem, shrink_above)  # no lip
    assert abs((last[:, 1, 1] - last[:, 0, 1]).mean()) < 0.1 * scene.edge  # not pulled up into the skirt
    assert last[:, 1, 2].mean() <= last[:, 0, 2].mean() * 1.001  # no sawtooth
    if name == "smooth-big-folds":  # the preset that moves the hem most: what the presets did before
        slide = replace(layer, smoothing=replace(layer.smoothing, boundary="SLIDE"))
        last = ring_figures(scene, scenes.play(scene, slide), ROWS - 1)
        assert last[:, 1, 2].mean() > 2 * last[:, 0, 2].mean()  # the outline's sawtooth
        before = scenes.play(scene, replace(slide, keep_shape=False))
        last, above = ring_figures(scene, before, ROWS - 1), ring_figures(scene, before, ROWS - 3)
        lip = (last[:, 1, 0] - last[:, 0, 0]).mean() - (above[:, 1, 0] - above[:, 0, 0]).mean()
        assert lip > 0.5 * scene.edge and abs(shrink_hem - shrink_above) < 0.6 * lip
        half, half_before = ring_figures(scene, results, 30), ring_figures(scene, before, 30)
        shrink, shrink_before = ((h[:, 1, 0] - h[:, 0, 0]).mean() for h in (half, half_before))
        assert shrink_before < -0.5 * scene.edge and abs(shrink) < 0.3 * abs(shrink_before)  # Keep Shape


@pytest.mark.parametrize("around, rows", [(40, 18), (64, 48)])
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_skirt_without_folds_keeps_its_hem(name, around, rows):
    """A fold-free flared skirt at rest (``meshes.flared_tube``, the waist pinned): no preset finds
    a fold at its hem nor moves it, with the rest mesh given (the add-on's default, whose moves
    the layer takes off: ``core.drift``) and without one. The detection mesh's border smoothed
    freely was pulled up into the skirt there and scored as a fold: smooth-big-folds pulled the
    hem in by 83 mm (40 × 18, 1.5 edges) and 29 mm (64 × 48); smooth-small-folds kept it as a fold."""
    from meshes import flared_tube
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.topology import topology_for
    pos, *polygons = flared_tube(around, rows)
    topo = topology_for(len(pos), *polygons)
    pinned = np.zeros(len(pos), np.float32)
    pinned[:around] = 1.0
    edge = topo.mean_edge_length(pos)
    layer = preset_layer(name, edge)
    hem = slice(len(pos) - around, len(pos))
    for rest in (pos, None):
        res = run_layer(topo, pos, layer, rest=rest, pinned=pinned)
        radius = [np.linalg.norm(x[hem, :2], axis=1).mean() for x in (pos, res.positions)]
        assert abs(radius[1] - radius[0]) < 0.05 * edge, (radius, edge, rest is None)
        assert not res.state.seeds[hem].any()
    if name == "smooth-big-folds":  # the case: with the border smoothed freely, the hem went in
        free = replace(layer.detection, smoothing=replace(layer.detection.smoothing, boundary="FREE"))
        moved = run_layer(topo, pos, replace(layer, detection=free), pinned=pinned).positions
        assert np.linalg.norm(moved[hem, :2], axis=1).mean() < radius[0] - 0.5 * edge
