"""Temporal stability of the presets on cloth in motion (issue 12, item 1).

A skirt pinned at the waist of a swinging, twisting hip capsule, simulated by Blender's cloth
solver once per session (``scenes.skirt``). Every preset runs over its 32 frames in order, as
in playback, with and without collision (thickness half an edge length):

- output jitter (mean over vertices and frames of |x(t+1) - 2 x(t) + x(t-1)|) at most the input's;
- seeds entering or leaving per frame at least 5× fewer than with stabilisation switched off;
- the documented lag (``presets``: a fold that appears scoring s × the threshold is a seed after
  k frames, 1 - rise^k > 1 / s, its weight rising from half the threshold) and release (held
  while its score decays, then let go by at most ``WEIGHT_STEP`` a frame) on a sheet where a fold
  comes and goes; the presets that smooth what they find rise fast, the one that keeps it slowly;
- a frame without history (scrubbing) is the layer's stateless result.
"""

from dataclasses import replace

import numpy as np
import pytest

import scenes
from foldsmooth_addon.core.collision import CollisionSettings
from foldsmooth_addon.core.pipeline import run_layer
from foldsmooth_addon.core.presets import (FAST_IN, KEPT_IN, LEAVE_RATIO, PRESETS, SCORE_BLEND, SEED_SOFTNESS,
                                           WEIGHT_STEP, preset_layer)
from foldsmooth_addon.core.turning import turned, turns
from sheets import sheet

pytest.importorskip("bpy")
DETECTING = sorted(n for n, p in PRESETS.items() if p.target != "ALL")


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
    assert j_out <= j_in, f"jitter x{j_out / j_in:.3f}"
    if name in DETECTING:
        flips = scenes.seed_flips(results)
        assert np.mean([r.stats["seeds"] for r in results]) > 50  # the skirt has folds to follow
        assert flips * 5 <= unstabilised_flips[name], f"{unstabilised_flips[name] / max(flips, 1e-9):.1f}x fewer flips"


@pytest.fixture(scope="session")
def coarse_skirt():
    """The skirt at 40 × 18 vertices, from rest: it falls into its folds over the first frames."""
    return scenes.skirt(preroll=0, around=40, rows=18)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_coarse_skirt_falling_into_its_folds_does_not_pop(coarse_skirt, name):
    """With its rest mesh (as the add-on runs): the wide smoothing of smooth-big-folds, switched
    on as the folds form, moved the whole skirt with it, shape and all (×1.125 the simulation's
    jitter when only the rest's slide was taken off, ×1.28 without the rest mesh); with what it
    does to the rest mesh taken off, only the folds go (measured ×0.984-×1.0005)."""
    scene = coarse_skirt
    results = scenes.play(scene, preset_layer(name, scene.edge), rest=scene.rest)
    ratio = scenes.jitter([r.positions for r in results]) / scenes.jitter(scene.frames)
    assert ratio <= (1.0 if name == "smooth-big-folds" else 1.002), f"jitter x{ratio:.4f}"
    if name == "smooth-big-folds":
        assert np.mean([r.w_s.mean() for r in results[-10:]]) > 0.5  # it does smooth the skirt's folds


