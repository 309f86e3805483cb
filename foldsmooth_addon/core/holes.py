"""Holes of an open body closed: its open seams welded, its small holes capped by a fan of
triangles from each rim to its centre.

A seam split open (an Edge Split modifier's flat shading, a game mesh split at its hard edges or
UV seams) is two rows of vertices at the same places: ``weld_seams`` makes them one where that
joins the surface without making an edge of three triangles or turning a triangle into a line.

An arm proxy with its end cap deleted, a character open at the neck or wrists, a tube: an open
body is a one-sided shell whose inside is only a slab of ``open_depth`` behind its surface (see
:mod:`.body`). Cloth the simulation left deeper in it than that (an armpit's overlap, centimetres deep)
is outside to the resolver: it was left there, or pushed out of the slab wherever that was
nearest, differently from frame to frame; and an open body certifies no answer near its surface.
Closed, the body has a volume: the exact inside test and its certificates (BENCHMARKS.md,
"Session 19": the sleeve on an arm without its hand).

Only holes small for their body are closed: each cap at most ``HOLE_AREA`` of the closed
surface (the body's area and its caps'). A floor, a table top, a bowl, a box without its lid or
a cup (a sixth of the closed surface), whose opening is the cloth's way in, stay open. A body is
closed only where that closes it whole: every hole small, every fan a disc seen along its rim's
axis (each fan triangle facing the rim's way: a rim folded over itself, or two holes that meet at
a vertex, are left open), and the body wound consistently with every edge in two triangles but
the rims' (else it stays open, as it was).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .triangles import _cross, _norm, component_labels

#: Largest cap, as a fraction of the closed surface, that closes a hole (a box without its lid: 1/6).
HOLE_AREA = 0.1


@dataclass(frozen=True)
class Caps:
    """How a body's holes are closed: fixed for its triangles, the centres follow its vertices."""

    tris: np.ndarray  # (T + R, 3) the body's triangles, then one per rim edge (corner n + hole)
    rim: np.ndarray  # (R,) the rims' vertices, one per rim edge (its start)
    hole: np.ndarray  # (R,) the hole of each
    holes: int

    def verts(self, verts) -> np.ndarray:
        """The body's vertices (N, 3), then each hole's centre (the mean of its rim's vertices)."""
        v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        count = np.bincount(self.hole, minlength=self.holes)
        centre = np.stack([np.bincount(self.hole, v[self.rim, k], self.holes) for k in range(3)], axis=1)
        return np.concatenate([v, centre / count[:, None]])


def close_small_holes(verts, tris, hole_area: float = HOLE_AREA) -> Caps | None:
    """The caps that close a body's holes (see the module docstring), or None where the body is
    closed already or stays open."""
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    n = len(v)
    if len(t) == 0:
        return None
    a, b = t.ravel(), t[:, [1, 2, 0]].ravel()  # directed edges a -> b
    key = a * n + b
    order = np.sort(key)
    if (order[1:] == order[:-1]).any():  # an edge used twice one way: not consistently wound
        return None
    border = ~np.isin(b * n + a, order, assume_unique=True)  # no triangle uses it the other way
    if not border.any():
        return None
    ra, rb = a[border], b[border]
    hole_ids, hole = np.unique(component_labels(n, np.column_stack([ra, rb]))[ra], return_inverse=True)
    hole = hole.ravel()
    holes = len(hole_ids)
    caps = Caps(np.concatenate([t, np.column_stack([rb, ra, n + hole])]), ra, hole, holes)
    cv = caps.verts(v)
    fan = caps.tris[len(t):]
    area = _cross(cv[fan[:, 1]] - cv[fan[:, 0]], cv[fan[:, 2]] - cv[fan[:, 0]])  # twice each triangle's
    axis = np.stack([np.bincount(hole, area[:, k], holes) for k in range(3)], axis=1)
    if not (np.einsum("ij,ij->i", area, axis[hole]) > 0).all():  # a fan triangle facing back
        return None
    body_area = _norm(_cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])).sum()
    cap_area = np.bincount(hole, _norm(area), holes)
    if (cap_area > hole_area * (body_area + cap_area.sum())).any():
        return None
    return caps


def weld_seams(verts, tris) -> np.ndarray | None:
    """The triangles with the two sides of each open seam made one: open edges (in one triangle)
    whose ends are at the same positions (bit for bit in float32, as the BVH tree holds them) as
    an open edge's the other way round are one edge, their ends one vertex. None where there is
    no such edge, or a triangle would lose a corner, or an edge would then be used twice one way
    (two closed parts touching, faces wound against each other). Vertices that only touch (two
    parts meeting at a point, as Suzanne's eyes meet her head) stay apart."""
    v = np.ascontiguousarray(np.asarray(verts, dtype=np.float32).reshape(-1, 3)) + np.float32(0.0)  # -0 is +0
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    n = len(v)
    if len(t) == 0 or n < 2:
        return None
    _, place = np.unique(v.view(np.dtype((np.void, 12))).ravel(), return_inverse=True)
    place = place.ravel()  # one number per position
    a, b = t.ravel(), t[:, [1, 2, 0]].ravel()
    order = np.sort(a * n + b)
    border = ~np.isin(b * n + a, order)
    ra, rb = a[border], b[border]
    m = int(place.max()) + 1
    key = place[ra] * m + place[rb]
    joined = np.isin(key, place[rb] * m + place[ra]) & (place[ra] != place[rb])
    if not joined.any():
        return None
    seam = np.zeros(n, dtype=bool)
    seam[ra[joined]] = seam[rb[joined]] = True
    first = np.full(m, n, dtype=np.int64)
    np.minimum.at(first, place[seam], np.flatnonzero(seam))
    same = np.where(seam, first[place], np.arange(n))  # a seam's vertices: the first of theirs at that place
    w = same[t]
    if ((w[:, 0] == w[:, 1]) | (w[:, 1] == w[:, 2]) | (w[:, 2] == w[:, 0])).any():
        return None
    key = np.sort(w.ravel() * n + w[:, [1, 2, 0]].ravel())
    if (key[1:] == key[:-1]).any():
        return None
    return w
