"""Per-face and per-vertex geometric quantities shared by smoothing, detection and collision."""

from __future__ import annotations

import weakref

import numpy as np

from .topology import MAX_TABLE_WIDTH, Topology


def face_normals_t(topo: Topology, p_t: np.ndarray) -> np.ndarray:
    """Face normals as a (3, F) array from (3, V) positions (length = twice the polygon area)."""
    grid = topo.quad_grid
    if grid is not None:  # the same differences, read as strided views instead of gathers
        g = np.ascontiguousarray(p_t).reshape(3, *grid)
        e1 = (g[:, 1:, 1:] - g[:, :-1, :-1]).reshape(3, -1)
        e2 = (g[:, 1:, :-1] - g[:, :-1, 1:]).reshape(3, -1)
        return cross_t(e1, e2)
    if topo.tris_per_face == 2:  # quads: the sum of the two fan triangles' normals is d02 x d13
        c0, c1, c2, c3 = topo.quad_columns
        e1 = np.take(p_t, c2, axis=1, mode="clip") - np.take(p_t, c0, axis=1, mode="clip")
        e2 = np.take(p_t, c3, axis=1, mode="clip") - np.take(p_t, c1, axis=1, mode="clip")
        return cross_t(e1, e2)
    c0, c1, c2 = topo.tri_columns
    a = np.take(p_t, c0, axis=1, mode="clip")
    e1 = np.take(p_t, c1, axis=1, mode="clip") - a
    e2 = np.take(p_t, c2, axis=1, mode="clip") - a
    n = cross_t(e1, e2)
    k = topo.tris_per_face
    if k == 1:
        return n
    if k:  # k triangles per face, stored together: add the k strided slices (a sum over a
        r = n.reshape(3, topo.n_faces, k)  # length-k axis is several times slower)
        out = r[:, :, 0].copy()
        for j in range(1, k):
            out += r[:, :, j]
        return out
    return np.add.reduceat(n, topo.tri_face_start, axis=1)


def cross_t(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Cross products of the columns of two (3, N) arrays."""
    n = np.empty_like(e1)
    for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(e1[i], e2[j], out=n[c])
        n[c] -= e1[j] * e2[i]
    return n


def vertex_normals(topo: Topology, positions: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals; vertices without faces get (0, 0, 0).

    Summed through a per-topology vertex → triangle table with np.take, which is several times
    faster than a scatter (bincount / add.at); triangles past the table width go through add.at.
    """
    p = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).T)  # (3, V)
    return normalized(np.ascontiguousarray(_normal_sums_t(topo, p).T))


def vertex_normals_t(topo: Topology, p_t: np.ndarray) -> np.ndarray:
    """``vertex_normals`` from (3, V) float32 positions as a (3, V) array, bit for bit (the same
    sums, the lengths summed in the same order), without the two transposes."""
    return _unit_columns(_normal_sums_t(topo, p_t))


def _unit_columns(s: np.ndarray) -> np.ndarray:
    length = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    scale = np.where(length > 0, 1.0 / np.maximum(length, np.finfo(s.dtype).tiny), 0.0).astype(s.dtype)
    return s * scale


#: A border vertex's frame takes in its 1-ring's normal where its own normal sum (twice its
#: triangles' area) is under this fraction of the squared edge to its first neighbour, the more
#: the weaker it is (``vertex_frames_t``; a border vertex of a quad grid sums 1-2 squared edges,
#: one on a triangle of 175 degrees 0.1).
WEAK_NORMAL = 1.0


