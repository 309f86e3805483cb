"""What the layer's smoothing does to the rest mesh is taken off (``core.drift``): flat cloth on an
irregular mesh does not slide along itself, a coarse skirt keeps its shape at any weight, also
when the cloth has moved and turned since; folds are smoothed as before and a regular grid is
left bit for bit."""

from dataclasses import replace

import numpy as np
import pytest

from meshes import flared_tube, grid, irregular_sheet
from foldsmooth_addon.core.presets import PRESETS
from foldsmooth_addon.core.pipeline import run_layer
from foldsmooth_addon.core.presets import preset_layer
from foldsmooth_addon.core.topology import topology_for

N = 31


def _sheet(irregular: bool, size=0.8):
    """A flat N × N grid: quads, or ``irregular_sheet``'s triangles; (positions, topology)."""
    if not irregular:
        pos, starts, sizes, corners = grid(N, N, size)
        return pos.astype(np.float64), topology_for(N * N, starts, sizes, corners)
    pos, tris = irregular_sheet(N, size)
    return pos, topology_for(N * N, np.arange(len(tris)) * 3, np.full(len(tris), 3), tris.ravel())


def _turned(p, angle=0.7):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return p @ rot.T + np.array([0.3, -1.2, 2.0])


@pytest.mark.parametrize("name", ["smooth-small-folds", "smooth-all"])
def test_flat_irregular_cloth_stays_where_it_is(name):
    rest, topo = _sheet(True)
    edge = topo.mean_edge_length(rest)
    layer = preset_layer(name, edge)
    for p in (rest, _turned(rest)):  # as at rest, then moved and turned as a whole
        out = run_layer(topo, p.astype(np.float32), layer, rest=rest.astype(np.float32)).positions
        assert np.linalg.norm(out - p, axis=1).max() < 1e-3 * edge
    # without the rest (nothing to measure the slide on) it slides: the case
    slid = run_layer(topo, rest.astype(np.float32), layer).positions
    assert np.linalg.norm(slid - rest, axis=1).max() > 0.2 * edge


def test_a_fold_on_irregular_cloth_is_smoothed_as_without_the_correction():
    """A bump on the irregular sheet: the same height left as without the correction (the slide
    is along the cloth), and the flat cloth around it in place."""
    rest, topo = _sheet(True)
    edge = topo.mean_edge_length(rest)
    r2 = ((rest[:, 0] - 0.4) ** 2 + (rest[:, 1] - 0.4) ** 2) / (1.5 * edge) ** 2
    p = rest.copy()
    p[:, 2] = 2 * edge * np.exp(-r2)
    layer = preset_layer("smooth-all", edge)
    out = run_layer(topo, p.astype(np.float32), layer, rest=rest.astype(np.float32)).positions
    plain = run_layer(topo, p.astype(np.float32), layer).positions
    assert out[:, 2].max() < 0.7 * p[:, 2].max()  # smoothed (measured 0.56)
    assert abs(out[:, 2].max() - plain[:, 2].max()) < 0.05 * p[:, 2].max()  # the height kept (vertices
    # that slid sample the bump elsewhere: vertex by vertex the heights differ)
    far = r2 > 36
    assert np.linalg.norm(out[far] - p[far], axis=1).max() < 0.01 * edge
    assert np.linalg.norm(plain[far] - p[far], axis=1).max() > 0.2 * edge


def test_a_regular_grid_is_left_bit_for_bit():
    rest, topo = _sheet(False)
    rest[:, 2] = 0.02 * np.sin(rest[:, 0] * 40)  # folds: the smoothing moves it
    edge = topo.mean_edge_length(rest)
    layer = preset_layer("smooth-all", edge)
    flat = rest.copy()
    flat[:, 2] = 0
    with_rest = run_layer(topo, rest.astype(np.float32), layer, rest=flat.astype(np.float32)).positions
    without = run_layer(topo, rest.astype(np.float32), layer).positions
    np.testing.assert_array_equal(with_rest, without)
    assert np.abs(with_rest - rest).max() > 0.1 * edge


def test_the_slide_is_measured_with_the_layers_smoothing_settings():
    """Fewer iterations slide less: the slide taken off is each layer's own."""
    rest, topo = _sheet(True)
    edge = topo.mean_edge_length(rest)
    layer = preset_layer("smooth-all", edge)
    short = replace(layer, smooth_width=0.3 * layer.smooth_width)
    for lay in (layer, short):
        out = run_layer(topo, rest.astype(np.float32), lay, rest=rest.astype(np.float32)).positions
        assert np.linalg.norm(out - rest, axis=1).max() < 1e-3 * edge