@pytest.fixture(scope="session")
def coarse_swinging_skirt():
    """The skirt at 40 × 18 vertices with its pre-roll, and its hip capsule."""
    scene = scenes.skirt(around=40, rows=18)
    return scene, scene.all_bodies()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_the_collision_meets_a_coarse_skirt_where_it_will_be(coarse_swinging_skirt, name):
    """With its rest mesh and collision (as the add-on runs): the layers' smoothing pulls the coarse
    skirt in and what Keep Shape and the rest's move add after it take the skirt back out, outside
    the hips (at the waist 8 mm from them, under the thickness). The collision, shown the smoothing's own positions,
    pushed out cloth the output never brings near the hips, which then went that much farther
    (smooth-big-folds: ×1.093 the simulation's jitter, 2873 vertex-frames pushed; shown the rest's
    move only, ×0.977 and 956); shown where the cloth will be, it leaves the skirt as the layer
    makes it."""
    scene, bodies = coarse_swinging_skirt
    layer = preset_layer(name, scene.edge)
    th = 0.5 * scene.edge
    free = scenes.play(scene, layer, rest=scene.rest)
    for f, r in enumerate(free, start=1):  # the case: the layer's output outside the hips
        (a, b, radius), = scene.capsules(f)
        assert scenes.capsule_distance(r.positions.astype(np.float64), a, b, radius).min() > 0.0
    results = scenes.play(scene, replace(layer, collision=CollisionSettings(thickness=th)), bodies, rest=scene.rest)
    assert sum(r.stats["collision"]["pushed"] for r in results) == 0
    for r, fr in zip(results, free):
        np.testing.assert_allclose(r.positions, fr.positions, rtol=0, atol=1e-4 * scene.edge)  # float32 roundings
    ratio = scenes.jitter([r.positions for r in results]) / scenes.jitter(scene.frames)
    assert ratio <= 1.0, f"jitter x{ratio:.4f}"


@pytest.fixture(scope="session")
def sleeve():
    return scenes.sleeve()


@pytest.mark.parametrize("name", DETECTING)
def test_seeds_on_a_bending_sleeve_flip_least_and_folds_are_followed(sleeve, name):
    """The sleeve on an arm bending into the torso: its folds form and move during the shot, so
    no stabilisation that admits the seeds the frames find flips less than keeping each from the
    frame it is first found (``scenes.kept_seed_flips``). Every preset is within 10 % of that
    bound, 5× fewer flips than without stabilisation where the bound allows it, and follows the
    folds the frames find: its fold weight at them is on average 0.8 or more (smooth-small-folds
    had 0.54 when it waited for a score to settle before protecting its fold)."""
    layer = preset_layer(name, sleeve.edge)
    played = scenes.play(sleeve, layer)
    bare = scenes.play(sleeve, scenes.unstabilised(layer))
    flips, flips_bare, bound = scenes.seed_flips(played), scenes.seed_flips(bare), scenes.kept_seed_flips(bare)
    assert flips <= 1.1 * bound, f"{flips:.3f} flips, {bound:.3f} kept from first"
    if 5 * bound <= flips_bare:
        assert 5 * flips <= flips_bare, f"{flips_bare / flips:.1f}x fewer flips"
    found = np.array([r.state.seeds for r in bare])
    assert found.sum() > 500
    assert np.array([r.w_f for r in played])[found].mean() >= 0.8


@pytest.fixture(scope="session")
def cape():
    scene = scenes.cape()
    return scene, scene.all_bodies()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_cape_that_keeps_folding_neither_jitters_nor_flickers(cape, name):
    """A cape on a walking, twisting torso, draping over the hips, as the add-on runs it (its rest
    mesh; with and without collision): new folds form all through the shot. No jitter added; the
    presets that smooth what they find flip 5× less than without stabilisation, within 10 % of
    ``scenes.kept_seed_flips``' bound. Smooth-small-folds waits for a fold's score to rise
    (``KEPT_IN``): no seed it admits ever leaves, but the seeds it admits late count each new fold
    against fewer seeds, 4.2× fewer flips here (5.1× admitting them at once, the bound; but then its
    jitter over the two-bodies sheet with collision went ×0.994 → ×1.009, ``test_two_bodies``)."""
    scene, bodies = cape
    layer = preset_layer(name, scene.edge)
    j_in = scenes.jitter(scene.frames)
    played = scenes.play(scene, layer, rest=scene.rest)
    collided = scenes.play(scene, replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge)), bodies,
                           rest=scene.rest)
    for results in (played, collided):
        ratio = scenes.jitter([r.positions for r in results]) / j_in
        assert ratio <= 1.0, f"jitter x{ratio:.4f}"
    if name in DETECTING:
        bare = scenes.play(scene, scenes.unstabilised(layer), rest=scene.rest)
        flips, flips_bare, bound = scenes.seed_flips(played), scenes.seed_flips(bare), scenes.kept_seed_flips(bare)
        seeds = np.array([r.state.seeds for r in played])
        assert np.array([r.state.seeds for r in bare]).sum() > 2000
        assert 5 * bound <= flips_bare  # the case: a bound that allows 5x
        if PRESETS[name].target == "SMALL":
            assert not (seeds[:-1] & ~seeds[1:]).any()  # no flicker: every seed stays
            assert 4 * flips <= flips_bare, f"{flips_bare / flips:.2f}x fewer flips"
        else:
            assert flips <= 1.1 * bound, f"{flips:.3f} flips, {bound:.3f} kept from first"
            assert 5 * flips <= flips_bare, f"{flips_bare / flips:.2f}x fewer flips"


