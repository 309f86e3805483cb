"""What is left inside the bodies: an exact classification of finished positions (numpy only).

The collision resolver's own tests take shortcuts (answers carried between iterations and frames,
answers spread from neighbours), so its statistics cannot vouch for its result. :func:`measure`
classifies every given vertex that lies in a body's box again with :meth:`.body.Body.classify`
alone, and reports how many are inside a body and how deep the deepest one is: the figures
``CollisionStats.inside_after`` and ``max_depth_after`` show, measured on the output. (A body
answers a position it was asked about before, bit for bit, from the answer its own test gave
there, without querying again: still that test's exact answer for that position, none of the
resolver's shortcuts.) Two certificates save queries, both exact: ``beyond`` (given by the
resolver) may vouch for points beyond a body's extent along a triangle's normal (outside its
convex hull: cloth pushed out over a convex part of a body); of the others, every
``SEED_STRIDE``-th point in a body's box (in the given order: a mesh's neighbours lie near each
other) is classified first, and a point within the ball of the "outside" answer of the seed
before it or after it (``radius``: the distance to the surface is 1-Lipschitz), or for which
``beyond`` vouches with the nearest triangle of one of them, is outside; every other point is
classified (on the sleeve of ``tests/scenes.py``: 60 % fewer queries).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import Body
from .triangles import _norm

#: One point in this many (of those in a body's box) is classified first (see the module docstring).
SEED_STRIDE = 3


@dataclass(frozen=True)
class Penetration:
    """Exact inside answers for a set of positions against a set of bodies."""

    checked: int  # vertices in some body's box (grown by open_depth for open bodies): classified
    inside: int  # vertices inside at least one body
    max_depth: float  # largest distance to the surface among them (0 when none is inside)
    queried: int  # points sent to a body query


def measure(positions, bodies, open_depth: float = 0.0, beyond=None, exempt=None) -> Penetration:
    """Classify ``positions`` (V, 3) against ``bodies`` (a Body or a list): see the module docstring.
    ``beyond``: None, or a function (body index, vertex indices, their points (N, 3) float64,
    triangles (N,) to use (-1: none) or None: the resolver's own) -> (N,) bool, True only where
    a point is certainly outside that body. ``exempt``: None, or per body None or a (V,) bool mask
    of the vertices not classified against it (``collision.kept_behind``: cloth the simulation
    has behind an open body, left there)."""
    return inside_mask(positions, bodies, open_depth, beyond, exempt)[1]


def inside_mask(positions, bodies, open_depth: float = 0.0, beyond=None, exempt=None):
    """``measure``, with which positions are inside a body and how deep (the deepest body's
    depth, 0 outside): ((V,) bool, Penetration, (V,) float64)."""
    if isinstance(bodies, Body):
        bodies = [bodies]
    p = np.asarray(positions).reshape(-1, 3)
    if p.dtype != np.float32:
        p = np.asarray(p, dtype=np.float64)
    # the box tests on contiguous coordinates (float32 ones in float32: ``Body.in_box``), the points
    # in a box gathered with np.take (both several times quicker than on (V, 3) rows)
    cols = np.ascontiguousarray(p.T).T
    checked = np.zeros(len(p), dtype=bool)
    inside = np.zeros(len(p), dtype=bool)
    depths = np.zeros(len(p))
    queried = 0
    for bi, body in enumerate(bodies or []):
        if body.empty:
            continue
        idx = body.in_box(cols, 0.0 if body.closed else float(open_depth)).nonzero()[0]
        if exempt is not None and exempt[bi] is not None:
            idx = idx[~exempt[bi][idx]]
        if idx.size == 0:
            continue
        checked[idx] = True
        pts = p.take(idx, axis=0).astype(np.float64, copy=False)
        if beyond is not None:
            keep = (~beyond(bi, idx, pts, None)).nonzero()[0]
            if keep.size == 0:
                continue
            idx, pts = idx[keep], pts[keep]
        seed = np.arange(0, idx.size, SEED_STRIDE)
        first = body.classify(pts.take(seed, axis=0), open_depth=open_depth, need_nearest=True)
        covered = np.zeros(idx.size, dtype=bool)
        covered[seed] = True
        at = np.arange(idx.size) // SEED_STRIDE
        for up in (0, 1):  # the seed before each point and the one after
            k = (~covered).nonzero()[0]
            own = np.minimum(at[k] + up, seed.size - 1)
            near = pts.take(k, axis=0) - pts.take(seed[own], axis=0)
            ok = ~first.inside[own] & (_norm(near) < first.radius[own] * (1 - 1e-9))
            if beyond is not None:  # or the support planes of the seed's nearest triangle
                no = (~ok).nonzero()[0]
                ok[no] = beyond(bi, idx[k[no]], pts.take(k[no], axis=0), first.face[own[no]])
            covered[k] = ok
        rest = (~covered).nonzero()[0]
        done = [(seed, first)]
        if rest.size:
            done.append((rest, body.classify(pts.take(rest, axis=0), open_depth=open_depth, need_nearest=True)))
        for rows, cls in done:
            queried += cls.queried
            k = idx[rows[cls.inside]]
            inside[k] = True
            depths[k] = np.maximum(depths[k], cls.depth[cls.inside])
    return inside, Penetration(int(checked.sum()), int(inside.sum()), float(depths.max(initial=0.0)), queried), depths
