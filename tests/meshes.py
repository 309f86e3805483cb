"""Test meshes built from scratch, as Blender-style polygon data or triangles."""

import numpy as np


def grid(nx, ny, size=1.0, z=None):
    """Quad grid in the XY plane: (positions, face_start, face_size, corner_verts)."""
    xs = np.linspace(0, size, nx)
    ys = np.linspace(0, size * (ny - 1) / max(nx - 1, 1), ny)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    Z = np.zeros_like(X) if z is None else z(X, Y)
    pos = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1).astype(np.float32)
    idx = np.arange(nx * ny).reshape(ny, nx)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1, 4)
    n = quads.shape[0]
    return pos, np.arange(n) * 4, np.full(n, 4), quads.ravel()


def flared_tube(around, rows, r0=0.32, r1=0.55, height=0.7):
    """A fold-free flared skirt: a cone's ring of ``around`` vertices at radius r0 (the waist, its
    first row) widening to r1 over ``height`` (the hem, its last row), as quads: (positions
    float32, face_start, face_size, corner_verts)."""
    t = np.linspace(0.0, 1.0, rows)[:, None]
    a = 2 * np.pi * np.arange(around)[None, :] / around
    r = r0 + (r1 - r0) * t
    pos = np.stack([r * np.cos(a), r * np.sin(a), np.broadcast_to(1.0 - height * t, (rows, around))], axis=-1)
    i = np.arange(around)
    ring = np.stack([i, (i + 1) % around, (i + 1) % around + around, i + around], axis=1)
    quads = (ring[None] + around * np.arange(rows - 1)[:, None, None]).reshape(-1, 4)
    return pos.reshape(-1, 3).astype(np.float32), np.arange(len(quads)) * 4, np.full(len(quads), 4), quads.ravel()


def irregular_sheet(n, size=1.0, seed=3):
    """A flat n × n grid's positions (float64) and triangles: its quads split along random
    diagonals, its inner vertices jittered by up to a third of an edge (a garment tool's mesh)."""
    pos, _, _, corners = grid(n, n, size)
    q = corners.reshape(-1, 4)
    rng = np.random.default_rng(seed)
    flip = rng.random(len(q)) < 0.5
    tris = np.concatenate([np.where(flip[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]]),
                           np.where(flip[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]])])
    pos = pos.astype(np.float64)
    inner = (pos[:, 0] > 1e-6) & (pos[:, 0] < size - 1e-6) & (pos[:, 1] > 1e-6) & (pos[:, 1] < size - 1e-6)
    edge = size / (n - 1)
    pos[inner, :2] += rng.uniform(-edge / 3, edge / 3, (int(inner.sum()), 2))
    return pos, tris


def triangulate_quads(face_start, face_size, corner_verts):
    q = np.asarray(corner_verts).reshape(-1, 4)
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return tris


def polygons_to_lists(face_start, face_size, corner_verts):
    return [list(corner_verts[s:s + n]) for s, n in zip(face_start, face_size)]


def lists_to_polygons(faces):
    sizes = np.array([len(f) for f in faces])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return starts, sizes, np.concatenate([np.asarray(f) for f in faces])


def ngon_disk(n_outer=8, rings=3, radius=1.0):
    """A central n-gon surrounded by rings of quads: n-gons and quads mixed."""
    pos = []
    for r in range(rings + 1):
        rad = radius * (r + 1) / (rings + 1)
        for k in range(n_outer):
            a = 2 * np.pi * k / n_outer
            pos.append((rad * np.cos(a), rad * np.sin(a), 0.0))
    faces = [list(range(n_outer))]
    for r in range(rings):
        for k in range(n_outer):
            a, b = r * n_outer + k, r * n_outer + (k + 1) % n_outer
            faces.append([a, b, b + n_outer, a + n_outer])
    return np.array(pos, np.float32), faces


def fan(n_segments=64, radius=1.0):
    """A cone-like fan: one centre vertex of valence n_segments, plus an outer ring of quads."""
    pos = [(0.0, 0.0, 0.3)]
    for ring in (1, 2):
        for k in range(n_segments):
            a = 2 * np.pi * k / n_segments
            pos.append((radius * ring * np.cos(a), radius * ring * np.sin(a), 0.0))
    faces = []
    for k in range(n_segments):
        a, b = 1 + k, 1 + (k + 1) % n_segments
        faces.append([0, a, b])
        faces.append([a, a + n_segments, b + n_segments, b])
    return np.array(pos, np.float32), faces


def neighbour_sets(n_verts, faces):
    """Independent neighbour lists from polygon sides (used by the reference smoothers)."""
    nb = [set() for _ in range(n_verts)]
    for f in faces:
        for i in range(len(f)):
            a, b = int(f[i]), int(f[(i + 1) % len(f)])
            if a != b:
                nb[a].add(b)
                nb[b].add(a)
    return [sorted(s) for s in nb]


def reference_step(p, nb, lam, fujiwara=False, eps=1e-12):
    """One explicit smoothing step written vertex by vertex, in float64."""
    out = p.copy()
    for i, ns in enumerate(nb):
        if not ns:
            continue
        q = p[ns]
        if fujiwara:
            w = 1.0 / np.maximum(np.linalg.norm(q - p[i], axis=1), eps)
        else:
            w = np.ones(len(ns))
        out[i] = p[i] + lam * ((w[:, None] * q).sum(0) / w.sum() - p[i])
    return out
