"""Push-outs from two overlapping bodies under a sheet in motion (issue 12, "two bodies, sheet").

A sheet draped over a ball and a bar through it that slides and turns (``scenes.two_bodies_sheet``,
Blender's cloth solver, 4.6k vertices, 30 frames): the bodies are proxies 2 cm larger than the
colliders and the solver lets cloth through the moving bar, so the input has 270 to 2000
vertices a frame inside the union, up to 11 cm deep, some inside both bodies. Every preset runs
over the frames in order (the state carried), collision thickness half an edge length:

- no vertex inside either body after (the independent winding number, ``winding.py``);
- jitter over the sheet at most the input's, and at most 1.2 × the input's in the resolved
  region (vertices ever inside + 2 rings); roughness there at most the input's; without
  collision too;
- a vertex the input had inside moves at most its depth in the union (``scenes.union_depth``) +
  the thickness + 2 edge lengths (the final pass's lifts of cut edges took one or two
  vertex-frames of 33k to 2.1-2.3 edges before ``collision.LIFT_REACH``);
- smooth-big-folds: seeds flip at least 5 × less than without stabilisation. The other
  detecting presets miss that target here (3.0 × and 4.4 ×: the sheet's folds form as it falls
  and is dragged, seeds that enter and do not leave), so it is not asserted for them.
"""

from dataclasses import replace

import numpy as np
import pytest

import scenes
from foldsmooth_addon.core.collision import CollisionSettings
from foldsmooth_addon.core.fields import ring_distance
from foldsmooth_addon.core.presets import PRESETS, preset_layer

pytest.importorskip("bpy")

#: Move allowed beyond depth + thickness, in edge lengths (the issue's target; measured 1.58-1.84).
EXTRA_EDGES = 2.0
#: Spacing of the samples of the bodies' surfaces for the depth in the union (its error is below it).
DEPTH_SPACING = 0.003


@pytest.fixture(scope="session")
def two_bodies():
    scene = scenes.two_bodies_sheet()
    depth = [scenes.union_depth(scene, f, p, spacing=DEPTH_SPACING) for f, p in enumerate(scene.frames, start=1)]
    region = ring_distance(scene.topo, np.any([d > 0 for d in depth], axis=0), 2) >= 0
    return scene, scene.all_bodies(), depth, region


def _layer(scene, name, collision=True):
    layer = preset_layer(name, scene.edge)
    return replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge)) if collision else layer


def _quality(scene, region, outs):
    """(jitter over the sheet, jitter in the region, roughness in the region), over the input's."""
    j = scenes.jitter(outs) / scenes.jitter(scene.frames)
    jr = scenes.jitter_per_vertex(outs)[region].mean() / scenes.jitter_per_vertex(scene.frames)[region].mean()
    r = (np.mean([scenes.roughness(scene.topo, o, region) for o in outs])
         / np.mean([scenes.roughness(scene.topo, p, region) for p in scene.frames]))
    return j, jr, r


def test_the_sheet_is_in_both_bodies_and_through_the_bar(two_bodies):
    scene, _, depth, region = two_bodies
    assert 4000 < scene.topo.n_verts < 5000 and len(scene.frames) == 30
    counts = [int((d > 0).sum()) for d in depth]
    assert min(counts) > 200 and max(counts) > 1500
    assert max(float(d.max()) for d in depth) > 0.09  # through the bar (radius 11 cm)
    both = []
    for f, p in enumerate(scene.frames, start=1):
        dist = np.stack([scenes.capsule_distance(p.astype(np.float64), a, b, r) for a, b, r in scene.capsules(f)])
        both.append(int((dist < 0).all(axis=0).sum()))
        # the union's depth where only the ball holds a point: the ball's exact depth
        ball, bar = dist
        only = (ball < 0) & (bar > 0.05)
        assert only.sum() > 100
        np.testing.assert_allclose(depth[f - 1][only], -ball[only], atol=DEPTH_SPACING)
    assert max(both) > 20  # the overlap holds cloth
    assert region.sum() < 0.9 * scene.topo.n_verts
    # the cloth moves: the bar drags it (the input's jitter is not a resting sheet's)
    assert scenes.jitter(scene.frames) > 1e-3


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_push_outs_from_two_overlapping_bodies(two_bodies, name):
    scene, bodies, depth, region = two_bodies
    th = 0.5 * scene.edge
    results = scenes.play(scene, _layer(scene, name), bodies)
    outs = [r.positions for r in results]
    for f, out in enumerate(outs, start=1):
        assert not scene.inside_union(f, out).any(), f"frame {f}"
        assert results[f - 1].stats["collision"]["max_depth_after"] == 0.0
    j, jr, r = _quality(scene, region, outs)
    assert j <= 1.0, f"jitter x{j:.3f} over the sheet"
    assert jr <= 1.2, f"jitter x{jr:.3f} in the resolved region"
    assert r <= 1.0, f"roughness x{r:.3f} in the resolved region"
    extra = max(float(((np.linalg.norm(o - p, axis=1) - d - th)[d > 0]).max()) for p, o, d in zip(scene.frames, outs, depth))
    assert extra <= EXTRA_EDGES * scene.edge, f"{extra / scene.edge:.2f} edges beyond depth + thickness"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_move_step_holds_no_push_beyond_the_bound(two_bodies, name):
    """With the layer's move step on (``LayerSettings.move_step``, half an edge) a vertex the
    input has inside still ends within its depth + thickness + 2 edges: its held-back move is no
    longer than the layer's own (held at full length, a push that shrinks kept cloth 2.5-2.6 edges
    beyond), and none is left inside."""
    scene, bodies, depth, _ = two_bodies
    th = 0.5 * scene.edge
    results = scenes.play(scene, replace(_layer(scene, name), move_step=0.5 * scene.edge), bodies)
    assert sum(r.stats["moves_limited"] for r in results) > 1000
    outs = [r.positions for r in results]
    for f, out in enumerate(outs, start=1):
        assert not scene.inside_union(f, out).any(), f"frame {f}"
    extra = max(float(((np.linalg.norm(o - p, axis=1) - d - th)[d > 0]).max()) for p, o, d in zip(scene.frames, outs, depth))
    assert extra <= EXTRA_EDGES * scene.edge, f"{extra / scene.edge:.2f} edges beyond depth + thickness"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_no_added_jitter_without_collision(two_bodies, name):
    scene, _, _, region = two_bodies
    j, jr, r = _quality(scene, region, [res.positions for res in scenes.play(scene, _layer(scene, name, False))])
    assert j <= 1.0 and jr <= 1.0 and r <= 1.0, (j, jr, r)


def test_seeds_flip_less_with_stabilisation(two_bodies):
    """smooth-big-folds: seeds entering or leaving per frame at least 5 × fewer than with every
    temporal stabilisation off (measured 5.1 ×; smooth-small-folds 3.0 ×, cleanup-crumpling 4.4 ×)."""
    scene, *_ = two_bodies
    layer = _layer(scene, "smooth-big-folds", False)
    played = scenes.play(scene, layer)
    stable = scenes.seed_flips(played)
    bare = scenes.seed_flips(scenes.play(scene, scenes.unstabilised(layer)))
    assert np.mean([r.stats["seeds"] for r in played]) > 100
    assert stable * 5 <= bare, f"{bare / max(stable, 1e-9):.1f}x fewer flips"