def test_every_detecting_preset_stabilises():
    for name in DETECTING:
        w = preset_layer(name, 0.01).weights
        assert (w.hysteresis, w.leave_ratio, w.score_blend, w.seed_softness, w.weight_step) == (
            True, LEAVE_RATIO, SCORE_BLEND, SEED_SOFTNESS, WEIGHT_STEP)


def test_no_stabilisation_that_admits_every_seed_flips_less_than_keeping_them():
    """``scenes.kept_seed_flips``'s bound, on random seed sets: delaying each seed's admission,
    holding it or dropping it again never gives fewer flips; keeping from the first frame gives it."""
    from types import SimpleNamespace
    rng = np.random.default_rng(4)

    def results(seeds):
        return [SimpleNamespace(state=SimpleNamespace(seeds=s)) for s in seeds]

    for _ in range(200):
        found = rng.random((rng.integers(3, 12), 40)) < rng.uniform(0.05, 0.6)
        kept = scenes.kept_seed_flips(results(found))
        first = np.where(found.any(0), found.argmax(0), found.shape[0])
        admit = np.minimum(first + rng.integers(0, 4, found.shape[1]), found.shape[0] - 1)
        t = np.arange(found.shape[0])[:, None]
        held = (t >= admit) & (first < found.shape[0]) & ~((t > admit + 2) & (rng.random(found.shape) < 0.3))
        assert scenes.seed_flips(results(held)) >= kept - 1e-12
        assert scenes.seed_flips(results(np.logical_or.accumulate(found, axis=0))) == kept
    assert scenes.kept_seed_flips(results(np.array([[1, 0, 0], [0, 1, 0], [1, 1, 1]], bool))) == 2 / 5


def _frames_to(level, times, rise):
    """Frames until a score of ``times`` × the threshold, filtered from 0 with blend ``rise``,
    exceeds ``level`` × the threshold: the smallest k with (1 - rise^k) times > level."""
    return next(k for k in range(1, 100) if (1 - rise ** k) * times > level)


