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

from .geometry import cross_t, face_normals_t, vertex_normals_at, vertex_normals_t
from .topology import Topology


def position_score(topo: Topology, positions, detection_mesh, d_max: float, along_normal: bool,
                   floor: float | None = None, columns: bool = False) -> np.ndarray:
    """|P_o - P_d| (or its component along the detection mesh's normal) divided by ``d_max``;
    ``columns``: both meshes are given as (3, V) float32 columns, not (V, 3) rows.

    With ``floor``, the normal component is computed only where the full distance scores above
    it (the component is never larger): scores at or below ``floor`` are then the full distance,
    an upper bound that cannot change a decision taken above ``floor``.
    """
    if along_normal and floor is None:  # in columns: the same products summed in the same order as by rows
        d = _normal_component(topo, positions if columns else _columns_of(positions),
                              detection_mesh if columns else _columns_of(detection_mesh))
        return (np.abs(d) / np.float32(d_max)).astype(np.float32)
    if columns:  # rows, laid out as the row sums below expect
        positions, detection_mesh = np.ascontiguousarray(positions.T), np.ascontiguousarray(detection_mesh.T)
    delta = np.asarray(positions, np.float32) - np.asarray(detection_mesh, np.float32)
    full = np.sqrt(np.einsum("ij,ij->i", delta, delta)) / np.float32(d_max)
    if not along_normal:
        return full.astype(np.float32)
    score = full.astype(np.float32)
    cand = np.flatnonzero(score > floor)
    if cand.size:
        n = vertex_normals_at(topo, detection_mesh, cand)
        score[cand] = np.abs(np.einsum("ij,ij->i", delta[cand], n)) / np.float32(d_max)
    return score


def relief_score(topo: Topology, positions, detection_mesh, d_max: float, smooth) -> np.ndarray:
    """min(|d - smooth(d)|, |d|) / ``d_max``, ``d`` the signed component of P_o - P_d along the
    detection mesh's normal (both (3, V) float32 columns), ``smooth`` a low-pass of a (V,) field.
    On a curved garment without folds ``d`` is about the same everywhere (its curvature times the
    smoothing's reach squared), so only its changes score; never more than ``d`` itself, so flat
    cloth beside a tall fold (``d`` 0, its mean not) scores nothing."""
    d = _normal_component(topo, positions, detection_mesh)
    return (np.minimum(np.abs(d - np.asarray(smooth(d), np.float32)), np.abs(d)) / np.float32(d_max)).astype(np.float32)


def _normal_component(topo: Topology, p_t, d_t) -> np.ndarray:
    """The signed component of P_o - P_d along the detection mesh's vertex normals, from (3, V)
    float32 columns."""
    n, delta = vertex_normals_t(topo, d_t), p_t - d_t
    return (delta[0] * n[0] + delta[1] * n[1] + delta[2] * n[2]).astype(np.float32)


def dihedral_angles(topo: Topology, positions) -> np.ndarray:
    """Signed dihedral angle (radians, 0 = flat) of each interior edge, in ``topo.interior_edges`` order.

    The sign says whether the edge folds one way or the other (valley or ridge for a consistently
    oriented mesh), so a fold flipped inside out counts as a change. Boundary edges have one
    face and non-manifold edges (3+ faces) have no single dihedral angle: both are left out.
    """
    p_t = _columns_of(positions)
    return _dihedral(topo, p_t, face_normals_t(topo, p_t))


def _dihedral(topo: Topology, p_t, fn, cols=None):
    """dihedral_angles from (3, V) positions and their (3, F) face normals, for the interior
    edges of ``cols`` (``_edge_columns``; None: all)."""
    f0, f1, u, v, sign = _interior_columns(topo) if cols is None else cols
    # the face normals are not normalised: atan2(a y, a x) = atan2(y, x) for a > 0
    n0 = np.take(fn, f0, axis=1, mode="clip")
    n1 = np.take(fn, f1, axis=1, mode="clip")
    d = np.take(p_t, v, axis=1, mode="clip")
    d -= np.take(p_t, u, axis=1, mode="clip")
    d *= sign
    # sin and cos of the angle, both times |n0| |n1| |d|
    sin = np.einsum("ij,ij->j", cross_t(n0, n1), d)
    cos = np.einsum("ij,ij->j", n0, n1)
    cos *= np.sqrt(np.einsum("ij,ij->j", d, d))
    return np.arctan2(sin, cos)


def _edge_columns(topo: Topology, edges):
    """The ``_interior_columns`` of the interior edges ``edges`` (indices in their order)."""
    return tuple(c[edges] for c in _interior_columns(topo))


def _columns_of(positions) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(positions, np.float32).T)


def _turned_edges(topo: Topology, fn_a, fn_b, angle: float) -> np.ndarray:
    """Interior edges whose dihedral angle may differ by more than ``angle`` between two meshes.

    An edge's dihedral angle changes by at most the sum of the angles its two faces' normals turn
    through (the triangle inequality on the sphere of directions), so the edges whose two faces
    turn less than ``angle`` together are left out. Faces without area count as turned by π.
    """
    c = cross_t(fn_a, fn_b)
    sin2 = np.einsum("ij,ij->j", c, c)
    cos = np.einsum("ij,ij->j", fn_a, fn_b)
    turn = np.arctan2(np.sqrt(sin2), cos)
    turn[(sin2 == 0) & (cos == 0)] = np.pi  # |a x b|² + (a · b)² = |a|² |b|²: a face without area
    f0, f1, _, _, _ = _interior_columns(topo)
    bound = np.take(turn, f0, mode="clip") + np.take(turn, f1, mode="clip")
    return np.flatnonzero(bound > np.float32(angle * (1 - 1e-3) - 1e-5))  # slack for float32 rounding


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


def angle_score(topo: Topology, positions, detection_mesh, ang_max: float, reference_angles=None,
                floor: float = 0.0) -> np.ndarray:
    """Per-vertex max over its interior edges of |ang_d - ang_o| / ``ang_max``; ``reference_angles``
    (the detection mesh's dihedral angles, when already known) replaces ``detection_mesh``.

    Only edges that can score above ``floor`` are measured and reduced per vertex (the others
    give 0): pass the lowest threshold that will be applied. Against a detection mesh, edges whose
    faces barely turned between the two meshes are ruled out first (see ``_turned_edges``):
    on real cloth that is most of them.
    """
    p_t = _columns_of(positions)
    fn = face_normals_t(topo, p_t)
    if reference_angles is None:
        d_t = _columns_of(detection_mesh)
        fn_d = face_normals_t(topo, d_t)
        edges = _turned_edges(topo, fn, fn_d, floor * ang_max) if floor > 0 else None
        cols = None if edges is None else _edge_columns(topo, edges)
        ref = _dihedral(topo, d_t, fn_d, cols)
    else:
        edges = cols = None
        ref = reference_angles
    ang = _dihedral(topo, p_t, fn, cols)
    change = np.abs(ref - ang)
    change = np.minimum(change, np.float32(2 * np.pi) - change)  # signed angles wrap at ±π
    diff = change / np.float32(ang_max)
    score = np.zeros(topo.n_verts, dtype=np.float32)
    above = np.flatnonzero(diff > floor)
    if above.size:
        _, _, u, v, _ = _interior_columns(topo)
        edge = above if edges is None else edges[above]
        np.maximum.at(score, u[edge], diff[above])
        np.maximum.at(score, v[edge], diff[above])
    return score
