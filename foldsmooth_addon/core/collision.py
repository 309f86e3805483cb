"""Collision resolution of smoothed cloth against one or several bodies (numpy only).

Use::

    resolver = CollisionResolver(topo, bodies, CollisionSettings(thickness=0.005))
    out = smoother.smooth(p, s, weight=w, on_iteration=resolver.on_iteration)
    out = resolver.final(out)                # (V, 3) float32, no vertex inside any body
    resolver.stats                           # CollisionStats; .as_dict() for the panel

    out, stats = resolve(topo, positions, bodies, settings)   # a layer without smoothing

``bodies`` is a :class:`~.body.Body` or a list of them (the Blender side builds them in
``body_query.bodies_from``); a vertex is inside if it is inside any of them.

On an evaluated iteration (every ``settings.every``-th, counted from 1) the hook
1. finds the vertices inside a body: the body's box first, then answers reused from earlier
   iterations where still valid (see *Speed*), the exact inside test of :mod:`.body` otherwise;
2. moves each one to its nearest surface point ``q`` and gives it the offset vector
   ``thickness · n`` along its push direction ``n``; every other vertex gets 0;
3. smooths only the offsets over the cloth, ``offset_iterations`` Laplacian steps of
   ``offset_lambda`` with the pushed vertices held (so they keep ``thickness``), and displaces the
   cloth by them: the pushed region blends into its neighbourhood instead of forming a crater.

:meth:`CollisionResolver.final` then pushes every vertex still inside to ``q + margin · n``
(``margin = final_margin``, at least 16 float32 steps of the body's coordinates), without smoothing,
re-checking the moved vertices until none is inside any body. Several bodies: a vertex inside
some of them goes to the nearest of the candidate points ``q_b + margin n_b`` that lies outside
all; when none does, from there again; after three rounds it marches along its summed push
directions, which ends outside all bodies (at worst just outside their common bounding box).

Speed: every answer of the exact test carries a radius within which it holds (the distance to
the surface is 1-Lipschitz), so a vertex found outside stays outside, without a query, until it
has moved that far. Between evaluations, a vertex whose nearest triangle is known and that has
moved less than ``reuse_radius`` (the body's mean edge length, at most 5 % of its size) is
tested against that triangle alone (``reuse``). That shortcut is never used by the final pass,
which only trusts exact answers.

Painted weights are not used: a vertex inside the body is pushed whatever its smoothing weight.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from .body import Body, _norm
from .topology import Topology

#: Final-pass rounds of "push to the nearest valid candidate" before marching.
CANDIDATE_ROUNDS = 3
#: Marching steps of the final fallback before leaving the bodies' common box.
MARCH_STEPS = 32
#: Reuse of a known nearest triangle: at most this fraction of the body's diagonal.
REUSE_DIAGONAL_FRACTION = 0.05
#: Evaluations between full scans of the body's box; in between, only the vertices that were
#: within ``_active_radius`` of the surface (or unanswered) are looked at.
RESCAN_EVERY = 4
#: Rounds of the seeded exact test (the last one tests every vertex left), spreading steps per
#: round, and the batch size below which every vertex is simply tested.
COVER_ROUNDS = 3
SPREAD_STEPS = 4
COVER_MIN_BATCH = 64


@dataclass(frozen=True)
class CollisionSettings:
    """Collision settings of one layer (lengths in scene units).

    ``thickness`` (o_b): distance kept from the surface by pushed vertices. ``every``: evaluate
    every n-th smoothing iteration. ``offset_iterations`` / ``offset_lambda``: smoothing of the
    offsets. ``final_margin``: how far outside the final pass puts a vertex. ``open_depth``: how
    far behind an open body's surface a vertex still counts as inside. ``reuse``: allow the
    single-triangle shortcut between evaluations.
    """

    thickness: float = 0.005
    every: int = 1
    offset_iterations: int = 5
    offset_lambda: float = 0.5
    final_margin: float = 1e-4
    open_depth: float = 0.05
    reuse: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self):
        for name in ("thickness", "final_margin", "open_depth"):
            value = getattr(self, name)
            if isinstance(value, bool) or not np.isfinite(value) or value < 0:
                raise ValueError(f"collision {name} must be a finite number >= 0, not {value!r}")
        for name, low in (("every", 1), ("offset_iterations", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"collision {name} must be a whole number >= {low}, not {value!r}")
        if isinstance(self.offset_lambda, bool) or not (np.isfinite(self.offset_lambda) and 0 < self.offset_lambda <= 1):
            raise ValueError(f"collision offset_lambda must be in (0, 1], not {self.offset_lambda!r}")


@dataclass
class CollisionStats:
    """Per-frame statistics of one layer's collision stage."""

    bodies: int = 0
    evaluations: int = 0  # smoothing iterations that ran the collision step
    pushed: int = 0  # distinct vertices pushed (iterations and final pass)
    final_pushed: int = 0  # vertices the final pass moved
    max_depth_before: float = 0.0  # deepest penetration found before a push
    max_depth_after: float = 0.0  # deepest penetration after the final pass (0)
    queries: int = 0  # points sent to a body query
    marched: int = 0  # vertices resolved by the marching fallback
    ms: float = 0.0  # total time in the resolver
    ms_inside: float = 0.0  # inside tests (queries included)
    ms_offsets: float = 0.0  # offset smoothing
    ms_final: float = 0.0  # final pass

    def as_dict(self) -> dict:
        return asdict(self)