@pytest.mark.parametrize("name", ["smooth-small-folds", "smooth-big-folds"])
@pytest.mark.parametrize("times", [2.0, 1.2])
def test_a_fold_that_appears_is_followed_within_the_documented_lag(name, times):
    """Flat for 3 frames, then a fold whose score is ``times`` the threshold for 20 frames, then
    flat again: the seed comes, the weight rises and falls as ``presets`` documents."""
    h = 0.01
    pos0, topo = sheet(121, 41, h, lambda x, y: 0.0 * x)
    layer = preset_layer(name, h)
    w = layer.weights
    fold_size = layer.detection.fold_size

    def fold(x, height):
        u = (x - 0.3) / fold_size
        return np.where((u >= 0) & (u <= 1), 0.5 * height * (1 - np.cos(2 * np.pi * u)), 0.0)

    from foldsmooth_addon.core.pipeline import detect

    def folded(height):
        p = pos0.copy()
        p[:, 2] = fold(pos0[:, 0].astype(np.float64), height)
        return p, float(detect(topo, p, layer.detection, None, h).max())

    height = 0.01
    for _ in range(6):  # the peak score is nearly linear in the height: a few rescalings
        moved, peak = folded(height)
        height *= times * 1.001 / peak
    moved, peak = folded(height)
    assert times < peak < times * 1.01
    frames = [pos0] * 3 + [moved] * 20 + [pos0] * 40
    state, first_seed, w_max = None, None, []
    for f, p in enumerate(frames, start=1):
        res = run_layer(topo, p, layer, state=state, frame=f)
        state = res.state
        if first_seed is None and res.stats["seeds"] > 0:
            first_seed = f
        w_max.append(float(res.w_f.max()))
    w_max = np.array(w_max)
    # the fold is in from frame 4: a seed k frames later, the weight rising before it (from half
    # the threshold, no jump at it) by at most weight_rise a frame, and at 1 soon after
    k = _frames_to(1.0, peak, w.score_rise)
    assert first_seed == 3 + k
    assert np.flatnonzero(w_max > 0)[0] + 1 == 3 + _frames_to(1.0 - w.seed_softness, peak, w.score_rise)
    assert np.diff(w_max[:23]).max() <= w.weight_rise + 1e-6
    full = 3 + k + int(np.ceil(1 / w.weight_rise)) - 1
    assert (w_max[full - 1:23] == 1.0).all()
    # it goes on frame 24: held while the filtered score decays, then let go gradually
    falls = -np.diff(w_max[22:])
    assert falls.max() == pytest.approx(WEIGHT_STEP, abs=1e-6) and w_max[-1] == 0.0
    stateless = run_layer(topo, moved, layer)
    assert stateless.stats["seeds"] > 0 and stateless.w_f.max() == 1.0  # without history: at once


def test_presets_that_smooth_the_folds_they_find_follow_them_fast():
    for name in DETECTING:
        w = preset_layer(name, 0.01).weights
        fast = PRESETS[name].target != "SMALL"
        assert (w.score_rise, w.weight_rise) == (FAST_IN if fast else KEPT_IN)
    assert FAST_IN[0] < KEPT_IN[0] and FAST_IN[1] > KEPT_IN[1]


def test_scrubbing_gives_the_stateless_result(skirt):
    scene, bodies = skirt
    layer = _layer(scene, "smooth-small-folds", True)
    played = scenes.play(scene, layer, bodies)
    f = 20
    # a state from a frame that is not the previous one is ignored (a jump on the timeline)
    scrub = run_layer(scene.topo, scene.frames[f - 1], layer, state=played[f - 10].state, frame=f, bodies=bodies[f - 1])
    fresh = run_layer(scene.topo, scene.frames[f - 1], layer, bodies=bodies[f - 1])
    np.testing.assert_array_equal(scrub.positions, fresh.positions)
    bare = scenes.unstabilised(layer)  # the temporal settings off; the soft seeds are not temporal
    bare = replace(bare, weights=replace(bare.weights, seed_softness=layer.weights.seed_softness))
    bare = run_layer(scene.topo, scene.frames[f - 1], bare, bodies=bodies[f - 1])
    np.testing.assert_array_equal(fresh.w_f, bare.w_f)  # no history: the weights of this frame alone
    assert scenes.roughness(scene.topo, fresh.positions) < scenes.roughness(scene.topo, scene.frames[f - 1])
    # and it is close to what playback gives on that frame (the lag changes a few weights only)
    assert np.abs(fresh.w_f - played[f - 1].w_f).mean() < 0.2


@pytest.fixture(scope="session")
def box():
    return scenes.box_drape()


