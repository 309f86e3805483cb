"""Smoothing methods on a fixed topology, blended per vertex on every iteration.

All methods share one loop: ``P_{k+1} = P_o + w_s (S(P_k) - P_o)``, written as the exact lerp
``S w_s + P_o (1 - w_s)`` so that ``w_s = 0`` returns the input bit for bit and ``w_s = 1`` the
unblended result. Positions are kept as a (3, V + 1) float32 array whose last column is zero:
padding slots of the neighbour table point at it, so a neighbour sum needs no mask.
"""

from __future__ import annotations

import functools
import os
import time
import weakref
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from . import chebyshev
from .fields import ring_distance
from .geometry import from_frames, in_frames, vertex_frames_t
from .stencil import GridStencil, Stencil, stencil_for
from .topology import Topology

METHODS = ("LAPLACIAN", "FUJIWARA", "TAUBIN", "DELTA_MUSH")
#: The most a Taubin pass may grow any frequency of the mesh: its pass band's bump (λ 0.5 with
#: μ -0.53: 1.0009); a pair past it blows the cloth up pass after pass (λ 0.8 with μ -0.87: the
#: finest wrinkles ×1.64 a pass, 3.5e30 edges in 20 frames).
TAUBIN_MAX_GAIN = 1.01
INNER_METHODS = ("LAPLACIAN", "FUJIWARA", "TAUBIN")
BOUNDARY_MODES = ("FREE", "PINNED", "SLIDE", "ALONG")
MAX_ITERATIONS = 10_000
#: A sliding boundary vertex whose two boundary edges turn by more than this (radians) is a
#: corner and stays: sliding it along one edge would cut the corner off.
CORNER_ANGLE = float(np.radians(45.0))
#: Shortest edge length used in Fujiwara's 1/|e| weights, so coincident vertices give no inf.
FUJIWARA_EPS = 1e-12


@dataclass(frozen=True)
class SmoothSettings:
    """One smoothing method and its parameters.

    ``TAUBIN``: one iteration is one λ step followed by one μ step (μ < −λ), so N iterations do
    2N neighbour averages. ``DELTA_MUSH`` smooths the rest and the deformed mesh with ``inner``
    and adds the rest mesh's details back in the deformed mesh's per-vertex frames.
    ``boundary``: open-boundary vertices move freely, stay ``PINNED``, or ``SLIDE`` along the
    boundary (smoothed with their two boundary neighbours only, then projected back onto the
    input boundary polyline; boundary vertices that are not on a simple chain, and corners
    where the boundary turns by more than CORNER_ANGLE, in ``smooth``'s ``corners_of`` when given,
    else in the rest shape when one is given, else in the input, stay pinned), or are smoothed
    ``ALONG`` the boundary and may leave it: each
    moves by a quarter of λ times the sum of its two boundary neighbours' offsets, as if the
    cloth went on beyond it mirrored (a wave along the border is smoothed as the cloth beside it
    is, and the border is not pulled into the cloth as ``FREE`` pulls it), holding the same
    vertices as a slide: a hem loses its folds with the cloth above it.
    """

    method: str = "LAPLACIAN"
    iterations: int = 10
    lam: float = 0.5
    mu: float = -0.53
    boundary: str = "FREE"
    inner: str = "LAPLACIAN"
    chebyshev: bool = False

    def __post_init__(self):
        self.validate()

    @property
    def steps(self) -> int:
        """Passes of the loop: ``iterations``, or fewer with ``chebyshev``."""
        plan = chebyshev.plan(self.iterations, self.lam) if self.chebyshev else None
        return self.iterations if plan is None else len(plan[0])

    def validate(self):
        if self.method not in METHODS:
            raise ValueError(f"smoothing method must be one of {METHODS}, not {self.method!r}")
        if self.inner not in INNER_METHODS:
            raise ValueError(f"Delta Mush inner method must be one of {INNER_METHODS}, not {self.inner!r}")
        if self.boundary not in BOUNDARY_MODES:
            raise ValueError(f"boundary mode must be one of {BOUNDARY_MODES}, not {self.boundary!r}")
        if isinstance(self.iterations, bool) or int(self.iterations) != self.iterations:
            raise ValueError(f"iterations must be a whole number, not {self.iterations!r}")
        if not 1 <= self.iterations <= MAX_ITERATIONS:
            raise ValueError(f"iterations must be between 1 and {MAX_ITERATIONS}, not {self.iterations}")
        if not (np.isfinite(self.lam) and 0.0 < self.lam <= 1.0):
            raise ValueError(f"lam (λ) must be in (0, 1], not {self.lam}")
        laplacian = self.method == "LAPLACIAN" or (self.method == "DELTA_MUSH" and self.inner == "LAPLACIAN")
        if self.chebyshev and not laplacian:
            raise ValueError(f"chebyshev acceleration needs Laplacian steps, not {self.method!r}")
        uses_taubin = self.method == "TAUBIN" or (self.method == "DELTA_MUSH" and self.inner == "TAUBIN")
        if uses_taubin and not (np.isfinite(self.mu) and -1.5 <= self.mu < -self.lam):
            raise ValueError(f"mu (μ) must satisfy -1.5 <= μ < -λ = {-self.lam:.4g}, not {self.mu:.4g}")
        if uses_taubin and taubin_gain(self.lam, self.mu) > TAUBIN_MAX_GAIN:
            raise ValueError(f"λ {self.lam:.4g} with μ {self.mu:.4g} grows the mesh's finest wrinkles "
                             f"{taubin_gain(self.lam, self.mu):.3g} times a pass (the cloth blows up): lower λ or raise "
                             "μ towards -λ (Taubin's own pair is λ 0.5, μ -0.53)")