def vertex_frames_t(topo: Topology, p_t: np.ndarray):
    """Per vertex (tangent, binormal, normal), each (3, V) float32, from (3, V) positions: the
    direction to its first neighbour in the tangent plane (to the next where that gives none), the
    cross product, the normal; 0 where the vertex has no neighbour or normal. Frames that turn
    with the mesh, for details carried from one shape to another (Delta Mush, ``drift``); on
    columns, several times quicker than rows."""
    c = np.ascontiguousarray(p_t, dtype=np.float32)
    s = _normal_sums_t(topo, c)
    e = np.take(c, topo.first_nbr, axis=1) - c
    # a border vertex whose triangles are slivers (a hem vertex on one triangle of 175 degrees)
    # has a normal that any small move of it turns: its 1-ring's normal comes in (a triangulated
    # skirt's hem vertex turned 70 degrees from one frame to the next, carrying the rest's move
    # with it: its hem 1.6x rougher than the simulation's). Not inside the cloth: there a crumpled
    # vertex's frame, so changed, moved its neighbour's frame with it (the direction to its first
    # neighbour) and popped it 58 mm in a two-layer stack
    strength = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    floor = np.float32(WEAK_NORMAL) * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    weak = ((strength < floor) & topo.boundary).nonzero()[0]
    if weak.size:  # blended in as the vertex's own sum weakens: no jump where it crosses the floor
        padded = np.concatenate([s, np.zeros((3, 1), dtype=s.dtype)], axis=1)
        share = np.float32(1.0) - strength[weak] / floor[weak]
        s[:, weak] += np.take(padded, topo.padded_nbrs[weak], axis=1).sum(axis=2) * share
    n = _unit_columns(s)
    e -= (e[0] * n[0] + e[1] * n[1] + e[2] * n[2]) * n
    length = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    lost = (length == 0).nonzero()[0]
    if lost.size:  # a first neighbour on the vertex (a collapsed quad): the next one that is not
        e, length = _next_direction(topo, c, n, e, length, lost)
    t = e * np.where(length > 0, 1.0 / np.maximum(length, np.float32(1e-30)), 0.0).astype(np.float32)
    b = np.stack([n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]])
    return t, b, n


def _next_direction(topo: Topology, c, n, e, length, rows):
    """``vertex_frames_t``'s tangent directions (3, V) and their lengths with the rows ``rows``,
    whose first neighbour gives none (it lies on the vertex, or along its normal), taken from the
    first of their other neighbours that gives one: without a tangent a frame carries only the
    normal part of a move (a static sheet with collapsed quads, its rest the sheet itself, slid
    0.9 edges where the rest's move should have taken the smoothing's back)."""
    nbrs = topo.padded_nbrs[rows]
    for k in range(1, nbrs.shape[1]):
        if rows.size == 0:
            break
        j = nbrs[:, k]
        real = (j < topo.n_verts).nonzero()[0]
        rows, nbrs, j = rows[real], nbrs[real], j[real]
        d = np.take(c, j, axis=1) - np.take(c, rows, axis=1)
        nr = np.take(n, rows, axis=1)
        d -= (d[0] * nr[0] + d[1] * nr[1] + d[2] * nr[2]) * nr
        size = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        got = size > 0
        e[:, rows[got]], length[rows[got]] = d[:, got], size[got]
        rows, nbrs = rows[~got], nbrs[~got]
    return e, length


def in_frames(frames, v_t: np.ndarray) -> np.ndarray:
    """(3, V) vectors in the ``vertex_frames_t`` frames: (V, 3) float32 components."""
    return np.stack([(v_t * a).sum(axis=0) for a in frames], axis=1).astype(np.float32)


def from_frames(frames, local: np.ndarray) -> np.ndarray:
    """(V, 3) components in the ``vertex_frames_t`` frames as (3, V) vectors."""
    t, b, n = frames
    return t * local[:, 0] + b * local[:, 1] + n * local[:, 2]