def test_cloth_held_still_gives_a_still_output(box):
    """The sheet on the cube held still after its last frame (a cloth cache that ends, a paused
    pose), Smooth Big Folds with collision: once the temporal filters settle (its smoothing
    weight within ``pipeline.HOLD_WEIGHT`` of a frame's) every held frame is that frame's result
    bit for bit (computed again, the collision's carried answers kept moving it, 0.08-0.17 edges
    a frame and never settling). Anything of the frame's that changes (here the body, moved
    1 mm) is computed again."""
    layer = replace(preset_layer("smooth-big-folds", box.edge), collision=CollisionSettings(thickness=0.5 * box.edge))
    bodies = box.all_bodies()
    state = scenes.play(box, layer, bodies)[-1].state
    frame, outs, held = len(box.frames), [], []
    for _ in range(30):
        frame += 1
        res = run_layer(box.topo, box.frames[-1], layer, state=state, frame=frame, bodies=bodies[-1])
        outs.append(res.positions)
        held.append(bool(res.stats.get("held")))
        state = res.state
    assert all(held[-15:]), held
    for out in outs[-15:]:
        np.testing.assert_array_equal(out, outs[-1])
    from foldsmooth_addon.body_query import body_from_arrays
    name, v, t = box.body_arrays[-1][0]
    moved = body_from_arrays(v + (0.0, 0.0, 0.001), t, name=name)
    res = run_layer(box.topo, box.frames[-1], layer, state=state, frame=frame + 1, bodies=[moved])
    assert "held" not in res.stats and not np.array_equal(res.positions, outs[-1])
    # the cloth moved by less than HOLD_MOVE edges (a layer below still settling) holds; more does not
    from foldsmooth_addon.core.pipeline import HOLD_MOVE
    for shift, holds in ((0.5 * HOLD_MOVE, True), (2.0 * HOLD_MOVE, False)):
        nudged = box.frames[-1] + np.float32([0.0, 0.0, shift * state.edge_length])
        res = run_layer(box.topo, nudged, layer, state=state, frame=frame + 1, bodies=bodies[-1])
        assert bool(res.stats.get("held")) == holds, shift


def _settling_jitter(scene, layer):
    played = [r.positions for r in scenes.play(scene, layer)]
    return scenes.jitter(played[scenes.BOX_SETTLE - 1:]) / scenes.jitter(scene.frames[scenes.BOX_SETTLE - 1:])


@pytest.mark.parametrize("name", DETECTING)
def test_folds_that_form_are_smoothed_as_they_grow(box, name):
    """A sheet falling on a cube: its folds form once and stay. A weight that lags behind a
    forming fold makes the output form it, then flatten it; fast in (``score_rise``, soft seeds,
    no rise limit) follows it: jitter at most the input's, and below what the symmetric
    filter with hard seeds gives (smooth-big-folds: ×1.22 with it). The small-fold preset keeps
    what it finds and protects it once settled: following the raw score there adds jitter.
    (smooth-big-folds gave 1.017 with its borders sliding on their outline and without Keep
    Shape, its heavy smoothing carrying the swinging sides' motion into the top; 0.974 now.)"""
    layer = preset_layer(name, box.edge)
    ratio = _settling_jitter(box, layer)
    assert ratio <= 1.0, f"jitter x{ratio:.3f}"
    w = layer.weights
    if name == "smooth-big-folds":
        lagging = replace(layer, weights=replace(w, score_rise=w.score_blend, seed_softness=0.0, weight_rise=w.weight_step))
        assert _settling_jitter(box, lagging) > 1.1 * ratio
    if name == "smooth-small-folds":  # the folds it keeps are protected once settled: less jitter than fast
        fast = replace(layer, weights=replace(w, score_rise=FAST_IN[0], weight_rise=FAST_IN[1]))
        assert _settling_jitter(box, fast) > ratio


def _hem_pops(scene, results):
    """Vertex-frames whose second difference is over half an edge beyond the input's, and the largest (edges)."""
    over = scenes.pops(scene.frames, [r.positions for r in results], scene.edge)
    return int((over > 0.5).sum()), float(over.max())


