"""Every preset on a real cloth simulation (Blender's solver, simulated once per session)."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import drape_scene  # noqa: E402  (a sheet dropped on a sphere and a box)

from foldsmooth_addon.body_query import bodies_from  # noqa: E402
from foldsmooth_addon.core.collision import CollisionSettings  # noqa: E402
from foldsmooth_addon.core.pipeline import run_layer  # noqa: E402
from foldsmooth_addon.core.presets import PRESETS, preset_layer  # noqa: E402
from winding import winding_numbers  # noqa: E402

FRAMES = 24
#: Width of the folds each preset removes, in mean edge lengths (its fold size x smooth width, as
#: documented in core/presets.py): flattening them moves no vertex more than 0.28 x this (the
#: small-folds preset given the big folds' width moves the cloth 1.8 edges; as it is, 1.1).
REMOVED_WIDTH_EDGES = {"smooth-small-folds": 6.0, "smooth-big-folds": 15.0, "cleanup-crumpling": 4.5, "smooth-all": 4.0}


@pytest.fixture(scope="module")
def cloth():
    scene, obj, bodies = drape_scene.build_scene(res=40, frames=FRAMES)
    topo = drape_scene.topology_of(obj.data)
    frames, body_list = [], []
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        frames.append(drape_scene.evaluated_world(obj, dg))
        body_list.append(bodies_from(bodies, dg))
    tris = [(b.verts, b.tris) for b in body_list[-1]]
    return topo, frames, body_list, tris


def _play(topo, frames, layer, bodies=None):
    state, out = None, []
    for f, p in enumerate(frames, start=1):
        res = run_layer(topo, p, layer, state=state, frame=f, bodies=None if bodies is None else bodies[f - 1])
        state = res.state
        out.append(res)
    return out


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_on_simulated_cloth(cloth, name):
    topo, frames, bodies, tris = cloth
    edge = topo.mean_edge_length(frames[0])
    preset = PRESETS[name]
    layer = replace(preset_layer(name, edge), collision=CollisionSettings(thickness=0.25 * edge))
    results = _play(topo, frames, layer, bodies)
    free = _play(topo, frames, replace(layer, collision=None))[-1]  # the same layer without collision
    last, before = results[-1], frames[-1]
    assert np.isfinite(last.positions).all()
    assert 0.0 <= last.w_s.min() and last.w_s.max() <= 1.0
    moved = np.linalg.norm(last.positions - before, axis=1)
    assert moved.max() > 1e-3  # the layer does something on real cloth
    # and no more than flattening the folds it removes: a vertex moves less than 0.28 x their width
    assert moved.max() < 0.28 * REMOVED_WIDTH_EDGES[name] * edge, moved.max() / edge
    rough_before = drape_scene.roughness(topo, before)
    rough_after = drape_scene.roughness(topo, last.positions)
    assert rough_after < rough_before
    if name in ("smooth-small-folds", "smooth-all"):
        assert rough_after < 0.6 * rough_before
    # selectivity, from the fold weight alone: SMALL smooths 1 - w_f, BIG w_f, ALL everything
    expected = {"SMALL": 1.0 - last.w_f, "BIG": last.w_f, "ALL": np.ones_like(last.w_f)}[preset.target]
    np.testing.assert_allclose(last.w_s, expected, atol=1e-6)
    if preset.target != "ALL":
        assert last.stats["seeds"] > 0
        # vertices collision did not touch (the same output as without collision) and weight 0 stay
        untouched = np.all(last.positions == free.positions, axis=1)
        held = untouched & (expected == 0)
        # smooth-small-folds keeps its (stabilised) big folds whole; smooth-big-folds finds this
        # draped sheet a big fold nearly everywhere, so its held part may be empty
        if preset.target == "SMALL":
            assert (expected == 0).sum() > 10
        assert held.sum() >= 0.5 * (expected == 0).sum()
        assert moved[held].max(initial=0.0) == 0.0
        assert moved[expected > 0.5].max() > 0.1 * edge  # while the weighted part moves
    for verts, t in tris:  # independent check: no vertex inside a body (winding number)
        assert (winding_numbers(last.positions.astype(np.float64), verts, t) > 0.5).sum() == 0
    assert last.stats["collision"]["inside_after"] == 0 and last.stats["collision"]["max_depth_after"] == 0.0


def test_weights_are_steady_from_frame_to_frame(cloth):
    topo, frames, _, _ = cloth
    edge = topo.mean_edge_length(frames[0])
    base = preset_layer("smooth-small-folds", edge)
    steady = replace(base, weights=replace(base.weights, hysteresis=True, temporal_blend=0.5))

    def change(layer):
        res = _play(topo, frames[8:], layer)
        return np.mean([np.abs(a.w_f - b.w_f).mean() for a, b in zip(res, res[1:])])

    assert change(steady) < change(base)