def _skirt():
    """``meshes.flared_tube`` 40 × 18 (5.6 cm edges): smoothing as wide as its curvature shrinks it."""
    pos, *polygons = flared_tube(40, 18)
    return pos.astype(np.float64), topology_for(len(pos), *polygons)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_curved_rest_stays_where_it_is_at_any_weight(name):
    """The coarse skirt at rest, moved and turned as a whole, and smoothed everywhere or with a
    painted ramp of weights (the smoothing's response to weights under 1 is not proportional to
    them): it stays where it is. Without the rest smooth-big-folds pulled it in by an edge."""
    rest, topo = _skirt()
    edge = topo.mean_edge_length(rest)
    layer = replace(preset_layer(name, edge), target="ALL")
    ramp = np.clip((rest[:, 2] - 0.3) / 0.7 + 0.2 * np.cos(3 * np.arctan2(rest[:, 1], rest[:, 0])), 0, 1)
    for mask in (None, ramp.astype(np.float32)):
        for p in (rest, _turned(rest)):
            out = run_layer(topo, p.astype(np.float32), layer, rest=rest.astype(np.float32), mask=mask).positions
            assert np.linalg.norm(out - p, axis=1).max() < 1e-3 * edge, (name, mask is None)
    if name == "smooth-big-folds":  # the case
        shrunk = run_layer(topo, rest.astype(np.float32), layer).positions
        assert np.linalg.norm(shrunk - rest, axis=1).max() > 0.5 * edge


def test_a_fold_on_a_curved_rest_is_smoothed_and_the_rest_kept():
    """A bulge on the coarse skirt (outwards, 1.5 edges, on one side of it), smoothed everywhere
    by smooth-big-folds' smoothing: the bulge goes, down to the rest's surface and not under it,
    and the far side stays where it is (without the rest both are pulled in)."""
    rest, topo = _skirt()
    edge = topo.mean_edge_length(rest)
    a = np.arctan2(rest[:, 1], rest[:, 0])
    radial = np.stack([np.cos(a), np.sin(a), 0 * a], axis=1)
    bump = 1.5 * edge * np.exp(-(a / 0.3) ** 2 - ((rest[:, 2] - 0.6) / 0.1) ** 2)
    p = rest + radial * bump[:, None]
    layer = replace(preset_layer("smooth-big-folds", edge), target="ALL")
    out = run_layer(topo, p.astype(np.float32), layer, rest=rest.astype(np.float32)).positions
    plain = run_layer(topo, p.astype(np.float32), layer).positions

    def height(x):  # the bulge's height over the rest, along the radius, at its top
        top = np.argmax(bump)
        return float((x[top] - rest[top]) @ radial[top])

    # smoothed to a tenth over the rest mesh (measured 0.10); without the rest the whole skirt is
    # pulled in, the bulge's top to under the rest (-0.42)
    assert -0.05 * height(p) < height(out) < 0.2 * height(p)
    assert height(plain) < -0.2 * height(p)
    far = np.abs(np.abs(a) - np.pi) < 1.0
    assert np.linalg.norm(out[far] - rest[far], axis=1).max() < 0.02 * edge
    assert np.linalg.norm(plain[far] - rest[far], axis=1).max() > 0.2 * edge


def test_the_frame_of_a_vertex_on_one_sliver_turns_with_the_cloth():
    """A hem vertex on a single triangle of about 175 degrees (a triangulated garment's hem): a
    small move of it out of the cloth's plane turns that triangle's normal far, and with it the
    frame the rest's move is carried in (a skirt's hem 1.6x rougher than the simulation's on the
    frame it turned 70 degrees). Its frame takes in its neighbours' normals: it turns with the
    cloth, not with the sliver."""
    from foldsmooth_addon.core.geometry import vertex_frames_t
    pos, starts, sizes, corners = grid(N, N, 0.8)
    edge = 0.8 / (N - 1)
    a, b = 10, 11  # on the hem row y = 0
    m = len(pos)
    pos = np.vstack([pos, (pos[a] + pos[b]) / 2 - [0.0, 0.04 * edge, 0.0]]).astype(np.float64)
    faces = [list(corners[s:s + k]) for s, k in zip(starts, sizes)] + [[b, a, m]]
    topo = topology_for(m + 1, np.cumsum([0] + [len(f) for f in faces[:-1]]), [len(f) for f in faces],
                        np.concatenate(faces))
    rest_n = vertex_frames_t(topo, pos.T.astype(np.float32))[2][:, m]
    lifted = pos.copy()
    lifted[m, 2] += 0.05 * edge
    moved = _turned(lifted)
    turn = _turned(np.eye(3)) - _turned(np.zeros((1, 3)))  # the rotation's rows: e_i @ R.T
    expected = rest_n @ turn
    own = np.cross(moved[a] - moved[m], moved[b] - moved[m])
    own /= np.linalg.norm(own)
    n = vertex_frames_t(topo, moved.T.astype(np.float32))[2][:, m]
    assert np.degrees(np.arccos(min(1.0, abs(own @ expected)))) > 40  # the case: the sliver's own normal turns far
    assert np.degrees(np.arccos(min(1.0, n @ expected))) < 15