class _BodyState:
    """Answers kept per cloth vertex for one body between evaluations."""

    def __init__(self, n):
        self.anchor = np.zeros((n, 3), dtype=np.float32)  # where the exact answer was given
        self.radius = np.full(n, -1.0, dtype=np.float32)  # it holds within this distance
        self.inside = np.zeros(n, dtype=bool)
        self.ref_face = np.full(n, -1, dtype=np.int64)  # nearest triangle, for the shortcut
        self.ref_pos = np.zeros((n, 3), dtype=np.float32)


class CollisionResolver:
    """Collision stage of one layer and one frame; see the module docstring."""

    def __init__(self, topo: Topology, bodies, settings: CollisionSettings | None = None):
        self.topo = topo
        self.settings = settings if settings is not None else CollisionSettings()
        if isinstance(bodies, Body):
            bodies = [bodies]
        self.bodies = [b for b in (bodies or []) if not b.empty]
        n = topo.n_verts
        self._states = [_BodyState(n) for _ in self.bodies]
        s = self.settings
        self._reuse_radius = [min(b.mean_edge, REUSE_DIAGONAL_FRACTION * b.diag) for b in self.bodies]
        self._active_radius = [max(3.0 * s.thickness, 0.5 * (b.near_limit if b.closed else s.open_depth))
                               for b in self.bodies]
        self._active = [None] * len(self.bodies)
        self.stats = CollisionStats(bodies=len(self.bodies))
        #: Vertices pushed by any evaluation, by the last evaluation, by the final pass.
        self.pushed = np.zeros(n, dtype=bool)
        self.last_pushed = np.zeros(n, dtype=bool)
        self.final_pushed = np.zeros(n, dtype=bool)
        #: Offset of the last evaluation / thickness, in [0, 1] (1 where pushed): a weight to show.
        self.collision_weight = np.zeros(n, dtype=np.float32)
        self._mark = np.zeros(n, dtype=bool)
        self._loc = np.full(n, -1, dtype=np.int64)
        self._high_pos = np.full(n, -1, dtype=np.int64)
        self._high_pos[topo.high_verts] = np.arange(topo.high_verts.size)
        self._priority = np.random.default_rng(0x5EED).permutation(n).astype(np.int64)
        #: Smallest distance from the surface a push leaves: twice the bodies' "on the surface"
        #: distance (8 float32 steps of their coordinates), so pushed vertices test as outside.
        self._margin = max([2.0 * b.eps for b in self.bodies], default=1e-12)

    # -- public -------------------------------------------------------------------------------

    def on_iteration(self, k: int, x: np.ndarray) -> None:
        """Smoothing hook: ``x`` is the (3, V) float32 positions after iteration ``k``, changed in place."""
        if not self.bodies or (int(k) + 1) % self.settings.every:
            return
        t0 = time.perf_counter()
        self._evaluate(x)
        self.stats.evaluations += 1
        self.stats.ms += (time.perf_counter() - t0) * 1e3

    def final(self, positions: np.ndarray) -> np.ndarray:
        """Copy of ``positions`` (V, 3) with every vertex still inside a body pushed just outside."""
        out = np.array(positions, dtype=np.float32, copy=True).reshape(-1, 3)
        if out.shape[0] != self.topo.n_verts:
            raise ValueError(f"positions must have shape ({self.topo.n_verts}, 3), not {np.shape(positions)}")
        if not self.bodies:
            return out
        t0 = time.perf_counter()
        self._final(out)
        dt = (time.perf_counter() - t0) * 1e3
        self.stats.ms_final += dt
        self.stats.ms += dt
        self.stats.pushed = int(np.count_nonzero(self.pushed | self.final_pushed))
        return out

    # -- evaluation during the iterations -----------------------------------------------------

    def _evaluate(self, x):
        s = self.settings
        held_idx, held_dir = [], []
        t0 = time.perf_counter()
        full = self.stats.evaluations % RESCAN_EVERY == 0
        for bi, (body, st) in enumerate(zip(self.bodies, self._states)):
            cand = _in_box(x, body.lo, body.hi) if full or self._active[bi] is None else self._active[bi]
            if cand.size == 0:
                self._active[bi] = cand
                continue
            p = x[:, cand].T.astype(np.float64, order="C")
            slack = st.radius[cand] - _norm(p - st.anchor[cand])
            todo = np.flatnonzero(~((slack > 0) & ~st.inside[cand]))
            ci, pc = cand[todo], p[todo]
            approx = np.zeros(ci.size, dtype=bool)
            if s.reuse and ci.size:
                approx = (st.ref_face[ci] >= 0) & (_norm(pc - st.ref_pos[ci]) < self._reuse_radius[bi])
                approx &= ~((slack[todo] > 0) & st.inside[ci])  # certified inside: exact push below
            parts = []
            ai = np.flatnonzero(approx)
            if ai.size:
                ins, q, n, depth = body.approximate(pc[ai], st.ref_face[ci[ai]], s.open_depth)
                parts.append((ci[ai[ins]], q[ins], n[ins], depth[ins]))
            ei = np.flatnonzero(~approx)
            if ei.size:
                parts.append(self._inside_of(body, st, ci[ei], pc[ei], exact_nearest=False))
                slack[todo[ei]] = st.radius[ci[ei]]
            if full:  # the next evaluations look only at vertices that may come close
                self._active[bi] = cand[slack < self._active_radius[bi]]
            if not parts:
                continue
            idx = np.concatenate([a[0] for a in parts])
            if idx.size == 0:
                continue
            q = np.concatenate([a[1] for a in parts])
            n = np.concatenate([a[2] for a in parts])
            depth = np.concatenate([a[3] for a in parts])
            self.stats.max_depth_before = max(self.stats.max_depth_before, float(depth.max()))
            x[:, idx] = (q + self._margin * n).T.astype(np.float32)
            held_idx.append(idx)
            held_dir.append(n)
        self.stats.ms_inside += (time.perf_counter() - t0) * 1e3
        self.last_pushed[:] = False
        self.collision_weight[:] = 0.0
        if not held_idx:
            return
        idx = np.concatenate(held_idx)
        vec = np.concatenate(held_dir) * s.thickness
        idx, first = np.unique(idx[::-1], return_index=True)  # a vertex pushed by two bodies: the last
        vec = vec[::-1][first].astype(np.float32)
        self.last_pushed[idx] = True
        self.pushed[idx] = True
        if s.thickness <= 0:
            return
        t1 = time.perf_counter()
        region, disp = self._smooth_offsets(idx, vec)
        x[:, region] += disp.T
        self.collision_weight[region] = np.minimum(_norm(disp) / s.thickness, 1.0)
        self.stats.ms_offsets += (time.perf_counter() - t1) * 1e3

    def _inside_of(self, body, st, idx, p, exact_nearest):
        """Exact inside test of cloth vertices ``idx`` at ``p``: (inside idx, q, n, depth).

        The nearest points are exact when ``exact_nearest``; otherwise vertices answered through a
        neighbour use that neighbour's triangle (the inside answer itself is always exact).
        """
        c = self._cover(body, st, idx, p)
        ins = np.flatnonzero(c["inside"])
        if ins.size == 0:
            return idx[:0], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        q, n, depth = c["nearest"][ins], c["normal"][ins], c["depth"][ins]
        lack = ~c["exact"][ins]
        if lack.any() and not exact_nearest:
            li = np.flatnonzero(lack & (c["face"][ins] >= 0))
            if li.size:
                a_in, a_q, a_n, a_d = body.approximate(p[ins[li]], c["face"][ins[li]], self.settings.open_depth)
                q[li[a_in]], n[li[a_in]], depth[li[a_in]] = a_q[a_in], a_n[a_in], a_d[a_in]
                lack[li[a_in]] = False
        li = np.flatnonzero(lack)
        if li.size:
            pts = p[ins[li]]
            face = c["face"][ins[li]]
            bound = np.full(li.size, np.inf)
            known = face >= 0
            if known.any():  # the distance to a known triangle bounds the search
                _, dk, _ = body.nearest_on(pts[known], face[known])
                bound[known] = dk * (1 + 1e-6) + 4 * body.eps
            self.stats.queries += li.size
            for limit in np.unique(np.isfinite(bound)):
                sel = np.isfinite(bound) == limit
                lim = float(bound[sel].max()) if limit else np.inf
                f, qq, dd, nn = body.nearest(pts[sel], lim)
                miss = f < 0
                if miss.any():  # cannot happen with a true bound; be safe
                    f2, qq[miss], dd[miss], nn[miss] = body.nearest(pts[sel][miss], np.inf)
                out = qq - pts[sel]
                n_sel = np.where((dd > body.eps)[:, None], out / np.maximum(dd, body.eps)[:, None], nn)
                n_sel /= np.maximum(_norm(n_sel), 1e-300)[:, None]
                k = li[sel]
                q[k], n[k], depth[k] = qq, n_sel, dd
        return idx[ins], q, n, depth

    def _cover(self, body, st, idx, p):
        """Exact inside answers for a batch, with as few queries as the geometry allows.

        The grid answers far points. Near points are answered in rounds: a spread-out subset
        (priority maxima within two rings of the cloth) is tested exactly, then answers spread
        along cloth edges through the empty balls around answered vertices (a neighbour at
        distance e of a vertex whose answer holds within r gets the same answer, holding
        within r - e); the last round tests every vertex still unanswered.
        """
        m = idx.size
        far, inside, radius = body.classify_far(p)
        c = {
            "inside": inside, "radius": np.where(far, radius, -np.inf), "face": np.full(m, -1, dtype=np.int64),
            "nearest": p.copy(), "normal": np.zeros((m, 3)), "depth": np.zeros(m), "exact": np.zeros(m, dtype=bool),
        }
        known = far.copy()
        if not known.all():
            nbs, length = self._local_table(idx, p)
            prio = self._priority[idx]
            for rnd in range(COVER_ROUNDS):
                unknown = ~known
                if not unknown.any():
                    break
                if rnd < COVER_ROUNDS - 1 and m > COVER_MIN_BATCH:
                    seeds = np.flatnonzero(unknown & _is_local_max(np.where(unknown, prio, -1), nbs, 2))
                else:
                    seeds = np.flatnonzero(unknown)
                cls = body.classify(p[seeds], open_depth=self.settings.open_depth)
                self.stats.queries += cls.queried
                c["inside"][seeds] = cls.inside
                c["radius"][seeds] = cls.radius
                c["face"][seeds] = cls.face
                c["nearest"][seeds] = cls.nearest
                c["normal"][seeds] = cls.normal
                c["depth"][seeds] = cls.depth
                c["exact"][seeds] = cls.face >= 0
                known[seeds] = True
                if rnd < COVER_ROUNDS - 1:
                    self._spread(c, known, nbs, length)
        r = np.maximum(c["radius"], 0.0)
        st.anchor[idx] = p
        st.radius[idx] = r * np.float32(1 - 1e-6)
        st.inside[idx] = c["inside"]
        f = c["face"] >= 0
        st.ref_face[idx[f]] = c["face"][f]
        st.ref_pos[idx[f]] = p[f]
        return c

    def _local_table(self, idx, p):
        """Neighbour slots of a batch in batch indices (sentinel ``m``) and the edge lengths."""
        m = idx.size
        loc = self._loc
        loc[idx] = np.arange(m)
        nb = loc[self.topo.nbr_idx[idx]]
        loc[idx] = -1
        nb = np.where(self.topo.nbr_valid[idx] & (nb >= 0), nb, m)
        pe = np.concatenate([p, np.zeros((1, 3))])
        length = np.empty(nb.shape)
        for j in range(nb.shape[1]):
            length[:, j] = np.where(nb[:, j] < m, _norm(pe[nb[:, j]] - p), np.inf)
        return nb, length

    @staticmethod
    def _spread(c, known, nbs, length):
        """Answers spread to unanswered neighbours through the empty balls (see _cover)."""
        radius = c["radius"]
        for _ in range(SPREAD_STEPS):
            r = np.concatenate([np.where(known | (radius > 0), radius, -np.inf), [-np.inf]])
            val = r[nbs[:, 0]] - length[:, 0]
            src = nbs[:, 0].copy()
            for j in range(1, nbs.shape[1]):
                v = r[nbs[:, j]] - length[:, j]
                better = v > val
                val[better] = v[better]
                src[better] = nbs[better, j]
            upd = np.flatnonzero(~known & (val > 0) & (val > radius))
            if upd.size == 0:
                break
            s = src[upd]
            radius[upd] = val[upd]
            c["inside"][upd] = c["inside"][s]
            c["face"][upd] = c["face"][s]
        known |= radius > 0

    # -- offsets --------------------------------------------------------------------------------

    def _smooth_offsets(self, held, vec):
        """Laplacian smoothing of offset vectors, ``vec`` held on ``held``: (region, offsets)."""
        s = self.settings
        iterations = int(s.offset_iterations)
        if iterations == 0:
            return held, vec
        topo = self.topo
        mark = self._mark
        mark[held] = True
        rings = []
        frontier = held
        for _ in range(iterations):
            nb = topo.nbr_idx[frontier][topo.nbr_valid[frontier]]
            hp = self._high_pos[frontier]
            if (hp >= 0).any():
                extra = [topo.high_nbrs[topo.high_ptr[h]:topo.high_ptr[h + 1]] for h in hp[hp >= 0]]
                nb = np.concatenate([nb] + extra)
            nb = np.unique(nb[~mark[nb]])
            if nb.size == 0:
                break
            mark[nb] = True
            rings.append(nb)
            frontier = nb
        free = np.concatenate(rings) if rings else np.zeros(0, dtype=np.int64)
        mark[held] = False
        mark[free] = False
        if free.size == 0:
            return held, vec
        region = np.concatenate([held, free])
        nh, nr = held.size, region.size
        loc = self._loc
        loc[region] = np.arange(nr)
        table = loc[topo.nbr_idx[free]]
        table = np.where(topo.nbr_valid[free] & (table >= 0), table, nr)  # slot nr holds zero
        high = np.flatnonzero(self._high_pos[free] >= 0)
        high_lists = []
        for j in high:
            h = self._high_pos[free[j]]
            lst = loc[topo.high_nbrs[topo.high_ptr[h]:topo.high_ptr[h + 1]]]
            high_lists.append(np.where(lst >= 0, lst, nr))
        loc[region] = -1
        inv_val = (1.0 / np.maximum(topo.valence[free], 1)).astype(np.float32)[:, None]
        f = np.zeros((nr + 1, 3), dtype=np.float32)
        f[:nh] = vec
        lam = np.float32(s.offset_lambda)
        for _ in range(iterations):
            acc = f[table[:, 0]].copy()
            for j in range(1, table.shape[1]):
                acc += f[table[:, j]]
            for j, lst in zip(high, high_lists):
                acc[j] = f[lst].sum(axis=0)
            cur = f[nh:nr]
            f[nh:nr] = cur + lam * (acc * inv_val - cur)
        return region, f[:nr]

    # -- final pass -----------------------------------------------------------------------------

    def _final(self, out):
        margin = max(self.settings.final_margin, self._margin)
        check = None  # None: every vertex; else the vertices moved in the previous round
        first_dir = {}
        resolved = False
        for rnd in range(CANDIDATE_ROUNDS + MARCH_STEPS + 1):
            found = self._final_inside(out, check)
            if not found:
                resolved = True
                break
            idx, per_body = self._group(found)
            self.final_pushed[idx] = True
            depth = np.max([d for _, _, _, d in per_body], axis=0)
            if rnd == 0:
                self.stats.final_pushed = int(idx.size)
                self.stats.max_depth_before = max(self.stats.max_depth_before, float(depth.max()))
            p = out[idx].astype(np.float64)
            if rnd < CANDIDATE_ROUNDS:
                target = self._best_candidate(p, per_body, margin)
            elif rnd < CANDIDATE_ROUNDS + MARCH_STEPS:
                target = self._march(idx, p, per_body, depth, margin, first_dir)
            else:
                target = self._leave_box(idx, p, per_body, margin, first_dir)
            out[idx] = target.astype(np.float32)
            check = idx
        if not resolved:
            found = self._final_inside(out, check)
            self.stats.max_depth_after = max((float(v[3].max()) for v in found.values()), default=0.0)

    def _final_inside(self, out, check):
        """Exact inside answers for the vertices to check: {body index: (idx, q, n, depth)}."""
        t0 = time.perf_counter()
        found = {}
        base = np.arange(out.shape[0]) if check is None else check
        pts = out[base]
        for bi, (body, st) in enumerate(zip(self.bodies, self._states)):
            inb = np.flatnonzero(body.in_box(pts))
            if inb.size == 0:
                continue
            idx = base[inb]
            p = pts[inb].astype(np.float64)
            cert = (_norm(p - st.anchor[idx]) < st.radius[idx]) & ~st.inside[idx]
            idx, p = idx[~cert], p[~cert]
            if idx.size == 0:
                continue
            vi, q, n, d = self._inside_of(body, st, idx, p, exact_nearest=True)
            if vi.size:
                found[bi] = (vi, q, n, d)
        self.stats.ms_inside += (time.perf_counter() - t0) * 1e3
        return found

    def _group(self, found):
        """Inside vertices and, per body, (contains, q, n, depth) aligned with them."""
        idx = np.unique(np.concatenate([v[0] for v in found.values()]))
        per_body = []
        for bi in found:
            vi, q, n, d = found[bi]
            pos = np.searchsorted(idx, vi)
            contains = np.zeros(idx.size, dtype=bool)
            contains[pos] = True
            qq = np.zeros((idx.size, 3))
            nn = np.zeros((idx.size, 3))
            dd = np.zeros(idx.size)
            qq[pos], nn[pos], dd[pos] = q, n, d
            per_body.append((contains, qq, nn, dd))
        return idx, per_body

    def _best_candidate(self, p, per_body, margin):
        """Nearest of the points q_b + margin n_b that lies outside every body (else the nearest).

        With one body the candidate is taken as it is: the next round checks it anyway.
        """
        if len(self.bodies) == 1:
            _, q, n, _ = per_body[0]
            return q + margin * n
        m = len(p)
        best = np.full(m, np.inf)
        best_any = np.full(m, np.inf)
        target = p.copy()
        fallback = p.copy()
        for contains, q, n, _ in per_body:
            ci = np.flatnonzero(contains)
            y = q[ci] + margin * n[ci]
            y32 = y.astype(np.float32).astype(np.float64)
            dist = _norm(y - p[ci])
            valid = ~self._inside_any(y32)
            nearer = dist < best_any[ci]
            fallback[ci[nearer]] = y[nearer]
            best_any[ci[nearer]] = dist[nearer]
            good = valid & (dist < best[ci])
            target[ci[good]] = y[good]
            best[ci[good]] = dist[good]
        none = ~np.isfinite(best)
        target[none] = fallback[none]
        return target

    def _inside_any(self, pts):
        inside = np.zeros(len(pts), dtype=bool)
        for body in self.bodies:
            inb = np.flatnonzero(body.in_box(pts))
            if inb.size:
                cls = body.classify(pts[inb], open_depth=self.settings.open_depth, need_nearest=False)
                self.stats.queries += cls.queried
                inside[inb[cls.inside]] = True
        return inside

    def _march_direction(self, idx, per_body, first_dir):
        d = np.zeros((idx.size, 3))
        for contains, _, n, _ in per_body:
            d[contains] += n[contains]
        length = _norm(d)
        d = np.where(length[:, None] > 1e-12, d / np.maximum(length, 1e-12)[:, None], np.array([0.0, 0.0, 1.0]))
        for j, v in enumerate(idx):
            v = int(v)
            if v in first_dir:
                d[j] = first_dir[v]
            else:
                first_dir[v] = d[j].copy()
        return d

    def _march(self, idx, p, per_body, depth, margin, first_dir):
        """Step along a fixed direction per vertex by its depth: progress ≥ margin per round."""
        self.stats.marched = max(self.stats.marched, int(idx.size))
        d = self._march_direction(idx, per_body, first_dir)
        return p + d * (depth + margin)[:, None]

    def _leave_box(self, idx, p, per_body, margin, first_dir):
        """Last resort: the exit of the bodies' common box along the march direction."""
        d = self._march_direction(idx, per_body, first_dir)
        lo = np.min([b.lo for b in self.bodies], axis=0) - margin
        hi = np.max([b.hi for b in self.bodies], axis=0) + margin
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = np.where(d > 0, (hi - p) / d, np.where(d < 0, (lo - p) / d, np.inf))
        t = np.min(t_hi, axis=1)
        t = np.where(np.isfinite(t), t, 0.0)
        return p + d * (t + margin)[:, None]