def taubin_stable(lam: float, mu: float) -> bool:
    """Whether λ and μ make a valid Taubin pair that grows no frequency past ``TAUBIN_MAX_GAIN``."""
    return bool(np.isfinite(mu) and -1.5 <= mu < -lam and taubin_gain(lam, mu) <= TAUBIN_MAX_GAIN)


def taubin_gain(lam: float, mu: float) -> float:
    """The most a Taubin pass (a λ step, then a μ step) scales a frequency of the mesh: the
    largest |(1 - λk)(1 - μk)| over the spectrum of the mean-of-neighbours Laplacian, k in [0, 2]."""
    k = np.linspace(0.0, 2.0, 801)
    return float(np.abs((1.0 - lam * k) * (1.0 - mu * k)).max())


@dataclass(frozen=True)
class _Border:
    """How a boundary chain is smoothed along itself: its step is ``rate`` × λ × (the two
    boundary neighbours' offsets summed), then (``segments``: not None) it is projected back onto
    the input's boundary (see ``Smoother._boundary_segments``)."""

    rate: float
    segments: tuple | None


#: The chain's step factor: SLIDE averages the two boundary neighbours, ALONG mirrors the cloth
BORDER_RATES = {"SLIDE": 0.5, "ALONG": 0.25}


@dataclass
class _Block:
    """A piece of one smoothing step: the columns ``lo:hi`` of a region's (3, m + 1) arrays, with
    its own slices of the tables and its own scratch buffers; it computes straight into its
    columns of the output."""

    lo: int
    hi: int
    slots: list
    valid: list
    inv_valence: np.ndarray
    moves: np.ndarray
    whole: bool = False  # the only block: its columns are the whole arrays
    zero_column: bool = False  # its last column is the zero column, which must stay zero
    coeffs: dict = field(default_factory=dict)
    stencil: Stencil | GridStencil | None = None  # the slots' neighbour sums (set by _make_region)

    def step_coeffs(self, s):
        """(a, b) with S(x) = a · Σ neighbours + b · x for a uniform step of size s."""
        if s not in self.coeffs:
            a = (np.float32(s) * self.inv_valence).astype(np.float32)
            b = (np.float32(1.0) - np.float32(s) * self.moves).astype(np.float32)
            if self.zero_column:
                b[-1] = 0.0
            self.coeffs[s] = (a, b)
        return self.coeffs[s]

    def blend_coeffs(self, s, w, keep):
        """(a w, b w, keep) for a step of size s blended with this block's weights w and
        keep = P_o (1 - w)."""
        a, b = self.step_coeffs(s)
        return a * w, b * w, keep

    @property
    def size(self) -> int:
        return self.hi - self.lo

    def current(self, x):
        """This block's columns of x (a view)."""
        return x if self.whole else x[:, self.lo:self.hi]

    def scratch(self, name, shape):
        """A float32 buffer kept between steps (each block runs in one thread at a time)."""
        key = "_scratch_" + name
        buf = getattr(self, key, None)
        if buf is None or buf.shape != shape:
            buf = np.empty(shape, np.float32)
            setattr(self, key, buf)
        return buf