@pytest.mark.parametrize("name", ["smooth-small-folds", "smooth-all"])
def test_flat_cloth_with_collapsed_quads_stays_where_it_is(name):
    """Quads collapsed onto an edge (two of their vertices moved onto the other two: a first
    neighbour on the vertex itself) left those vertices without a tangent, so their frames carried
    only the normal part of the rest's move: a static sheet whose rest is itself slid 0.9 edges
    there. Their tangent comes from the next neighbour: the sheet stays, as at rest and moved and
    turned as a whole."""
    from foldsmooth_addon.core.geometry import vertex_frames_t
    rest, topo = _sheet(False)
    edge = 0.8 / (N - 1)
    collapsed = []
    for row, col in ((5, 5), (12, 20), (22, 9)):  # the quad's upper two corners onto its lower two
        lo, hi = row * N + col, (row + 1) * N + col
        rest[hi], rest[hi + 1] = rest[lo], rest[lo + 1]
        collapsed += [lo, lo + 1, hi, hi + 1]
    t = vertex_frames_t(topo, rest.T.astype(np.float32))[0]
    assert (np.linalg.norm(t[:, collapsed], axis=0) > 0.99).all()
    layer = preset_layer(name, edge)
    for p in (rest, _turned(rest)):
        out = run_layer(topo, p.astype(np.float32), layer, rest=rest.astype(np.float32)).positions
        assert np.linalg.norm(out - p, axis=1).max() < 1e-3 * edge


def test_the_rest_move_turns_with_the_smoothed_cloth_not_with_a_neighbour():
    """The rest's move is carried in the frames of the cloth as the layer smooths it (as Corrective
    Smooth carries its deltas): a vertex's own frame turns with the direction to its first neighbour
    and with its normal where the cloth crumples, and the rest's move with it. Moving only that
    neighbour by 0.3 edges changed the output at the vertex by 0.36 edges (more than the neighbour
    moved; measured 0.025 now); a tester's sheet with a triangulated quarter popped 2.5 edges so."""
    rest, topo = _sheet(True)
    edge = topo.mean_edge_length(rest)
    layer = preset_layer("smooth-all", edge)
    r32 = rest.astype(np.float32)
    slide = np.linalg.norm(run_layer(topo, r32, layer).positions - rest, axis=1)
    inner = (~topo.boundary) & (np.abs(rest[:, :2] - 0.4) < 0.2).all(axis=1)
    v = int(np.flatnonzero(inner)[np.argmax(slide[inner])])
    assert slide[v] > 0.5 * edge  # the case: the rest's move there is large
    u = int(topo.first_nbr[v])
    d = rest[u] - rest[v]
    p = rest.copy()
    p[u] += 0.3 * edge * np.array([-d[1], d[0], 0.0]) / np.linalg.norm(d[:2])
    before = run_layer(topo, r32, layer, rest=r32).positions.astype(np.float64)
    after = run_layer(topo, p.astype(np.float32), layer, rest=r32).positions.astype(np.float64)
    change = np.linalg.norm(after - before, axis=1)
    assert change[v] < 0.1 * edge, change[v] / edge
    assert change.max() < 0.15 * edge, change.max() / edge


def _counted(topo, rest, name):
    """The layer's smoothing of the rest (as ``pipeline._rest_move`` gives it to ``rest_moves``),
    counting its runs."""
    from foldsmooth_addon.core.pipeline import _keep_shape
    from foldsmooth_addon.core.smoothing import smoother_for
    layer = preset_layer(name, topo.mean_edge_length(rest))
    runs = []

    def smooth(x, w):
        runs.append(w)
        y = smoother_for(topo).smooth(x, layer.smoothing, weight=w, rest=rest)
        return _keep_shape(topo, x, y, layer.smoothing, w), y

    return (layer.smoothing, True, name), smooth, runs


@pytest.mark.parametrize("irregular", [False, True])
def test_a_rest_no_smoothing_moves_is_not_smoothed_for_each_frames_weights(irregular):
    """A regular grid's rest is a fixed point of the smoothing (its full-weight smoothing moves
    nothing): no weight moves it, and each frame's new weights cost no smoothing of it. An
    irregular rest is smoothed with each frame's weights, with the answer it had before."""
    from foldsmooth_addon.core import drift
    rest, topo = _sheet(irregular)
    rest = rest.astype(np.float32)
    settings, smooth, runs = _counted(topo, rest, "smooth-small-folds")
    rng = np.random.default_rng(3)
    for frame in range(3):
        w = rng.uniform(0, 1, topo.n_verts).astype(np.float32)
        got = drift.rest_moves(topo, rest, w, settings, smooth)
        want = drift._moves(topo, rest, w, smooth)
        if irregular:
            assert want is not None and np.abs(want).max() > 0.05 * topo.mean_edge_length(rest)
            np.testing.assert_array_equal(got, want)
        else:
            assert got is None and want is None
    # the full weight asked once, then each frame's weights, each twice above (rest_moves, _moves)
    assert [w is None for w in runs] == [True] + [False] * (6 if irregular else 3)
