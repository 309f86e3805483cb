"""Where cloth vertices inside the union of several bodies leave it (numpy only).

Used by :class:`.collision.CollisionResolver`. An exit is a point outside every body (checked
exactly) with its *wedge*: the normals g1, g2 of the one or two surfaces it lies on (equal for
one surface; two at a crease). :func:`wedge` moves a point to the nearest point outside those
tangent planes, without a query: how a vertex keeps its exit while it moves a little.

:meth:`UnionExit.choose`, for a batch of vertices inside the union:

1. A vertex with a preferred exit (chosen earlier this frame, or last frame's) is moved into its
   wedge; where that lands inside a body, the crease search below starts from there. The result
   is taken, without looking for other exits, when it lies outside every body and either the
   exit was chosen this frame or it is no farther than the depth of the deepest body holding
   the vertex (no exit can be nearer than that) plus the hysteresis. Last frame's exit is
   dropped where its wedge point lies farther than the projection onto that body on its side by
   ``DRIFT`` × the hysteresis: cloth sliding along a body leaves its old tangent planes, which lie
   above the surface. During the iterations
   (``loose``) an exit chosen this frame is taken unchecked.
2. The others get candidates: the *projections* ``q_b + margin n_b`` onto each body b that holds
   the vertex; the *creases*: where a projection onto b lands inside another body c, the nearest
   point to the vertex on the curve where the two surfaces meet, by at most ``CREASE_STEPS``
   steps of sequential quadratic programming (each step: the nearest point to the vertex on the
   two tangent planes, moved to ``4 margin`` outside both; exact on planes, quadratic near the
   crease on curved bodies); the wedge of the preferred exit; in up to ``COHERENCE_ROUNDS``
   rounds (until one changes no exit), the wedge of a trapped neighbour's chosen exit. Each
   candidate costs its distance from the vertex plus ``hysteresis × (1 - n · m) / 2``, where
   ``m`` is the unit sum of the preferred direction (twice), the direction of the vertex's
   connected trapped patch (twice: the unit sum of its chosen directions) and the directions its
   trapped neighbours chose: the chosen exit is never more than the hysteresis farther than the
   nearest candidate, and a patch goes out together instead of in a sawtooth.
3. Vertices without any valid candidate take the nearest exit along the 26 directions of a
   3 × 3 × 3 block (``ray_exit``); the few left after that keep their point (the caller's final
   pass finishes them).
"""

from __future__ import annotations

import numpy as np

from .triangles import _dot, _norm, _unit