@dataclass
class _Region:
    """The vertices an iteration computes, as the columns of compact (3, m + 1) arrays (column m
    is zero; padding and neighbours outside the region point at it): every vertex, or (when most
    blend weights are 0) the weighted ones plus a ring per step of an iteration. Every other
    vertex keeps its input position, so skipping it changes nothing; the ring vertices have
    weight 0, so their own steps (which see zeros beyond the region) are blended away, and they
    hold exact values for the weighted vertices' steps."""

    rows: np.ndarray | None  # the vertex of each column; None: every vertex, in order
    m: int
    blocks: list
    groups: list  # the blocks (indices) each thread computes, in order
    chain: np.ndarray  # columns of sliding boundary vertices, and of their two boundary neighbours
    chain_a: np.ndarray
    chain_b: np.ndarray
    high: np.ndarray  # columns of high-valence vertices, their concatenated neighbour columns
    high_lists: np.ndarray
    high_src: np.ndarray  # the owner column of each entry of high_lists
    high_starts: np.ndarray
    high_inv: np.ndarray


#: Below this fraction of weighted vertices the loop computes only the weighted region.
REGION_FRACTION = 0.5
#: Below this fraction of vertices with a weight under 1, only those are blended.
PARTIAL_FRACTION = 0.05
#: A step works through a region in blocks of at most this many columns, so that one block's
#: operations stay in cache. Measured on a 100k grid cloth, one thread, with shifted-slice sums:
#: 8k columns 1.5x the time of 64k, 16k 1.1x, 128k (one block) 1.03x.
BLOCK_COLUMNS = 65_536
#: Worker threads share a step's blocks (see _ThreadChoice: only while that is faster).
THREADS = max(1, min(4, os.cpu_count() or 1))
_pool: ThreadPoolExecutor | None = None


def run_parallel(fn, items) -> list:
    """``[fn(item) for item in items]``: the first item on this thread, the others on the worker
    threads at the same time (one wake-up fewer than handing them all over, and no idle wait)."""
    global _pool
    if len(items) == 1 or THREADS == 1:
        return [fn(item) for item in items]
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=max(THREADS - 1, 1), thread_name_prefix="foldsmooth")
    futures = [_pool.submit(fn, item) for item in items[1:]]
    first = fn(items[0])
    return [first] + [future.result() for future in futures]


def _run_blocks(fn, reg: _Region, extra=None, threaded=True):
    """``fn(block, extra[i])`` for every block of the region, each thread through its group (or
    all of them on this thread)."""
    extra = extra or [None] * len(reg.blocks)
    groups = reg.groups if threaded else [range(len(reg.blocks))]
    run_parallel(lambda group: [fn(reg.blocks[i], extra[i]) for i in group], groups)


class _ThreadChoice:
    """Whether the worker threads pay off now. They overlap gathers (np.take releases the GIL);
    element-wise work runs at memory speed and gains nothing, and where the other cores are busy
    (a shared machine, a farm node running other jobs) handing half of each step to another
    thread costs more than it saves. So the loop runs on one thread, times a threaded run now
    and then, per kind of step, and keeps threads while they are clearly faster. The results are
    the same bit for bit either way."""

    TRY_EVERY = 32  # every this many runs, the other way once more
    KEEP = 5  # the costs remembered per way
    MARGIN = 0.9  # threads must take at most this fraction of the single thread's time
    MIN_STEPS = 4  # shorter runs are not timed: their fixed costs would blur the cost of a step

    def __init__(self):
        self.cost: dict = {}
        self.runs = 0

    def use_threads(self, kind) -> bool:
        self.runs += 1
        single, threaded = self.cost.get((kind, False), []), self.cost.get((kind, True), [])
        if len(single) < 2 or len(threaded) < 2:  # one thread first, then threads, twice each
            return len(single) >= 2
        best = float(np.median(threaded)) < self.MARGIN * float(np.median(single))
        return (not best) if self.runs % self.TRY_EVERY == 0 else best

    def record(self, kind, threaded: bool, seconds_per_column_step: float):
        seen = self.cost.setdefault((kind, threaded), [])
        seen.append(seconds_per_column_step)
        del seen[:-self.KEEP]


_threads = _ThreadChoice()


