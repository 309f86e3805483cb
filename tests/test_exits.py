"""The exits from a union of bodies (``core.exits``), numpy only: the ray search's stop and the
choice's checks, against an independent computation or the plain version written out here.

Bodies are trimesh spheres (brute-force numpy query); inside answers are checked with the
generalised winding number of ``tests/winding.py``.
"""

import numpy as np
import pytest
import trimesh

from foldsmooth_addon.core import exits
from foldsmooth_addon.core.body import Body
from foldsmooth_addon.core.collision import CollisionResolver, CollisionSettings
from foldsmooth_addon.core.topology import Topology
from meshes import grid
from winding import winding_numbers


def _lens(n=12, size=0.6):
    """Two unit spheres overlapping by 0.8 along x, a square sheet across their lens (z = 0) and
    the exits of a resolver of the two for it: (exits, sphere vertices, faces, sheet positions)."""
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    verts = [v + [-0.6, 0.0, 0.0], v + [0.6, 0.0, 0.0]]
    pos, fs, fz, cv = grid(n, n, size=size)
    resolver = CollisionResolver(Topology.from_polygons(len(pos), fs, fz, cv), [Body(w, f) for w in verts],
                                 CollisionSettings(thickness=0.01))
    pos = (pos - np.array([0.5 * size, 0.5 * size, 0.0], np.float32)).astype(np.float64)
    return resolver._exits, verts, f, pos


def _inside_union(pts, verts, f):
    return np.any([winding_numbers(pts, w, f) > 0.5 for w in verts], axis=0)


def _first_exit(p, d, verts, f):
    """Where the ray from each point of ``p`` (inside the union) along ``d`` first leaves the union
    of the convex bodies ``verts`` (each inside all of its face planes): the end of the run of
    overlapping intervals that starts at the point."""
    spans = []
    for w in verts:
        a, b, c = (w[f[:, k]] for k in range(3))
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        room, rate = (a * n).sum(axis=1)[None, :] - p @ n.T, n @ d  # n . (p + t d) <= n . a
        with np.errstate(divide="ignore"):
            t = room / rate
        lo = np.max(np.where(rate < 0, t, -np.inf), axis=1)
        hi = np.min(np.where(rate > 0, t, np.inf), axis=1)
        spans.append((lo, np.where(lo <= hi, hi, -np.inf)))
    end = np.max([np.where(lo <= 0.0, hi, -np.inf) for lo, hi in spans], axis=0)
    for _ in verts:  # a span starting before the run ends prolongs it
        end = np.max([end] + [np.where((lo <= end) & (hi > end), hi, end) for lo, hi in spans], axis=0)
    return end


def _rays_without_stop(ex, p, margin):
    """``UnionExit.ray_exit`` as it was before rays stopped once beaten: every ray marches until it
    leaves or runs out of steps."""
    dirs = exits.RAY_EXIT_DIRECTIONS
    m, k = len(p), len(dirs)
    y, d = np.repeat(p, k, axis=0), np.tile(dirs, (m, 1))
    travelled, active = np.zeros(m * k), np.arange(m * k)
    for _ in range(exits.RAY_EXIT_STEPS):
        ins, depth = ex.inside_any(y[active], need_depth=True)
        active = active[ins]
        if active.size == 0:
            break
        step = np.maximum(depth[ins], 0.0) + margin
        y[active] += d[active] * step[:, None]
        travelled[active] += step
    travelled[active] = np.inf
    rows = np.arange(m) * k + np.argmin(travelled.reshape(m, k), axis=1)
    found = np.isfinite(travelled[rows])
    return np.where(found[:, None], y[rows], p), np.where(found[:, None], d[rows], 0.0)