def resolve(topo: Topology, positions, bodies, settings: CollisionSettings | None = None):
    """Push + offset smoothing + final pass on unsmoothed positions: (out (V, 3) float32, stats)."""
    resolver = CollisionResolver(topo, bodies, settings)
    p = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    if p.shape[0] != topo.n_verts:
        raise ValueError(f"positions must have shape ({topo.n_verts}, 3), not {np.shape(positions)}")
    x = np.ascontiguousarray(p.T)
    resolver.on_iteration(resolver.settings.every - 1, x)
    out = resolver.final(x.T)
    return out, resolver.stats


def _is_local_max(values, nbs, rings):
    """values[i] is the largest within ``rings`` rings (nbs: batch neighbour slots, sentinel last)."""
    cur = values
    for _ in range(rings):
        ext = np.concatenate([cur, [np.iinfo(np.int64).min]])
        cur = np.maximum(cur, ext[nbs].max(axis=1))
    return (values == cur) & (values >= 0)


def _in_box(x, lo, hi):
    """Indices of the columns of x (3, V) inside the box [lo, hi]."""
    m = (x[0] >= lo[0]) & (x[0] <= hi[0])
    m &= (x[1] >= lo[1]) & (x[1] <= hi[1])
    m &= (x[2] >= lo[2]) & (x[2] <= hi[2])
    return np.flatnonzero(m)
