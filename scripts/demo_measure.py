"""The demo's own measurements, numpy only and independent of the add-on's code: vertices inside
the body by generalised winding number, jitter over frames, and roughness.

Winding number w(p) = (1 / 4π) Σ Ω_t(p), the solid angle of every body triangle seen from p
(Van Oosterom & Strackee): 1 inside a closed, outward-oriented part, 0 outside. Each body part is
tested alone, only for the points in its bounding box, and a point is inside the body when it is
inside any part.
"""

from __future__ import annotations

import numpy as np


def winding_numbers(points, verts, tris, chunk_pairs=1 << 20):
    """Generalised winding number of each point (N,) with respect to the triangles (T, 3)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.zeros(len(p))
    if len(p) == 0 or len(tris) == 0:
        return out
    v = np.asarray(verts, np.float64)
    t = np.asarray(tris, np.int64)
    a0, b0, c0 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    step = max(1, chunk_pairs // len(t))
    for s in range(0, len(p), step):
        pc = p[s:s + step, None, :]
        a, b, c = a0[None] - pc, b0[None] - pc, c0[None] - pc
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("ntk,ntk->nt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ntk,ntk->nt", a, b) * lc
               + np.einsum("ntk,ntk->nt", b, c) * la + np.einsum("ntk,ntk->nt", c, a) * lb)
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def inside_body(points, parts) -> np.ndarray:
    """Boolean (N,): points inside any of the closed ``parts`` [(verts (M, 3), tris (T, 3)), ...].

    The winding number decides for every point in a part's bounding box; on a convex part only
    points behind (or within 0.1 mm of) every triangle's plane can be inside, so only those
    are tested there (the demo's capsules are convex: the same answer, many times faster)."""
    p = np.asarray(points, np.float64)
    inside = np.zeros(len(p), bool)
    for verts, tris in parts:
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        near = np.flatnonzero(((p >= lo) & (p <= hi)).all(axis=1) & ~inside)
        normal, offset = _planes(verts, tris)
        if (verts @ normal.T - offset).max() < 1e-6:  # convex: every vertex behind every plane (float32 data)
            near = near[(p[near] @ normal.T - offset).max(axis=1, initial=-np.inf) < 1e-4]
        inside[near] = winding_numbers(p[near], verts, tris) > 0.5
    return inside


def _planes(verts, tris):
    """Unit normals (T, 3) and offsets (T,) of the non-degenerate triangles' planes."""
    a, b, c = (verts[tris[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    keep = length > 1e-12 * max(1.0, float(np.abs(verts).max()) ** 2)
    n = n[keep] / length[keep, None]
    return n, np.einsum("tk,tk->t", n, a[keep])


def jitter(frames) -> float:
    """Mean over vertices and frames of |x(t+1) - 2 x(t) + x(t-1)| (metres per frame²)."""
    x = np.asarray(frames, np.float64)
    return float(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=2).mean())


def roughness(edges, boundary, p) -> float:
    """Mean |uniform Laplacian| over interior vertices, from the edge list: how wrinkled."""
    p = np.asarray(p, np.float64)
    e = np.asarray(edges)
    n = len(p)
    deg = np.bincount(e.ravel(), minlength=n).astype(np.float64)
    acc = np.stack([np.bincount(e[:, 0], p[e[:, 1], c], n) + np.bincount(e[:, 1], p[e[:, 0], c], n)
                    for c in range(3)], axis=1)
    lap = acc / np.maximum(deg, 1)[:, None] - p
    keep = ~np.asarray(boundary, bool) & (deg > 0)
    return float(np.linalg.norm(lap[keep], axis=1).mean())


def mesh_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges (E, 2) of polygons (lists of vertex indices) and the boundary mask per vertex
    (vertices on an edge used by one face)."""
    pairs = np.array([(f[i], f[(i + 1) % len(f)]) for f in faces for i in range(len(f))])
    pairs.sort(axis=1)
    edges, count = np.unique(pairs, axis=0, return_counts=True)
    boundary = np.zeros(int(edges.max()) + 1, bool)
    boundary[edges[count == 1].ravel()] = True
    return edges, boundary