def test_a_hem_without_a_rest_mesh_keeps_the_corners_of_its_first_frame(skirt):
    """Without a rest mesh (the core alone), the corners a sliding hem holds are the first frame's in
    playback (``LayerState.corners_of``). Taken from each frame's own zigzags, hem vertices toggled
    between held and sliding, and smooth-big-folds popped the skirt's hem by up to 3 edges (672
    vertex-frames over half an edge; 17, at most 1.2 edges, with the first frame's)."""
    scene, _ = skirt
    layer = preset_layer("smooth-big-folds", scene.edge)
    played = scenes.play(scene, layer)
    np.testing.assert_array_equal(played[-1].state.corners_of, scene.frames[0])
    state, own = None, []  # each frame's own corners: the state's dropped before every frame
    for f, p in enumerate(scene.frames, start=1):
        res = run_layer(scene.topo, p, layer, state=state, frame=f)
        own.append(res)
        state = replace(res.state, corners_of=None)
    kept, kept_max = _hem_pops(scene, played)
    toggled, toggled_max = _hem_pops(scene, own)
    assert kept * 10 < toggled, (kept, toggled)
    assert kept_max < 1.5 < toggled_max, (kept_max, toggled_max)
    with_rest = scenes.play(scene, layer, rest=scene.rest)  # the add-on's way: the rest mesh's corners
    assert with_rest[-1].state.corners_of is None


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_layers_move_changes_at_most_its_step_a_frame(sleeve, name):
    """In playback each vertex's displacement by the layer (output - input) changes by at most the
    layer's move step a frame (``LayerSettings.move_step``, here half an edge; off in the presets),
    last frame's turned with the cloth (``core.turning``, tests/test_turning.py): a fold taken at
    once, a weight that jumps, comes in over a few frames. A frame without history is the
    layer's own."""
    layer = replace(preset_layer(name, sleeve.edge), move_step=0.5 * sleeve.edge)
    played = scenes.play(sleeve, layer)
    alone = run_layer(sleeve.topo, sleeve.frames[19], layer, frame=20)
    np.testing.assert_array_equal(alone.positions, run_layer(sleeve.topo, sleeve.frames[19], replace(layer, move_step=None),
                                                             frame=20).positions)
    moved = [r.positions.astype(np.float64) - p for r, p in zip(played, sleeve.frames)]
    change = max(float(np.linalg.norm(b - turned(turns(sleeve.topo, p, q), a), axis=1).max())
                 for a, b, p, q in zip(moved, moved[1:], sleeve.frames, sleeve.frames[1:]))
    assert change <= layer.move_step + 1e-6, change / sleeve.edge  # (1e-6: float32 positions about 1 m out)
    free = scenes.play(sleeve, replace(layer, move_step=None))
    free_moved = [r.positions.astype(np.float64) - p for r, p in zip(free, sleeve.frames)]
    free_change = max(float(np.linalg.norm(b - a, axis=1).max()) for a, b in zip(free_moved, free_moved[1:]))
    if name != "smooth-all":  # the case: without it the layer's move jumps (smooth-all's changes slowly)
        assert free_change > 1.5 * layer.move_step, free_change / sleeve.edge
        assert sum(r.stats["moves_limited"] for r in played) > 0


def test_a_move_step_follows_cloth_that_turns_as_a_whole(skirt):
    """The skirt's frames turned about its axis by 8° more each frame (a turntable): with the move
    step on, each frame's output is the still skirt's output turned, as without the step. Taken
    in world space, the step held the layer's move back: 2.5 edges off (a tester's flag turning
    8° a frame, 1.15 edges)."""
    scene, _ = skirt
    layer = replace(preset_layer("smooth-big-folds", scene.edge), move_step=0.5 * scene.edge)
    frames = scene.frames[:16]
    rot = [_turntable(np.radians(8.0 * f)) for f in range(len(frames))]
    still = scenes.play(replace(scene, frames=frames), layer)
    turning = scenes.play(replace(scene, frames=[p @ r.T for p, r in zip(frames, rot)]), layer)
    off = max(float(np.linalg.norm(b.positions - a.positions.astype(np.float64) @ r.T, axis=1).max())
              for a, b, r in zip(still, turning, rot))
    assert off < 1e-3 * scene.edge, off / scene.edge
    assert sum(r.stats["moves_limited"] for r in still) > 0  # the case: the step holds moves back


