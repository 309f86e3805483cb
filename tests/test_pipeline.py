from dataclasses import replace

import numpy as np
import pytest

from foldsmooth_addon.core import detection, weights
from foldsmooth_addon.core.fields import ring_distance
from foldsmooth_addon.core.pipeline import (DetectionSettings, LayerSettings, WeightSettings, detect,
                                            run_layer, run_stack)
from foldsmooth_addon.core.presets import PRESETS, preset_layer
from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother, smooth
from foldsmooth_addon.core.topology import Topology
from meshes import grid
from sheets import amplitude, ridge, sheet, three_region_sheet


def _retained(pos, out, region):
    return amplitude(out[:, 2], region) / amplitude(pos[:, 2], region)


def test_smooth_small_folds_preset_keeps_the_big_fold():
    pos, topo, reg = three_region_sheet()
    layer = preset_layer("smooth-small-folds", topo.mean_edge_length(pos))
    res = run_layer(topo, pos, layer)
    assert _retained(pos, res.positions, reg["wrinkles"]) <= 0.2
    assert _retained(pos, res.positions, reg["big"]) >= 0.85
    still = res.w_s == 0
    assert still.any()
    assert np.abs(res.positions[still] - pos[still]).max() < 1e-6
    assert res.stats["seeds"] > 0 and res.stats["smoothed"] < topo.n_verts


def test_smooth_big_folds_preset_flattens_the_big_fold_only():
    pos, topo, reg = three_region_sheet()
    layer = preset_layer("smooth-big-folds", topo.mean_edge_length(pos))
    res = run_layer(topo, pos, layer)
    assert _retained(pos, res.positions, reg["big"]) <= 0.5
    assert _retained(pos, res.positions, reg["wrinkles"]) >= 0.85
    still = res.w_s == 0
    assert np.abs(res.positions[still] - pos[still]).max() < 1e-6
    assert still[reg["flat"]].all()


def test_smooth_all_smooths_everything():
    pos, topo, reg = three_region_sheet()
    res = run_layer(topo, pos, preset_layer("smooth-all", 1.0))
    assert _retained(pos, res.positions, reg["wrinkles"]) < 0.3
    assert res.stats["seeds"] == 0 and res.stats["smoothed"] == topo.n_verts


def test_cleanup_crumpling_finds_and_smooths_crumpled_cloth_only():
    rng = np.random.default_rng(7)
    crumple = rng.normal(0.0, 0.4, (41, 81))  # sharp, edge-scale crumples in 20 <= x <= 35

    def z(x, y):
        patch = (x >= 20) & (x <= 35) & (y >= 10) & (y <= 30)
        return np.where(patch, crumple[np.rint(y).astype(int), np.rint(x).astype(int)], 0.0) + ridge(x, 50, 12, 4)

    pos, topo = sheet(81, 41, 1.0, z)
    x, y = pos[:, 0], pos[:, 1]
    patch = (x >= 20) & (x <= 35) & (y >= 10) & (y <= 30)
    res = run_layer(topo, pos, preset_layer("cleanup-crumpling", topo.mean_edge_length(pos)))
    seeds = res.state.seeds
    assert seeds[patch].mean() > 0.3
    near = (x >= 18) & (x <= 37) & (y >= 8) & (y <= 32)
    assert not seeds[~near].any()  # the big smooth fold is no crumple
    inner = (x >= 22) & (x <= 33) & (y >= 12) & (y <= 28)
    assert np.std(res.positions[inner, 2]) < 0.3 * np.std(pos[inner, 2])
    big = (x >= 48) & (x <= 64)
    assert amplitude(res.positions[:, 2], big) == amplitude(pos[:, 2], big)  # untouched
    still = res.w_s == 0
    assert still.sum() > topo.n_verts // 2 and np.array_equal(res.positions[still], pos[still])


def _creased(n=41, h=1.0, creases=()):
    """A sheet folded sharply (piecewise linear) along lines x = c, by the given angles."""
    def z(x, y):
        out = np.zeros_like(x)
        for c, slope in creases:
            out += np.maximum(x - c * h, 0) * slope
        return out
    return sheet(n, 21, h, z)


