"""Where cloth vertices inside the union of several bodies leave it (numpy only).

Used by :class:`.collision.CollisionResolver`. For a batch of cloth vertices inside the union,
:meth:`UnionExit.choose` lists candidate exit points, each a point outside every body (checked
exactly) with its outward direction:

- the *projections* ``q_b + margin n_b`` onto each body b that holds the vertex;
- the *creases*: where a projection onto b lands inside another body c, the nearest point to
  the vertex on the curve where the two surfaces meet, by a few steps of sequential quadratic
  programming (each step: the nearest point to the vertex on the two tangent planes, moved to
  ``2 margin`` outside both; exact on planes, quadratic near the crease on curved bodies);
- the *planes* of a preferred exit (this frame's earlier exit of the vertex, or last frame's):
  the vertex moved onto that plane;
- in rounds of coherence, the plane of a neighbour's chosen exit.

Each candidate costs its distance from the vertex plus ``hysteresis × (1 - n · m) / 2``, where
``m`` is the unit sum of the vertex's preferred direction (twice) and of the directions its
trapped neighbours chose: an exit on the side the vertex left by last time and its neighbours
leave by costs its distance, one on the other side up to ``hysteresis`` more. So the chosen exit
is never more than ``hysteresis`` farther than the nearest candidate, a vertex keeps its side
from frame to frame while it stays trapped, and a patch goes out together instead of in a
sawtooth. Vertices without any valid candidate take the nearest exit along the 26 directions of
a 3 × 3 × 3 block (``ray_exit``); the few left after that keep their point (the caller's final
pass finishes them).
"""

from __future__ import annotations

import numpy as np

from .triangles import _dot, _norm, _unit

#: Steps (at most) of the crease search, and the sine of the angle the two surfaces must meet at (else
#: the step is too long to trust).
CREASE_STEPS = 12
CREASE_MIN_SIN = 0.1
#: Rounds of choice with the neighbours' directions after the first.
COHERENCE_ROUNDS = 2
#: Directions and steps of the ray search (``ray_exit``): the 26 directions of a 3 × 3 × 3
#: block, at most 27° from any direction.
RAY_EXIT_DIRECTIONS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                                if (i, j, k) != (0, 0, 0)], dtype=np.float64)
RAY_EXIT_DIRECTIONS /= np.linalg.norm(RAY_EXIT_DIRECTIONS, axis=1, keepdims=True)
RAY_EXIT_STEPS = 24


