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


#: Vertex-group weights are written in this many levels (error at most 1 / (2 LEVELS)):
#: one ``VertexGroup.add`` per level instead of one per vertex (measured ~10× faster).
WEIGHT_LEVELS = 255


def quantised(weights: np.ndarray) -> np.ndarray:
    """The weights as the vertex groups store them (levels of 1 / WEIGHT_LEVELS)."""
    return np.round(np.clip(weights, 0.0, 1.0) * WEIGHT_LEVELS) / WEIGHT_LEVELS


def write_vertex_group(obj, name: str, weights: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Set vertex group ``name`` of ``obj`` (created when missing) to ``weights`` (V,); vertices
    of weight 0 leave the group. ``previous``: the levels this call returned last time for this
    group, when nothing else has changed it since: only the vertices whose level changed are
    written (cloth weights change little from frame to frame). Returns the levels written."""
    group = obj.vertex_groups.get(name)
    if group is None:
        group, previous = obj.vertex_groups.new(name=name), None
    level = np.round(np.clip(weights, 0.0, 1.0) * WEIGHT_LEVELS).astype(np.int16)
    todo = np.flatnonzero(level != previous) if previous is not None and previous.shape == level.shape \
        else np.arange(level.size)
    order = todo[np.argsort(level[todo], kind="stable")]
    sorted_levels = level[order]
    cuts = np.flatnonzero(np.diff(sorted_levels)) + 1
    for idx, lvl in zip(np.split(order, cuts), sorted_levels[np.r_[0, cuts]] if order.size else []):
        if lvl == 0:
            group.remove(idx.tolist())
        else:
            group.add(idx.tolist(), float(lvl) / WEIGHT_LEVELS, "REPLACE")
    return level


def read_vertex_group(obj, name: str, mesh=None) -> np.ndarray | None:
    """Weights (V,) float32 of ``obj``'s vertex group ``name`` (0 where a vertex is not in it), or
    None; on ``mesh`` when given (the object's evaluated mesh: modifiers carry the weights along)."""
    group = obj.vertex_groups.get(name)
    if group is None:
        return None
    mesh = obj.data if mesh is None else mesh
    index = group.index
    out = np.zeros(len(mesh.vertices), dtype=np.float32)
    for v in mesh.vertices:  # no foreach access to deform weights exists
        for g in v.groups:
            if g.group == index:
                out[v.index] = g.weight
    return out


def loose_edge_vertices(mesh, topo) -> np.ndarray:
    """The vertices of a mesh's edges that no face uses (``topo``: its faces' topology), sorted."""
    e = np.empty(len(mesh.edges) * 2, dtype=np.int64)
    mesh.edges.foreach_get("vertices", e)
    e = np.sort(e.reshape(-1, 2), axis=1)
    n = max(len(mesh.vertices), 1)
    faced = np.asarray(topo.edges, dtype=np.int64)
    loose = ~np.isin(e[:, 0] * n + e[:, 1], np.sort(faced, axis=1) @ np.array([n, 1]))
    return np.unique(e[loose])


def seam_vertices(rest: np.ndarray, topo) -> np.ndarray:
    """Boundary vertices at the same rest position as another boundary vertex (within 1e-5 of
    the mean edge length), sorted: the two sides of an unwelded seam (an imported garment's
    panels, or its UV splits). A simulation that kept them together gives them one position, and
    smoothing each panel's boundary on its own would open the seam."""
    b = np.flatnonzero(topo.boundary)
    if b.size < 2:
        return b[:0]
    cell = max(1e-5 * topo.mean_edge_length(rest), 1e-12)
    _, inverse, counts = np.unique(np.round(rest[b] / cell), axis=0, return_inverse=True, return_counts=True)
    return b[counts[inverse.ravel()] > 1]


def write_point_attribute(mesh, name: str, values: np.ndarray) -> None:
    """A float point attribute ``name`` on ``mesh`` (created when missing) set to ``values``."""
    attr = mesh.attributes.get(name)
    if attr is not None and (attr.data_type != "FLOAT" or attr.domain != "POINT"):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = mesh.attributes.new(name, "FLOAT", "POINT")
    attr.data.foreach_set("value", np.ascontiguousarray(values, dtype=np.float32))
