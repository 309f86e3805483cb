"""From seeds to fold weights ``w_f`` and smoothing weights ``w_s``.

Seeds are often only a fold's crest: spreading grows them by rings of neighbours, and weight
smoothing gives the weighted regions soft edges while the seeds stay at 1. The temporal part
(hysteresis and a blend with the previous frame) keeps weights from popping between frames.
"""

from __future__ import annotations

import numpy as np

from .topology import Topology


def ring_distance(topo: Topology, seeds: np.ndarray, rings: int) -> np.ndarray:
    """Ring distance (0 at seeds, 1 for their neighbours, ...) up to ``rings``; -1 beyond.
    A breadth-first front: the cost follows the grown region, not the mesh."""
    dist = np.full(topo.n_verts, -1, dtype=np.int64)
    front = np.flatnonzero(np.asarray(seeds, bool))
    dist[front] = 0
    mark = np.zeros(topo.n_verts, dtype=bool)
    for r in range(1, rings + 1):
        if front.size == 0:
            break
        nb = topo.neighbours_of(front)
        mark[nb[dist[nb] < 0]] = True  # a mask, not np.unique: no sort of the front
        front = np.flatnonzero(mark)
        mark[front] = False
        dist[front] = r
    return dist


def spread(topo: Topology, seeds: np.ndarray, rings: int, falloff: str = "CONSTANT") -> np.ndarray:
    """Weights after growing the seeds by ``rings``: 1 on the rings (``CONSTANT``) or
    ``1 - r / (rings + 1)`` at ring r (``LINEAR``); seeds are 1 either way."""
    seeds = np.asarray(seeds, bool)
    if rings <= 0:
        return seeds.astype(np.float32)
    dist = ring_distance(topo, seeds, rings)
    w = np.zeros(topo.n_verts, dtype=np.float32)
    inside = dist >= 0
    if falloff == "LINEAR":
        w[inside] = 1.0 - dist[inside] / np.float32(rings + 1)
    else:
        w[inside] = 1.0
    return w


def smooth_weights(topo: Topology, weights: np.ndarray, seeds: np.ndarray, iterations: int, lam: float = 0.5) -> np.ndarray:
    """Laplacian-smooth a weight field for ``iterations`` while seeds are held at 1.

    Only vertices within ``iterations`` rings of a non-zero weight can change, so only they are
    computed."""
    w = np.asarray(weights, np.float32).copy()
    seeds = np.asarray(seeds, bool)
    w[seeds] = 1.0
    if iterations <= 0 or not w.any():
        return np.clip(w, 0.0, 1.0)
    rows = np.flatnonzero(ring_distance(topo, w > 0, iterations) >= 0)
    table = topo.padded_nbrs[rows]
    cols = [np.ascontiguousarray(table[:, j]) for j in range(table.shape[1])]
    count = topo.nbr_valid[rows].sum(axis=1).astype(np.float32)
    high = np.flatnonzero(np.isin(rows, topo.high_verts))
    high_pos = np.searchsorted(topo.high_verts, rows[high])
    count[high] = topo.valence[rows[high]]
    has = count > 0
    inv = np.where(has, 1.0 / np.maximum(count, 1), 0.0).astype(np.float32)
    pinned = seeds[rows]
    lam = np.float32(lam)
    padded = np.zeros(topo.n_verts + 1, np.float32)
    for _ in range(iterations):
        padded[:-1] = w
        total = np.take(padded, cols[0], mode="clip")
        for col in cols[1:]:
            total += np.take(padded, col, mode="clip")
        if high.size:
            total[high] = np.add.reduceat(w[topo.high_nbrs], topo.high_ptr[:-1])[high_pos]
        cur = w[rows]
        new = np.where(has, cur + lam * (total * inv - cur), cur)
        new[pinned] = 1.0
        w[rows] = new
    return np.clip(w, 0.0, 1.0)


def seeds_with_hysteresis(score: np.ndarray, previous_seeds, leave: float) -> np.ndarray:
    """Seeds enter where score > 1; a previous seed stays while score > ``leave`` (< 1)."""
    seeds = score > 1.0
    if previous_seeds is not None:
        seeds |= np.asarray(previous_seeds, bool) & (score > leave)
    return seeds


def blend_previous(w_f: np.ndarray, previous_w_f, amount: float) -> np.ndarray:
    """``(1 - amount) w_f + amount w_prev``: weights follow the folds with a short lag."""
    if previous_w_f is None or amount <= 0:
        return w_f
    return ((1.0 - amount) * w_f + amount * np.asarray(previous_w_f, np.float32)).astype(np.float32)


def smoothing_weight(n_verts: int, w_f, target: str, mask=None, invert_mask: bool = False, factor: float = 1.0):
    """``w_s`` from the fold weight: ``BIG`` smooths detected folds (w_f), ``SMALL`` the rest
    (1 - w_f), ``ALL`` ignores detection; times the painted mask and the global factor.
    Returns None when every vertex gets 1 (the smoother then skips the blend)."""
    if target == "BIG":
        w = np.asarray(w_f, np.float32)
    elif target == "SMALL":
        w = np.float32(1.0) - np.asarray(w_f, np.float32)
    else:
        w = np.ones(n_verts, np.float32)
    if mask is not None:
        m = np.clip(np.asarray(mask, np.float32).ravel(), 0.0, 1.0)
        if m.shape != (n_verts,):
            raise ValueError(f"mask must have {n_verts} values, not {m.shape[0]}")
        w = w * (np.float32(1.0) - m if invert_mask else m)
    w = np.clip(w * np.float32(factor), 0.0, 1.0).astype(np.float32)
    return None if w.min(initial=1.0) >= 1.0 else w