class UnionExit:
    """Exact inside tests of free points against a list of bodies, and the choice of exits.

    ``grow``: per body, how far outside its box a point can count as inside (open bodies);
    ``close``: points closer than this to a surface count as inside (their side is rounding);
    ``stats``: an object whose ``queries`` counts the points sent to a body query; ``nbrs``:
    the cloth's padded neighbour table (``Topology.padded_nbrs``)."""

    def __init__(self, bodies, grow, open_depth, close, stats, nbrs):
        self.bodies = bodies
        self.grow = grow
        self.open_depth = open_depth
        self.close = close
        self.stats = stats
        self.nbrs = nbrs
        self._loc = np.full(nbrs.shape[0] + 1, -1, dtype=np.int64)

    # -- inside tests of free points ------------------------------------------------------------

    def inside_points(self, pts):
        """Exact inside answers: {body index: (rows, q, n, depth)} of the inside rows."""
        found = {}
        for bi, (body, grow) in enumerate(zip(self.bodies, self.grow)):
            inb = np.flatnonzero(body.in_box(pts, grow))
            if inb.size == 0:
                continue
            cls = body.classify(pts[inb], open_depth=self.open_depth)
            self.stats.queries += cls.queried
            k = np.flatnonzero(cls.inside)
            if k.size:
                found[bi] = (inb[k], cls.nearest[k], cls.normal[k], cls.depth[k])
        return found

    def inside_any(self, pts, need_depth=False):
        """Exact: inside any body or closer than ``close`` to one, and the largest depth among them
        when ``need_depth``."""
        inside = np.zeros(len(pts), dtype=bool)
        depth = np.zeros(len(pts))
        for body, grow in zip(self.bodies, self.grow):
            inb = np.flatnonzero(body.in_box(pts, grow))
            if inb.size:
                cls = body.classify(pts[inb], open_depth=self.open_depth, need_nearest=need_depth)
                self.stats.queries += cls.queried
                inside[inb[cls.inside | (cls.dist < self.close)]] = True
                depth[inb] = np.maximum(depth[inb], cls.depth)
        return (inside, depth) if need_depth else inside

    def holders(self, pts):
        """Exact: (blocked: inside a body or closer than ``close`` to one, the first body that holds
        each point, -1: none)."""
        blocked = np.zeros(len(pts), dtype=bool)
        holder = np.full(len(pts), -1, dtype=np.int64)
        for bi, (body, grow) in enumerate(zip(self.bodies, self.grow)):
            inb = np.flatnonzero(body.in_box(pts, grow))
            if inb.size:
                cls = body.classify(pts[inb], open_depth=self.open_depth, need_nearest=False)
                self.stats.queries += cls.queried
                blocked[inb[cls.inside | (cls.dist < self.close)]] = True
                new = inb[cls.inside & (holder[inb] < 0)]
                holder[new] = bi
        return blocked, holder

    def signed(self, bi, pts):
        """Signed distance to body ``bi`` (positive outside) and its gradient (the outward push
        direction) at points near it."""
        body = self.bodies[bi]
        cls = body.classify(pts, open_depth=self.open_depth)
        self.stats.queries += cls.queried
        sd = np.where(cls.inside, -cls.depth, cls.dist)
        g = cls.normal.copy()
        miss = np.flatnonzero(cls.face < 0)  # far outside: no nearest point yet
        if miss.size:
            _, q, d, _ = body.nearest(pts[miss])
            self.stats.queries += miss.size
            sd[miss] = d
            g[miss] = _unit(pts[miss] - q)
        return sd, g

    # -- exits ----------------------------------------------------------------------------------

    def choose(self, idx, p, per_body, margin, hysteresis, prefer=None, loose=False):
        """Exits of the cloth vertices ``idx`` at ``p`` (M, 3) float64, inside the union:
        (targets (M, 3), outward directions (M, 3), found (M,) bool: outside every body).

        ``per_body``: [(body index, contains (M,) bool, q, n, depth)] for the bodies holding them;
        ``prefer``: None or (has (M,) bool, plane points (M, 3), plane normals (M, 3));
        ``hysteresis``: a length, or one per vertex.
        ``loose`` (during the iterations): a vertex without a valid candidate that has a preferred
        plane goes onto it unchecked, instead of searching along rays.
        """
        m = len(p)
        rows, ys, ns = [], [], []
        for _, contains, q, n, _ in per_body:
            ci = np.flatnonzero(contains)
            rows.append(ci)
            ys.append(q[ci] + margin * n[ci])
            ns.append(n[ci])
        r0 = np.concatenate(rows)
        y0 = np.concatenate(ys)
        n0 = np.concatenate(ns)
        src = np.concatenate([np.full(len(ci), bi) for (bi, *_), ci in zip(per_body, rows)])
        has = prefer is not None and prefer[0].any()
        if len(self.bodies) == 1 and not has:  # the projection is outside: the caller checks it anyway
            target, normal = p.copy(), np.zeros((m, 3))
            target[r0], normal[r0] = y0, n0
            return target, normal, np.ones(m, dtype=bool)
        blocked, holder = self.holders(y0.astype(np.float32).astype(np.float64))
        cand = [(r0, y0, n0, ~blocked)]
        # creases: a projection onto b inside another body c
        go = np.flatnonzero(blocked & (holder >= 0) & (holder != src))
        if go.size:
            cand.append(self._creases(p[r0[go]], r0[go], y0[go], src[go], holder[go], margin))
        depth = np.stack([np.where(c, d, -1.0) for _, c, _, _, d in per_body])
        deep = np.array([bi for bi, *_ in per_body])[np.argmax(depth, axis=0)]
        if has:
            hi = np.flatnonzero(prefer[0])
            cand += self._plane_candidates(p, hi, prefer[1][hi], prefer[2][hi], margin, deep)
        pref_n = np.zeros((m, 3))
        if has:
            pref_n[prefer[0]] = 2.0 * prefer[2][prefer[0]]
        target, normal, found = self._pick(p, cand, pref_n, hysteresis)
        if m > 1 and np.any(hysteresis > 0):
            nb = self._batch_nbrs(idx)
            for _ in range(COHERENCE_ROUNDS):
                ext = np.concatenate([np.where(found[:, None], normal, 0.0), np.zeros((1, 3))])
                mean = pref_n + ext[nb].sum(axis=1)
                # the neighbour whose direction is nearest the mean offers its plane
                dots = np.einsum("mkj,mj->mk", ext[nb], mean)
                dots[nb == m] = -np.inf
                best = nb[np.arange(m), np.argmax(dots, axis=1)]
                give = np.flatnonzero((best < m) & found[np.minimum(best, m - 1)])
                give = give[_dot(normal[best[give]], normal[give]) < 0.99]  # a plane it does not have
                if give.size:
                    cand += self._plane_candidates(p, give, target[best[give]], normal[best[give]], margin, deep)
                target, normal, found = self._pick(p, cand, mean, hysteresis)
        left = np.flatnonzero(~found)
        if left.size and loose and has:
            lp = left[prefer[0][left]]
            n = _unit(prefer[2][lp])
            target[lp] = p[lp] + np.maximum(_dot(prefer[1][lp] - p[lp], n), margin)[:, None] * n
            normal[lp] = n
            left = left[~prefer[0][left]]
        if left.size:
            ty, tn = self.ray_exit(p[left], margin)
            ok = _norm(tn) > 0
            target[left[ok]], normal[left[ok]] = ty[ok], tn[ok]
            found[left[ok]] = True
        return target, normal, found

    def _plane_candidates(self, p, rows, q, n, margin, deep):
        """The points ``p[rows]`` moved onto the planes (q, n) (at least ``margin`` along n),
        checked; where one lands inside a body, also the crease from there between that body and
        the deepest one holding the vertex (``deep``): a list of candidate entries."""
        n = _unit(np.asarray(n, dtype=np.float64))
        y = p[rows] + np.maximum(_dot(q - p[rows], n), margin)[:, None] * n
        blocked, holder = self.holders(y.astype(np.float32).astype(np.float64))
        out = [(rows, y, n, ~blocked)]
        go = np.flatnonzero(blocked & (holder >= 0) & (holder != deep[rows]))
        if go.size:
            out.append(self._creases(p[rows[go]], rows[go], y[go], deep[rows[go]], holder[go], margin))
        return out

    @staticmethod
    def _pick(p, cand, mean, hysteresis):
        """Per row, the valid candidate of least cost (distance + hysteresis × disagreement with
        the unit of ``mean``): (targets, normals, found)."""
        m = len(p)
        r = np.concatenate([c[0] for c in cand])
        y = np.concatenate([c[1] for c in cand])
        n = np.concatenate([c[2] for c in cand])
        ok = np.concatenate([c[3] for c in cand])
        mu = _unit(mean)
        cost = _norm(y - p[r]) + np.broadcast_to(hysteresis, (m,))[r] * 0.5 * (1.0 - _dot(n, mu[r]))
        cost[~ok] = np.inf
        best = np.full(m, np.inf)
        np.minimum.at(best, r, cost)
        win = np.flatnonzero(np.isfinite(cost) & (cost == best[r]))
        target, normal = p.copy(), np.zeros((m, 3))
        target[r[win]], normal[r[win]] = y[win], n[win]
        return target, normal, np.isfinite(best)

    def _batch_nbrs(self, idx):
        """Neighbour rows of a batch in batch indices (sentinel ``len(idx)``: none in the batch)."""
        m = idx.size
        loc = self._loc
        loc[idx] = np.arange(m)
        nb = loc[self.nbrs[idx]]
        loc[idx] = -1
        return np.where(nb >= 0, nb, m)

    def _creases(self, p, rows, y, b, c, margin):
        """The nearest points to ``p`` where the surfaces of bodies ``b`` and ``c`` meet, from
        starts ``y`` (a candidate list entry: rows, points, directions, valid)."""
        y = y.copy()
        ok = np.array([self.bodies[i].closed for i in b]) & np.array([self.bodies[i].closed for i in c])
        gb, gc = np.zeros_like(y), np.zeros_like(y)
        reach = _norm(y - p) + margin
        active = np.flatnonzero(ok)
        for _ in range(CREASE_STEPS):
            if active.size == 0:
                break
            sb, sc = np.zeros(active.size), np.zeros(active.size)
            ya, ba, ca = y[active], b[active], c[active]
            for pair in set(zip(ba.tolist(), ca.tolist())):
                sel = np.flatnonzero((ba == pair[0]) & (ca == pair[1]))
                sb[sel], gb[active[sel]] = self.signed(pair[0], ya[sel])
                sc[sel], gc[active[sel]] = self.signed(pair[1], ya[sel])
            ga, gca = gb[active], gc[active]
            k = _dot(ga, gca)
            det = 1.0 - k * k
            fine = det > CREASE_MIN_SIN ** 2
            det = np.where(fine, det, 1.0)
            v = p[active] - ya
            rb = _dot(ga, v) + sb - 4.0 * margin
            rc = _dot(gca, v) + sc - 4.0 * margin
            lb, lc = (rb - k * rc) / det, (rc - k * rb) / det
            step = v - lb[:, None] * ga - lc[:, None] * gca
            length = _norm(step)
            scale = np.minimum(1.0, 2.0 * reach[active] / np.maximum(length, 1e-300))  # a step far off: cut short
            y[active] = ya + step * scale[:, None]
            ok[active[~fine]] = False
            # converged: both surfaces left behind and the step down to a thousandth of the way
            done = (sb >= margin) & (sc >= margin) & (length < 1e-3 * reach[active])
            active = active[fine & ~done]
        n = _unit(gb + gc)
        blocked = self.inside_any(y.astype(np.float32).astype(np.float64))
        return rows, y, n, ok & ~blocked

    def ray_exit(self, p, margin):
        """The nearest exit from the union along ``RAY_EXIT_DIRECTIONS`` from each point: (exit
        points, ray directions; 0 where none was found). Each ray steps by the largest depth among
        the bodies holding its point (a ball that large lies inside the union, so no exit is
        skipped) plus ``margin``; rays still inside after ``RAY_EXIT_STEPS`` steps do not count."""
        dirs = RAY_EXIT_DIRECTIONS
        m, k = len(p), len(dirs)
        y = np.repeat(p, k, axis=0)
        d = np.tile(dirs, (m, 1))
        travelled = np.zeros(m * k)
        active = np.arange(m * k)
        for _ in range(RAY_EXIT_STEPS):
            ins, depth = self.inside_any(y[active], need_depth=True)
            active = active[ins]
            if active.size == 0:
                break
            step = np.maximum(depth[ins], 0.0) + margin
            y[active] += d[active] * step[:, None]
            travelled[active] += step
        travelled[active] = np.inf
        best = np.argmin(travelled.reshape(m, k), axis=1)
        rows = np.arange(m) * k + best
        found = np.isfinite(travelled[rows])
        return np.where(found[:, None], y[rows], p), np.where(found[:, None], d[rows], 0.0)
