"""Fold detection: where does the cloth differ from a detection mesh (smoothed or rest)?

Position-based: flat cloth barely moves under smoothing, folds move a lot, so the distance from
each vertex to the smoothed detection mesh scores it. Angle-based: a fold is a change of the
angle between the two faces of an edge, measured against the smoothed mesh or the rest mesh
(so creases modelled into the garment are not mistaken for folds).

Both detectors return a per-vertex *score*, the measured value divided by its threshold: a vertex
is a seed where its score exceeds 1. Keeping the ratio (not just a mask) lets the temporal
hysteresis in ``weights`` use a lower leave threshold.
"""

from __future__ import annotations

import weakref
import zlib

import numpy as np

from .geometry import face_normals_t, vertex_normals, vertex_normals_at
from .topology import Topology


def position_score(topo: Topology, positions, detection_mesh, d_max: float, along_normal: bool,
                   floor: float | None = None) -> np.ndarray:
    """|P_o - P_d| (or its component along the detection mesh's normal) divided by ``d_max``.

    With ``floor``, the normal component is computed only where the full distance scores above
    it (the component is never larger): scores at or below ``floor`` are then the full distance,
    an upper bound that cannot change a decision taken above ``floor``.
    """
    delta = np.asarray(positions, np.float32) - np.asarray(detection_mesh, np.float32)
    full = np.sqrt(np.einsum("ij,ij->i", delta, delta)) / np.float32(d_max)
    if not along_normal:
        return full.astype(np.float32)
    if floor is None:
        d = np.abs(np.einsum("ij,ij->i", delta, vertex_normals(topo, detection_mesh)))
        return (d / np.float32(d_max)).astype(np.float32)
    score = full.astype(np.float32)
    cand = np.flatnonzero(score > floor)
    if cand.size:
        n = vertex_normals_at(topo, detection_mesh, cand)
        score[cand] = np.abs(np.einsum("ij,ij->i", delta[cand], n)) / np.float32(d_max)
    return score


def dihedral_angles(topo: Topology, positions) -> np.ndarray:
    """Signed dihedral angle (radians, 0 = flat) of each interior edge, in ``topo.interior_edges`` order.

    The sign says whether the edge folds one way or the other (valley or ridge for a consistently
    oriented mesh), so a fold flipped inside out counts as a change. Boundary edges have one
    face and non-manifold edges (3+ faces) have no single dihedral angle: both are left out.
    """
    p_t = np.ascontiguousarray(np.asarray(positions, np.float32).T)
    fn = face_normals_t(topo, p_t)
    fn /= np.maximum(np.sqrt(np.einsum("ij,ij->j", fn, fn)), np.float32(1e-30))
    f0, f1, u, v, sign = _interior_columns(topo)
    n0 = np.take(fn, f0, axis=1, mode="clip")
    n1 = np.take(fn, f1, axis=1, mode="clip")
    d = np.take(p_t, v, axis=1, mode="clip") - np.take(p_t, u, axis=1, mode="clip")
    d *= sign
    cross = np.empty_like(n0)
    for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(n0[i], n1[j], out=cross[c])
        cross[c] -= n0[j] * n1[i]
    length = np.maximum(np.sqrt(np.einsum("ij,ij->j", d, d)), np.float32(1e-30))
    sin = np.einsum("ij,ij->j", cross, d) / length
    cos = np.einsum("ij,ij->j", n0, n1)
    return np.arctan2(sin, cos).astype(np.float32)


_columns_cache: "weakref.WeakKeyDictionary[Topology, tuple]" = weakref.WeakKeyDictionary()


def _interior_columns(topo: Topology):
    """Per topology: faces, edge ends and orientation sign of the interior edges, contiguous."""
    cols = _columns_cache.get(topo)
    if cols is None:
        e = topo.edges[topo.interior_edges]
        cols = _columns_cache[topo] = (
            np.ascontiguousarray(topo.interior_edge_faces[:, 0]), np.ascontiguousarray(topo.interior_edge_faces[:, 1]),
            np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1]),
            np.where(topo.interior_edge_forward, 1.0, -1.0).astype(np.float32))
    return cols


_rest_cache: "weakref.WeakKeyDictionary[Topology, tuple]" = weakref.WeakKeyDictionary()


def rest_dihedral_angles(topo: Topology, rest) -> np.ndarray:
    """``dihedral_angles`` of a rest mesh, kept per topology while the rest positions are unchanged
    (the rest mesh is the same on every frame)."""
    rest = np.ascontiguousarray(rest, dtype=np.float32)
    key = zlib.crc32(rest.tobytes())
    cached = _rest_cache.get(topo)
    if cached is None or cached[0] != key:
        cached = _rest_cache[topo] = (key, dihedral_angles(topo, rest))
    return cached[1]


def angle_score(topo: Topology, positions, detection_mesh, ang_max: float, reference_angles=None) -> np.ndarray:
    """Per-vertex max over its interior edges of |ang_d - ang_o| / ``ang_max``; ``reference_angles``
    (the detection mesh's dihedral angles, when already known) replaces ``detection_mesh``."""
    ref = dihedral_angles(topo, detection_mesh) if reference_angles is None else reference_angles
    change = np.abs(ref - dihedral_angles(topo, positions))
    change = np.minimum(change, np.float32(2 * np.pi) - change)  # signed angles wrap at ±π
    diff = change / np.float32(ang_max)
    score = np.zeros(topo.n_verts, dtype=np.float32)
    edge, verts, first = topo.interior_incidence
    if verts.size:
        score[verts] = np.maximum.reduceat(diff[edge], first)
    return score