def test_rest_angle_detection_ignores_modelled_crease_and_finds_new_fold():
    # a ramp up at x = 10 and back to flat at x = 16 is modelled; the cloth adds the same at 30/36
    rest, topo = _creased(creases=[(10, 0.8), (16, -0.8)])
    now, _ = _creased(creases=[(10, 0.8), (16, -0.8), (30, 0.8), (36, -0.8)])
    det = DetectionSettings(position=False, angle=True, angle_reference="REST", ang_max=np.radians(20))
    layer = LayerSettings(target="BIG", detection=det, weights=WeightSettings(spread_rings=0, smooth_iterations=0))
    res = run_layer(topo, now, layer, rest=rest)
    seeds_x = now[res.state.seeds, 0]
    assert (np.abs(seeds_x - 30) < 1.01).any() and (np.abs(seeds_x - 36) < 1.01).any()
    assert np.all((np.abs(seeds_x - 30) < 1.01) | (np.abs(seeds_x - 36) < 1.01))
    # the crease is as sharp as the fold: against the smoothed mesh both are detected
    res_s = run_layer(topo, now, replace(layer, detection=replace(det, angle_reference="SMOOTHED")))
    xs = now[res_s.state.seeds, 0]
    assert (np.abs(xs - 10) < 1.01).any() and (np.abs(xs - 30) < 1.01).any()


def test_dihedral_angles_of_a_known_bend():
    rest, topo = _creased(creases=[(10, 1.0)])
    ang = detection.dihedral_angles(topo, rest)
    e = topo.edges[topo.interior_edges]
    on_crease = (rest[e[:, 0], 0] == 10) & (rest[e[:, 1], 0] == 10)
    np.testing.assert_allclose(np.abs(ang[on_crease]), np.pi / 4, atol=1e-5)
    assert np.abs(ang[~on_crease]).max() < 1e-5
    flipped = rest.copy(); flipped[:, 2] *= -1
    ang_f = detection.dihedral_angles(topo, flipped)
    np.testing.assert_allclose(ang_f[on_crease], -ang[on_crease], atol=1e-5)  # valley vs ridge


def test_nonmanifold_edges_are_skipped_without_error():
    tris = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 5]])
    pos = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1], [1.5, 1, 0.3]], np.float32)
    topo = Topology.from_triangles(6, tris)
    score = detection.angle_score(topo, pos, pos * 1.1, np.radians(10))
    assert np.isfinite(score).all() and topo.interior_edges.size == 1


def test_spreading_matches_ring_distance_and_seeds_stay_one():
    pos, fs, fz, cv = grid(9, 9)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    seeds = np.zeros(81, bool); seeds[4 * 9 + 4] = True
    ix, iy = np.arange(81) % 9, np.arange(81) // 9
    ring = np.abs(ix - 4) + np.abs(iy - 4)  # graph distance on a quad grid
    const = weights.spread(topo, seeds, 2, "CONSTANT")
    np.testing.assert_array_equal(const, (ring <= 2).astype(np.float32))
    lin = weights.spread(topo, seeds, 2, "LINEAR")
    np.testing.assert_allclose(lin, np.where(ring <= 2, 1 - ring / 3, 0), atol=1e-6)
    sm = weights.smooth_weights(topo, lin, seeds, 10)
    assert sm[seeds].min() == 1.0 and (sm > 0).sum() > (lin > 0).sum()
    assert sm.max() <= 1.0


def test_graded_weights_spread_like_seeds_and_rise_smoothly_with_the_score():
    pos, fs, fz, cv = grid(9, 9)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    ix, iy = np.arange(81) % 9, np.arange(81) // 9
    ring = np.abs(ix - 4) + np.abs(iy - 4)  # graph distance on a quad grid
    seeds = ring == 0
    for falloff in ("CONSTANT", "LINEAR"):  # binary weights: the seeds' spreading
        np.testing.assert_allclose(weights.dilate(topo, seeds.astype(np.float32), 2, falloff),
                                   weights.spread(topo, seeds, 2, falloff), atol=1e-6)
    # graded peaks (one on the border, where the grid's rows wrap): each vertex takes the largest
    # weight within 2 rings, less 1/3 a ring
    w = np.where(ring <= 1, 0.6 - 0.2 * ring, 0.0).astype(np.float32)
    w[4 * 9 + 0], w[4 * 9 + 8], w[8 * 9 + 8] = 0.9, 0.7, 0.8
    expect = np.max([np.where(np.abs(ix - i) + np.abs(iy - j) <= 2, w[j * 9 + i] - (np.abs(ix - i) + np.abs(iy - j)) / 3, 0)
                     for i in range(9) for j in range(9)], axis=0)
    np.testing.assert_allclose(weights.dilate(topo, w, 2, "LINEAR"), np.maximum(expect, 0), atol=1e-6)
    # soft seeds: smoothstep from 1 - softness to 1, seeds at 1 whatever their score
    score = np.array([0.2, 0.5, 0.625, 0.75, 0.875, 1.0, 1.5, 0.3], np.float32)
    held = np.zeros(8, bool); held[-1] = True
    t = np.clip((score - 0.5) / 0.5, 0, 1)
    np.testing.assert_allclose(weights.soft_seeds(score, held, 0.5), np.where(held, 1.0, 3 * t ** 2 - 2 * t ** 3), atol=1e-6)
    # the score filter: a rise blends with score_rise, a fall with score_blend
    np.testing.assert_allclose(weights.filter_score(np.array([1.0, 0.0], np.float32), np.array([0.0, 1.0], np.float32),
                                                    0.8, 0.25), [0.75, 0.8], atol=1e-6)
    np.testing.assert_allclose(weights.limit_step(np.array([1.0, 0.0], np.float32), np.array([0.0, 1.0], np.float32),
                                                  0.25, 1.0), [1.0, 0.75], atol=1e-6)


