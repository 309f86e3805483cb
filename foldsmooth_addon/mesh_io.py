"""Reading and writing mesh data with foreach_get/foreach_set, on every Blender we support.

Blender 3.5+ stores positions as the generic ``position`` attribute and corners as
``.corner_vert`` (4.x): those are the fast paths (see STYLE.md's measurements); Blender 3.4 only
has ``vertices[].co`` and ``loops[].vertex_index``.
"""

from __future__ import annotations

import numpy as np


def read_positions(mesh, out: np.ndarray | None = None) -> np.ndarray:
    """Vertex positions (V, 3) float32 in object space, into ``out`` when it fits."""
    n = len(mesh.vertices)
    if out is None or out.shape != (n, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        out = np.empty((n, 3), dtype=np.float32)
    if n:
        attr = mesh.attributes.get("position")
        if attr is not None and attr.data_type == "FLOAT_VECTOR" and attr.domain == "POINT":
            attr.data.foreach_get("vector", out.ravel())
        else:
            mesh.vertices.foreach_get("co", out.ravel())
    return out


def write_positions(mesh, positions: np.ndarray) -> None:
    """Set a mesh's vertex positions from a (V, 3) array and tag it for update."""
    p = np.ascontiguousarray(positions, dtype=np.float32)
    attr = mesh.attributes.get("position")
    if attr is not None and attr.data_type == "FLOAT_VECTOR" and attr.domain == "POINT":
        attr.data.foreach_set("vector", p.ravel())
    else:
        mesh.vertices.foreach_set("co", p.ravel())
    mesh.update()


def read_polygons(mesh):
    """(n_verts, loop_start, loop_total, corner_verts) as int32 arrays, for ``core.topology``."""
    nf = len(mesh.polygons)
    start = np.empty(nf, dtype=np.int32)
    total = np.empty(nf, dtype=np.int32)
    corners = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.polygons.foreach_get("loop_start", start)
    mesh.polygons.foreach_get("loop_total", total)
    attr = mesh.attributes.get(".corner_vert")
    if attr is not None:
        attr.data.foreach_get("value", corners)
    else:
        mesh.loops.foreach_get("vertex_index", corners)
    return len(mesh.vertices), start, total, corners
