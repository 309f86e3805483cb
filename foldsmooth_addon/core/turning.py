"""How each part of the cloth turned from one frame to the next (numpy only).

The move step (``pipeline._limited``) compares a layer's move of a vertex (output - input) with
last frame's, and that move is a vector that turns with the cloth: compared in world space, cloth
turning as a whole held the layer's move back (a flag turning 8° a frame: 1.15 edges off its still
result, 1.98 at 20°). A vertex's turn is the rotation that best maps its neighbourhood on last
frame's input onto this frame's (``RINGS`` rings, weighted by repeated averaging; the polar factor
of their covariance, as Kabsch's method takes it): exact for cloth that moves as a whole, and,
fitted over a region, steady where the cloth crumples (the frames of a vertex's own normal and
edges flip there: carried in them, the sleeve's move popped 5-7 edges).
"""

from __future__ import annotations

import numpy as np

from .geometry import vertex_normals_t
from .topology import Topology

#: Rings a vertex's turn is fitted over (each an averaging of a vertex with its neighbours).
RINGS = 4
#: The largest turn a frame taken as one (a sheet falling onto a cube's edge fitted 143° where it
#: folded over it): larger, the neighbourhood is not turning but folding up, and keeps its move.
MAX_TURN = 30.0
#: Newton steps of the polar decomposition (scaled: quadratic from the first; 8 reach float64's
#: precision from a condition number of 10^4).
POLAR_STEPS = 8


def turns(topo: Topology, before, after, rings: int = RINGS) -> np.ndarray:
    """(V, 3, 3) float64: each vertex's rotation from ``before`` to ``after`` (V, 3): the rotation
    nearest ``sum_j w_ij (b_j - mean_i b)(a_j - mean_i a)^T`` (``w_i``: vertex i's row of the mean
    over a vertex and its neighbours taken ``rings`` times, ``mean_i`` weighted by it), plus half
    its size times the outer product of the normals averaged the same way; the identity where
    that turns by more than ``MAX_TURN``."""
    a = np.asarray(before, dtype=np.float64)
    b = np.asarray(after, dtype=np.float64)
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    n = len(a)
    fields = np.concatenate([a, b, (b[:, :, None] * a[:, None, :]).reshape(n, 9)], axis=1)
    for _ in range(rings):
        fields = _ring_mean(topo, fields)
    ma, mb = fields[:, :3], fields[:, 3:6]
    m = fields[:, 6:].reshape(n, 3, 3) - mb[:, :, None] * ma[:, None, :]  # maps a's spread to b's
    # a flat neighbourhood spreads in two directions only: its normals fix the third
    na = vertex_normals_t(topo, np.ascontiguousarray(before, dtype=np.float32).T).T.astype(np.float64)
    nb = vertex_normals_t(topo, np.ascontiguousarray(after, dtype=np.float32).T).T.astype(np.float64)
    for _ in range(rings):
        na, nb = np.split(_ring_mean(topo, np.concatenate([na, nb], axis=1)), 2, axis=1)
    scale = np.sqrt(np.einsum("vij,vij->v", m, m))[:, None, None]
    m = m + 0.5 * scale * nb[:, :, None] * na[:, None, :]
    rot = _rotation(m)
    # a turn larger than MAX_TURN is a neighbourhood that folds up or crumples, not one that turns
    cos = 0.5 * (np.einsum("vii->v", rot) - 1.0)
    rot[cos < np.cos(np.radians(MAX_TURN))] = np.eye(3)
    return rot


def turned(rotations: np.ndarray, vectors) -> np.ndarray:
    """(V, 3) float64: each vector turned by its vertex's rotation."""
    return np.einsum("vij,vj->vi", rotations, np.asarray(vectors, dtype=np.float64))


def _ring_mean(topo: Topology, x: np.ndarray) -> np.ndarray:
    """Each vertex's row of ``x`` (V, C) averaged with its neighbours'."""
    padded = np.concatenate([x, np.zeros((1, x.shape[1]))])
    total = x.copy()
    for slot in topo.padded_nbrs.T:  # a slot at a time: several times quicker than one (V, K, C) sum
        total += padded.take(slot, axis=0)
    count = 1.0 + topo.nbr_valid.sum(axis=1)
    if topo.high_verts.size:
        total[topo.high_verts] = x[topo.high_verts] + np.add.reduceat(x[topo.high_nbrs], topo.high_ptr[:-1])
        count[topo.high_verts] = 1.0 + topo.valence[topo.high_verts]
    return total / count[:, None]


def _rotation(m: np.ndarray) -> np.ndarray:
    """The rotation nearest each (3, 3) matrix (the polar factor, scaled Newton steps); the
    identity where a matrix is degenerate or mirrors (no turn to trust)."""
    x = m.copy()
    ok = _inverse_transpose(x)[1] > 1e-12 * np.einsum("vij,vij->v", x, x) ** 1.5
    x[~ok] = np.eye(3)
    rows = np.arange(len(x))
    for _ in range(POLAR_STEPS):  # the rows not yet converged
        y = x[rows]
        inv_t = _inverse_transpose(y)[0]
        g = np.sqrt(np.sqrt(np.einsum("vij,vij->v", inv_t, inv_t) / np.einsum("vij,vij->v", y, y)))[:, None, None]
        z = 0.5 * (g * y + inv_t / g)
        x[rows] = z
        rows = rows[np.abs(z - y).max(axis=(1, 2)) > 1e-12]
        if rows.size == 0:
            break
    return x


def _inverse_transpose(x: np.ndarray):
    """(V, 3, 3) inverse transposes (their columns: the cross products of the columns' pairs over
    the determinant) and the determinants (V,): in closed form, many times quicker than
    ``np.linalg.inv`` on 3 × 3 blocks."""
    cof = np.empty_like(x)
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):  # column k: column i × column j
        a, b = x[:, :, i], x[:, :, j]
        cof[:, 0, k] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
        cof[:, 1, k] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
        cof[:, 2, k] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    det = np.einsum("vi,vi->v", x[:, :, 0], cof[:, :, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return cof / det[:, None, None], det