def test_temporal_hysteresis_reduces_flicker_and_stateless_matches_definition():
    rng = np.random.default_rng(3)
    h = 1.0
    frames = []
    for t in range(40):
        height = 4.0 * (1 + 0.08 * rng.standard_normal())  # the fold hovers around the threshold
        frames.append(sheet(61, 21, h, lambda x, y: ridge(x, 20, 12, height))[0])
    topo = sheet(61, 21, h, lambda x, y: 0 * x)[1]
    det = DetectionSettings(d_max=1.0, smoothing=SmoothSettings("LAPLACIAN", 10, 0.5))
    # calibrate d_max so that the mean fold sits on the threshold
    mean_score = detection.position_score(topo, frames[0], smooth(topo, frames[0], det.smoothing), 1.0, True)
    det = replace(det, d_max=float(np.quantile(mean_score, 0.97)))

    def flips(layer):
        state, prev, count = None, None, 0
        for f, p in enumerate(frames):
            res = run_layer(topo, p, layer, state=state, frame=f)
            if prev is not None:
                count += int((res.state.seeds != prev).sum())
            prev, state = res.state.seeds, res.state
        return count

    plain = LayerSettings(target="BIG", detection=det, weights=WeightSettings(spread_rings=0, smooth_iterations=0))
    hyst = replace(plain, weights=replace(plain.weights, hysteresis=True, leave_ratio=0.7))
    f_plain, f_hyst = flips(plain), flips(hyst)
    assert f_plain > 20
    assert f_hyst * 5 <= f_plain

    # stateless: seeds are exactly score > 1; in order with a blend: (1 - a) w + a w_prev
    res0 = run_layer(topo, frames[5], plain)
    score = detect(topo, frames[5], det, None, 1.0)
    np.testing.assert_array_equal(res0.state.seeds, score > 1)
    blend = replace(plain, weights=replace(plain.weights, temporal_blend=0.6))
    r1 = run_layer(topo, frames[0], blend, frame=0)
    r2 = run_layer(topo, frames[1], blend, state=r1.state, frame=1)
    raw2 = run_layer(topo, frames[1], plain).w_f
    np.testing.assert_allclose(r2.w_f, 0.4 * raw2 + 0.6 * r1.w_f, atol=1e-6)
    # a jump in frames drops the history: same as stateless
    r9 = run_layer(topo, frames[1], blend, state=r1.state, frame=9)
    np.testing.assert_array_equal(r9.w_f, raw2)


@pytest.mark.parametrize("subdivide", [1, 2])
def test_fold_size_separates_fold_widths_at_two_resolutions(subdivide):
    h = 1.0
    hs = h / subdivide

    def z(x, y):  # narrow folds 4 h wide and wide ones 16 h wide, each a quarter as tall as wide
        return ridge(x, 10, 4, 1) + ridge(x, 20, 4, 1) + ridge(x, 40, 16, 4) + ridge(x, 62, 16, 4)

    pos, topo = sheet(90 * subdivide + 1, 20 * subdivide + 1, hs, z)
    det = DetectionSettings(fold_size=8 * h)
    layer = LayerSettings(target="BIG", detection=det, weights=WeightSettings(spread_rings=0, smooth_iterations=0))
    seeds = run_layer(topo, pos, layer).state.seeds
    x = pos[:, 0]
    assert seeds[(x > 40) & (x < 56)].sum() > 0 and seeds[(x > 62) & (x < 78)].sum() > 0
    assert seeds[(x < 26)].sum() == 0
    assert seeds[x > 82].sum() == 0  # flat


