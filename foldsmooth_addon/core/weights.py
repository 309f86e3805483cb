"""From seeds to fold weights ``w_f`` and smoothing weights ``w_s``.

Seeds are often only a fold's crest: spreading grows them by rings of neighbours, and weight
smoothing gives the weighted regions soft edges while the seeds stay at 1. The temporal part
(hysteresis, a blend with the previous frame, a limit on each frame's change) keeps weights
from popping between frames.
"""

from __future__ import annotations

import weakref
import zlib

import numpy as np

from .fields import RegionSmoother, ring_distance
from .topology import Topology

#: Weights non-zero on more than this fraction of the mesh are smoothed by whole-mesh passes
#: (measured on a 100k grid cloth: the region's own tables cost more above about 3 %).
WHOLE_FRACTION = 0.03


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
    computed, unless the weights cover more than WHOLE_FRACTION of the mesh: then whole-mesh
    passes cost less than building the region's tables."""
    w = np.asarray(weights, np.float32).copy()
    seeds = np.asarray(seeds, bool)
    w[seeds] = 1.0
    if iterations <= 0 or not w.any():
        return np.clip(w, 0.0, 1.0)
    if np.count_nonzero(w != 0) > WHOLE_FRACTION * topo.n_verts:  # a mask counts 10x faster than floats
        region = RegionSmoother.whole(topo)
    else:
        region = RegionSmoother(topo, np.flatnonzero(ring_distance(topo, w > 0, iterations) >= 0))
    held = region.slot[np.flatnonzero(seeds)]
    w[region.index] = region.smooth(w[None, region.index], held, np.float32(1.0), iterations, lam)[0]
    return np.clip(w, 0.0, 1.0)


def seeds_with_hysteresis(score: np.ndarray, previous_seeds, leave: float) -> np.ndarray:
    """Seeds enter where score > 1; a previous seed stays while score > ``leave`` (< 1)."""
    seeds = score > 1.0
    if previous_seeds is not None:
        seeds |= np.asarray(previous_seeds, bool) & (score > leave)
    return seeds


def soft_seeds(score: np.ndarray, seeds: np.ndarray, softness: float) -> np.ndarray:
    """Weights rising with the score from ``1 - softness`` to the threshold 1 (smoothstep), 1 at
    seeds: a fold that grows is weighted progressively, with no jump when it crosses the threshold."""
    w = np.zeros(len(score), dtype=np.float32)
    rising = np.flatnonzero(score > np.float32(1.0 - softness))
    t = np.minimum((score[rising] - np.float32(1.0 - softness)) / np.float32(softness), np.float32(1.0))
    w[rising] = t * t * (np.float32(3.0) - np.float32(2.0) * t)
    w[np.asarray(seeds, bool)] = 1.0
    return w


def dilate(topo: Topology, w: np.ndarray, rings: int, falloff: str = "CONSTANT") -> np.ndarray:
    """``spread`` for graded weights: each vertex takes the largest weight within ``rings`` rings,
    less ``1 / (rings + 1)`` a ring (``LINEAR``); binary weights give ``spread``'s result. It is
    continuous in the weights, so weights that change smoothly from frame to frame spread smoothly."""
    w = np.asarray(w, np.float32)
    if rings <= 0 or not w.any():
        return w.copy()
    weighted = w > 0
    if np.count_nonzero(weighted) > WHOLE_FRACTION * topo.n_verts:
        region = RegionSmoother.whole(topo)
    else:
        region = RegionSmoother(topo, np.flatnonzero(ring_distance(topo, weighted, rings) >= 0))
    r = region.rows.size
    f = np.zeros(r + 1, dtype=np.float32)  # entry r: the padding of the neighbour columns (0)
    f[:r] = w[region.index]
    drop = np.float32(1.0 / (rings + 1) if falloff == "LINEAR" else 0.0)
    for _ in range(rings):
        np.maximum(f[:r], region.neighbour_max(f) - drop, out=f[:r])
    out = w.copy()
    out[region.index] = f[:r]
    return out


def filter_score(score: np.ndarray, previous, fall: float, rise: float) -> np.ndarray:
    """``(1 - a) s + a s_prev`` with ``a = rise`` where the score rises, ``fall`` where it falls."""
    if previous is None:
        return score
    prev = np.asarray(previous, np.float32)
    a = np.where(score > prev, np.float32(rise), np.float32(fall))
    return ((1.0 - a) * score + a * prev).astype(np.float32)


