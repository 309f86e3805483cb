"""Per-face and per-vertex geometric quantities shared by smoothing, detection and collision."""

from __future__ import annotations

import numpy as np

from .topology import Topology


def face_normals(topo: Topology, positions: np.ndarray) -> np.ndarray:
    """Area-weighted polygon normals (length = polygon area, summed over its fan triangles)."""
    p = np.asarray(positions, dtype=np.float32)
    t = topo.tris
    tri_n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]) * np.float32(0.5)
    out = np.empty((topo.n_faces, 3), dtype=np.float32)
    for c in range(3):
        out[:, c] = np.bincount(topo.tri_face, weights=tri_n[:, c], minlength=topo.n_faces)
    return out


def vertex_normals(topo: Topology, positions: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals; vertices without faces get (0, 0, 0)."""
    p = np.asarray(positions, dtype=np.float32)
    t = topo.tris
    tri_n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    acc = np.empty((topo.n_verts, 3), dtype=np.float32)
    flat = t.ravel()
    for c in range(3):
        acc[:, c] = np.bincount(flat, weights=np.repeat(tri_n[:, c], 3), minlength=topo.n_verts)
    return normalized(acc)


def normalized(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero (never NaN)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    scale = np.where(length > 0, 1.0 / np.maximum(length, np.finfo(v.dtype).tiny), 0.0)
    return (v * scale[:, None].astype(v.dtype)).astype(v.dtype, copy=False)