def test_presets_are_scale_and_resolution_invariant():
    pos, topo, reg = three_region_sheet()
    big = pos * 100
    fine, topo_f, reg_f = three_region_sheet(subdivide=2)
    for name in ("smooth-small-folds", "smooth-big-folds"):
        a = run_layer(topo, pos, preset_layer(name, topo.mean_edge_length(pos))).positions
        b = run_layer(topo, big, preset_layer(name, topo.mean_edge_length(big))).positions
        # the same world-space preset on a 2x finer mesh of the same cloth: iterations follow the mesh
        c = run_layer(topo_f, fine, preset_layer(name, topo.mean_edge_length(pos))).positions
        for region in ("big", "wrinkles"):
            ra = _retained(pos, a, reg[region])
            rb = _retained(big, b, reg[region])
            rc = _retained(fine, c, reg_f[region])
            assert abs(ra - rb) < 1e-3
            assert abs(ra - rc) < 0.1, (name, region, ra, rc)


def test_stack_feeds_each_layer_into_the_next_and_skips_disabled():
    pos, topo, reg = three_region_sheet()
    h = topo.mean_edge_length(pos)
    small = preset_layer("smooth-small-folds", h)
    allx = preset_layer("smooth-all", h)
    res = run_stack(topo, pos, [small, allx])
    step = run_layer(topo, run_layer(topo, pos, small).positions, allx, edge_length=h).positions
    np.testing.assert_allclose(res.positions, step, atol=1e-6)
    res2 = run_stack(topo, pos, [small, replace(allx, enabled=False)])
    np.testing.assert_array_equal(res2.positions, run_layer(topo, pos, small).positions)
    assert res2.layers[1] is None and len(res2.stats) == 1


def test_painted_mask_and_invert_restrict_the_effect():
    pos, topo, reg = three_region_sheet()
    mask = (pos[:, 0] > 80).astype(np.float32)
    layer = preset_layer("smooth-all", topo.mean_edge_length(pos))
    res = run_layer(topo, pos, layer, mask=mask)
    assert np.array_equal(res.positions[mask == 0], pos[mask == 0])
    inv = run_layer(topo, pos, replace(layer, invert_mask=True), mask=mask)
    assert np.array_equal(inv.positions[mask == 1], pos[mask == 1])
    half = run_layer(topo, pos, replace(layer, factor=0.0), mask=mask)
    assert np.array_equal(half.positions, pos)


def test_pinned_vertices_stay_whatever_the_mask():
    pos, topo, reg = three_region_sheet()
    pinned = np.zeros(len(pos), np.float32)
    pinned[::7] = 1.0
    pinned[3::7] = 0.5
    layer = preset_layer("smooth-all", topo.mean_edge_length(pos))
    free = run_layer(topo, pos, layer)
    for inverted in (False, True):  # the pins are not the mask: inverting the mask keeps them
        res = run_layer(topo, pos, replace(layer, invert_mask=inverted), mask=np.ones(len(pos), np.float32) * (1 - inverted),
                        pinned=pinned)
        assert np.array_equal(res.positions[pinned == 1], pos[pinned == 1])
    res = run_layer(topo, pos, layer, pinned=pinned)
    assert np.array_equal(res.positions[pinned == 1], pos[pinned == 1])
    half = np.linalg.norm(res.positions - pos, axis=1)[pinned == 0.5]
    assert (half > 0).any() and half.mean() < np.linalg.norm(free.positions - pos, axis=1)[pinned == 0.5].mean()
    with pytest.raises(ValueError, match="pin weights must be"):
        run_layer(topo, pos, layer, pinned=pinned[:-1])