def blend_previous(w_f: np.ndarray, previous_w_f, amount: float) -> np.ndarray:
    """``(1 - amount) w_f + amount w_prev``: weights follow the folds with a short lag."""
    if previous_w_f is None or amount <= 0:
        return w_f
    return ((1.0 - amount) * w_f + amount * np.asarray(previous_w_f, np.float32)).astype(np.float32)


def limit_step(w_f: np.ndarray, previous_w_f, step: float, rise: float | None = None) -> np.ndarray:
    """``w_f`` fallen at most ``step`` and risen at most ``rise`` (None: ``step``) from the previous
    frame's weights (a slew-rate limit)."""
    rise = step if rise is None else rise
    if previous_w_f is None or min(step, rise) >= 1.0:
        return w_f
    prev = np.asarray(previous_w_f, np.float32)
    return np.clip(w_f, prev - np.float32(step), prev + np.float32(rise)).astype(np.float32)


def smoothing_weight(n_verts: int, w_f, target: str, mask=None, invert_mask: bool = False, factor: float = 1.0,
                     pinned=None):
    """``w_s`` from the fold weight: ``BIG`` smooths detected folds (w_f), ``SMALL`` the rest
    (1 - w_f), ``ALL`` ignores detection; times the painted mask, the global factor and
    ``1 - pinned`` (pinned vertices keep their positions). Returns None when every vertex gets
    1 (the smoother then skips the blend)."""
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
    if pinned is not None:
        w = w * (np.float32(1.0) - np.clip(np.asarray(pinned, np.float32).ravel(), 0.0, 1.0))
    w = np.clip(w * np.float32(factor), 0.0, 1.0).astype(np.float32)
    return None if w.min(initial=1.0) >= 1.0 else w


#: A vertex the simulation pulled along one of its edges, stretched past ``TAUT_FROM`` times its
#: length in the reference shape while its others are not (a pin pulled faster than the solver
#: follows: 34 times beside a hooked pin), is on taut cloth: no fold is there to smooth, and
#: smoothing pulled a vertex beside such an edge 15 edges off the simulation, towards the pin. Its
#: smoothing weight fades to 0 at ``TAUT_TO`` times its least stretched edge's stretch (at least
#: 1): a spike, every edge of its vertex stretched alike, is smoothed back as before, and cloth
#: stretched evenly is no taut cloth either.
TAUT_FROM, TAUT_TO = 2.0, 4.0


def taut_share(topo: Topology, positions, reference) -> np.ndarray | None:
    """(V,) float32 in [0, 1]: the share of the smoothing each vertex keeps by how lopsidedly its
    edges are stretched over the ``reference`` shape's (the rest; None: nothing to measure by, and
    none is taken from another frame: a frame would depend on the frames before it); None where
    no edge is stretched past ``TAUT_FROM`` (the usual case: no change)."""
    if reference is None:
        return None
    u, v = topo.edge_columns
    p = np.asarray(positions, dtype=np.float32)
    d = p.take(u, axis=0) - p.take(v, axis=0)
    now = np.einsum("ij,ij->i", d, d)
    was = _rest_lengths(topo, reference)
    if not (now > was * np.float32(TAUT_FROM ** 2)).any():
        return None
    stretch = np.sqrt(now / np.maximum(was, np.float32(1e-30)))
    most = np.zeros(topo.n_verts, dtype=np.float32)
    least = np.full(topo.n_verts, np.inf, dtype=np.float32)
    np.maximum.at(most, u, stretch)
    np.maximum.at(most, v, stretch)
    np.minimum.at(least, u, stretch)
    np.minimum.at(least, v, stretch)
    lopsided = most / np.maximum(least, np.float32(1.0))
    share = np.clip((TAUT_TO - lopsided) / np.float32(TAUT_TO - TAUT_FROM), 0.0, 1.0).astype(np.float32)
    return None if share.min() >= 1.0 else share


_rest_cache: "weakref.WeakKeyDictionary[Topology, tuple]" = weakref.WeakKeyDictionary()


def _rest_lengths(topo: Topology, reference) -> np.ndarray:
    """The squared edge lengths of the reference shape, kept for its topology while it is the same."""
    r = np.ascontiguousarray(reference, dtype=np.float32)
    key = zlib.crc32(r.tobytes())
    cached = _rest_cache.get(topo)
    if cached is None or cached[0] != key:
        u, v = topo.edge_columns
        d = r.take(u, axis=0) - r.take(v, axis=0)
        cached = _rest_cache[topo] = (key, np.einsum("ij,ij->i", d, d))
    return cached[1]