class Smoother:
    """Per-topology tables and buffers for the smoothing loop; reuse it while the topology holds."""

    def __init__(self, topo: Topology):
        self.topo = topo
        v, k = topo.nbr_idx.shape
        self.n = v
        pad = np.int64(v)
        self._slots = [np.ascontiguousarray(np.where(topo.nbr_valid[:, j], topo.nbr_idx[:, j], pad)) for j in range(k)]
        self._valid = [topo.nbr_valid[:, j].astype(np.float32) for j in range(k)]
        in_table = topo.nbr_valid.any(axis=1)
        self._inv_valence = np.where(in_table, 1.0 / np.maximum(topo.valence, 1), 0.0).astype(np.float32)
        self._moves = in_table.astype(np.float32)  # loose and high-valence vertices: handled apart
        self._all = self._make_region(None)
        self._rest_cache = None
        self._threaded = False  # this run's choice (see _ThreadChoice)

    def _make_region(self, rows, with_valid=True) -> _Region:
        """The tables of a region (None: every vertex) in its own column numbering; only
        Fujiwara steps read ``valid``."""
        topo, n = self.topo, self.n
        m = n if rows is None else rows.size
        if rows is None:
            local = np.arange(n + 1, dtype=np.int64)  # the padding slot n is already the zero column
            pick = slice(None)
        else:
            local = np.full(n + 1, m, dtype=np.int64)
            local[rows] = np.arange(m)
            pick = rows
        zero = np.zeros(1, np.float32)
        slots = [np.append(local[sl[pick]], m) for sl in self._slots]
        valid = [np.append(va[pick], zero) for va in self._valid] if with_valid else [None] * len(slots)
        inv = np.append(self._inv_valence[pick], zero)
        moves = np.append(self._moves[pick], zero)
        parts = max(1, -(-(m + 1) // BLOCK_COLUMNS))
        grid = topo.quad_grid if rows is None else None
        if grid is not None:  # whole rows, so that each block's sums are shifted slices (see GridStencil)
            parts = min(parts, grid[0])
            cuts = np.linspace(0, grid[0], parts + 1).astype(np.int64) * grid[1]
            cuts[-1] = m + 1
        else:
            cuts = np.linspace(0, m + 1, parts + 1).astype(np.int64)
        blocks = [_Block(int(lo), int(hi), [np.ascontiguousarray(sl[lo:hi]) for sl in slots],
                         [None if va is None else np.ascontiguousarray(va[lo:hi]) for va in valid],
                         inv[lo:hi].copy(), moves[lo:hi].copy(),
                         whole=parts == 1, zero_column=hi == m + 1)
                  for lo, hi in zip(cuts[:-1], cuts[1:])]
        threads = min(THREADS, parts)
        for blk in blocks:
            blk.stencil = stencil_for(blk.slots, blk.lo, m + 1, grid)
        verts = np.arange(n) if rows is None else rows
        chain = verts[topo.boundary_chain[verts]]
        hv = topo.high_verts
        which = np.flatnonzero(np.isin(hv, verts, assume_unique=True)) if rows is not None else np.arange(hv.size)
        lists, lengths = topo.high_lists(which)
        groups = [list(g) for g in np.array_split(np.arange(parts), threads)]
        return _Region(rows, m, blocks, groups, local[chain], local[topo.boundary_nbrs[chain, 0]],
                       local[topo.boundary_nbrs[chain, 1]], local[hv[which]], local[lists],
                       np.repeat(local[hv[which]], lengths), np.cumsum(lengths) - lengths,
                       (1.0 / np.maximum(topo.valence[hv[which]], 1)).astype(np.float32))

    # -- public -------------------------------------------------------------------------------

    def smooth(self, positions, settings: SmoothSettings, weight=None, rest=None, on_iteration=None,
               plain_first: int = 0, columns: bool = False, corners_of=None) -> np.ndarray:
        """Smoothed copy of ``positions`` (V, 3) float32; ``weight`` (V,) in [0, 1] blends per vertex.
        With ``chebyshev``, the first ``plain_first`` iterations are plain steps (``on_iteration``
        sees their exact results) and only the rest is accelerated. ``columns``: the result as
        (3, V) columns (the loop's own layout: no transpose), not (V, 3) rows. ``corners_of``: the
        positions whose boundary turns decide the corners a slide holds (None: the rest, else
        ``positions``).

        ``on_iteration(k, x)`` runs after iteration k (0-based) with the current positions as a
        (3, V) float32 array that it may change in place (collision resolution hooks in here).
        """
        p_o, r, w = self._inputs(positions, settings, weight, rest, corners_of)
        if settings.method == "DELTA_MUSH":
            if rest is None:
                raise ValueError("Delta Mush needs rest positions")
            out = self._delta_mush(p_o, r, settings, w, on_iteration)
            return out.T if columns else out
        return self._iterate(p_o, settings, w, on_iteration, plain_first, columns)

    def left(self, positions, settings: SmoothSettings, weight=None, rest=None, corners_of=None) -> np.ndarray | None:
        """(V,) bool, or None for none: the vertices ``smooth`` with these arguments leaves where
        they are (weight 0, or held by its boundary rule). A hook sees them set back to their input
        before each call, so what it did to them the call before is gone."""
        w = self._inputs(positions, settings, weight, rest, corners_of)[2]
        return None if w is None else w == 0

    def _inputs(self, positions, settings, weight, rest, corners_of=None):
        p_o = self._positions(positions, "positions")
        r = None if rest is None else self._positions(rest, "rest")
        # corners are the rest shape's when there is one: a simulated hem zigzags on a frame, and
        # pinning those zigzags while their neighbours slide would leave spikes
        if corners_of is not None:
            shape = self._positions(corners_of, "corner shape")
        else:
            shape = p_o if r is None else r
        return p_o, r, self._weight(weight, settings.boundary, shape)

    # -- the loop -----------------------------------------------------------------------------

    def _iterate(self, p_o: np.ndarray, settings: SmoothSettings, w, on_iteration=None, plain_first=0,
                 columns=False) -> np.ndarray:
        """Run the iterations on (V, 3) input; returns a new (V, 3) array (``columns``: (3, V))."""
        steps = (settings.lam, settings.mu) if settings.method == "TAUBIN" else (settings.lam,)
        reg = (self._all if (w is None or on_iteration is not None)
               else self._region(w, len(steps), settings.method == "FUJIWARA"))
        m = reg.m
        x = np.empty((3, m + 1), dtype=np.float32)
        x[:, :m] = (p_o if reg.rows is None else p_o[reg.rows]).T  # rows of (V, 3) gather fast
        x[:, m] = 0.0
        start = x[:, :m].copy()
        y = x.copy()
        fujiwara = settings.method == "FUJIWARA"
        slide = settings.boundary in BORDER_RATES and reg.chain.size > 0
        boundary = None
        if slide:
            boundary = _Border(BORDER_RATES[settings.boundary],
                               self._boundary_segments(x, reg) if settings.boundary == "SLIDE" else None)
        plan = None
        if settings.chebyshev and settings.iterations > plain_first:
            plan = chebyshev.plan(settings.iterations - plain_first, settings.lam)
        blend = fused = apart = None
        if w is not None:
            w = w if reg.rows is None else w[reg.rows]
            blend, fused, apart = self._blend_plan(w, start, reg, settings, slide, partial_ok=plan is None)
        plain = settings.iterations if plan is None else plain_first
        kind = (settings.method, plan is not None)
        self._threaded = len(reg.groups) > 1 and _threads.use_threads(kind)
        hook_seconds = [0.0]
        if on_iteration is not None and len(reg.groups) > 1:  # the hook's time is not the loop's
            hook = on_iteration

            def on_iteration(k, xv):
                t = time.perf_counter()
                hook(k, xv)
                hook_seconds[0] += time.perf_counter() - t

        t0 = time.perf_counter()
        for k in range(plain):
            for s in steps:
                if fujiwara:
                    self._fujiwara_step(x, s, y, reg)
                else:
                    self._uniform_step(x, s, y, reg, fused)
                if slide:
                    self._boundary_step(x, s, fujiwara, y, reg, boundary.rate)
                x, y = y, x
            if slide:
                self._project_to_boundary(x, reg, boundary)
            if w is not None:
                cols, w_c, keep_c = apart if fused is not None else blend
                if cols is None:
                    np.multiply(x, w_c, out=x)
                    np.add(x, keep_c, out=x)
                elif cols.size:
                    x[:, cols] = x[:, cols] * w_c + keep_c
            if on_iteration is not None:
                on_iteration(k, x[:, :m])
        if plan is not None:
            loose = self.topo.loose if reg.rows is None else self.topo.loose[reg.rows]
            kept = np.zeros(0, dtype=np.int64) if w is None else np.flatnonzero(w == 0)
            # with a hook, the vertices of weight 0 are set back before it sees them (as the plain
            # steps' blend does), not after: what it does to them stays (a vertex the layer leaves
            # where the simulation put it inside a body went out to the thickness, then back to
            # its input: the final pass left it on the surface)
            x = self._chebyshev_loop(x, y, reg, settings.lam, plan[0], fused, apart, boundary, on_iteration, plain,
                                     (kept, start) if on_iteration is not None and kept.size else None)
            held = np.flatnonzero(loose) if on_iteration is not None else np.union1d(np.flatnonzero(loose), kept)
            x[:, held] = start[:, held]  # exact, not rounded sums
        steps_run = plain + (len(plan[0]) if plan is not None else 0)
        if len(reg.groups) > 1 and steps_run >= _ThreadChoice.MIN_STEPS:
            loop_seconds = time.perf_counter() - t0 - hook_seconds[0]
            _threads.record(kind, self._threaded, loop_seconds / (steps_run * m))
        if reg.rows is None:
            return x[:, :m] if columns else np.ascontiguousarray(x[:, :m].T)
        out = p_o.copy()
        out[reg.rows] = x[:, :m].T
        return out.T if columns else out

    def _chebyshev_loop(self, x, y, reg: _Region, lam, coeffs, fused, apart, boundary, on_iteration, k0=0,
                        held=None):
        """The steps of ``chebyshev``: d = c_r (G(x) - x) + c_d d, x += d, with G the blended step.
        The blocks update their own columns while they are in cache; the columns computed after
        them (high valence, sliding boundary) are blended and updated apart. ``on_iteration``
        sees the steps as iterations k0, k0 + 1, ...; ``held``: None or (columns, their positions),
        set before each call (their step undone). Returns the (3, m + 1) result."""
        m = reg.m
        d = np.zeros_like(x)
        cols = apart[0] if apart is not None else np.union1d(reg.high, reg.chain[:0] if boundary is None else reg.chain)
        chain_only = boundary is not None and reg.high.size == 0  # cols is the chain
        for k, (c_r, c_d) in enumerate(coeffs):
            c_r, c_d = np.float32(c_r), np.float32(c_d)
            d_cols = np.take(d, cols, axis=1)  # a copy: the blocks update d for these columns with a wrong G
            self._uniform_step(x, lam, y, reg, fused, (d, c_r, c_d))
            if chain_only:
                self._chain_update(x, y, d, reg, lam, c_r, c_d, d_cols, apart, boundary)
                x, y = y, x
            else:
                if boundary is not None:
                    self._boundary_step(x, lam, False, y, reg, boundary.rate)
                if cols.size:
                    g = y[:, cols]
                    if apart is not None:
                        g = g * apart[1] + apart[2]
                    d[:, cols] = c_r * (g - x[:, cols]) + c_d * d_cols
                    y[:, cols] = x[:, cols] + d[:, cols]
                x, y = y, x
                if boundary is not None:
                    self._project_to_boundary(x, reg, boundary)
            if held is not None:
                x[:, held[0]] = held[1][:, held[0]]
                d[:, held[0]] = 0.0
            if on_iteration is not None:
                on_iteration(k0 + k, x[:, :m])
        return x

    def _chain_update(self, x, y, d, reg: _Region, lam, c_r, c_d, d_cols, apart, boundary):
        """A Chebyshev step's sliding boundary columns (the blocks gave them a wrong G), when
        they are the only columns computed apart: their boundary step, blend, update and
        projection on the gathered columns, with the operations of ``_boundary_step``, the loop
        and ``_project_to_boundary``, so the same values; y gets only the projected ones."""
        c = reg.chain
        xc = np.take(x, c, axis=1)
        delta = (np.take(x, reg.chain_a, axis=1) - xc + (np.take(x, reg.chain_b, axis=1) - xc)) * np.float32(boundary.rate)
        g = xc + np.float32(lam) * delta
        if apart is not None:
            g = g * apart[1] + apart[2]
        dn = c_r * (g - xc) + c_d * d_cols
        d[:, c] = dn
        y[:, c] = self._projected(xc + dn, boundary)

    @staticmethod
    def _blend_plan(w, start, reg: _Region, settings, slide, partial_ok=True):
        """How the loop applies ``S w + P_o (1 - w)`` on the region's columns: (blend, fused, apart).

        ``blend`` is (columns or None for all, w, keep) for a separate pass; w = 1 gives S exactly,
        so when few weights are under 1 (and ``partial_ok``) only those columns are blended. A
        uniform step takes the lerp into its coefficients instead (``fused``, per block; one pass,
        not two) and only the columns computed after the blocks (high valence, sliding boundary)
        are blended apart.
        """
        m = reg.m
        partial = np.flatnonzero(w < 1) if partial_ok else None
        if partial is not None and partial.size < PARTIAL_FRACTION * m:
            w_p = w[partial]
            return (partial, w_p, start[:, partial] * (np.float32(1.0) - w_p)), None, None
        w_r = np.append(w, np.float32(0.0))
        keep = np.zeros((3, m + 1), dtype=np.float32)
        np.multiply(start, np.float32(1.0) - w, out=keep[:, :m])
        blend = (None, w_r, keep)
        if settings.method != "LAPLACIAN":  # Fujiwara has its own step; Taubin blends after two
            return blend, None, None
        fused = [blk.blend_coeffs(settings.lam, w_r[blk.lo:blk.hi], keep[:, blk.lo:blk.hi]) for blk in reg.blocks]
        cols = np.union1d(reg.high, reg.chain if slide else np.zeros(0, np.int64))
        return blend, fused, (cols, w_r[cols], keep[:, cols])

    def _region(self, w, rings: int = 1, with_valid: bool = True) -> _Region:
        active = w > 0
        if active.sum() > REGION_FRACTION * self.n:
            return self._all
        return self._make_region(np.flatnonzero(ring_distance(self.topo, active, rings) >= 0), with_valid)

    def _uniform_step(self, x, s, out, reg: _Region, fused=None, combine=None):
        """out = x + s (mean of neighbours - x), for the region's vertices; ``fused``: per block,
        (a w, b w, keep) of a blended step (see _blend_plan); ``combine``: (d, c_r, c_d) makes it
        a Chebyshev step, d = c_r (out - x) + c_d d, out = x + d (see _chebyshev_loop)."""

        def block_step(blk: _Block, blended):
            acc = blk.current(out)
            tmp = blk.scratch("tmp", acc.shape)
            blk.stencil.sum(x, acc, tmp)
            a, b, keep = (*blk.step_coeffs(s), None) if blended is None else blended
            np.multiply(acc, a, out=acc)
            np.multiply(blk.current(x), b, out=tmp)
            np.add(acc, tmp, out=acc)
            if keep is not None:
                np.add(acc, keep, out=acc)
            if combine is not None:
                d, c_r, c_d = combine
                cur, dv = blk.current(x), blk.current(d)
                np.subtract(acc, cur, out=acc)
                np.multiply(acc, c_r, out=acc)
                np.multiply(dv, c_d, out=dv)
                np.add(dv, acc, out=dv)
                np.add(cur, dv, out=acc)

        _run_blocks(block_step, reg, fused, self._threaded)
        if reg.high.size:
            hv = reg.high
            mean = np.add.reduceat(x[:, reg.high_lists], reg.high_starts, axis=1) * reg.high_inv
            out[:, hv] = x[:, hv] + np.float32(s) * (mean - x[:, hv])

    def _fujiwara_step(self, x, s, out, reg: _Region):
        """out = x + s (Σ w_j x_j / Σ w_j - x) with w_j = 1 / |x_j - x|, from the current x."""

        def block_step(blk: _Block, _):
            cur = blk.current(x)
            m = blk.size
            acc = blk.current(out)
            acc.fill(0.0)
            wsum = blk.scratch("wsum", (m,))
            wsum.fill(0.0)
            d = blk.scratch("d", (3, m))
            length = blk.scratch("length", (m,))
            for idx, valid in zip(blk.slots, blk.valid):
                np.take(x, idx, axis=1, out=d, mode="clip")
                np.subtract(d, cur, out=d)
                np.einsum("ij,ij->j", d, d, out=length)
                np.sqrt(length, out=length)
                np.maximum(length, FUJIWARA_EPS, out=length)
                np.divide(valid, length, out=length)
                np.add(wsum, length, out=wsum)
                np.multiply(d, length, out=d)
                np.add(acc, d, out=acc)
            np.maximum(wsum, np.float32(1e-30), out=wsum)
            np.divide(np.float32(s), wsum, out=wsum)
            np.multiply(acc, wsum, out=acc)
            np.add(acc, cur, out=acc)

        _run_blocks(block_step, reg, None, self._threaded)
        if reg.high.size:
            hv = reg.high
            dh = x[:, reg.high_lists] - x[:, reg.high_src]
            wh = 1.0 / np.maximum(np.sqrt(np.einsum("ij,ij->j", dh, dh)), FUJIWARA_EPS)
            num = np.add.reduceat(dh * wh, reg.high_starts, axis=1)
            den = np.add.reduceat(wh, reg.high_starts)
            out[:, hv] = x[:, hv] + np.float32(s) * num / den

    def _boundary_step(self, x, s, fujiwara, out, reg: _Region, rate=0.5):
        """Chain boundary vertices move by ``rate`` × s × their two boundary neighbours' offsets
        (Fujiwara's weighted mean × 2 ``rate``)."""
        c, a, b = reg.chain, reg.chain_a, reg.chain_b
        xc = x[:, c]
        da = x[:, a] - xc
        db = x[:, b] - xc
        if fujiwara:
            wa = 1.0 / np.maximum(np.linalg.norm(da, axis=0), FUJIWARA_EPS)
            wb = 1.0 / np.maximum(np.linalg.norm(db, axis=0), FUJIWARA_EPS)
            delta = (da * wa + db * wb) / (wa + wb) * np.float32(2.0 * rate)
        else:
            delta = (da + db) * np.float32(rate)
        out[:, c] = xc + np.float32(s) * delta

    @staticmethod
    def _boundary_segments(start, reg: _Region):
        """Per chain vertex, as (3, n) columns: its input position, its two incident input
        boundary edges (2, 3, n) and their inverse squared lengths (2, n), from the (3, m + 1)
        input with its zero column (a neighbour outside the region reads it: only ring vertices,
        blended away)."""
        v0 = start[:, reg.chain]
        e = np.stack([start[:, reg.chain_a] - v0, start[:, reg.chain_b] - v0])
        inv = np.float32(1.0) / np.maximum(np.einsum("kjn,kjn->kn", e, e), np.float32(1e-30))
        return v0, e, inv

    @staticmethod
    def _project_to_boundary(x, reg: _Region, boundary: _Border):
        """Move chain vertices to the nearest point of their two incident input boundary edges."""
        if boundary.segments is not None:
            x[:, reg.chain] = Smoother._projected(np.take(x, reg.chain, axis=1), boundary)

    @staticmethod
    def _projected(p, boundary: _Border):
        """The chain vertices at (3, n) ``p`` moved to the nearest point of their two edges (as
        they are, along a border that is not projected)."""
        if boundary.segments is None:
            return p
        v0, e, inv = boundary.segments
        p = p - v0
        t = np.clip(np.einsum("kjn,jn->kn", e, p) * inv, 0.0, 1.0)
        off = e * t[:, None, :]
        r = p[None] - off
        d = np.einsum("kjn,kjn->kn", r, r)
        return v0 + np.where(d[1] < d[0], off[1], off[0])

    # -- Delta Mush -----------------------------------------------------------------------------

    def _delta_mush(self, p_o, rest, settings, w, on_iteration=None):
        inner = replace(settings, method=settings.inner)
        rest_key = (inner, _crc(rest), None if w is None else _crc(w))
        if self._rest_cache is None or self._rest_cache[0] != rest_key:
            rest_s = self._iterate(rest, inner, w, columns=True)
            local = in_frames(vertex_frames_t(self.topo, rest_s), rest.T - rest_s)
            self._rest_cache = (rest_key, local)
        local = self._rest_cache[1]
        smooth = self._iterate(p_o, inner, w, on_iteration, columns=True)
        return np.ascontiguousarray((smooth + from_frames(vertex_frames_t(self.topo, smooth), local)).T)

    # -- helpers --------------------------------------------------------------------------------

    def _positions(self, positions, name):
        p = np.ascontiguousarray(positions, dtype=np.float32)
        if p.shape != (self.n, 3):
            raise ValueError(f"{name} must have shape ({self.n}, 3), not {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError(f"{name} contain NaN or infinite values")
        return p

    def _corners(self, p):
        """Sliding boundary vertices where the boundary turns by more than CORNER_ANGLE in ``p`` (indices)."""
        topo = self.topo
        c = self._held["chain"]
        a, b = topo.boundary_nbrs[c, 0], topo.boundary_nbrs[c, 1]
        e1, e2 = p[c] - p[a], p[b] - p[c]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), np.float32(1e-30))
        return c[cos < np.cos(CORNER_ANGLE)]

    @functools.cached_property
    def _held(self):
        """Per topology, as indices: the sliding chain, the boundary vertices a slide holds (not on
        a simple chain) and those a pinned boundary holds."""
        topo = self.topo
        return {"chain": np.flatnonzero(topo.boundary_chain), "SLIDE": np.flatnonzero(topo.boundary & ~topo.boundary_chain),
                "PINNED": np.flatnonzero(topo.boundary)}

    def _weight(self, weight, boundary, p=None):
        if boundary in BORDER_RATES:
            held = self._held["SLIDE"]
            if p is not None:
                held = np.union1d(held, self._corners(p))
        else:
            held = self._held["PINNED"]
        pin = boundary in ("PINNED", *BORDER_RATES) and held.size > 0
        if weight is None and not pin:
            return None
        w = np.ones(self.n, dtype=np.float32) if weight is None else np.asarray(weight, dtype=np.float32).ravel()
        if w.shape != (self.n,):
            raise ValueError(f"smoothing weight must have {self.n} values, not {w.shape[0]}")
        if not np.isfinite(w).all():
            raise ValueError("smoothing weight contains NaN or infinite values")
        w = np.clip(w, 0.0, 1.0)
        if pin:
            w[held] = 0.0
        return w


_smoothers: "weakref.WeakKeyDictionary[Topology, Smoother]" = weakref.WeakKeyDictionary()


def smoother_for(topo: Topology) -> Smoother:
    """The cached Smoother of a topology (built on first use)."""
    s = _smoothers.get(topo)
    if s is None:
        s = _smoothers[topo] = Smoother(topo)
    return s


def smooth(topo: Topology, positions, settings: SmoothSettings, weight=None, rest=None, on_iteration=None) -> np.ndarray:
    """Smooth ``positions`` on ``topo``; see :class:`SmoothSettings` for the methods."""
    return smoother_for(topo).smooth(positions, settings, weight=weight, rest=rest, on_iteration=on_iteration)


def _crc(a: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(a).tobytes())