def _normal_sums_t(topo: Topology, p):
    """Each vertex's sum of its triangles' normals (twice their areas), (3, V) from (3, V) positions."""
    if topo.quad_grid is not None:
        return _grid_normal_sums(p, topo.quad_grid)
    cols, table, over_vert, over_tri = _vertex_triangles(topo)
    t = cols[0].size
    a = np.take(p, cols[0], axis=1, mode="clip")
    e1 = np.take(p, cols[1], axis=1, mode="clip")
    e2 = np.take(p, cols[2], axis=1, mode="clip")
    np.subtract(e1, a, out=e1)
    np.subtract(e2, a, out=e2)
    tri_n = np.zeros((3, t + 1), dtype=np.float32)  # last column: the zero triangle of padding slots
    for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(e1[i], e2[j], out=tri_n[c, :t])
        np.subtract(tri_n[c, :t], e1[j] * e2[i], out=tri_n[c, :t])
    acc = np.take(tri_n, table[0], axis=1, mode="clip")
    tmp = np.empty_like(acc)
    for slot in table[1:]:
        np.take(tri_n, slot, axis=1, out=tmp, mode="clip")
        np.add(acc, tmp, out=acc)
    if over_vert.size:
        for c in range(3):
            np.add.at(acc[c], over_vert, tri_n[c, over_tri])
    return acc


def _grid_normal_sums(p, grid):
    """The triangle normal sums of ``vertex_normals`` on a ``quad_grid`` mesh, from flat shifted
    slices instead of gathers: the same triangles in the same order (by triangle index: of the
    quads up-left, up, left and at a vertex, each quad's two fan triangles 012 and 023), so the
    same sums bit for bit (missing quads at the border add zeros). (3, V).

    Quad q (its corner 0 at vertex q) sits at column q + nx + 1 of a zero-padded row of quads, so
    a vertex's four quads are at columns v, v + 1, v + nx and v + nx + 1; the slices also compute
    a quad for the last vertex of each row, where there is none: it is set to zero (it then
    stands for the missing quads left of column 0 and right of column nx - 1)."""
    ny, nx = grid
    v = ny * nx
    n = (ny - 1) * nx - 1  # quads 0 .. n - 1, those at the end of a row included
    p = p[:, :v]
    a = p[:, :n]
    d1, d2, d3 = p[:, 1:n + 1] - a, p[:, nx + 1:n + nx + 1] - a, p[:, nx:n + nx] - a  # corners 1, 2, 3
    tri = np.empty((2, 3, v + nx + 1), dtype=np.float32)
    tri[:, :, :nx + 1] = 0.0
    tri[:, :, nx + 1 + n:] = 0.0
    tmp = np.empty(n, dtype=np.float32)
    for t, (e1, e2) in enumerate(((d1, d2), (d2, d3))):
        for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            out = tri[t, c, nx + 1:nx + 1 + n]
            np.multiply(e1[i], e2[j], out=out)
            np.multiply(e1[j], e2[i], out=tmp)
            np.subtract(out, tmp, out=out)
    tri[:, :, 2 * nx::nx] = 0.0  # the quads at the ends of the rows (column nx - 1: none there)
    t0, t1 = tri
    acc = t0[:, :v] + t1[:, :v]  # the quad up-left: the vertex is its corner 2
    acc += t1[:, 1:v + 1]  # up: corner 3
    acc += t0[:, nx:v + nx]  # left: corner 1
    acc += t0[:, nx + 1:]  # at the vertex: corner 0
    acc += t1[:, nx + 1:]
    return acc