#: Steps (at most) of the crease search (more changed no figure on the sleeve), and the sine of
#: the angle the two surfaces must meet at (else the step is too long to trust).
CREASE_STEPS = 5
CREASE_MIN_SIN = 0.1
#: The search stops once both surfaces are behind and a step is shorter than this fraction of
#: the way from the vertex.
CREASE_TOLERANCE = 1e-2
#: Rounds of choice with the patch's and the neighbours' directions after the first (a sheet with
#: random sides settles on one in about 6; rounds stop early when no candidate is left to try, or
#: at a fixed point: a round that changes no exit, after which every round would offer the same).
COHERENCE_ROUNDS = 8
#: Exits whose directions are within about 25° are on the same side (another one's plane need
#: not be tried).
SAME_SIDE_COS = 0.9
#: Last frame's exit is chosen again when it lies farther from the vertex than the projection onto
#: the deepest body on its side by more than this fraction of the hysteresis (the vertex slid).
#: On a sheet sliding over a sphere it is inside (``tests/scenes.py``: ``sliding_sphere``), the
#: highest pushed vertex over the frame computed without history, × the thickness: 2.5 when kept
#: (and a snap back of 4.1), 0.62-0.68 with this (1.0: 2.5 still); on the skirt, the cubes and the
#: sleeve every figure of ``bench_pipeline.py --motion`` and ``bench_collision.py --overlap`` the same.
#: 0.03 (tried in session 17, beside ``collision.PLANE_TOLERANCE``): the proxy sphere's jitter with
#: collision 0.008 lower for every preset (smooth-all 1.015 → 1.007), but the sheet settling on
#: a cube 1.012 → 1.017 with smooth-big-folds, and on the sliding cube cleanup-crumpling cut it
#: with 2 edges (0) and moved cloth 2.54 × the thickness from where the frame alone puts it (1.57).
DRIFT = 0.1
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
    the cloth's padded neighbour table (``Topology.padded_nbrs``); ``beyond``: None, or a
    function (body index, cloth vertices, points) -> (N,) bool that certifies, without a query,
    points that lie outside that body and farther than ``close`` from it (for a point offered
    as an exit of a vertex: the resolver's support planes, see ``CollisionResolver._beyond_support``)."""

    def __init__(self, bodies, grow, open_depth, close, stats, nbrs, beyond=None, exempt=None):
        self.bodies = bodies
        self.exempt = exempt  # per body, None or the vertices not tested against it (collision.kept_behind)
        self.grow = grow
        self.open_depth = open_depth
        self.close = close
        self.stats = stats
        self.nbrs = nbrs
        self.beyond = beyond
        self._loc = np.full(nbrs.shape[0] + 1, -1, dtype=np.int64)
        #: Whether the bodies keep the answers of these tests for points asked again (see
        #: ``body._Memo``): not while choosing during the iterations, whose targets the smoothing
        #: moves on from (the answers are the same either way).
        self.remember = True

    # -- inside tests of free points ------------------------------------------------------------

    def inside_points(self, pts):
        """Exact inside answers: {body index: (rows, q, n, depth)} of the inside rows."""
        found = {}
        for bi, (body, grow) in enumerate(zip(self.bodies, self.grow)):
            inb = body.in_box(pts, grow).nonzero()[0]
            if inb.size == 0:
                continue
            cls = body.classify(pts[inb], open_depth=self.open_depth, remember=self.remember)
            self.stats.queries += cls.queried
            k = cls.inside.nonzero()[0]
            if k.size:
                found[bi] = (inb[k], cls.nearest[k], cls.normal[k], cls.depth[k])
        return found

    def _asked(self, bi, pts, vertices):
        """The points of ``pts`` to test against body ``bi``: in its box and not certified
        outside it by ``beyond`` (``vertices``: the cloth vertex each point is an exit of, or None)."""
        body = self.bodies[bi]
        inb = body.in_box(pts, self.grow[bi]).nonzero()[0]
        if inb.size and vertices is not None and self.exempt is not None and self.exempt[bi] is not None:
            inb = inb[~self.exempt[bi][vertices[inb]]]
        if inb.size and vertices is not None and self.beyond is not None:
            inb = inb[~self.beyond(bi, vertices[inb], pts[inb])]
        return inb

    def inside_any(self, pts, need_depth=False, vertices=None):
        """Exact: inside any body or closer than ``close`` to one, and the largest depth among them
        when ``need_depth`` (``vertices``: see ``_asked``)."""
        inside = np.zeros(len(pts), dtype=bool)
        depth = np.zeros(len(pts))
        for bi, body in enumerate(self.bodies):
            inb = self._asked(bi, pts, vertices)
            if inb.size:
                cls = body.classify(pts[inb], open_depth=self.open_depth, need_nearest=need_depth,
                                    remember=self.remember)
                self.stats.queries += cls.queried
                inside[inb[cls.inside | (cls.dist < self.close)]] = True
                depth[inb] = np.maximum(depth[inb], cls.depth)
        return (inside, depth) if need_depth else inside

    def holders(self, pts, vertices=None):
        """Exact: (blocked: inside a body or closer than ``close`` to one, the first body that holds
        each point, -1: none; ``vertices``: see ``_asked``)."""
        blocked = np.zeros(len(pts), dtype=bool)
        holder = np.full(len(pts), -1, dtype=np.int64)
        for bi, body in enumerate(self.bodies):
            inb = self._asked(bi, pts, vertices)
            if inb.size:
                cls = body.classify(pts[inb], open_depth=self.open_depth, need_nearest=False, remember=self.remember)
                self.stats.queries += cls.queried
                blocked[inb[cls.inside | (cls.dist < self.close)]] = True
                new = inb[cls.inside & (holder[inb] < 0)]
                holder[new] = bi
        return blocked, holder

    def signed(self, bi, pts, bound=np.inf):
        """Signed distance to body ``bi`` (positive outside) and its gradient (the outward push
        direction) at points near it; ``bound``: a length no point's distance to the body exceeds
        (the query searches no farther: the same nearest triangles, sooner), or one per point."""
        body = self.bodies[bi]
        # the inside test's near path (closed bodies only here): the sign of the nearest feature's
        # pseudo-normal, ray parity where unsure; within the bound (padded for the query's float32),
        # so every point has its nearest
        limit = (bound + 16.0 * body.eps) * (1.0 + 1e-6)
        face, q, dist, normal = body.nearest(pts, limit)
        self.stats.queries += len(pts)
        miss = (face < 0).nonzero()[0]
        if miss.size:  # none within the bound (cannot happen with a true one): the whole search
            _, q[miss], dist[miss], normal[miss] = body.nearest(pts[miss])
            self.stats.queries += miss.size
        behind, sure = body.side(pts, q, dist, normal)
        unsure = (~sure).nonzero()[0]
        if unsure.size:
            behind[unsure] = body.ray_parity_inside(pts[unsure])
        out = (pts - q) * np.where(behind, -1.0, 1.0)[:, None]
        g = _unit(np.where((dist > body.eps)[:, None], out, normal))
        return np.where(behind, -dist, dist), g

    # -- exits ----------------------------------------------------------------------------------

    def choose(self, idx, p, per_body, margin, hysteresis, prefer=None, decided=None, loose=False):
        """Exits of the cloth vertices ``idx`` at ``p`` (M, 3) float64, inside the union:
        an :class:`Exit` (targets, directions, the two surface normals there, found).

        ``per_body``: [(body index, contains (M,) bool, q, n, depth)] for the bodies holding them;
        ``prefer``: None or (has (M,) bool, exit points (M, 3), normals g1, g2 (M, 3) of the
        surfaces there: the side kept); ``decided`` (M,) bool: rows whose preferred exit was chosen
        this frame, taken as it is when its wedge (``wedge``) gives a point outside every body;
        ``hysteresis``: a length, or one per vertex. ``loose`` (during the iterations): a vertex
        without a valid candidate that has a preferred exit goes onto its wedge unchecked,
        instead of searching along rays.
        """
        self.remember = not loose
        try:
            return self._choose(idx, p, per_body, margin, hysteresis, prefer, decided, loose)
        finally:
            self.remember = True

    def _choose(self, idx, p, per_body, margin, hysteresis, prefer, decided, loose):
        m = len(p)
        hyst = np.broadcast_to(np.asarray(hysteresis, dtype=np.float64), (m,))
        if prefer is not None:
            prefer = self._drop_drifted(p, prefer, decided, per_body, margin, hyst)
        has = np.zeros(m, dtype=bool) if prefer is None else prefer[0]
        out = Exit.empty(p)
        todo = np.arange(m)
        tried = None  # the preferred exits' candidates, checked (the full choice takes them over)
        first = None  # the full choice's first candidates, when found beforehand
        if loose and decided is not None and (decided & has).any():
            # during the iterations, this frame's exit is kept unchecked (the final pass checks)
            di = (decided & has).nonzero()[0]
            g1, g2 = prefer[2][di], prefer[3][di]
            out.put((di, wedge(p[di], prefer[1][di], g1, g2, margin), _unit(g1 + g2), None, g1, g2), None)
            has = has & ~decided
            todo = (~(decided & prefer[0])).nonzero()[0]
        if has.any():
            # the preferred side, where it leads outside: taken if decided this frame, or if no
            # exit can be more than the hysteresis nearer (every exit is at least as far as the
            # deepest body holding the vertex is deep)
            depth = np.stack([np.where(c, d, -1.0) for _, c, _, _, d in per_body])
            deep = np.array([bi for bi, *_ in per_body])[np.argmax(depth, axis=0)]
            hi = has.nonzero()[0]
            reach = depth.max(axis=0) + hyst
            if len(self.bodies) > 1:
                cand, first = self._preferred_and_first(p, idx, hi, prefer, todo, per_body, margin, deep, reach,
                                                        decided)
            else:  # one body: no crease, and the full choice needs no checked projections
                cand = self._more(p, idx, hi, tuple(a[hi] for a in prefer[1:]), margin, deep, None, hyst, None)
            tried = cand
            res = self._pick(p, cand, np.zeros((m, 3)), np.zeros(m))
            near_enough = _norm(res.target - p) <= reach
            if decided is not None:
                near_enough |= decided
            take = res.found & near_enough
            out.take(take.nonzero()[0], res.subset(take))
            todo = np.setdiff1d(todo, take.nonzero()[0])
        if todo.size == 0:
            return out
        sub = [(bi, cc[todo], q[todo], n[todo], d[todo]) for bi, cc, q, n, d in per_body]
        sub = [t for t in sub if t[1].any()]
        sp = None if prefer is None else tuple(a[todo] for a in prefer)
        res = self._choose_all(idx[todo], p[todo], sub, margin, hyst[todo], sp, loose,
                               None if tried is None else _restrict(tried, todo, m),
                               None if first is None else _restrict(first, todo, m))
        out.take(todo, res)
        left = (~out.found).nonzero()[0]
        if left.size and loose and has.any():
            lp = left[has[left]]
            out.target[lp] = wedge(p[lp], prefer[1][lp], prefer[2][lp], prefer[3][lp], margin)
            out.g1[lp], out.g2[lp] = prefer[2][lp], prefer[3][lp]
            out.normal[lp] = _unit(prefer[2][lp] + prefer[3][lp])
            left = left[~has[left]]
        if left.size:
            ty, tn = self.ray_exit(p[left], margin, idx[left])
            ok = _norm(tn) > 0
            lo = left[ok]
            out.target[lo], out.normal[lo], out.g1[lo], out.g2[lo] = ty[ok], tn[ok], tn[ok], tn[ok]
            out.found[lo] = True
        return out

    @staticmethod
    def _drop_drifted(p, prefer, decided, per_body, margin, hyst):
        """``prefer`` without last frame's exits the vertex has slid along the body away from: their
        tangent planes lie ever farther above the surface (a sheet sliding over a sphere went out
        to 2.5 × the thickness above where the frame alone puts it, then snapped back). Such an exit's
        wedge point lies farther from the vertex than the projection onto the deepest body holding
        it, on its side, by more than ``DRIFT`` × the hysteresis; the vertex then chooses afresh
        (that projection, or a neighbour's side)."""
        last = prefer[0] if decided is None else prefer[0] & ~decided
        rows = last.nonzero()[0]
        # not in an overlap (held by two bodies) nor at a crease exit (two planes): there the side
        # kept is what keeps trapped cloth going out together (on a bending elbow, dropping those
        # took vertices 2.2 edges beyond their depth + thickness, 1.98 kept)
        one = np.sum([c[rows] for _, c, _, _, _ in per_body], axis=0) == 1
        rows = rows[one & (_dot(prefer[2][rows], prefer[3][rows]) >= SAME_SIDE_COS)]
        if rows.size == 0:
            return prefer
        y = wedge(p[rows], prefer[1][rows], prefer[2][rows], prefer[3][rows], margin)
        q, n = _deepest_projection([(b, c[rows], qq[rows], nn[rows], d[rows]) for b, c, qq, nn, d in per_body], margin)
        drifted = ((_norm(y - p[rows]) > _norm(q - p[rows]) + DRIFT * hyst[rows])
                   & (_dot(n, _unit(prefer[2][rows] + prefer[3][rows])) >= SAME_SIDE_COS))
        if not drifted.any():
            return prefer
        has = prefer[0].copy()
        has[rows[drifted]] = False
        return (has, *prefer[1:])

    def _choose_all(self, idx, p, per_body, margin, hyst, prefer, loose, tried=None, first=None):
        """The full choice (see the module docstring) for vertices without a decided exit
        (``loose``: the coherence rounds try the neighbours' wedges only, no crease from there;
        ``tried``: the candidates of the preferred exits, already checked by ``choose``;
        ``first``: the projections and their creases (``_first_candidates``), when found already)."""
        m = len(p)
        depth = np.stack([np.where(c, d, -1.0) for _, c, _, _, d in per_body])
        deep = np.array([bi for bi, *_ in per_body])[np.argmax(depth, axis=0)]
        held = _held(per_body, len(self.bodies), m)
        if first is not None:
            cand = first
        elif len(self.bodies) == 1:  # the projection is outside (the caller checks it anyway)
            r0, y0, n0, _ = _projections(np.arange(m), per_body, margin)
            cand = [(r0, y0, n0, np.ones(len(r0), dtype=bool), n0, n0)]
        else:
            cand, job = self._first_candidates(p, idx, np.arange(m), per_body, margin)
            cand += [self._creases(*j, margin, held) for j in job]
        has = np.zeros(m, dtype=bool) if prefer is None else prefer[0]
        pref_n = np.zeros((m, 3))
        if has.any():
            pref_n[has] = 2.0 * _unit(prefer[2][has] + prefer[3][has])
        res = self._pick(p, cand, pref_n, hyst)
        if has.any():
            if tried is None:
                hi = has.nonzero()[0]
                cand += self._more(p, idx, hi, tuple(a[hi] for a in prefer[1:]), margin, deep, res, hyst, held)
            else:  # the same candidates as _more's, without checking them again
                cand += _only_useful(p, tried, res, hyst)
            res = self._pick(p, cand, pref_n, hyst)
        if m > 1 and hyst.any():
            nb = self._batch_nbrs(idx)
            patch = _patches(nb, m)
            for _ in range(COHERENCE_ROUNDS):
                ext = np.concatenate([np.where(res.found[:, None], res.normal, 0.0), np.zeros((1, 3))])
                # the direction of the whole trapped patch, and of the neighbours
                consensus = np.zeros((m, 3))
                np.add.at(consensus, patch, ext[:m])
                mean = pref_n + 2.0 * _unit(consensus[patch]) + ext[nb].sum(axis=1)
                # the neighbour whose direction is nearest the mean offers its exit
                dots = np.einsum("mkj,mj->mk", ext[nb], mean)
                dots[nb == m] = -np.inf
                best = nb[np.arange(m), np.argmax(dots, axis=1)]
                give = ((best < m) & res.found[np.minimum(best, m - 1)]).nonzero()[0]
                b = best[give]
                extra = self._more(p, idx, give, (res.target[b], res.g1[b], res.g2[b]), margin, deep, res, hyst,
                                   held, creases=not loose)
                if not extra:
                    break
                cand += extra
                prev, res = res, self._pick(p, cand, mean, hyst)
                if res.same(prev):  # a fixed point: every further round offers the same exits again
                    break
        return res

    def _first_candidates(self, p, idx, rows, per_body, margin):
        """The full choice's first candidates for the batch rows ``rows`` (sorted): the projections
        onto the bodies holding them, checked, as a candidate entry in a list, and the crease
        searches still to run from those inside another body (a list of ``_creases`` arguments)."""
        r0, y0, n0, src = _projections(rows, per_body, margin)
        blocked, holder = self.holders(y0.astype(np.float32).astype(np.float64), idx[r0])
        return [(r0, y0, n0, ~blocked, n0, n0)], _crease_job(p, idx, r0, y0, src, blocked, holder)

    def _preferred_and_first(self, p, idx, hi, prefer, todo, per_body, margin, deep, reach, decided):
        """For ``choose`` with several bodies: the candidates of the preferred exits of rows ``hi``
        (their wedge points, checked, and the creases from those inside a body) and the full
        choice's first candidates (``_first_candidates``) for the rows of ``todo`` no wedge point
        takes (outside every body and within ``reach``, or ``decided``), with every crease search as
        one batch. A row without a preferred exit, or whose wedge point is beyond ``reach`` and not
        decided, needs its first candidates whatever the check says: their projections are checked
        with the wedge points, in one query per body."""
        y = wedge(p[hi], prefer[1][hi], prefer[2][hi], prefer[3][hi], margin)
        maybe = _norm(y - p[hi]) <= reach[hi]  # a wedge point that may take its row
        if decided is not None:
            maybe |= decided[hi]
        need = np.ones(len(p), dtype=bool)
        need[hi[maybe]] = False
        rows = todo[need[todo]]
        r0, y0, n0, src = _projections(rows, per_body, margin)
        pts = np.concatenate([y, y0]).astype(np.float32).astype(np.float64)
        blocked, holder = self.holders(pts, idx[np.concatenate([hi, r0])])
        wb, wh, pb, ph = blocked[:hi.size], holder[:hi.size], blocked[hi.size:], holder[hi.size:]
        g1, g2 = prefer[2][hi], prefer[3][hi]
        cand = [(hi, y, _unit(g1 + g2), ~wb, g1, g2)]
        jobs = _crease_job(p, idx, hi, y, deep[hi], wb, wh)
        late = hi[maybe & wb]  # a wedge point that could have taken its row, inside a body
        if late.size:  # their projections, checked now (the same answers as with the others)
            rows = np.union1d(rows, late)
            r0, y0, n0, src = _projections(rows, per_body, margin)
            now = np.isin(r0, late)
            lb, lh = self.holders(y0[now].astype(np.float32).astype(np.float64), idx[r0[now]])
            blocked, holder = np.empty(r0.size, dtype=bool), np.empty(r0.size, dtype=np.int64)
            blocked[now], holder[now], blocked[~now], holder[~now] = lb, lh, pb, ph
            pb, ph = blocked, holder
        first = [(r0, y0, n0, ~pb, n0, n0)]
        more = _crease_job(p, idx, r0, y0, src, pb, ph)
        held = _held(per_body, len(self.bodies), len(p))
        found = self._crease_jobs(jobs + more, margin, held) if jobs or more else []
        cand += found[:len(jobs)]
        return cand, first + found[len(jobs):]

    def _crease_jobs(self, jobs, margin, held):
        """Several sets of ``_creases`` arguments searched as one batch (each row's search is its
        own): their candidate entries."""
        if len(jobs) == 1:
            return [self._creases(*jobs[0], margin, held)]
        p, rows, y, b, c, vertices = (np.concatenate(parts) for parts in zip(*jobs))
        _, y, n, ok, g1, g2 = self._creases(p, rows, y, b, c, vertices, margin, held)
        out, at = [], 0
        for job in jobs:
            k = slice(at, at + len(job[1]))
            out.append((job[1], y[k], n[k], ok[k], g1[k], g2[k]))
            at = k.stop
        return out

    def _more(self, p, idx, rows, exits, margin, deep, current, hyst, held, creases=True):
        """Candidates from other exits (points, g1, g2 per row; ``idx``: the batch's cloth
        vertices): ``p[rows]`` moved into their wedges, checked; where one lands inside a body,
        also the crease from there between that body and the deepest one holding the vertex
        (``deep``; ``held``: see ``_creases``). Only exits that could change the ``current`` choice
        (None: no choice yet) are tried: for a vertex without an exit, or on another side than its
        exit and less than the hysteresis farther."""
        q, g1, g2 = exits
        y = wedge(p[rows], q, g1, g2, margin)
        n = _unit(g1 + g2)
        if current is not None:
            keep = _useful(p, rows, y, n, current, hyst).nonzero()[0]
            if keep.size == 0:
                return []
            rows, y, n, g1, g2 = rows[keep], y[keep], n[keep], g1[keep], g2[keep]
        blocked, holder = self.holders(y.astype(np.float32).astype(np.float64), idx[rows])
        out = [(rows, y, n, ~blocked, g1, g2)]
        job = _crease_job(p, idx, rows, y, deep[rows], blocked, holder) if creases else []
        if job:
            out.append(self._creases(*job[0], margin, held))
        return out

    @staticmethod
    def _pick(p, cand, mean, hysteresis):
        """Per row, the valid candidate of least cost (distance + hysteresis × disagreement with
        the unit of ``mean``)."""
        m = len(p)
        r, y, n, ok, g1, g2 = (np.concatenate([c[k] for c in cand]) for k in range(6))
        mu = _unit(mean)
        cost = _norm(y - p[r]) + hysteresis[r] * 0.5 * (1.0 - _dot(n, mu[r]))
        cost[~ok] = np.inf
        best = np.full(m, np.inf)
        np.minimum.at(best, r, cost)
        win = (np.isfinite(cost) & (cost == best[r])).nonzero()[0]
        out = Exit.empty(p)
        out.put((r[win], y[win], n[win], None, g1[win], g2[win]), None)
        return out

    def _batch_nbrs(self, idx):
        """Neighbour rows of a batch in batch indices (sentinel ``len(idx)``: none in the batch)."""
        m = idx.size
        loc = self._loc
        loc[idx] = np.arange(m)
        nb = loc[self.nbrs[idx]]
        loc[idx] = -1
        return np.where(nb >= 0, nb, m)

    def _creases(self, p, rows, y, b, c, vertices, margin, held):
        """The nearest points to ``p`` (of cloth ``vertices``) where the surfaces of bodies ``b``
        and ``c`` meet, from starts ``y``: a candidate entry (rows, points, directions, valid, the
        two normals). ``held`` (bodies, batch rows): each row's depth in each body (0: outside);
        every start lies inside ``c`` and every vertex inside ``b``."""
        y = y.copy()
        lo, hi = np.minimum(b, c), np.maximum(b, c)  # one query per body and step
        ok = np.array([self.bodies[i].closed for i in lo]) & np.array([self.bodies[i].closed for i in hi])
        g1, g2 = np.zeros_like(y), np.zeros_like(y)
        reach = _norm(y - p) + margin
        # how far each start may be from the nearest point of body lo / hi (the distance is
        # 1-Lipschitz): at first the way from the vertex plus the vertex's depth in that body (a
        # vertex outside c has its start inside c: the way crosses c's surface; a true bound with
        # exact depths, and the few starts that an approximate depth, a tangent plane's during the
        # iterations, leaves without a triangle get the whole search in ``signed``), then the
        # distance found a step before plus the step
        way = reach - margin
        bound = np.stack([way + held[lo, rows], way + held[hi, rows]])
        active = ok.nonzero()[0]
        for _ in range(CREASE_STEPS):
            if active.size == 0:
                break
            s1, s2 = np.zeros(active.size), np.zeros(active.size)
            ya = y[active]
            for bi in np.union1d(lo[active], hi[active]):
                a1 = (lo[active] == bi).nonzero()[0]
                a2 = (hi[active] == bi).nonzero()[0]
                both = np.concatenate([a1, a2])
                sd, g = self.signed(int(bi), ya[both], np.concatenate([bound[0, active[a1]], bound[1, active[a2]]]))
                s1[a1], g1[active[a1]] = sd[:a1.size], g[:a1.size]
                s2[a2], g2[active[a2]] = sd[a1.size:], g[a1.size:]
            ga, gb = g1[active], g2[active]
            k = _dot(ga, gb)
            det = 1.0 - k * k
            fine = det > CREASE_MIN_SIN ** 2
            det = np.where(fine, det, 1.0)
            v = p[active] - ya
            r1 = _dot(ga, v) + s1 - 4.0 * margin
            r2 = _dot(gb, v) + s2 - 4.0 * margin
            l1, l2 = (r1 - k * r2) / det, (r2 - k * r1) / det
            step = v - l1[:, None] * ga - l2[:, None] * gb
            length = _norm(step)
            # a step far off is cut short: to twice the way so far plus how deep it still is
            room = 2.0 * (reach[active] + np.maximum(-np.minimum(s1, s2), 0.0))
            scale = np.minimum(1.0, room / np.maximum(length, 1e-300))
            y[active] = ya + step * scale[:, None]
            moved = _norm(y[active] - ya)
            bound[0, active], bound[1, active] = np.abs(s1) + moved, np.abs(s2) + moved
            ok[active[~fine]] = False
            # converged: both surfaces left behind and the step down to CREASE_TOLERANCE of the way
            done = (s1 >= margin) & (s2 >= margin) & (length < CREASE_TOLERANCE * reach[active])
            active = active[fine & ~done]
        blocked = self.inside_any(y.astype(np.float32).astype(np.float64), vertices=vertices)
        return rows, y, _unit(g1 + g2), ok & ~blocked, g1, g2

    def ray_exit(self, p, margin, vertices=None):
        """The nearest exit from the union along ``RAY_EXIT_DIRECTIONS`` from each point: (exit
        points, ray directions; 0 where none was found). Each ray steps by the largest depth among
        the bodies holding its point (a ball that large lies inside the union, so no exit is
        skipped) plus ``margin``; rays still inside after ``RAY_EXIT_STEPS`` steps do not count,
        and a ray stops once it has gone farther than the nearest exit found from its point (it
        leaves farther still, if at all). ``vertices``: see ``_asked``."""
        dirs = RAY_EXIT_DIRECTIONS
        m, k = len(p), len(dirs)
        y = np.repeat(p, k, axis=0)
        of = None if vertices is None else np.repeat(vertices, k)
        d = np.tile(dirs, (m, 1))
        travelled = np.zeros(m * k)
        best = np.full(m, np.inf)  # the nearest exit found from each point so far
        active = np.arange(m * k)
        for _ in range(RAY_EXIT_STEPS):
            ins, depth = self.inside_any(y[active], need_depth=True, vertices=None if of is None else of[active])
            left = active[~ins]
            np.minimum.at(best, left // k, travelled[left])
            active = active[ins]
            step = np.maximum(depth[ins], 0.0) + margin
            y[active] += d[active] * step[:, None]
            travelled[active] += step
            active = active[travelled[active] <= best[active // k]]
            if active.size == 0:
                break
        travelled[active] = np.inf
        rows = np.arange(m) * k + np.argmin(travelled.reshape(m, k), axis=1)
        found = np.isfinite(travelled[rows])
        return np.where(found[:, None], y[rows], p), np.where(found[:, None], d[rows], 0.0)


def _deepest_projection(per_body, margin):
    """Each batch row's projection ``q + margin n`` onto the deepest body holding it, and ``n``."""
    depth = np.stack([np.where(c, d, -1.0) for _, c, _, _, d in per_body])
    k = np.argmax(depth, axis=0)
    m = depth.shape[1]
    q = np.stack([e[2] for e in per_body])[k, np.arange(m)]
    n = np.stack([e[3] for e in per_body])[k, np.arange(m)]
    return q + margin * n, n


def _projections(rows, per_body, margin):
    """The projections ``q_b + margin n_b`` of the batch rows ``rows`` onto each body b holding them,
    body by body: (rows, points, directions, the body of each)."""
    r, y, n, b = [], [], [], []
    for bi, contains, q, nb, _ in per_body:
        ci = rows[contains[rows]]
        r.append(ci)
        y.append(q[ci] + margin * nb[ci])
        n.append(nb[ci])
        b.append(np.full(len(ci), bi))
    return np.concatenate(r), np.concatenate(y), np.concatenate(n), np.concatenate(b)


def _crease_job(p, idx, rows, y, b, blocked, holder):
    """The crease search to run from the candidates (batch rows ``rows``, points ``y``, onto or
    into body ``b`` each) that the check (``holders``: ``blocked``, ``holder``) found inside another
    body: [] or one set of ``_creases`` arguments (up to margin and held)."""
    go = (blocked & (holder >= 0) & (holder != b)).nonzero()[0]
    return [(p[rows[go]], rows[go], y[go], b[go], holder[go], idx[rows[go]])] if go.size else []


def _held(per_body, n_bodies, m):
    """Each batch row's depth in each body (0: not held): (n_bodies, m)."""
    out = np.zeros((n_bodies, m))
    for bi, contains, _, _, depth in per_body:
        out[bi] = np.where(contains, depth, 0.0)
    return out


def _useful(p, rows, y, n, current, hyst):
    """Which candidates (rows, points y, directions n) could change the ``current`` choice: for a
    vertex without an exit, or on another side than its exit and less than the hysteresis farther."""
    return ~current.found[rows] | ((_dot(n, current.normal[rows]) < SAME_SIDE_COS)
                                   & (_norm(y - p[rows]) < _norm(current.target[rows] - p[rows]) + hyst[rows]))


def _only_useful(p, entries, current, hyst):
    """The candidate entries of ``UnionExit._more`` (a wedge entry, then its creases, whose rows
    are some of the wedge's) cut to the rows whose wedge is ``_useful``: what ``_more`` with
    ``current`` gives, each crease being computed row by row."""
    rows, y, n = entries[0][:3]
    ok = np.zeros(len(p), dtype=bool)
    ok[rows[_useful(p, rows, y, n, current, hyst)]] = True
    out = []
    for e in entries:
        k = ok[e[0]].nonzero()[0]
        if k.size:
            out.append(tuple(a[k] for a in e))
    return out


def _restrict(entries, rows, m):
    """Candidate entries cut to the batch rows ``rows`` (sorted, of ``m``), renumbered in them."""
    loc = np.full(m, -1, dtype=np.int64)
    loc[rows] = np.arange(rows.size)
    out = []
    for e in entries:
        k = (loc[e[0]] >= 0).nonzero()[0]
        out.append((loc[e[0][k]],) + tuple(a[k] for a in e[1:]))
    return out


def _patches(nb, m):
    """Connected patches of a batch (``nb``: its neighbour rows, sentinel ``m``): a label per row
    (min-label propagation with pointer jumping)."""
    rows = np.repeat(np.arange(m), nb.shape[1])
    cols = nb.ravel()
    keep = cols < m
    u, w = rows[keep], cols[keep]
    label = np.arange(m)
    while True:
        new = label.copy()
        np.minimum.at(new, u, label[w])
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new


class Exit:
    """Chosen exits of a batch: targets, outward directions, the normals g1, g2 of the one or
    two surfaces there (equal for a single surface), and whether each was found."""

    def __init__(self, target, normal, g1, g2, found):
        self.target, self.normal, self.g1, self.g2, self.found = target, normal, g1, g2, found

    @classmethod
    def empty(cls, p):
        m = len(p)
        return cls(p.copy(), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros(m, dtype=bool))

    def put(self, cand, ok):
        """Take the rows of a candidate entry (all, or where ``ok``)."""
        r, y, n, _, g1, g2 = cand
        if ok is not None:
            r, y, n, g1, g2 = r[ok], y[ok], n[ok], g1[ok], g2[ok]
        self.target[r], self.normal[r], self.g1[r], self.g2[r] = y, n, g1, g2
        self.found[r] = True

    def subset(self, rows):
        """The exits of some rows (indices or a mask), as a batch."""
        return Exit(self.target[rows], self.normal[rows], self.g1[rows], self.g2[rows], self.found[rows])

    def same(self, other):
        """Whether another batch holds exactly these exits."""
        pairs = ((self.found, other.found), (self.target, other.target), (self.normal, other.normal),
                 (self.g1, other.g1), (self.g2, other.g2))
        return all(np.array_equal(a, b) for a, b in pairs)

    def take(self, rows, other):
        """Take another batch's exits for ``rows``."""
        self.target[rows], self.normal[rows] = other.target, other.normal
        self.g1[rows], self.g2[rows], self.found[rows] = other.g1, other.g2, other.found


def wedge(p, y, g1, g2, margin):
    """The nearest points to ``p`` on the outside of the two planes through ``y`` with normals g1,
    g2 (``margin`` beyond them): the union's outside near an exit at ``y``, without a query."""
    p = np.asarray(p, dtype=np.float64)
    d1 = _dot(p - y, g1) - margin
    x1 = p - np.minimum(d1, 0.0)[:, None] * g1  # onto plane 1 where behind it
    k = _dot(g1, g2)
    two = (~(k > 1.0 - 1e-9)).nonzero()[0]  # the others have one plane: x1 (one body: every row)
    if two.size == 0:
        return x1
    if two.size < len(p):
        p, y, g1, g2, d1, k = p[two], y[two], g1[two], g2[two], d1[two], k[two]
        out = x1.copy()
        out[two] = _two_planes(p, y, g1, g2, margin, d1, x1[two], k)
        return out
    return _two_planes(p, y, g1, g2, margin, d1, x1, k)


def _two_planes(p, y, g1, g2, margin, d1, x1, k):
    """``wedge`` of rows with two planes (``d1``, ``x1``: p's offset from plane 1 and its point
    there, ``k``: g1 · g2)."""
    d2 = _dot(p - y, g2) - margin
    x2 = p - np.minimum(d2, 0.0)[:, None] * g2
    ok1 = _dot(x1 - y, g2) - margin >= -1e-12
    ok2 = _dot(x2 - y, g1) - margin >= -1e-12
    # both planes: the nearest point on their line of intersection
    det = np.maximum(1.0 - k * k, 1e-12)
    l1, l2 = (d1 - k * d2) / det, (d2 - k * d1) / det
    x12 = p - l1[:, None] * g1 - l2[:, None] * g2
    out = np.where(ok1[:, None], x1, x12)
    better = ok2 & (~ok1 | (_norm(x2 - p) < _norm(x1 - p)))
    return np.where(better[:, None], x2, out)
