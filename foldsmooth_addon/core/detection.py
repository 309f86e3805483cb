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

import numpy as np

from .geometry import face_normals, normalized, vertex_normals
from .topology import Topology


def position_score(topo: Topology, positions, detection_mesh, d_max: float, along_normal: bool) -> np.ndarray:
    """|P_o - P_d| (or its component along the detection mesh's normal) divided by ``d_max``."""
    delta = np.asarray(positions, np.float32) - np.asarray(detection_mesh, np.float32)
    if along_normal:
        d = np.abs(np.einsum("ij,ij->i", delta, vertex_normals(topo, detection_mesh)))
    else:
        d = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    return (d / np.float32(d_max)).astype(np.float32)


def dihedral_angles(topo: Topology, positions) -> np.ndarray:
    """Signed dihedral angle (radians, 0 = flat) of each interior edge, in ``topo.interior_edges`` order.

    The sign says whether the edge folds one way or the other (valley or ridge for a consistently
    oriented mesh), so a fold flipped inside out counts as a change. Boundary edges have one
    face and non-manifold edges (3+ faces) have no single dihedral angle: both are left out.
    """
    p = np.asarray(positions, np.float32)
    fn = normalized(face_normals(topo, p))
    f0, f1 = topo.interior_edge_faces[:, 0], topo.interior_edge_faces[:, 1]
    n0, n1 = fn[f0], fn[f1]
    e = topo.edges[topo.interior_edges]
    direction = normalized(p[e[:, 1]] - p[e[:, 0]])
    direction[~topo.interior_edge_forward] *= -1
    sin = np.einsum("ij,ij->i", np.cross(n0, n1), direction)
    cos = np.einsum("ij,ij->i", n0, n1)
    return np.arctan2(sin, cos).astype(np.float32)


def angle_score(topo: Topology, positions, detection_mesh, ang_max: float, floor: float = 0.0) -> np.ndarray:
    """Per-vertex max over its interior edges of |ang_d - ang_o| / ``ang_max``.

    Only edges scoring above ``floor`` are scattered to their vertices (the others cannot change
    any seed decision), which keeps the scatter small on cloth that is mostly flat.
    """
    change = np.abs(dihedral_angles(topo, detection_mesh) - dihedral_angles(topo, positions))
    change = np.minimum(change, np.float32(2 * np.pi) - change)  # signed angles wrap at ±π
    diff = change / np.float32(ang_max)
    score = np.zeros(topo.n_verts, dtype=np.float32)
    keep = np.flatnonzero(diff > floor)
    if keep.size:
        ends = topo.edges[topo.interior_edges[keep]]
        np.maximum.at(score, ends[:, 0], diff[keep])
        np.maximum.at(score, ends[:, 1], diff[keep])
    return score
