"""Triangle geometry for the bodies: nearest points with their Voronoi feature, a numpy
reference query, ray crossings and connected parts (numpy only, row-vectorised)."""

from __future__ import annotations

import numpy as np

#: Feature of the nearest point on a triangle: its interior, an edge, or a corner.
FEATURE_FACE, FEATURE_EDGE, FEATURE_VERTEX = 0, 1, 2


# -- nearest point on triangles (Ericson, Real-Time Collision Detection 5.1.5), vectorised ------

# region codes: 0 face, 1 vertex A, 2 vertex B, 3 vertex C, 4 edge AB, 5 edge BC, 6 edge CA
REGION_KIND = np.array([FEATURE_FACE, FEATURE_VERTEX, FEATURE_VERTEX, FEATURE_VERTEX,
                         FEATURE_EDGE, FEATURE_EDGE, FEATURE_EDGE])
REGION_LOCAL = np.array([0, 0, 1, 2, 0, 1, 2])  # corner index, or edge index k (corners k, k+1)


def closest_point_on_triangles(p, a, b, c):
    """Nearest point on triangle (a, b, c) to p, row by row: (q (M, 3), region code (M,))."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    ok = denom != 0
    if ok.all():  # no degenerate triangle: the quotients as they are (the same values)
        v, w = vb / denom, vc / denom
    else:
        safe = np.where(ok, denom, 1.0)
        v = np.where(ok, vb / safe, 0.0)
        w = np.where(ok, vc / safe, 0.0)
    q = a + ab * v[:, None] + ac * w[:, None]
    region = np.zeros(len(p), dtype=np.int64)
    # each region below needs va, vb or vc <= 0, d3 or d6 >= 0, or d1 <= 0 (fmin, fmax: NaN left
    # out): without any, every row is the face's, and the six tests are skipped
    if not ((np.fmin(np.fmin(va, vb), vc) <= 0) | (np.fmax(d3, d6) >= 0) | (d1 <= 0)).any():
        region_rows = ()
    else:
        region_rows = _regions(d1, d2, d3, d4, d5, d6, va, vb, vc)
    # later assignments take precedence, in Ericson's order reversed (each on its rows only); a
    # zero denominator (a degenerate triangle) gives NaN, caught below, without a warning context
    for code, m in region_rows:
        if code == 5:
            t = (d4[m] - d3[m]) / _nonzero((d4[m] - d3[m]) + (d5[m] - d6[m]))
            q[m] = b[m] + (c[m] - b[m]) * t[:, None]
        elif code == 6:
            t = d2[m] / _nonzero(d2[m] - d6[m])
            q[m] = a[m] + ac[m] * t[:, None]
        elif code == 4:
            t = d1[m] / _nonzero(d1[m] - d3[m])
            q[m] = a[m] + ab[m] * t[:, None]
        else:
            q[m] = (a, b, c)[code - 1][m]
        region[m] = code
    bad = ~np.isfinite(q[:, 0] + q[:, 1] + q[:, 2])  # degenerate triangle: its first corner
    if bad.any():
        q[bad] = a[bad]
        region[bad] = 1
    return q, region


def _regions(d1, d2, d3, d4, d5, d6, va, vb, vc):
    """The rows of each of Ericson's edge and corner regions, in the order they are assigned:
    [(region code, rows)] for the non-empty ones."""
    tests = ((5, (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)), (6, (vb <= 0) & (d2 >= 0) & (d6 <= 0)),
             (3, (d6 >= 0) & (d5 <= d6)), (4, (vc <= 0) & (d1 >= 0) & (d3 <= 0)), (2, (d3 >= 0) & (d4 <= d3)),
             (1, (d1 <= 0) & (d2 <= 0)))
    out = []
    for code, mask in tests:
        m = mask.nonzero()[0]
        if m.size:
            out.append((code, m))
    return out


# -- reference queries ---------------------------------------------------------------------------


class BruteForceQuery:
    """numpy nearest-triangle and ray-crossing queries over all triangles (small meshes, tests)."""

    def __init__(self, verts, tris, chunk_pairs: int = 1 << 18):
        self.verts = np.asarray(verts, dtype=np.float64)
        self.tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
        self.chunk_pairs = chunk_pairs

    def nearest_face(self, points, max_dist):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), -1, dtype=np.int64)
        nt = len(self.tris)
        if nt == 0 or len(p) == 0:
            return out
        a, b, c = (self.verts[self.tris[:, k]] for k in range(3))
        step = max(1, self.chunk_pairs // nt)
        for s in range(0, len(p), step):
            pc = p[s:s + step]
            n = len(pc)
            pp = np.repeat(pc, nt, axis=0)
            q, _ = closest_point_on_triangles(pp, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
            d2 = np.einsum("ij,ij->i", pp - q, pp - q).reshape(n, nt)
            best = d2.argmin(axis=1)
            limit = np.asarray(max_dist[s:s + n] if np.ndim(max_dist) else max_dist, dtype=np.float64)
            ok = np.isinf(limit) | (d2[np.arange(n), best] <= np.square(limit))
            out[s:s + n] = np.where(ok, best, -1)
        return out

    def ray_count(self, points, direction):
        return ray_count_numpy(self.verts, self.tris, points, direction)

    def first_hit(self, origins, directions, max_dist):
        return first_hit_numpy(self.verts, self.tris, origins, directions, max_dist)


def ray_count_numpy(verts, tris, points, direction, chunk_pairs: int = 1 << 18):
    """Crossings of the rays ``points + t direction`` (t > 0) with the triangles (Möller–Trumbore)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(direction, dtype=np.float64)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    counts = np.zeros(len(p), dtype=np.int64)
    if len(t) == 0 or len(p) == 0:
        return counts
    v0 = verts[t[:, 0]]
    e1 = verts[t[:, 1]] - v0
    e2 = verts[t[:, 2]] - v0
    pv = np.cross(d, e2)
    det = _dot(e1, pv)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    step = max(1, chunk_pairs // len(t))
    for s in range(0, len(p), step):
        pc = p[s:s + step]
        tv = pc[:, None, :] - v0[None]
        u = np.einsum("ntk,tk->nt", tv, pv) * inv
        qv = np.cross(tv, e1[None])
        v = (qv @ d) * inv
        tt = np.einsum("ntk,tk->nt", qv, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt > 0)
        counts[s:s + step] = hit.sum(axis=1)
    return counts


def first_hit_numpy(verts, tris, origins, directions, max_dist, chunk_pairs: int = 1 << 18):
    """Distance along each ray ``origins + t directions`` (unit directions, 0 <= t <= its
    ``max_dist``) to the first triangle it meets (Möller–Trumbore), inf where none."""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    limit = np.broadcast_to(np.asarray(max_dist, dtype=np.float64), (len(o),))
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    out = np.full(len(o), np.inf)
    if len(t) == 0 or len(o) == 0:
        return out
    v0 = verts[t[:, 0]]
    e1 = verts[t[:, 1]] - v0
    e2 = verts[t[:, 2]] - v0
    step = max(1, chunk_pairs // len(t))
    for s in range(0, len(o), step):
        oc, dc = o[s:s + step, None, :], d[s:s + step, None, :]
        pv = np.cross(dc, e2[None])
        det = np.einsum("ntk,tk->nt", pv, e1)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = oc - v0[None]
        u = np.einsum("ntk,ntk->nt", tv, pv) * inv
        qv = np.cross(tv, e1[None])
        v = np.einsum("ntk,ntk->nt", dc, qv) * inv
        tt = np.einsum("tk,ntk->nt", e2, qv) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt >= 0) & (tt <= limit[s:s + step, None])
        out[s:s + step] = np.where(hit, tt, np.inf).min(axis=1)
    return out


# -- helpers --------------------------------------------------------------------------------------


def split_components(verts, tris, max_components: int = 16, return_indices: bool = False):
    """Split a triangle mesh into its edge-connected parts: list of (verts, tris).

    Overlapping closed parts of one object are then separate bodies (their union is handled by
    the resolver). More than ``max_components`` parts, or one part: the mesh is returned whole.
    With ``return_indices`` the parts are (vertex indices into ``verts`` or None, tris).
    """
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    whole = [(None, t)] if return_indices else [(v, t)]
    if len(t) == 0:
        return whole
    label = component_labels(len(v), t[:, [0, 1, 1, 2]].reshape(-1, 2))
    tri_label = label[t[:, 0]]
    roots, tri_comp = np.unique(tri_label, return_inverse=True)
    if roots.size <= 1 or roots.size > max_components:
        return whole
    parts = []
    for k in range(roots.size):
        sub = t[tri_comp.ravel() == k]
        used, local = np.unique(sub, return_inverse=True)
        parts.append((used if return_indices else v[used], local.reshape(-1, 3)))
    return parts


def component_labels(n, edges):
    """A label per vertex of ``n``: the least vertex of its connected component over ``edges``
    (E, 2) (min-label propagation with pointer jumping)."""
    label = np.arange(n, dtype=np.int64)
    if len(edges) == 0:
        return label
    u, w = edges[:, 0], edges[:, 1]
    while True:
        m = np.minimum(label[u], label[w])
        new = label.copy()
        np.minimum.at(new, u, m)
        np.minimum.at(new, w, m)
        new = new[new]
        while True:
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, label):
            return label
        label = new


def _nonzero(d):
    """Denominators with zeros as NaN (the quotient is NaN, without a division warning)."""
    return np.where(d != 0, d, np.nan)


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _norm(v):
    """Row lengths of (N, 3) (faster than np.linalg.norm(axis=1) for short rows)."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _cross(u, v):
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def _unit(v):
    n = _norm(v)
    ok = n > 0
    if ok.all():  # no zero (or NaN) row: nothing to mask
        return v * (1.0 / n)[:, None]
    return v * np.where(ok, 1.0 / np.where(ok, n, 1.0), 0.0)[:, None]