def test_ray_exit_stops_beaten_rays_and_finds_the_same_exits():
    """Points inside two overlapping spheres (in the lens and in one sphere only): the ray search
    finds, for each, a point outside both (winding number) along one of its 26 directions, no
    nearer than the first exit along any of them (the convex spheres' face planes clip each ray)
    and no farther than it plus the margin and twice the exits' "close" distance, and
    exactly what the search finds without stopping the rays that an exit of their point has
    beaten, with far fewer points tested."""
    ex, verts, f, _ = _lens()
    rng = np.random.default_rng(4)
    pts = rng.uniform([-1.4, -0.9, -0.9], [1.4, 0.9, 0.9], (400, 3))
    p = pts[_inside_union(pts, verts, f)][:40]
    lens = np.all([winding_numbers(p, w, f) > 0.5 for w in verts], axis=0)
    assert len(p) == 40 and 0 < lens.sum() < 40
    margin = 1e-3
    ex.stats.queries = 0
    target, direction = ex.ray_exit(p, margin)
    fast = ex.stats.queries
    ex.stats.queries = 0
    ref_target, ref_direction = _rays_without_stop(ex, p, margin)
    np.testing.assert_array_equal(target, ref_target)
    np.testing.assert_array_equal(direction, ref_direction)
    assert fast < 0.5 * ex.stats.queries, (fast, ex.stats.queries)
    # independent: outside the union, on a ray of the block, near the nearest exit along the rays
    assert (np.linalg.norm(direction, axis=1) > 0).all()
    assert not _inside_union(target, verts, f).any()
    off = target - p
    t = np.linalg.norm(off, axis=1)
    assert np.allclose(np.cross(off, direction), 0.0, atol=1e-9) and ((off * direction).sum(axis=1) > 0).all()
    first = np.min([_first_exit(p, d, verts, f) for d in exits.RAY_EXIT_DIRECTIONS], axis=0)
    assert (t >= first - 1e-9).all()
    assert (t <= first + margin + 2.0 * ex.close + 1e-9).all()


def test_crease_searches_start_with_a_bounded_query():
    """A sheet across the lens of two overlapping spheres: each vertex's projections land inside
    the other sphere, so its exits are creases. Every query of the crease searches is bounded (the
    first by the way from the vertex plus its depth, a true bound with the exact depths given
    here: no query finds nothing within it; each point by its own), and the exits are exactly those of the same searches
    with unbounded first queries."""
    ex, verts, f, p = _lens()
    found = ex.inside_points(p)
    rows = np.unique(np.concatenate([found[b][0] for b in found]))
    per_body = []
    for bi in range(2):
        contains, d = np.zeros(len(rows), bool), np.zeros(len(rows))
        q, n = np.zeros((len(rows), 3)), np.zeros((len(rows), 3))
        r, qb, nb, db = found[bi]
        k = np.searchsorted(rows, r)
        contains[k], q[k], n[k], d[k] = True, qb, nb, db
        per_body.append((bi, contains, q, n, d))
    assert len(rows) == len(p)
    limits = []
    nearest = Body.nearest

    def recorded(self, pts, max_dist=np.inf):
        out = nearest(self, pts, max_dist)
        limits.append((max_dist, int((out[0] < 0).sum())))
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Body, "nearest", recorded)
        bounded = ex.choose(rows, p[rows], per_body, 1e-4, 0.05)
        assert limits and all(np.isfinite(lim).all() and miss == 0 for lim, miss in limits)
        assert any(np.ndim(lim) and np.ptp(lim) > 0 for lim, _ in limits)  # a bound of its own per point
        mp.setattr(exits, "_held", lambda per_body, n_bodies, m: np.full((n_bodies, m), np.inf))
        limits.clear()
        free = ex.choose(rows, p[rows], per_body, 1e-4, 0.05)
        assert any(np.isinf(lim).any() for lim, _ in limits)
    assert bounded.found.all() and not np.array_equal(bounded.g1, bounded.g2)
    assert not _inside_union(bounded.target, verts, f).any()
    for key in ("target", "normal", "g1", "g2", "found"):
        np.testing.assert_array_equal(getattr(bounded, key), getattr(free, key))