def vertex_normals_at(topo: Topology, positions: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """The normals of ``vertex_normals`` for the given vertices only, bit for bit (same sums in
    the same order), at a cost that follows their count."""
    verts = np.asarray(verts, dtype=np.int64)
    p = np.asarray(positions, dtype=np.float32)
    cols, table, over_vert, over_tri = _vertex_triangles(topo)
    t = cols[0].size
    ids = table[:, verts]  # (K, R), padding = t
    real = ids < t
    safe = np.where(real, ids, 0)
    a = p[cols[0][safe]]
    e1 = p[cols[1][safe]] - a
    e2 = p[cols[2][safe]] - a
    n = np.empty_like(a)
    for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        n[..., c] = e1[..., i] * e2[..., j] - e1[..., j] * e2[..., i]
    n[~real] = 0.0
    acc = n[0].copy()
    for k in range(1, n.shape[0]):
        acc += n[k]
    if over_vert.size:
        row = np.full(topo.n_verts, -1, dtype=np.int64)
        row[verts] = np.arange(verts.size)
        hit = row[over_vert] >= 0
        if hit.any():
            ov, ot = row[over_vert[hit]], over_tri[hit]
            tn = np.cross(p[topo.tris[ot, 1]] - p[topo.tris[ot, 0]], p[topo.tris[ot, 2]] - p[topo.tris[ot, 0]])
            for c in range(3):
                np.add.at(acc[:, c], ov, tn[:, c].astype(np.float32))
    return normalized(acc)


_vertex_tri_cache: "weakref.WeakKeyDictionary[Topology, tuple]" = weakref.WeakKeyDictionary()


def _vertex_triangles(topo: Topology):
    """Per topology: the triangles' corner columns, a (K, V) table of each vertex's triangles
    (padded with T, the zero triangle), and the (vertex, triangle) pairs that do not fit in it."""
    cached = _vertex_tri_cache.get(topo)
    if cached is None:
        tris = topo.tris
        t = tris.shape[0]
        flat = tris.ravel()
        owner = np.repeat(np.arange(t, dtype=np.int64), 3)
        order = np.argsort(flat, kind="stable")
        count = np.bincount(flat, minlength=topo.n_verts)
        start = np.concatenate([[0], np.cumsum(count)])[:-1]
        vert = flat[order]
        slot = np.arange(flat.size, dtype=np.int64) - start[vert]
        width = max(min(int(count.max(initial=0)), 2 * MAX_TABLE_WIDTH), 1)
        fits = slot < width
        table = np.full((width, topo.n_verts), t, dtype=np.int64)
        table[slot[fits], vert[fits]] = owner[order][fits]
        cols = tuple(np.ascontiguousarray(tris[:, c]) for c in range(3))
        cached = _vertex_tri_cache[topo] = (cols, table, vert[~fits], owner[order][~fits])
    return cached


def normalized(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero (never NaN)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    scale = np.where(length > 0, 1.0 / np.maximum(length, np.finfo(v.dtype).tiny), 0.0)
    return (v * scale[:, None].astype(v.dtype)).astype(v.dtype, copy=False)


def affine_inverse(matrix) -> np.ndarray:
    """The inverse of a 4 × 4 affine matrix (last row 0 0 0 1) in float64, from the adjugate of
    its 3 × 3 part. Not ``np.linalg.inv``: a LAPACK solve with a matrix right-hand side, which an
    OpenBLAS numpy runs on its thread pool; on a busy machine (more threads than free cores) a
    4 × 4 took 1.5-2.8 ms a call instead of 4 µs, and the add-on inverts a matrix or two a frame."""
    (a, b, c, x), (d, e, f, y), (g, h, i, z) = np.asarray(matrix, dtype=np.float64)[:3].tolist()
    co = (e * i - f * h, f * g - d * i, d * h - e * g)  # cofactors of the first row
    det = a * co[0] + b * co[1] + c * co[2]
    if not (np.isfinite(det) and det != 0.0):
        raise ValueError(f"the matrix is singular (its 3 × 3 part has determinant {det})")
    out = np.array([[co[0], c * h - b * i, b * f - c * e, 0.0],
                    [co[1], a * i - c * g, c * d - a * f, 0.0],
                    [co[2], b * g - a * h, a * e - b * d, 0.0],
                    [0.0, 0.0, 0.0, det]]) / det
    out[:3, 3] = -out[:3, :3] @ (x, y, z)
    return out


def rigid_motion(before, after):
    """The rotation R and shift t that best map the vertices ``before`` onto ``after`` (Kabsch),
    and the largest distance left between ``R before + t`` and ``after``, or None."""
    if len(before) < 3:
        return None
    ca, cb = before.mean(axis=0), after.mean(axis=0)
    u, _, vt = np.linalg.svd((before - ca).T @ (after - cb))
    sign = np.sign(np.linalg.det(vt.T @ u.T))  # a rotation, not a mirror
    rot = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    shift = cb - rot @ ca
    d = before @ rot.T + shift - after
    return rot, shift, float(np.sqrt(np.einsum("ij,ij->i", d, d)).max())
