"""The smoothing's own slide of an irregular mesh along itself, measured on the rest mesh and taken
off every frame (numpy only).

The uniform Laplacian moves each vertex towards the mean of its neighbours. On a regular quad or
triangle grid that mean is the vertex itself where the cloth is flat, but on irregular triangles
(a garment tool's), n-gons or a grid triangulated in part it is not: flat cloth without a fold
slid along itself by up to 0.88 edges (the texture moves on the surface; ``scripts/bench_pipeline.py --slide``), every frame the same way.
That slide is a property of the mesh, not of the frame: it is the tangential part of what the
layer's smoothing does to the rest mesh, in each vertex's frame there (its normal, and the
direction to its first neighbour in the tangent plane). Carried into the vertex's frame on this
frame and weighted like the smoothing, it is subtracted from the output. The smoothing's
tangential moves that the frame adds (the simulation's in-plane noise, which smoothing calms) are
kept; on a regular grid the slide is 0 and nothing changes.
"""

from __future__ import annotations

import weakref
import zlib

import numpy as np

from .geometry import vertex_normals_t
from .topology import Topology

_cache: "weakref.WeakKeyDictionary[Topology, dict]" = weakref.WeakKeyDictionary()


def rest_slide(topo: Topology, rest, settings, smooth) -> np.ndarray | None:
    """The rest mesh's slide in its vertices' frames: (V, 2) float32 (along the tangent, along the
    binormal), or None where it has none to speak of; ``smooth(positions)`` is the layer's
    smoothing, ``settings`` what it depends on (hashable). Kept per topology, rest mesh and settings."""
    r = np.asarray(rest, dtype=np.float32)
    key = (zlib.crc32(np.ascontiguousarray(r).tobytes()), settings)
    kept = _cache.setdefault(topo, {})
    if key not in kept:
        if len(kept) > 4:
            kept.clear()
        moved = (smooth(r) - r).astype(np.float64).T
        t, b, _ = _frames(topo, r)
        slide = np.stack([(moved * t).sum(axis=0), (moved * b).sum(axis=0)], axis=1)
        scale = topo.mean_edge_length(r)
        kept[key] = slide.astype(np.float32) if np.abs(slide).max(initial=0.0) > 1e-4 * scale else None
    return kept[key]


def without_slide(topo: Topology, p, out, slide, take) -> np.ndarray:
    """``out`` with ``take`` (V,) of the rest's ``slide`` (see ``rest_slide``), carried into the
    vertices' frames on ``p``, taken off."""
    t, b, _ = _frames(topo, p)
    move = t * (slide[:, 0] * take) + b * (slide[:, 1] * take)  # (3, V)
    return np.asarray(out, dtype=np.float32) - move.T


def _frames(topo: Topology, x):
    """Per vertex (tangent, binormal, normal), each (3, V) float32: the normal, the direction to
    its first neighbour in the tangent plane, their cross product; 0 where the vertex has no
    neighbour or normal. On columns: several times quicker than on (V, 3) rows."""
    c = np.ascontiguousarray(np.asarray(x, dtype=np.float32).T)
    n = vertex_normals_t(topo, c)
    first = topo.padded_nbrs[:, 0]
    e = np.take(c, np.minimum(first, topo.n_verts - 1), axis=1) - c
    e[:, first >= topo.n_verts] = 0.0
    e -= (e[0] * n[0] + e[1] * n[1] + e[2] * n[2]) * n
    length = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    t = e * np.where(length > 0, 1.0 / np.maximum(length, np.float32(1e-30)), 0.0).astype(np.float32)
    b = np.stack([n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]])
    return t, b, n
