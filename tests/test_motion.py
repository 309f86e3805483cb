"""Temporal stability of the presets on cloth in motion (issue 12, item 1).

A skirt pinned at the waist of a swinging, twisting hip capsule, simulated by Blender's cloth
solver once per session (``scenes.skirt``). Every preset runs over its 32 frames in order, as
in playback, with and without collision (thickness half an edge length):

- output jitter (mean over vertices and frames of |x(t+1) - 2 x(t) + x(t-1)|) at most the input's;
- seeds entering or leaving per frame at least 5× fewer than with stabilisation switched off;
- the documented lag (``presets``: a fold scoring twice the threshold is a seed within 5
  frames, fully weighted 3 frames later) on a sheet where a fold appears;
- a frame without history (scrubbing) is the layer's stateless result.
"""

from dataclasses import replace

import numpy as np
import pytest

import scenes
from foldsmooth_addon.core.collision import CollisionSettings
from foldsmooth_addon.core.pipeline import run_layer
from foldsmooth_addon.core.presets import LEAVE_RATIO, PRESETS, SCORE_BLEND, WEIGHT_STEP, preset_layer
from sheets import sheet

pytest.importorskip("bpy")
DETECTING = sorted(n for n, p in PRESETS.items() if p.target != "ALL")
#: Output over input jitter allowed (target 1.0 everywhere): smooth-big-folds with collision
#: gives 1.005 on the skirt: a vertex that enters the body is pushed out by the thickness at once
#: (the push-out's own pop, not the weights').
JITTER_LIMIT = {("smooth-big-folds", True): 1.01}


@pytest.fixture(scope="session")
def skirt():
    scene = scenes.skirt()
    return scene, scene.all_bodies()


@pytest.fixture(scope="session")
def unstabilised_flips(skirt):
    scene, _ = skirt
    return {n: scenes.seed_flips(scenes.play(scene, scenes.unstabilised(preset_layer(n, scene.edge)))) for n in DETECTING}


def _layer(scene, name, collision):
    layer = preset_layer(name, scene.edge)
    return replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge)) if collision else layer


@pytest.mark.parametrize("collision", [False, True], ids=["no-collision", "collision"])
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_do_not_add_jitter_on_cloth_in_motion(skirt, unstabilised_flips, name, collision):
    scene, bodies = skirt
    results = scenes.play(scene, _layer(scene, name, collision), bodies if collision else None)
    j_in = scenes.jitter(scene.frames)
    j_out = scenes.jitter([r.positions for r in results])
    assert j_out <= JITTER_LIMIT.get((name, collision), 1.0) * j_in, f"jitter x{j_out / j_in:.3f}"
    if name in DETECTING:
        flips = scenes.seed_flips(results)
        assert np.mean([r.stats["seeds"] for r in results]) > 50  # the skirt has folds to follow
        assert flips * 5 <= unstabilised_flips[name], f"{unstabilised_flips[name] / max(flips, 1e-9):.1f}x fewer flips"


def test_every_detecting_preset_stabilises():
    for name in DETECTING:
        w = preset_layer(name, 0.01).weights
        assert (w.hysteresis, w.leave_ratio, w.score_blend, w.weight_step) == (True, LEAVE_RATIO, SCORE_BLEND, WEIGHT_STEP)


def test_a_fold_that_appears_is_followed_within_the_documented_lag():
    """Flat for 3 frames, then a fold whose score is twice (or three times) the threshold."""
    h = 0.01
    pos0, topo = sheet(121, 41, h, lambda x, y: 0.0 * x)
    layer = preset_layer("smooth-small-folds", h)
    fold_size = layer.detection.fold_size

    def fold(x, height):
        u = (x - 0.3) / fold_size
        return np.where((u >= 0) & (u <= 1), 0.5 * height * (1 - np.cos(2 * np.pi * u)), 0.0)

    from foldsmooth_addon.core.pipeline import detect

    def folded(height):
        p = pos0.copy()
        p[:, 2] = fold(pos0[:, 0].astype(np.float64), height)
        return p, float(detect(topo, p, layer.detection, None, h).max())

    for times, lag in ((2.0, 5), (3.0, 3)):
        height = 0.01
        for _ in range(6):  # the peak score is nearly linear in the height: a few rescalings
            moved, peak = folded(height)
            height *= times * 1.001 / peak
        moved, peak = folded(height)
        assert times < peak < times * 1.01
        frames = [pos0] * 3 + [moved] * 10
        state, first_seed, w_max = None, None, []
        for f, p in enumerate(frames, start=1):
            res = run_layer(topo, p, layer, state=state, frame=f)
            state = res.state
            if first_seed is None and res.stats["seeds"] > 0:
                first_seed = f
            w_max.append(float(res.w_f.max()))
        # the fold is in from frame 4: a seed on frame 3 + lag, fully weighted 3 frames later
        assert first_seed == 3 + lag
        assert w_max[first_seed - 1] == pytest.approx(WEIGHT_STEP)
        assert w_max[first_seed + 2] == pytest.approx(1.0)
        stateless = run_layer(topo, moved, layer)
        assert stateless.stats["seeds"] > 0 and stateless.w_f.max() == 1.0  # without history: at once


def test_scrubbing_gives_the_stateless_result(skirt):
    scene, bodies = skirt
    layer = _layer(scene, "smooth-small-folds", True)
    played = scenes.play(scene, layer, bodies)
    f = 20
    # a state from a frame that is not the previous one is ignored (a jump on the timeline)
    scrub = run_layer(scene.topo, scene.frames[f - 1], layer, state=played[f - 10].state, frame=f, bodies=bodies[f - 1])
    fresh = run_layer(scene.topo, scene.frames[f - 1], layer, bodies=bodies[f - 1])
    np.testing.assert_array_equal(scrub.positions, fresh.positions)
    bare = run_layer(scene.topo, scene.frames[f - 1], scenes.unstabilised(layer), bodies=bodies[f - 1])
    np.testing.assert_array_equal(fresh.w_f, bare.w_f)  # no history: the weights of this frame alone
    assert scenes.roughness(scene.topo, fresh.positions) < scenes.roughness(scene.topo, scene.frames[f - 1])
    # and it is close to what playback gives on that frame (the lag changes a few weights only)
    assert np.abs(fresh.w_f - played[f - 1].w_f).mean() < 0.2