def test_bad_input_gives_clear_errors():
    pos, topo, _ = three_region_sheet()
    layer = preset_layer("smooth-small-folds", 1.0)
    bad = pos.copy(); bad[5, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        run_layer(topo, bad, layer)
    bad[5, 0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        run_layer(topo, bad, layer)
    with pytest.raises(ValueError, match="rest mesh has 3 vertices"):
        run_layer(topo, pos, layer, rest=pos[:3])
    empty = Topology.from_polygons(0, [], [], [])
    with pytest.raises(ValueError, match="empty"):
        run_layer(empty, np.zeros((0, 3), np.float32), layer)
    with pytest.raises(ValueError, match="rest mesh"):
        run_layer(topo, pos, replace(layer, detection=replace(layer.detection, angle=True, angle_reference="REST")))
    for make, word in [(lambda: DetectionSettings(d_max=-1), "d_max"),
                       (lambda: DetectionSettings(position=False, angle=False), "detection"),
                       (lambda: DetectionSettings(fold_size=0), "fold_size"),
                       (lambda: WeightSettings(spread_rings=-2), "spread_rings"),
                       (lambda: WeightSettings(leave_ratio=1.5), "leave_ratio"),
                       (lambda: LayerSettings(factor=2), "factor"),
                       (lambda: LayerSettings(target="HUGE"), "target"),
                       (lambda: preset_layer("nope", 1.0), "preset"),
                       (lambda: preset_layer("smooth-all", 0.0), "edge_length")]:
        with pytest.raises(ValueError, match=word):
            make()
    assert set(PRESETS) == {"smooth-small-folds", "smooth-big-folds", "cleanup-crumpling", "smooth-all"}


@pytest.mark.parametrize("name", ["smooth-small-folds", "smooth-big-folds", "cleanup-crumpling"])
def test_a_fold_size_too_wide_for_the_mesh_names_the_largest_one(name):
    """A fold size hundreds of edges wide needs more detection iterations than the smoother runs:
    the message says so and gives the largest that fits this edge length, which runs."""
    from foldsmooth_addon.core.pipeline import check_layer, detection_plan
    from foldsmooth_addon.core.smoothing import MAX_ITERATIONS
    edge = 0.05
    layer = preset_layer(name, edge)
    with pytest.raises(ValueError, match="lower the fold size") as err:
        check_layer(replace(layer, detection=replace(layer.detection, fold_size=12.0)), edge)
    text = str(err.value)
    assert text.startswith("fold size 12 is 240 edge lengths of this cloth (0.05)"), text
    most = float(text.split("at most ")[1].split()[0])
    m, n, _ = detection_plan(replace(layer.detection, fold_size=0.99 * most), edge)
    relief = 4 if layer.detection.curvature_relief else 1
    assert 0.9 * MAX_ITERATIONS < n * relief <= MAX_ITERATIONS  # the largest, nearly
    with pytest.raises(ValueError, match="lower the fold size"):
        check_layer(replace(layer, detection=replace(layer.detection, fold_size=1.02 * most)), edge)
    check_layer(preset_layer("smooth-all", edge), edge)  # no detection: any fold size


def test_spreading_and_weight_smoothing_through_a_high_valence_vertex():
    from meshes import fan, lists_to_polygons, neighbour_sets
    pos, faces = fan(64)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    nb = neighbour_sets(len(pos), faces)
    seeds = np.zeros(len(pos), bool); seeds[5] = True
    dist = ring_distance(topo, seeds, 2)
    assert set(np.flatnonzero(dist == 1)) == set(nb[5])
    assert 0 in nb[5] and set(np.flatnonzero(dist == 2)) == set().union(*[nb[v] for v in nb[5]]) - set(nb[5]) - {5}
    w0 = weights.spread(topo, seeds, 1, "LINEAR")
    for falloff in ("LINEAR", "CONSTANT"):  # graded spreading reaches the high-valence vertex's neighbours too
        np.testing.assert_allclose(weights.dilate(topo, seeds.astype(np.float32), 2, falloff),
                                   weights.spread(topo, seeds, 2, falloff), atol=1e-6)
        np.testing.assert_allclose(weights.dilate(topo, (dist == 2).astype(np.float32), 1, falloff),
                                   weights.spread(topo, dist == 2, 1, falloff), atol=1e-6)
    got = weights.smooth_weights(topo, w0, seeds, 3, lam=0.5)
    ref = w0.astype(np.float64).copy()
    for _ in range(3):  # full-mesh reference, vertex by vertex
        ref = np.array([ref[i] + 0.5 * (np.mean(ref[n]) - ref[i]) if n else ref[i] for i, n in enumerate(nb)])
        ref[seeds] = 1.0
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_layer_with_collision_keeps_the_cloth_out_of_the_body():
    import trimesh
    from foldsmooth_addon.core.body import Body
    from foldsmooth_addon.core.collision import CollisionSettings
    from winding import inside_mask
    ball = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    body = Body(ball.vertices, ball.faces, name="ball")
    # a cap of cloth lying 2 cm over the ball: smoothing shrinks it into the ball
    def z(x, y):
        return np.sqrt(np.maximum(1.0 - (x - 1.0) ** 2 - (y - 1.0) ** 2, 0.0)) * 1.02
    pos, topo = sheet(41, 41, 0.05, lambda x, y: z(x, y))
    pos[:, :2] -= 1.0
    # (Keep Shape off: it lifts the cap back off the ball after the last iterations)
    layer = replace(preset_layer("smooth-all", topo.mean_edge_length(pos)), smooth_width=0.8, smooth_keep=0.05,
                    keep_shape=False)
    plain = run_layer(topo, pos, layer)
    assert inside_mask(plain.positions, ball.vertices, ball.faces).sum() > 20  # smoothing sank it
    # evaluated every 4th iteration: the iterations after the last evaluation sink the cap again,
    # so the final pass has work, and the figures after it are measured on the output
    settings = CollisionSettings(thickness=0.01, every=4)
    assert plain.stats["iterations"] % settings.every
    hit = run_stack(topo, pos, [replace(layer, collision=settings)], bodies=[body])
    st = hit.stats[0]
    col = st["collision"]
    assert col["inside_after"] == 0 and col["max_depth_after"] == 0.0
    assert inside_mask(hit.positions, ball.vertices, ball.faces).sum() == 0  # winding number: outside
    assert col["pushed"] > 20 and col["final_pushed"] > 0 and col["max_depth_before"] > 0
    assert col["in_box_after"] == np.count_nonzero(body.in_box(hit.positions.astype(np.float64)))
    assert st["collision_ms"] > 0 and col["ms_check"] > 0


def test_position_score_is_the_distance_over_d_max():
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2)
    topo = Topology.from_triangles(len(m.vertices), m.faces)
    rng = np.random.default_rng(1)
    p = (m.vertices * (1 + 0.05 * rng.standard_normal((len(m.vertices), 1)))).astype(np.float32)
    det = smooth(topo, p, SmoothSettings("LAPLACIAN", 5))
    vec = detection.position_score(topo, p, det, 0.02, along_normal=False)
    np.testing.assert_allclose(vec, np.linalg.norm(p - det, axis=1) / 0.02, rtol=1e-5)
    ref_normals = trimesh.Trimesh(det.astype(np.float64), m.faces, process=False).vertex_normals
    nrm = detection.position_score(topo, p, det, 0.02, along_normal=True)
    # trimesh weights face normals by angle, ours by area: on a near-uniform sphere they agree closely
    np.testing.assert_allclose(nrm, np.abs(np.einsum("ij,ij->i", p - det, ref_normals)) / 0.02, atol=0.02)
    assert (nrm <= vec + 1e-5).all()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_survive_a_messy_mesh(name):
    """Triangles, quads, an n-gon, a non-manifold fin, a zero-area face and a loose vertex."""
    from meshes import lists_to_polygons
    pos, fs, fz, cv = grid(20, 20, z=lambda x, y: 0.05 * np.sin(17 * x) * np.cos(13 * y))
    faces = [list(cv[s:s + n]) for s, n in zip(fs, fz)]
    quads = faces[:40]
    faces = faces[40:] + [q[:3] for q in quads[:20]] + [[q[0], q[2], q[3]] for q in quads[:20]]
    faces += [[quads[20][0], quads[20][1], quads[21][1], quads[21][2], quads[20][2], quads[20][3]]]  # hexagon
    faces += quads[22:40]
    n = len(pos)
    extra = np.array([[0.3, 0.3, 0.4], [0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [2.0, 2.0, 2.0]], np.float32)
    pos = np.vstack([pos, extra])
    e = faces[100]
    faces += [[e[0], e[1], n]]  # a fin: the edge e0-e1 now has three faces
    faces += [[n + 1, n + 2, n + 3]]  # zero area; vertex n + 4 is loose
    fs2, fz2, cv2 = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs2, fz2, cv2)
    assert topo.nonmanifold_edges.size == 1 and topo.loose[n + 4]
    layer = preset_layer(name, topo.mean_edge_length(pos))
    state = None
    for f in range(3):
        res = run_layer(topo, pos + f * 0.001, layer, state=state, frame=f)
        state = res.state
        assert np.isfinite(res.positions).all() and np.isfinite(res.w_f).all()
    assert np.array_equal(res.positions[n + 4], (pos + 2 * 0.001)[n + 4])  # the loose vertex stays


def test_position_score_with_a_floor_is_exact_above_it():
    from foldsmooth_addon.core.geometry import vertex_normals, vertex_normals_at
    from meshes import fan, lists_to_polygons
    pos, faces = fan(64)  # the centre has more triangles than the vertex table holds
    rng = np.random.default_rng(5)
    pos = pos + rng.normal(0, 0.05, pos.shape).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    det = smooth(topo, pos, SmoothSettings("LAPLACIAN", 4))
    some = np.array([0, 3, 7, 64, 100])
    assert np.array_equal(vertex_normals_at(topo, det, some), vertex_normals(topo, det)[some])
    exact = detection.position_score(topo, pos, det, 0.01, True)
    fast = detection.position_score(topo, pos, det, 0.01, True, floor=0.8)
    above = fast > 0.8
    assert above.any() and (~above).any()
    assert np.array_equal(fast[above], exact[above])
    assert (fast >= exact - 1e-6).all()  # below the floor: an upper bound
    np.testing.assert_array_equal(exact > 1, fast > 1)
    # the smoother's (3, V) columns, as the detection passes them: the same scores bit for bit
    det_t = Smoother(topo).smooth(pos, SmoothSettings("LAPLACIAN", 4), columns=True)
    assert det_t.shape == (3, len(pos)) and np.array_equal(det_t.T, det)
    for floor, want in ((None, exact), (0.8, fast)):
        got = detection.position_score(topo, np.ascontiguousarray(pos.T), det_t, 0.01, True, floor, columns=True)
        assert np.array_equal(got, want)


@pytest.mark.parametrize("mesh", ["grid", "fan", "messy"])
def test_normal_scores_in_columns_are_the_row_formula_bit_for_bit(mesh):
    """The position score along the normal is computed on (3, V) columns: bit for bit
    |(P_o - P_d) · n| / d_max with the (V, 3) ``vertex_normals`` (as an einsum over rows), on a
    grid (its strided path), a fan whose centre overflows the triangle table, and triangles with
    a loose vertex (a zero normal); ``vertex_normals_t`` is ``vertex_normals`` transposed."""
    from foldsmooth_addon.core.geometry import vertex_normals, vertex_normals_t
    from meshes import fan, lists_to_polygons, polygons_to_lists
    rng = np.random.default_rng(7)
    if mesh == "grid":
        pos, fs, fz, cv = grid(40, 30, z=lambda x, y: 0.05 * np.sin(9 * x) * np.cos(7 * y))
    else:
        pos, faces = fan(64) if mesh == "fan" else (grid(12, 12)[0], polygons_to_lists(*grid(12, 12)[1:]))
        if mesh == "messy":
            faces = [f[:3] for f in faces] + [[f[0], f[2], f[3]] for f in faces]
            pos = np.vstack([pos, np.float32([[5.0, 5.0, 5.0]])])  # a loose vertex
        fs, fz, cv = lists_to_polygons(faces)
    pos = (pos + rng.normal(0, 0.01, pos.shape)).astype(np.float32)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    assert (topo.quad_grid is not None) == (mesh == "grid") and topo.loose.any() == (mesh == "messy")
    det = smooth(topo, pos, SmoothSettings("LAPLACIAN", 4))
    rows = vertex_normals(topo, det)
    assert np.array_equal(vertex_normals_t(topo, np.ascontiguousarray(det.T)), rows.T)
    ref = (np.abs(np.einsum("ij,ij->i", pos - det, rows)) / np.float32(0.01)).astype(np.float32)
    assert np.array_equal(detection.position_score(topo, pos, det, 0.01, True), ref)


def test_rest_angles_are_computed_once_per_rest_mesh():
    rest, topo = _creased(creases=[(10, 0.8), (16, -0.8)])
    a = detection.rest_dihedral_angles(topo, rest)
    assert detection.rest_dihedral_angles(topo, rest.copy()) is a  # same positions: reused
    np.testing.assert_array_equal(a, detection.dihedral_angles(topo, rest))
    moved = rest.copy(); moved[:, 2] *= 2
    b = detection.rest_dihedral_angles(topo, moved)
    assert b is not a and not np.allclose(a, b)


def _reference_signed_angles(topo, pos):
    """Signed dihedral angles edge by edge from unit face normals, in float64."""
    p = pos.astype(np.float64)
    faces = [topo.corner_verts[s:s + n] for s, n in zip(topo.face_start, topo.face_size)]
    fn = np.array([sum(np.cross(p[f[k]] - p[f[0]], p[f[k + 1]] - p[f[0]]) for k in range(1, len(f) - 1)) for f in faces])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    out = []
    for e, (f0, f1), fwd in zip(topo.interior_edges, topo.interior_edge_faces, topo.interior_edge_forward):
        u, v = topo.edges[e]
        d = (p[v] - p[u]) * (1 if fwd else -1)
        out.append(np.arctan2(np.dot(np.cross(fn[f0], fn[f1]), d / np.linalg.norm(d)), np.dot(fn[f0], fn[f1])))
    return np.array(out)


@pytest.mark.parametrize("kind", ["quads", "triangles"])
def test_angle_score_with_a_floor_is_exact_above_it(kind):
    pos, fs, fz, cv = grid(30, 30, z=lambda x, y: 0.05 * np.sin(20 * x) * np.cos(17 * y))
    pos[:, 2] += np.random.default_rng(3).normal(0, 0.01, len(pos)).astype(np.float32)
    if kind == "quads":
        topo = Topology.from_polygons(len(pos), fs, fz, cv)
    else:
        from meshes import triangulate_quads
        topo = Topology.from_triangles(len(pos), triangulate_quads(fs, fz, cv))
    det = smooth(topo, pos, SmoothSettings("LAPLACIAN", 4, 0.8))
    np.testing.assert_allclose(detection.dihedral_angles(topo, pos), _reference_signed_angles(topo, pos), atol=2e-5)
    ang_max = np.radians(20 if kind == "quads" else 40)
    full = detection.angle_score(topo, pos, det, ang_max)  # every edge measured
    change = np.abs(_reference_signed_angles(topo, pos) - _reference_signed_angles(topo, det)) / ang_max
    e = topo.edges[topo.interior_edges]
    ref = np.zeros(len(pos))
    np.maximum.at(ref, e[:, 0], change)
    np.maximum.at(ref, e[:, 1], change)
    np.testing.assert_allclose(full, ref, atol=1e-3)
    for floor in (0.7, 1.0):
        pruned = detection.angle_score(topo, pos, det, ang_max, floor=floor)
        above = full > floor
        assert 0.05 < above.mean() < 0.95
        assert np.array_equal(pruned > floor, above)
        assert np.array_equal(pruned[above], full[above])


@pytest.mark.parametrize("fraction", [0.02, 0.4])
def test_ring_distance_matches_breadth_first_search(fraction):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from meshes import fan, lists_to_polygons
    pos, faces = fan(64)  # the centre has more neighbours than the table holds
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    seeds = np.random.default_rng(5).random(len(pos)) < fraction
    seeds[0] = False
    e = topo.edges
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(pos),) * 2)
    ref = dijkstra(graph, directed=False, unweighted=True, indices=np.flatnonzero(seeds), min_only=True)
    ref = np.where(ref <= 3, ref, -1)
    np.testing.assert_array_equal(ring_distance(topo, seeds, 3), ref)