def test_a_move_step_keeps_its_own_copy_of_the_inputs(skirt):
    """The add-on reads every frame's cloth into one buffer: the turning skirt played through one
    array overwritten in place gives what fresh arrays give (the state held the buffer itself, so
    the turn compared a frame with itself: 0.95 edges off at 8° a frame, 1.68 at 20°)."""
    scene, _ = skirt
    layer = replace(preset_layer("smooth-big-folds", scene.edge), move_step=0.1 * scene.edge)
    frames = [p @ _turntable(np.radians(20.0 * f)).T for f, p in enumerate(scene.frames[:8])]
    fresh = scenes.play(replace(scene, frames=frames), layer)
    buffer, state = np.empty_like(frames[0], dtype=np.float32), None
    for f, (p, want) in enumerate(zip(frames, fresh), start=1):
        buffer[:] = p
        res = run_layer(scene.topo, buffer, layer, state=state, frame=f)
        np.testing.assert_array_equal(res.positions, want.positions)
        state = res.state


def _turntable(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_settings_change_shows_at_once_with_a_move_step(sleeve):
    """With the move step on, a change of the layer's settings (its Factor keyed from 1 to 0.7 on
    frame 21) is the layer's own move on that frame, as the same frame computed with the same
    history but no step; the frames after it step again (held back, the new Factor came in over
    4 frames)."""
    layer = replace(preset_layer("smooth-big-folds", sleeve.edge), move_step=0.5 * sleeve.edge)
    lower = replace(layer, factor=0.7)
    state, held = None, []
    for f, p in enumerate(sleeve.frames[:26], start=1):
        now = lower if f > 20 else layer
        res = run_layer(sleeve.topo, p, now, state=state, frame=f)
        if f == 21:
            own = run_layer(sleeve.topo, p, replace(now, move_step=None), state=state, frame=f)
            np.testing.assert_array_equal(res.positions, own.positions)
            before = np.linalg.norm(state.moved - (res.positions - p), axis=1).max()
            assert before > 2 * layer.move_step  # the case: a change larger than the step
        state = res.state
        held.append(res.stats["moves_limited"])
    assert held[20] == 0 and sum(held[21:]) > 0, held


def test_a_mask_painted_on_a_frame_shows_at_once_with_a_move_step(sleeve):
    """With the move step on, where the painted mask changes the layer's move is its own on that
    frame: the half of the sleeve painted out on frame 21 is the input there bit for bit, at once,
    while the other half keeps its step (the artist paints and sees it; held back, the cloth took
    4 frames to go back)."""
    layer = replace(preset_layer("smooth-big-folds", sleeve.edge), move_step=0.5 * sleeve.edge)
    n = sleeve.topo.n_verts
    out = np.arange(n) < n // 2
    state, moved = None, []
    for f, p in enumerate(sleeve.frames[:24], start=1):
        mask = np.where(out, 0.0, 1.0) if f > 20 else np.ones(n)
        res = run_layer(sleeve.topo, p, layer, mask=mask, state=state, frame=f)
        state = res.state
        moved.append(res.positions.astype(np.float64) - p)
    before = np.linalg.norm(moved[19], axis=1)
    assert before[out].max() > 2 * layer.move_step  # the layer had moved the painted-out half
    for d in moved[20:]:
        np.testing.assert_array_equal(d[out], 0.0)
    kept = [float(np.linalg.norm(b - a, axis=1)[~out].max()) for a, b in zip(moved[19:], moved[20:])]
    assert max(kept) <= layer.move_step + 1e-6, kept
