"""Independent inside test for the collision tests: the generalised winding number.

w(p) = (1 / 4π) Σ_t Ω_t(p), the solid angle of every triangle seen from p (Van Oosterom & Strackee),
summed over the body's triangles. For a closed, outward-oriented mesh w is 1 inside and 0 outside
(2 where two parts overlap); open meshes give fractional values. Vectorised numpy, float64, written
without any code of the add-on (the demo's measurements, ``scripts/demo_measure.py``, share it).
"""

import numpy as np

from scripts.demo_measure import winding_numbers


def inside_mask(points, verts, tris, threshold=0.5):
    """Points with winding number above ``threshold`` (inside a closed body, or the union of several)."""
    return winding_numbers(points, verts, tris) > threshold


def distance_to_mesh(points, verts, tris):
    """Unsigned distance from each point to the triangles (brute force, independent of the add-on)."""
    return nearest_points(points, verts, tris)[1]


def nearest_points(points, verts, tris, chunk_pairs=1 << 20):
    """Nearest point on the triangles and its distance, per point (brute force)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(verts, dtype=np.float64)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    dist = np.full(len(p), np.inf)
    near = p.copy()
    a0, b0, c0 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    step = max(1, chunk_pairs // max(len(t), 1))
    for s in range(0, len(p), step):
        pc = p[s:s + step, None, :]
        q = _point_triangle_nearest(pc, a0[None], b0[None], c0[None])
        d2 = np.einsum("ntk,ntk->nt", q - pc, q - pc)
        best = d2.argmin(axis=1)
        rows = np.arange(len(best))
        near[s:s + step] = q[rows, best]
        dist[s:s + step] = np.sqrt(d2[rows, best])
    return near, dist


def _point_triangle_nearest(p, a, b, c):
    """Nearest point of each triangle: the plane projection when it falls inside the triangle,
    else the nearest point of the three edge segments."""
    shape = np.broadcast_shapes(p.shape, a.shape)
    n = np.cross(b - a, c - a)
    nn = np.maximum(np.einsum("...k,...k->...", n, n), 1e-300)
    dp = np.einsum("...k,...k->...", p - a, n)
    proj = p - n * (dp / nn)[..., None]
    inside = np.ones(shape[:-1], dtype=bool)
    for u, w in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("...k,...k->...", np.cross(w - u, proj - u), n) >= 0
    best = np.where(inside[..., None], proj, np.inf)
    best_d2 = np.where(inside, dp * dp / nn, np.inf)
    for u, w in ((a, b), (b, c), (c, a)):
        e = w - u
        tt = np.clip(np.einsum("...k,...k->...", p - u, e) / np.maximum(np.einsum("...k,...k->...", e, e), 1e-300), 0, 1)
        q = np.broadcast_to(u + e * tt[..., None], shape)
        d2 = np.einsum("...k,...k->...", p - q, p - q)
        nearer = d2 < best_d2
        best = np.where(nearer[..., None], q, best)
        best_d2 = np.where(nearer, d2, best_d2)
    return best