def test_weight_smoothing_is_the_same_on_the_whole_mesh_and_on_the_region(monkeypatch):
    import foldsmooth_addon.core.weights as wmod
    pos, fs, fz, cv = grid(40, 40)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    seeds = np.random.default_rng(9).random(len(pos)) < 0.3
    w = weights.spread(topo, seeds, 2, "LINEAR")
    dense = weights.smooth_weights(topo, w, seeds, 3)
    monkeypatch.setattr(wmod, "WHOLE_FRACTION", 1.0)
    sparse = weights.smooth_weights(topo, w, seeds, 3)
    np.testing.assert_allclose(dense, sparse, atol=1e-6)
    assert (dense[seeds] == 1).all() and 0 < dense[~seeds].mean() < 1


def test_pins_near_a_pushed_region_stay_put():
    """A wrinkled sheet lying 2 cm into the top of a ball, then lifted off it, played in order, with a
    pinned ring just outside the ball around the part inside: the collision pushes the middle out
    and spreads its thickness offset over the rings around it, and in playback lets it down over
    a few frames; pins outside it take none of it (bit for bit the input), half-pinned vertices
    half. (A pin took the change of the offsets between two evaluations: the smoothing's blend
    puts it back on its input, the next evaluation takes the last offset off and adds its own.)"""
    import trimesh
    from foldsmooth_addon.core.body import Body
    from foldsmooth_addon.core.collision import CollisionSettings

    ball = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    body = Body(ball.vertices, ball.faces, name="ball")
    pos, topo = sheet(41, 41, 0.025, lambda x, y: 0.98 + 0.01 * np.sin(25 * x) * np.sin(23 * y))  # wrinkled
    pos[:, :2] -= 0.5
    r = np.linalg.norm(pos[:, :2], axis=1)
    out = pos[:, 2] > np.sqrt(np.maximum(1.0 - r ** 2, 0.0)) + 0.003  # outside the ball (the icosphere is within it)
    pinned = np.where(out & (r < 0.3), 1.0, 0.0).astype(np.float32)  # the wrinkles' crests among the pushed troughs
    pinned[out & (r >= 0.3) & (r < 0.35)] = 0.5
    layer = replace(preset_layer("smooth-all", topo.mean_edge_length(pos)), collision=CollisionSettings(thickness=0.02))
    frames = [pos, pos, pos + np.float32([0, 0, 0.03]), pos + np.float32([0, 0, 0.03])]
    moved = {}
    for pins in (None, pinned):
        state, worst = None, np.zeros(len(pos))
        for f, p in enumerate(frames, start=1):
            res = run_layer(topo, p, layer, bodies=[body], pinned=pins, state=state, frame=f)
            state = res.state
            assert res.stats["collision"]["inside_after"] == 0
            worst = np.maximum(worst, np.linalg.norm(res.positions - p, axis=1))
            if pins is not None:
                assert np.array_equal(res.positions[pinned == 1], p[pinned == 1]), f"frame {f}"
        moved[pins is None] = worst
    assert moved[True][pinned == 1].max() > 1e-3  # unpinned, the ring moves
    assert 0 < moved[False][pinned == 0.5].mean() < moved[True][pinned == 0.5].mean()
