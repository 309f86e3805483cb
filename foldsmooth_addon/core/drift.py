"""What the layer's smoothing does to the rest mesh, carried into each frame and taken off (numpy
only), as Blender's Corrective Smooth does.

Smoothing moves cloth that has no fold at all. The uniform Laplacian slides an irregular mesh
along itself (irregular triangles, n-gons, a grid triangulated in part: flat fold-free cloth slid
by up to 0.88 edges, the texture swimming; ``scripts/bench_pipeline.py --slide``), and smoothing
as wide as a garment's own curvature shrinks it, Keep Shape or not (a 40 × 18 flared skirt of
5.6 cm edges: smooth-big-folds moved its rest mesh by 59 mm; switched on as a fold formed, the
whole skirt popped in, ×2.06 the simulation's jitter). Both belong to the rest shape and to where
the layer smooths, not to the folds: the layer's smoothing of the rest mesh with this frame's
weights, in each vertex's frame (the direction to its first neighbour in the tangent plane, the
binormal, the normal) on the rest as smoothed, carried into the vertex's frame on this frame's
cloth as smoothed, is subtracted from the output. The smoothed shapes' frames, as Corrective
Smooth takes them: the cloth's own frames turn where it crumples (a vertex's normal sum all but
cancels) or where a neighbour moves (the direction to it), and a rest's move of an edge turned
with them (a tester's sheet, a triangulated quarter beside quads: 2.5 edges at once). The rest
mesh is then left where it is by every layer at any weight, also moved and turned as a whole; a
fold the frame adds to it is smoothed as before. Where the rest's smoothing moves nothing (a flat
regular grid) the output is the smoothing's, bit for bit.
"""

from __future__ import annotations

import weakref
import zlib

import numpy as np

from .geometry import from_frames, in_frames, vertex_frames_t
from .topology import Topology

#: The rest's moves kept per topology (a frame evaluated again, scrubbing back to it, a layer
#: smoothing everywhere: the same weights, no second smoothing of the rest).
KEPT = 4
_cache: "weakref.WeakKeyDictionary[Topology, dict]" = weakref.WeakKeyDictionary()
#: Per topology, per rest and settings: whether the smoothing moves that rest at all.
_still: "weakref.WeakKeyDictionary[Topology, dict]" = weakref.WeakKeyDictionary()


def rest_moves(topo: Topology, rest, weight, settings, smooth) -> np.ndarray | None:
    """How the layer's smoothing moves the rest mesh, in the vertices' frames on the rest as that
    smoothing leaves it (``smooth(rest, weight)``: (the rest smoothed and corrected, the rest
    smoothed)): (V, 3) float32 (along the tangent, the binormal, the normal), or None where it
    moves nothing to speak of; ``settings``: what ``smooth`` depends on (hashable).

    A rest the smoothing at full weight moves nowhere (a flat regular grid: the subdivided plane
    most cloth starts from) is a fixed point of its every step, so no weight moves it: it is not
    smoothed again for each frame's weights (a 100k grid: 31 ms of a 180 ms frame)."""
    r = np.ascontiguousarray(rest, dtype=np.float32)
    w = None if weight is None else np.ascontiguousarray(weight, dtype=np.float32)
    rest_key = (zlib.crc32(r.tobytes()), settings)
    still = _still.setdefault(topo, {})
    if rest_key not in still:
        if len(still) >= KEPT:
            still.pop(next(iter(still)))
        still[rest_key] = _moves(topo, r, None, smooth) is None
    if still[rest_key]:
        return None
    key = (rest_key, None if w is None else zlib.crc32(w.tobytes()))
    kept = _cache.setdefault(topo, {})
    if key not in kept:
        if len(kept) >= KEPT:
            kept.pop(next(iter(kept)))
        kept[key] = _moves(topo, r, w, smooth)
    return kept[key]


def _moves(topo, r, w, smooth):
    """``rest_moves``' answer computed (weights ``w``, None: full)."""
    y, smoothed = smooth(r, w)
    moved = (y - r).astype(np.float32).T
    local = in_frames(vertex_frames_t(topo, np.asarray(smoothed, dtype=np.float32).T), moved)
    return local if np.abs(local).max(initial=0.0) > 1e-4 * topo.mean_edge_length(r) else None


def rest_move_on(topo: Topology, p, local) -> np.ndarray:
    """The rest's moves ``local`` (see ``rest_moves``) carried into the vertices' frames on ``p``
    (this frame's cloth as the layer's smoothing leaves it): (3, V) float32, what to take off the
    output."""
    return from_frames(vertex_frames_t(topo, np.asarray(p, dtype=np.float32).T), local)
