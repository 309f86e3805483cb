"""Bodies wound one way: the triangles of each connected patch turned to agree (numpy only).

An imported or mirrored proxy, or a mesh joined from parts some of which were flipped, has faces
wound against the rest. Its edges between them are then used twice one way, so the body is not
closed (:mod:`.body`): a one-sided shell whose inside is the slab behind each face, the slab of a
flipped face lying outside the body, and cloth there was pushed into it (a sphere with 30 % of its
faces flipped: 250 cloth vertices a frame 3 cm inside it, none counted). Blender's Recalculate
Normals does the same to a mesh; which way a closed body then faces is the body's own affair (its
volume's sign, ``Body.orientation``).
"""

from __future__ import annotations

import numpy as np

from .triangles import component_labels


def consistent_winding(tris) -> np.ndarray | None:
    """``tris`` (T, 3) with the triangles that disagree with most of their patch turned over, or
    None when none disagrees. A patch: triangles joined across edges of exactly two triangles.
    Where a patch cannot be wound one way (a Möbius strip), the edges left disagreeing stay so."""
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(t) < 2:
        return None
    n = int(t.max()) + 1
    a, b = t.ravel(), t[:, [1, 2, 0]].ravel()  # corner slot 3 f + k: the edge from corner k to k + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    k = key[order]
    start = np.concatenate([[True], k[1:] != k[:-1]]).nonzero()[0]
    count = np.diff(np.append(start, len(k)))
    s = start[count == 2]
    u, w = order[s], order[s + 1]  # the two uses of each edge of two triangles
    disagree = (a[u] < b[u]) == (a[w] < b[w])  # used the same way round
    if not disagree.any():
        return None
    flip = _parity(len(t), u // 3, w // 3, disagree)
    out = t.copy()
    out[flip] = t[flip][:, [0, 2, 1]]
    return out


def _parity(n_tris, f0, f1, disagree):
    """Per triangle, whether to turn it over: a breadth-first walk from one triangle of each patch
    (parity 0) across its edges (the parity changes across an edge whose triangles disagree),
    then each patch's parity reversed where that turns fewer of its triangles."""
    src, dst = np.concatenate([f0, f1]), np.concatenate([f1, f0])
    rel = np.concatenate([disagree, disagree]).astype(np.int8)
    o = np.argsort(src, kind="stable")
    dst, rel = dst[o], rel[o]
    ptr = np.searchsorted(src[o], np.arange(n_tris + 1))
    label = component_labels(n_tris, np.column_stack([f0, f1]))
    parity = np.full(n_tris, -1, dtype=np.int8)
    frontier = np.unique(label)  # the least triangle of each patch
    parity[frontier] = 0
    while frontier.size:
        lens = ptr[frontier + 1] - ptr[frontier]
        total = int(lens.sum())
        if total == 0:
            break
        offset = np.arange(total) - np.repeat(np.cumsum(lens) - lens, lens)
        edge = np.repeat(ptr[frontier], lens) + offset
        nb = dst[edge]
        par = np.repeat(parity[frontier], lens) ^ rel[edge]
        new = parity[nb] < 0
        nb, first = np.unique(nb[new], return_index=True)
        parity[nb] = par[new][first]
        frontier = nb
    turned = np.bincount(label, weights=parity, minlength=n_tris)
    size = np.bincount(label, minlength=n_tris)
    reverse = turned > 0.5 * size
    return (parity == 1) ^ reverse[label]
