"""Chebyshev-accelerated Laplacian smoothing: the filter it promises, and the smoother computing it."""

import numpy as np
import pytest
from numpy.polynomial import chebyshev as npcheb

from foldsmooth_addon.core import chebyshev
from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother
from foldsmooth_addon.core.topology import Topology
from meshes import fan, grid, lists_to_polygons, ngon_disk
from sheets import amplitude, three_region_sheet

RNG = np.random.default_rng(11)
CASES = [(10, 0.8), (20, 0.5), (54, 0.8), (300, 0.8), (1000, 0.5), (10_000, 0.8)]


def _closed_form(t, steps, beta, t_min):
    """T_K(z(t)) / T_K(z(1)) from numpy's Chebyshev basis, z mapping [t_min, β] onto [-1, 1]."""
    basis = npcheb.Chebyshev.basis(steps)
    z = lambda s: (2.0 * s - beta - t_min) / (beta - t_min)  # noqa: E731
    return basis(z(t)) / basis(z(1.0))


@pytest.mark.parametrize("n,lam", [c for c in CASES if c[0] <= 300])
def test_recurrence_is_the_chebyshev_polynomial(n, lam):
    coeffs, beta, t_min = chebyshev.plan(n, lam)
    t = np.linspace(t_min, 1.0, 2001)
    np.testing.assert_allclose(chebyshev.response(t, len(coeffs), beta, t_min),
                               _closed_form(t, len(coeffs), beta, t_min), atol=1e-9)


@pytest.mark.parametrize("n,lam", CASES)
def test_plan_meets_its_bounds_with_far_fewer_steps(n, lam):
    coeffs, beta, t_min = chebyshev.plan(n, lam)
    t = np.linspace(t_min, 1.0, 400_001)
    q = chebyshev.response(t, len(coeffs), beta, t_min)
    plain = t ** n
    kept = (t >= 0) & (plain >= chebyshev.RIPPLE)
    assert np.abs(q - plain)[kept].max() <= chebyshev.TOLERANCE + 1e-6
    assert np.abs(q[~kept]).max() <= chebyshev.RIPPLE + 1e-6  # removed components stay removed
    assert q[-1] == pytest.approx(1.0)  # a flat mesh stays flat
    assert len(coeffs) * chebyshev.STEP_COST < n
    if n >= 54:
        assert len(coeffs) <= 3 * np.sqrt(n)


def test_no_plan_when_plain_steps_cost_no_more():
    for n, lam in ((2, 0.8), (3, 0.5), (5, 0.8), (8, 0.8)):
        assert chebyshev.plan(n, lam) is None
        assert SmoothSettings("LAPLACIAN", n, lam, chebyshev=True).steps == n
    for n in (9, 10, 54):
        assert len(chebyshev.plan(n, 0.8)[0]) * chebyshev.STEP_COST < n


@pytest.mark.parametrize("mesh", ["fan", "ngon", "jittered-triangles"])
def test_smoother_applies_the_filter_to_the_blended_step(mesh):
    """The smoother's result equals q(G) applied to the input, G the blended step as a matrix
    and q the plan's polynomial evaluated by the matrix three-term recurrence of T_K."""
    if mesh == "fan":
        pos, faces = fan(48)  # the centre's 48 neighbours take the high-valence path
    elif mesh == "ngon":
        pos, faces = ngon_disk(n_outer=12, rings=5)
    else:
        pos, fs, fz, cv = grid(14, 14)
        pos = pos + RNG.normal(0, 0.01, pos.shape).astype(np.float32)
        q = cv.reshape(-1, 4)
        faces = [list(f) for f in np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])]
    pos = (pos + RNG.normal(0, 0.05, pos.shape)).astype(np.float32)
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    v = topo.n_verts
    w = RNG.uniform(0.0, 1.0, v).astype(np.float32)
    w[RNG.random(v) < 0.2] = 0.0
    w[RNG.random(v) < 0.3] = 1.0
    n, lam = 40, 0.8
    settings = SmoothSettings("LAPLACIAN", n, lam, chebyshev=True)
    out = Smoother(topo).smooth(pos, settings, weight=w)

    coeffs, beta, t_min = chebyshev.plan(n, lam)
    wd = w.astype(np.float64)
    m = np.zeros((v + 1, v + 1))
    for i in range(v):
        nb = topo.neighbours_of(np.array([i]))
        m[i, i] = wd[i] * (1.0 - lam)
        np.add.at(m[i], nb, wd[i] * lam / nb.size)
    m[v, v] = 1.0
    c = (1.0 - wd)[:, None] * pos.astype(np.float64)  # G(x) = M x + c: the blend's P_o term
    expected = np.empty((v, 3))
    for axis in range(3):
        g = m.copy()  # G on [x; 1], one coordinate at a time
        g[:v, v] = c[:, axis]
        z = (2.0 * g - (beta + t_min) * np.eye(v + 1)) / (beta - t_min)
        t_prev, t_cur = np.eye(v + 1), z
        for _ in range(len(coeffs) - 1):
            t_prev, t_cur = t_cur, 2.0 * z @ t_cur - t_prev
        sigma = (2.0 - beta - t_min) / (beta - t_min)
        q = t_cur / npcheb.Chebyshev.basis(len(coeffs))(sigma)
        vec = np.append(pos[:, axis].astype(np.float64), 1.0)
        expected[:, axis] = (q @ vec)[:v]
    scale = np.abs(pos).max()
    np.testing.assert_allclose(out, expected, atol=2e-5 * scale)
    held = w == 0
    assert np.array_equal(out[held], pos[held])  # exactly, not up to rounding


def test_close_to_the_plain_steps_on_folds():
    """On the three-region sheet: each region keeps within the tolerance of what the plain
    steps leave, and what they remove stays removed."""
    pos, topo, regions = three_region_sheet()
    sm = Smoother(topo)
    for n in (10, 54):
        for boundary in ("FREE", "PINNED", "SLIDE", "ALONG"):
            plain = sm.smooth(pos, SmoothSettings("LAPLACIAN", n, 0.8, boundary=boundary))
            fast = sm.smooth(pos, SmoothSettings("LAPLACIAN", n, 0.8, boundary=boundary, chebyshev=True))
            for name in ("big", "wrinkles"):
                a0 = amplitude(pos[:, 2], regions[name])
                kept_plain = amplitude(plain[:, 2], regions[name]) / a0
                kept_fast = amplitude(fast[:, 2], regions[name]) / a0
                if kept_plain >= chebyshev.RIPPLE:
                    assert abs(kept_fast - kept_plain) <= chebyshev.TOLERANCE, (n, boundary, name)
                else:
                    assert kept_fast <= chebyshev.RIPPLE + chebyshev.TOLERANCE, (n, boundary, name)


def test_weights_loose_vertices_and_sliding_boundaries():
    pos, faces = ngon_disk(n_outer=24, rings=6)
    pos = pos + RNG.normal(0, 0.02, pos.shape).astype(np.float32)
    n = len(pos)
    pos = np.vstack([pos, [[3.0, 3.0, 3.0]]]).astype(np.float32)  # a loose vertex
    fs, fz, cv = lists_to_polygons(faces)
    topo = Topology.from_polygons(n + 1, fs, fz, cv)
    w = np.clip(np.linalg.norm(pos[:, :2], axis=1) * 1.5 - 0.2, 0, 1).astype(np.float32)
    for boundary in ("FREE", "PINNED", "SLIDE", "ALONG"):
        s = SmoothSettings("LAPLACIAN", 60, 0.8, boundary=boundary, chebyshev=True)
        out = Smoother(topo).smooth(pos, s, weight=w)
        assert np.isfinite(out).all()
        assert np.array_equal(out[w == 0], pos[w == 0])
        assert np.array_equal(out[n], pos[n])
        b = np.flatnonzero(topo.boundary)
        if boundary == "PINNED":
            assert np.array_equal(out[b], pos[b])
        if boundary == "SLIDE":
            be = topo.edges[topo.edge_face_count == 1]
            a, e = pos[be[:, 0]].astype(np.float64), pos[be[:, 1]].astype(np.float64) - pos[be[:, 0]]
            p = out[b].astype(np.float64)
            t = np.clip(np.einsum("pej,ej->pe", p[:, None] - a[None], e) / np.einsum("ej,ej->e", e, e), 0, 1)
            d = np.linalg.norm(p[:, None] - (a[None] + t[..., None] * e[None]), axis=2).min(axis=1)
            assert d.max() < 1e-5
            assert np.linalg.norm(out[b] - pos[b], axis=1).max() > 1e-3  # they slid


def test_on_iteration_sees_every_step_and_its_changes_stick():
    pos, fs, fz, cv = grid(30, 30, z=lambda x, y: 0.05 * np.sin(20 * x))
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    s = SmoothSettings("LAPLACIAN", 54, 0.8, chebyshev=True)
    seen = []

    def floor(k, x):  # a hook that keeps every vertex above z = 0 (as a collision push would)
        seen.append(k)
        np.maximum(x[2], 0.0, out=x[2])

    out = Smoother(topo).smooth(pos, s, on_iteration=floor)
    assert seen == list(range(len(chebyshev.plan(54, 0.8)[0])))
    assert out[:, 2].min() >= 0.0
    free = Smoother(topo).smooth(pos, s)
    assert free[:, 2].min() < -1e-3  # without the hook the mesh goes below


def test_only_laplacian_steps_accelerate():
    for kwargs in ({"method": "TAUBIN"}, {"method": "FUJIWARA"}, {"method": "DELTA_MUSH", "inner": "TAUBIN"}):
        with pytest.raises(ValueError, match="chebyshev"):
            SmoothSettings(chebyshev=True, **kwargs)
    SmoothSettings("DELTA_MUSH", inner="LAPLACIAN", chebyshev=True)


def test_a_move_made_by_the_hook_is_kept_as_it_is():
    """A hook's move is a change of the state, not an impulse: translating the whole mesh once,
    midway, translates the result by exactly that (the recurrence's momentum does not carry it)."""
    pos, fs, fz, cv = grid(30, 30, z=lambda x, y: 0.05 * np.sin(20 * x))
    topo = Topology.from_polygons(len(pos), fs, fz, cv)
    s = SmoothSettings("LAPLACIAN", 54, 0.8, chebyshev=True)
    shift = np.array([0.0, 0.0, 0.25], np.float32)

    def translate(k, x):
        if k == 3:
            x += shift[:, None]

    moved = Smoother(topo).smooth(pos, s, on_iteration=translate)
    still = Smoother(topo).smooth(pos, s)
    np.testing.assert_allclose(moved - still, np.broadcast_to(shift, pos.shape), atol=1e-5)
