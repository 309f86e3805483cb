"""A FoldSmooth layer (detection → weights → smoothing) and a stack of them, as pure functions.

``run_layer`` and ``run_stack`` take everything they need (positions, topology, rest mesh, painted
mask, settings, the previous frame's state) and return everything they produce (positions, fold
and smoothing weights, the new state, per-stage statistics), so the panel's live preview and a
headless bake compute the same thing when they play frames in the same order.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from . import detection, weights
from .drift import rest_move_on, rest_moves
from .collision import CONTACT, CollisionMemory, CollisionResolver, CollisionSettings, face_the_cloth
from .fields import ring_distance
from .smoothing import MAX_ITERATIONS, SmoothSettings, smoother_for
from .topology import Topology
from .turning import turned, turns
from .foldsize import iterations_to_keep

TARGETS = ("SMALL", "BIG", "ALL")
ANGLE_REFERENCES = ("SMOOTHED", "REST")
FALLOFFS = ("CONSTANT", "LINEAR")
#: With ``fold_size`` F and no ``fold_height``, a fold counts as big when its band-pass response
#: exceeds this × F: a fold of width F about a sixth as tall as wide, or a wider one of the same
#: proportions (the band-pass answers about a third of a fold's height at width F).
FOLD_HEIGHT_RATIO = 0.07
#: ``curvature_relief`` averages the response with this many times the detection's iterations.
#: smooth-big-folds (fold height 0.02 × the fold size), jitter on the sheet settling on a cube
#: (tests/test_motion.py) with 1, 2, 4, 8: ×1.060 (0.015), ×1.069, ×1.017, ×1.013 (×1.006 without
#: the relief). A fold height below 0.02 weighted the wrinkles beside a 15 % fold (0.83 of them
#: kept at 0.0175, 0.80 at 0.015; a 22k-vertex sheet of 6 mm edges). The sleeve of
#: tests/scenes.py: mean fold weight 0.59 with 4, 1.0 without.
RELIEF_ITERATIONS = 4
#: With collision, the corrections added after the smoothing (Keep Shape's, the rest's move) fade
#: in over this many rings around the cloth the simulation left inside a body, which takes none
#: (the body decides where it goes). smooth-big-folds with collision, 0 / 2 / 3 / 4 rings: jitter
#: on the sliding cube's overhanging top 1.004 / 1.008 / 1.012 / 1.017, the proxy sphere 1.055 /
#: 1.040 / 1.042 / 1.042 (smooth-all 1.028 / 1.018 / 1.016 / 1.014), the tablecloth on the
#: sliding cube 0.981 / 0.986 / 0.992 / 0.996; the sleeve's largest pop in playback 3.4 / 9.4 /
#: 3.4 / 3.4 edges (tests/scenes.py). Taking the first evaluation's pushes for the simulation's
#: (the cloth has been smoothed once by then) gave pops of 72 mm on an armature skirt as its
#: contact ended.
HELD_RINGS = 3
#: ``keep_shape`` smooths the displacement with this many times the layer's iterations. The second
#: pass then needs no more of the first's iterations (their collision evaluations cost the most):
#: 2 × keeps a fold of the smoothing width at the kept fraction with 4 % more; Guskov's ``2 S - S²``
#: (1 ×) needs 29 % more, and on the sleeve of tests/scenes.py its frame took 13 % longer.
SHAPE_ITERATIONS = 2


def _check(condition: bool, setting: str, message: str):
    if not condition:
        raise ValueError(f"{setting}: {message}")


@dataclass(frozen=True)
class DetectionSettings:
    """How folds are found. ``smoothing`` builds the detection mesh (independent of the layer's
    own smoothing). With ``fold_size`` (scene units) the detection mesh's strength and ``d_max``
    follow from it and the mesh's edge length: the distance is then measured between the mesh
    smoothed to remove folds narrower than ``fold_size`` and the detection mesh, so narrow
    wrinkles score nothing however tall they are (a band-pass on fold width).
    ``fold_height`` (scene units, with ``fold_size``): the sensitivity, the band-pass response a
    seed exceeds in place of ``d_max`` (a fold of width ``fold_size`` answers about a third of its
    peak-to-trough height); None: ``FOLD_HEIGHT_RATIO`` × ``fold_size``.
    ``curvature_relief`` (position, along the normal): the response is measured against its own
    mean over the detection smoothing's reach (``RELIEF_ITERATIONS``), so the garment's own
    curvature (a sleeve's, a skirt's over the hips), which every vertex there answers alike, is
    no fold; a fold's crest and trough answer with opposite signs and stay
    (``detection.relief_score``).
    ``iterations_override`` keeps ``smoothing.iterations`` even when ``fold_size`` is set."""

    position: bool = True
    angle: bool = False
    along_normal: bool = True
    d_max: float = 0.01
    ang_max: float = float(np.radians(20.0))
    angle_reference: str = "SMOOTHED"
    smoothing: SmoothSettings = field(default_factory=lambda: SmoothSettings("LAPLACIAN", 10, 0.5))
    fold_size: float | None = None
    fold_height: float | None = None
    iterations_override: bool = False
    curvature_relief: bool = False

    def __post_init__(self):
        _check(self.position or self.angle, "detection", "enable position-based or angle-based detection (or both)")
        _check(np.isfinite(self.d_max) and self.d_max > 0, "d_max", f"must be a positive distance, not {self.d_max}")
        _check(np.isfinite(self.ang_max) and 0 < self.ang_max <= np.pi, "ang_max", f"must be in (0, π] radians, not {self.ang_max}")
        _check(self.angle_reference in ANGLE_REFERENCES, "angle_reference", f"must be one of {ANGLE_REFERENCES}")
        _check(self.smoothing.method != "DELTA_MUSH", "detection smoothing", "Delta Mush cannot build a detection mesh")
        _check(self.fold_size is None or (np.isfinite(self.fold_size) and self.fold_size > 0), "fold_size",
               f"must be a positive length, not {self.fold_size}")
        _check(self.fold_height is None or (not isinstance(self.fold_height, bool) and np.isfinite(self.fold_height)
                                            and self.fold_height > 0), "fold_height",
               f"must be a positive length, not {self.fold_height}")


@dataclass(frozen=True)
class WeightSettings:
    """Seeds → fold weights: spreading, smoothing, and temporal stabilisation (in playback, with
    the previous frame's state; a frame without history gets its own weights unchanged).
    ``hysteresis``: a seed stays until its score drops below ``leave_ratio`` (< 1);
    ``score_blend`` / ``score_rise``: the detection score becomes ``(1 - a) s + a s_prev`` with
    the previous frame's filtered score, ``a = score_blend`` where the score falls and
    ``score_rise`` where it rises (0 = off): a low-pass that keeps a score hovering at the
    threshold from flickering. A fold scoring s (from 0) becomes a seed after k frames where
    ``1 - score_rise^k > 1 / s``; a fast rise and a slow fall follow a fold that forms without
    lagging behind it (a lagging weight makes the cloth form the fold, then smooth it away: two
    motions where the input had one);
    ``seed_softness`` (0 = off, < 1): the fold weight rises with the filtered score from
    ``1 - seed_softness`` to the threshold (smoothstep) instead of jumping at it, so a growing
    fold is smoothed progressively; seeds (held by hysteresis) stay at 1;
    ``temporal_blend`` mixes in the previous frame's ``w_f`` (0 = off);
    ``weight_step`` / ``weight_rise``: the most a fold weight falls / rises from one frame to the
    next (1 = off): a fold that goes is let go over ``ceil(1 / weight_step)`` frames, and its
    smoothing's displacement ramps instead of popping."""

    spread_rings: int = 1
    spread_distance: float | None = None  # scene units; when set, rings = distance / edge length
    falloff: str = "LINEAR"
    smooth_iterations: int = 3
    hysteresis: bool = False
    leave_ratio: float = 0.7
    score_blend: float = 0.0
    score_rise: float = 0.0
    seed_softness: float = 0.0
    temporal_blend: float = 0.0
    weight_step: float = 1.0
    weight_rise: float = 1.0

    def __post_init__(self):
        _check(isinstance(self.spread_rings, int) and 0 <= self.spread_rings <= 100, "spread_rings", f"must be 0..100, not {self.spread_rings}")
        _check(self.spread_distance is None or (np.isfinite(self.spread_distance) and self.spread_distance >= 0),
               "spread_distance", f"must be a length >= 0, not {self.spread_distance}")
        _check(self.falloff in FALLOFFS, "falloff", f"must be one of {FALLOFFS}")
        _check(isinstance(self.smooth_iterations, int) and 0 <= self.smooth_iterations <= 1000, "smooth_iterations",
               f"must be 0..1000, not {self.smooth_iterations}")
        _check(0.0 < self.leave_ratio < 1.0, "leave_ratio", f"must be over 0 and under 1, not {self.leave_ratio}")
        for name in ("score_blend", "score_rise", "seed_softness"):
            value = getattr(self, name)
            _check(not isinstance(value, bool) and 0.0 <= value < 1.0, name, f"must be in [0, 1), not {value}")
        _check(0.0 <= self.temporal_blend < 1.0, "temporal_blend", f"must be in [0, 1), not {self.temporal_blend}")
        for name in ("weight_step", "weight_rise"):
            value = getattr(self, name)
            _check(not isinstance(value, bool) and 0.0 < value <= 1.0, name, f"must be over 0 and at most 1, not {value}")


@dataclass(frozen=True)
class LayerSettings:
    """One layer of the stack. ``target``: ``SMALL`` smooths the small folds and keeps detected
    big ones (w_s = 1 - w_f), ``BIG`` smooths the detected folds (w_s = w_f), ``ALL`` smooths
    everywhere (no detection). ``factor`` scales w_s; the painted mask is passed at run time.
    ``smooth_width`` (scene units): when set, the smoothing's iteration count is derived per mesh
    so that folds this wide keep ``smooth_keep`` of their amplitude (see ``foldsize``).
    ``keep_shape``: the smoothing's displacement d is smoothed again, ``SHAPE_ITERATIONS`` times as
    far, and that part taken back: what is wider than the smoothing's reach stays (Guskov et al.'s
    ``2 S - S²`` with a wider second pass; a component the smoothing keeps q of keeps
    ``q + q^m (1 - q)``). Plain smoothing shrinks a garment's own shape (a sleeve of 8 edges' radius
    2.8 % thinner with smooth-small-folds, a skirt 19 mm of radius with smooth-big-folds, a dome
    sagging onto its body); so only the folds go.
    The derived iteration count solves ``q + q^m (1 - q) = smooth_keep``, so a fold of
    ``smooth_width`` keeps what it kept, a wider one more. Not taken back: a sliding or pinned
    boundary (it stays on the input's boundary), and with collision the cloth the simulation left
    inside a body, fading in around it (``HELD_RINGS``: the body decides where it goes); the
    collision's iterations are shown the rest (``_ShownCorrections``).
    ``collision``: resolve collisions with the bodies passed at run time (None = off).
    ``move_step`` (scene units, None = off): in playback, the most a vertex's displacement (output −
    input) changes from one frame to the next, last frame's turned with the cloth
    (``core.turning``), before the collision's final pass (which pushes
    out of the bodies whatever it takes): a fold the layer takes at once, a side the collision
    changes, a weight that jumps comes in over a few frames instead of popping (the sleeve in an
    armpit: 5.7 edges in one frame; a sheet landing on a torus with a wide smoothing: 1.9). A
    frame without history is the layer's own."""

    name: str = "Layer"
    enabled: bool = True
    target: str = "SMALL"
    detection: DetectionSettings = field(default_factory=DetectionSettings)
    weights: WeightSettings = field(default_factory=WeightSettings)
    smoothing: SmoothSettings = field(default_factory=SmoothSettings)
    invert_mask: bool = False
    factor: float = 1.0
    smooth_width: float | None = None
    smooth_keep: float = 0.1
    keep_shape: bool = False
    collision: CollisionSettings | None = None
    move_step: float | None = None

    def __post_init__(self):
        _check(self.move_step is None or (not isinstance(self.move_step, bool) and np.isfinite(self.move_step)
                                          and self.move_step > 0), "move_step",
               f"must be a positive length, not {self.move_step}")
        _check(self.smooth_width is None or (np.isfinite(self.smooth_width) and self.smooth_width > 0),
               "smooth_width", f"must be a positive length, not {self.smooth_width}")
        _check(0.0 < self.smooth_keep < 1.0, "smooth_keep", f"must be over 0 and under 1, not {self.smooth_keep}")
        _check(self.target in TARGETS, "target", f"must be one of {TARGETS}, not {self.target!r}")
        _check(np.isfinite(self.factor) and 0.0 <= self.factor <= 1.0, "factor", f"must be in [0, 1], not {self.factor}")


@dataclass
class LayerState:
    """What a layer carries from one frame to the next (None = no history, stateless)."""

    frame: int | None
    seeds: np.ndarray
    w_f: np.ndarray
    edge_length: float  # fixed on the first frame, so derived iteration counts never flicker
    #: without a rest mesh, the cloth on the first frame: its boundary turns decide the corners a
    #: sliding border holds on every frame after (a hem's pins from each frame's own zigzags popped
    #: the hem by up to 3 edges with smooth-big-folds; the rest mesh's, when given, hold throughout)
    corners_of: np.ndarray | None = None
    score: np.ndarray | None = None  # the filtered detection score (``score_blend`` / ``score_rise``)
    collision: CollisionMemory | None = None  # the collision stage's answers, reused on the next frame
    moved: np.ndarray | None = None  # (V, 3) the layer's displacement (output - input), with ``move_step``
    #: (this frame's inputs (``_inputs``: copies, a caller may reuse its arrays), its result): a
    #: next frame with the same inputs is this one (``_held``); the move step reads the inputs too
    held: tuple | None = None


@dataclass
class LayerResult:
    """A layer's output: positions, fold weight w_f, smoothing weight w_s, collision weight w_c
    (1 where pushed, fading with the push-out offset; None without collision), the state for the
    next frame and per-stage statistics."""

    positions: np.ndarray
    w_f: np.ndarray
    w_s: np.ndarray
    state: LayerState
    stats: dict
    w_c: np.ndarray | None = None


def check_inputs(topo: Topology, positions, rest=None, mask=None):
    """Validated float32 copies of the inputs; a clear ValueError for anything unusable."""
    if topo.n_verts == 0:
        raise ValueError("the mesh is empty: it has no vertices")
    p = np.ascontiguousarray(positions, dtype=np.float32)
    if p.shape != (topo.n_verts, 3):
        raise ValueError(f"positions must have shape ({topo.n_verts}, 3), not {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"positions contain NaN or infinite values ({int((~np.isfinite(p)).any(axis=1).sum())} vertices)")
    r = None
    if rest is not None:
        r = np.ascontiguousarray(rest, dtype=np.float32)
        if r.shape != p.shape:
            raise ValueError(f"rest mesh has {r.shape[0]} vertices, the cloth has {p.shape[0]}")
        if not np.isfinite(r).all():
            raise ValueError("rest positions contain NaN or infinite values")
    m = None
    if mask is not None:
        m = np.asarray(mask, dtype=np.float32).ravel()
        if m.shape != (topo.n_verts,):
            raise ValueError(f"mask has {m.shape[0]} values, the cloth has {topo.n_verts} vertices")
        if not np.isfinite(m).all():
            raise ValueError("mask contains NaN or infinite values")
    return p, r, m


def _relief(settings: DetectionSettings) -> bool:
    """Whether ``detect`` scores positions with the curvature relief (its mean smoothed longer)."""
    return settings.position and settings.curvature_relief and settings.along_normal


def detection_plan(settings: DetectionSettings, edge_length: float):
    """(prefilter iterations M, detection iterations N, d_max) for a mesh of this edge length."""
    s = settings.smoothing
    if settings.fold_size is None or edge_length <= 0:
        return 0, s.iterations, settings.d_max
    f = settings.fold_size
    m = iterations_to_keep(f, edge_length, 0.5, s.lam)
    n = s.iterations if settings.iterations_override else max(4 * m, m + 1)
    wide = RELIEF_ITERATIONS if _relief(settings) else 1  # the relief's mean smooths that much longer
    if max(n, m + 1) * wide > MAX_ITERATIONS:
        # the largest fold size within the limit (N = 4 M, M = ln 2 (f / (pi h))^2 / lam)
        most = math.pi * edge_length * math.sqrt(MAX_ITERATIONS // (4 * wide) * s.lam / math.log(2.0))
        raise ValueError(f"fold size {f:.4g} is {f / edge_length:.0f} edge lengths of this cloth ({edge_length:.3g}): "
                         f"detecting folds that wide takes {max(n, m + 1) * wide} smoothing iterations a frame, more "
                         f"than {MAX_ITERATIONS}; at most {most:.3g} here (lower the fold size)")
    return m, n, FOLD_HEIGHT_RATIO * f if settings.fold_height is None else settings.fold_height


def detect(topo: Topology, p: np.ndarray, settings: DetectionSettings, rest, edge_length: float,
           floor: float | None = None):
    """Per-vertex detection score (seed where > 1). Scores at or below ``floor`` are not exact
    (see ``detection``): pass the lowest threshold that will be applied.
    Angle detection against the rest mesh alone needs no detection mesh, so no smoothing."""
    smoother = smoother_for(topo)
    m, n, d_max = detection_plan(settings, edge_length)
    s = settings.smoothing
    reference, det = None, None  # (3, V) columns, the smoother's layout
    if settings.position and m > 0:  # the band-pass: the prefilter is the mesh after M of the N iterations
        kept = {}

        def keep_prefilter(k, x):
            if k == m - 1:
                kept["reference"] = x.copy()

        det = smoother.smooth(p, replace(s, iterations=max(n, m + 1)), on_iteration=keep_prefilter, plain_first=m,
                              columns=True)
        reference = kept["reference"]
    elif settings.position or settings.angle_reference == "SMOOTHED":
        det = smoother.smooth(p, replace(s, iterations=n), columns=True)
    score = np.zeros(topo.n_verts, dtype=np.float32)
    if settings.position:
        reference = np.ascontiguousarray(p.T) if reference is None else reference
        if _relief(settings):
            wide = replace(s, iterations=RELIEF_ITERATIONS * n)

            def mean(d):  # the smoother takes positions: the field as their x, the rest 0
                return smoother.smooth(np.stack([d, 0 * d, 0 * d], axis=1), wide, columns=True)[0]

            score = detection.relief_score(topo, reference, det, d_max, mean)
        else:
            score = detection.position_score(topo, reference, det, d_max, settings.along_normal, floor, columns=True)
    det = None if det is None else det.T
    if settings.angle:
        if settings.angle_reference == "REST":
            if rest is None:
                raise ValueError("angle detection against the rest mesh needs a rest mesh")
            angles = detection.angle_score(topo, p, None, settings.ang_max, detection.rest_dihedral_angles(topo, rest),
                                           floor=floor or 0.0)
        else:
            angles = detection.angle_score(topo, p, det, settings.ang_max, floor=floor or 0.0)
        score = np.maximum(score, angles)
    return score


def run_layer(topo: Topology, positions, settings: LayerSettings, rest=None, mask=None,
              state: LayerState | None = None, frame: int | None = None, edge_length: float | None = None,
              bodies=None, pinned=None) -> LayerResult:
    """One layer on one frame. ``state`` from the previous frame is used only when ``frame`` follows
    it directly (or either frame is None); otherwise the frame is computed without history.
    ``bodies``: the collision bodies (``core.body.Body`` or a list), used when the layer's
    ``collision`` is set. ``pinned`` (V,) in [0, 1]: the cloth's pin weights, 1 where the
    simulation pins a vertex (it keeps its position through the smoothing)."""
    p, r, m = check_inputs(topo, positions, rest, mask)
    if pinned is not None:
        pinned = np.asarray(pinned, dtype=np.float32).ravel()
        if pinned.shape != (topo.n_verts,) or not np.isfinite(pinned).all():
            raise ValueError(f"pin weights must be {topo.n_verts} finite values, not {pinned.shape[0]} "
                             f"({int((~np.isfinite(pinned)).sum())} not finite)")
    if state is not None and frame is not None and state.frame is not None and frame != state.frame + 1:
        state = None
    inputs = _inputs(p, r, m, pinned, settings, bodies if settings.collision is not None else None, edge_length)
    if edge_length is None:
        edge_length = state.edge_length if state is not None else topo.mean_edge_length(r if r is not None else p)
    corners_of = None
    if r is None:
        corners_of = state.corners_of if state is not None and state.corners_of is not None else p.copy()
    stats = {"layer": settings.name}
    t0 = time.perf_counter()
    n = topo.n_verts
    ws = settings.weights
    score = None
    filtered = ws.score_blend > 0 or ws.score_rise > 0  # the score carries history
    if settings.target == "ALL":
        seeds = np.zeros(n, dtype=bool)
        w_f = np.zeros(n, dtype=np.float32)
        stats["detection_ms"] = 0.0
        stats["weights_ms"] = 0.0
    else:
        floor = ws.leave_ratio if ws.hysteresis else 1.0
        if ws.seed_softness > 0:
            floor = min(floor, 1.0 - ws.seed_softness)
        history = state.score if (state is not None and filtered) else None
        # a filtered score is carried to the next frame, whose history can lift any score: exact everywhere
        score = detect(topo, p, settings.detection, r, edge_length, None if filtered else floor)
        if history is not None:
            score = weights.filter_score(score, history, ws.score_blend, ws.score_rise)
        t1 = time.perf_counter()
        stats["detection_ms"] = (t1 - t0) * 1e3
        previous = state.seeds if (state is not None and ws.hysteresis) else None
        seeds = weights.seeds_with_hysteresis(score, previous, ws.leave_ratio)
        rings = ws.spread_rings
        if ws.spread_distance is not None and edge_length > 0:
            rings = int(min(100, round(ws.spread_distance / edge_length)))
        if ws.seed_softness > 0:
            w_f = weights.soft_seeds(score, seeds, ws.seed_softness)
            w_f = weights.dilate(topo, w_f, rings, ws.falloff)
            w_f = np.maximum(w_f, weights.smooth_weights(topo, w_f, np.zeros(n, bool), ws.smooth_iterations))
        else:
            w_f = weights.spread(topo, seeds, rings, ws.falloff)
            w_f = weights.smooth_weights(topo, w_f, seeds, ws.smooth_iterations)
        w_f = weights.blend_previous(w_f, state.w_f if state is not None else None, ws.temporal_blend)
        w_f = weights.limit_step(w_f, state.w_f if state is not None else None, ws.weight_step, ws.weight_rise)
        t0 = time.perf_counter()
        stats["weights_ms"] = (t0 - t1) * 1e3
    w_s = weights.smoothing_weight(n, w_f, settings.target, m, settings.invert_mask, settings.factor, pinned)
    taut = weights.taut_share(topo, p, r)
    if taut is not None:
        w_s = taut if w_s is None else w_s * taut
        stats["taut"] = int(np.count_nonzero(taut < 1.0))
    if state is not None and state.held is not None and _holds(state.held, inputs, w_s, edge_length):
        return _held(state, frame, seeds, w_f, score if filtered else None, stats)
    smoothing = settings.smoothing
    if settings.smooth_width is not None and edge_length > 0:
        keep = settings.smooth_keep
        if settings.keep_shape:
            keep = _shape_kept(keep)
        n_it = iterations_to_keep(settings.smooth_width, edge_length, keep, smoothing.lam)
        smoothing = replace(smoothing, iterations=min(n_it, 10_000))
    stats["iterations"] = smoothing.iterations
    stats["steps"] = smoothing.steps
    resolver = None
    if settings.collision is not None and bodies:
        bodies, turned = face_the_cloth(bodies if isinstance(bodies, (list, tuple)) else [bodies], p,
                                        settings.collision.open_depth, CONTACT * settings.collision.thickness)
        resolver = CollisionResolver(topo, bodies, settings.collision,
                                     memory=state.collision if state is not None else None, steps=smoothing.steps,
                                     pinned=pinned, simulated=p,
                                     left=smoother_for(topo).left(p, smoothing, w_s, r, corners_of))
        resolver.stats.bodies_turned = turned
        resolver.stats.holes_closed = {b.name: b.holes_closed for b in bodies if b.holes_closed}
        resolver.stats.faces_turned = {b.name: b.faces_turned for b in bodies if b.faces_turned}
    rest_move = None
    if r is not None and smoothing.method != "DELTA_MUSH":  # (Delta Mush adds the rest's own moves back)
        rest_move = _rest_move(topo, r, smoothing, settings.keep_shape, w_s)
    if resolver is None:
        out = smoother_for(topo).smooth(p, smoothing, weight=w_s, rest=r, corners_of=corners_of)
        out = _corrected(topo, p, out, smoothing, w_s, settings.keep_shape, _carried(topo, out, rest_move))
        out, stats["moves_limited"] = _limited(topo, p, out, state, settings, m)
    else:
        out = _smoothed_colliding(topo, p, r, smoothing, w_s, settings.keep_shape, rest_move, resolver, corners_of)
        out, stats["moves_limited"] = _limited(topo, p, out, state, settings, m, resolver.simulated_inside())
        out = resolver.final(out)
        stats["collision"] = resolver.stats.as_dict()
    t1 = time.perf_counter()
    collision_ms = resolver.stats.ms if resolver is not None else 0.0
    stats["smoothing_ms"] = (t1 - t0) * 1e3 - collision_ms
    stats["collision_ms"] = collision_ms
    w_s_full = np.ones(n, np.float32) if w_s is None else w_s
    stats["seeds"] = int(np.count_nonzero(seeds))
    stats["smoothed"] = int(np.count_nonzero(w_s_full > 0))
    memory, w_c = None, None
    if resolver is not None:
        memory = resolver.memory()
        w_c = np.maximum(resolver.collision_weight, (resolver.pushed | resolver.final_pushed).astype(np.float32))
    new_state = LayerState(frame, seeds, w_f, edge_length, corners_of=corners_of, collision=memory,
                           score=score if filtered else None,
                           moved=None if settings.move_step is None else out - p,
                           held=(inputs, (out, w_f, w_s_full, w_c, stats)))
    return LayerResult(out, w_f, w_s_full, new_state, stats, w_c)


#: How far a frame's smoothing weight may be from the held result's and it still holds (see
#: ``_held``): the output then moves less than this share of the layer's move.
HOLD_WEIGHT = 1e-3
#: How far (in edges) a held layer's cloth may be from the held result's: a layer below one that
#: still settles gets its input moved by thousandths of an edge, which it made into pops of 0.07-
#: 0.21 edges (two layers on cloth held still); the output lags its input by no more.
HOLD_MOVE = 0.01


def _inputs(p, r, m, pinned, settings, bodies, edge_length) -> tuple:
    """What a layer's frame is computed from, to compare with the next frame's (``_held``,
    ``_limited``): the arrays copied (a caller may reuse its buffers: the add-on reads each
    frame's cloth into one, which the move step's turn then compared with itself), the bodies by
    their geometry's checksums."""
    if bodies is not None and not isinstance(bodies, (list, tuple)):
        bodies = [bodies]
    shapes = None if bodies is None else tuple(
        (b.name, b.closed, zlib.crc32(b.verts.tobytes()), zlib.crc32(b.tris.tobytes())) for b in bodies)
    return (p.copy(), None if r is None else r.copy(), None if m is None else m.copy(),
            None if pinned is None else pinned.copy(), settings, shapes, edge_length)


def _holds(held: tuple, inputs: tuple, w_s, edge_length: float) -> bool:
    """Whether a frame is the held result's (``_held``): the same inputs bit for bit but the cloth,
    within ``HOLD_MOVE`` edges of the held result's, and a smoothing weight within ``HOLD_WEIGHT``
    of the one it was computed with."""
    if float(np.abs(inputs[0] - held[0][0]).max(initial=0.0)) > HOLD_MOVE * edge_length:
        return False
    if not all(x is y if x is None or y is None else (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y)
               for x, y in zip(held[0][1:], inputs[1:])):
        return False
    was = held[1][2]
    now = np.ones_like(was) if w_s is None else w_s
    return float(np.abs(now - was).max(initial=0.0)) <= HOLD_WEIGHT


def _held(state: LayerState, frame, seeds, w_f, score, stats) -> LayerResult:
    """The held result for a frame whose inputs are its frame's (cloth held after its cache ends, a
    still pose; the cloth within ``HOLD_MOVE``, the rest bit for bit) once the temporal filters
    have settled (the smoothing weight within ``HOLD_WEIGHT``: a fold that appears in a still
    pose is still followed, within the documented lag): the output holds still. Computed again, the collision's carried answers
    kept moving it (a sheet on a box, still: 0.08-0.17 edges a frame, never settling). The
    filters go on in the state, and the frame is computed again once the weight moves on."""
    out, _, w_s, w_c, last = state.held[1]
    seen = {**last, **stats, "seeds": int(np.count_nonzero(seeds)), "held": True}
    return LayerResult(out.copy(), w_f, w_s.copy(), replace(state, frame=frame, seeds=seeds, w_f=w_f, score=score),
                       seen, None if w_c is None else w_c.copy())


def _limited(topo, p, out, state, settings, mask, trapped=None):
    """``out`` with each vertex's displacement from ``p`` moved at most ``settings.move_step`` from
    last frame's (``state.moved``, turned with the cloth: ``core.turning``; see
    ``LayerSettings.move_step``), and how many were held back.
    Where the painted ``mask`` changed since last frame the move is the layer's own: a mask
    painted on a frame shows on that frame (held back, a mask painted to 0 took 4 frames to let
    the cloth go); so is every vertex's where the settings changed (a new Factor came in over 4
    frames). ``trapped``: None or (V,) bool, the vertices the simulation left inside a body, whose
    held-back displacement is no longer than their own: a push that shrinks shrinks at once
    (held, cloth trapped between two bodies went 2.6 edges beyond its depth + thickness), and is
    not turned: their push is the bodies', not the cloth's (turned, a vertex deep in the sleeve's
    armpit took the other side and popped 9.8 edges)."""
    step = settings.move_step
    if step is None or state is None or state.moved is None or state.held[0][4] != settings:
        return out, 0
    before, _, previous_mask = state.held[0][:3]
    d = out.astype(np.float64) - p
    last = turned(turns(topo, before, p), state.moved)
    if trapped is not None:  # a push out of a body is the body's, not the cloth's
        last[trapped] = state.moved[trapped]
    change = d - last
    length = np.linalg.norm(change, axis=1)
    limit = length > step
    if mask is not None or previous_mask is not None:
        limit &= _same_mask(mask, previous_mask, len(p))
    over = limit.nonzero()[0]
    if over.size == 0:
        return out, 0
    free = None if trapped is None else np.linalg.norm(d[over], axis=1)
    d[over] = last[over] + change[over] * (step / length[over])[:, None]
    if trapped is not None:
        held = np.linalg.norm(d[over], axis=1)
        k = (trapped[over] & (held > free)).nonzero()[0]
        d[over[k]] *= (free[k] / held[k])[:, None]
    out = out.copy()
    out[over] = (p[over] + d[over]).astype(np.float32)
    return out, int(over.size)


def _same_mask(mask, previous, n):
    """(n,) bool: where the painted mask is as last frame (a mask added or removed changes all)."""
    if mask is None or previous is None:
        return np.zeros(n, dtype=bool)
    return mask == previous


def _shape_kept(keep: float) -> float:
    """The q with ``q + q^m (1 - q) = keep`` (m = ``SHAPE_ITERATIONS``; increasing on [0, 1])."""
    lo, hi = 0.0, keep
    for _ in range(60):
        q = 0.5 * (lo + hi)
        lo, hi = (q, hi) if q + q ** SHAPE_ITERATIONS * (1.0 - q) < keep else (lo, q)
    return 0.5 * (lo + hi)


def _keep_shape(topo: Topology, p, out, smoothing: SmoothSettings, w_s):
    """``out - S'(out - p)`` (see ``LayerSettings.keep_shape``), weighted by ``w_s`` so that a
    vertex the layer leaves keeps its input bit for bit."""
    take = np.ones(topo.n_verts, np.float32) if w_s is None else w_s.copy()
    if smoothing.boundary in ("SLIDE", "PINNED"):
        take[topo.boundary] = 0.0
    if not take.any():
        return out
    moved = (out - p) * take[:, None]
    method = smoothing.inner if smoothing.method == "DELTA_MUSH" else smoothing.method
    wide = smoother_for(topo).smooth(moved, replace(
        smoothing, method=method, boundary="FREE", chebyshev=smoothing.chebyshev and method == "LAPLACIAN",
        iterations=min(SHAPE_ITERATIONS * smoothing.iterations, MAX_ITERATIONS)))
    return out - take[:, None] * wide


def _corrected(topo: Topology, p, out, smoothing: SmoothSettings, w_s, keep_shape: bool, rest_move, share=None):
    """The smoothing's output ``out`` with what Keep Shape takes back and the rest's move taken off
    (``share`` (V,): the share of them each vertex takes; None: all)."""
    if keep_shape:
        out = _keep_shape(topo, p, out, smoothing, w_s if share is None else (share if w_s is None else w_s * share))
    if rest_move is None:
        return out
    return out - (rest_move if share is None else rest_move * share).T


def _smoothed_colliding(topo: Topology, p, r, smoothing: SmoothSettings, w_s, keep_shape: bool, rest_move,
                        resolver, corners_of=None):
    """The layer's smoothing with the collision evaluated in its iterations (``resolver``), shown
    where the cloth will be (``_ShownCorrections``: a second smoothing, without the bodies, gives
    the corrections to show), then this smoothing's corrections. Cloth the simulation left inside
    a body (deeper than ``collision.CONTACT`` × the thickness) takes none of them, fading in over
    ``HELD_RINGS`` rings around it (``_held_share``): the body decides where it goes."""
    smoother = smoother_for(topo)
    if not keep_shape and rest_move is None:
        return smoother.smooth(p, smoothing, weight=w_s, rest=r, on_iteration=resolver.on_iteration,
                               corners_of=corners_of)
    share = _held_share(topo, resolver.simulated_depth() > CONTACT * resolver.settings.thickness)
    free = smoother.smooth(p, smoothing, weight=w_s, rest=r, corners_of=corners_of)
    rest_move = _carried(topo, free, rest_move)
    shown = _ShownCorrections(p, free, _corrected(topo, p, free, smoothing, w_s, keep_shape, rest_move, share),
                              resolver)
    out = smoother.smooth(p, smoothing, weight=w_s, rest=r, on_iteration=shown.on_iteration, corners_of=corners_of)
    return _corrected(topo, p, out, smoothing, w_s, keep_shape, rest_move, share)


def _held_share(topo: Topology, inside) -> np.ndarray | None:
    """The share of the corrections each vertex takes with collision: 0 inside a body as
    simulated, k / (``HELD_RINGS`` + 1) k rings from it, 1 beyond (None: 1 everywhere)."""
    if not inside.any():
        return None
    rings = ring_distance(topo, inside, HELD_RINGS)
    return np.where(rings >= 0, rings / np.float32(HELD_RINGS + 1), 1.0).astype(np.float32)


class _ShownCorrections:
    """The collision's smoothing hook, shown the positions with the corrections the layer adds
    after its smoothing (Keep Shape's and the rest's move, as the smoothing without the bodies
    gives them). Shown the smoothing's own, it met the bodies where the smoothing pulls cloth in
    and the corrections then take it back out: it pushed out cloth the output never brings near a
    body, which the corrections then carried that much farther (a 40 × 18 skirt of 5.6 cm edges
    on an armature body, smooth-big-folds: ~100 vertices a frame, ×2.05 the simulation's jitter,
    pops of 61 mm; ×1.30 shown the rest's move only; ×0.943 and 34 mm shown both).

    The corrections undo the smoothing's wide moves, so each iteration is shown the share of them
    its smoothing has made (its displacement projected on the whole smoothing's, over the mesh):
    shown them whole from the start, the tablecloth on a sliding cube (tests/scenes.py) jittered
    ×1.021 its simulation with smooth-big-folds, ×0.992 with the share."""

    def __init__(self, p, free, corrected, resolver):
        self.resolver = resolver
        self.start = np.ascontiguousarray(p.T, dtype=np.float32)
        self.moved = np.ascontiguousarray((free - p).T, dtype=np.float32)
        self.moved_sq = float(np.einsum("ij,ij->", self.moved, self.moved))
        self.correction = np.ascontiguousarray((corrected - free).T, dtype=np.float32)

    def on_iteration(self, k, x):
        c = self.correction
        if self.moved_sq > 0:
            share = float(np.einsum("ij,ij->", x - self.start, self.moved)) / self.moved_sq
            if share < 1.0:
                c = c * np.float32(max(share, 0.0))
        x += c
        try:
            self.resolver.on_iteration(k, x)
        finally:
            x -= c


def _rest_move(topo: Topology, r, smoothing: SmoothSettings, keep_shape: bool, w_s):
    """What the layer's smoothing (and Keep Shape) does to the rest mesh with the same weights, in
    the frames of the rest so smoothed (see ``drift``; ``_carried`` carries it onto a frame), or None."""
    smoother = smoother_for(topo)

    def smooth(x, w):
        y = smoother.smooth(x, smoothing, weight=w, rest=r)
        return (_keep_shape(topo, x, y, smoothing, w) if keep_shape else y), y

    return rest_moves(topo, r, w_s, (smoothing, keep_shape), smooth)


def _carried(topo: Topology, smoothed, local):
    """The rest's moves ``local`` (``_rest_move``) carried into the frames of this frame's cloth as
    the layer's smoothing leaves it (``smoothed``; see ``drift``): (3, V) float32 to take off the
    output (with collision, see ``_ShownCorrections``), or None. In the frames of the cloth itself,
    a tester's sheet (a triangulated quarter beside quads) turned a crumpled vertex's normal 100°
    from one frame to the next, and its rest's move of 1.3 edges with it: a 2.5-edge pop."""
    return None if local is None else rest_move_on(topo, smoothed, local)


@dataclass
class StackResult:
    """The stack's output positions, each layer's result and the states for the next frame."""

    positions: np.ndarray
    layers: list  # LayerResult of each enabled layer, in order (None for disabled layers)
    states: list

    @property
    def stats(self):
        return [lr.stats for lr in self.layers if lr is not None]


def stack_edge_length(topo: Topology, positions, rest, states) -> float:
    """The edge length a stack's layers scale by: the one their history was computed with (the
    first frame's: a fold size holds the same all shot), else the rest mesh's, else the cloth's."""
    known = [st.edge_length for st in states if st is not None]
    return known[0] if known else topo.mean_edge_length(rest if rest is not None else positions)


def check_layer(settings: LayerSettings, edge_length: float, size: float | None = None) -> None:
    """Raise ValueError (its message for the artist) where ``settings`` cannot run on a cloth of
    this edge length (and ``size``, the diagonal of its bounding box): a fold size too wide for
    its detection's smoothing, or narrower than an edge (no fold that narrow is on the mesh: the
    layer would find and smooth nothing); a fold size or a smoothing width over the cloth's size
    (smoothing that wide flattens the whole drape: a 2 m sheet on a torus with fold size 5 went
    1.4 m off the simulation); a smoothing width under an edge (nothing smoothed); a fold height
    or a collision thickness over a quarter of the cloth's size (no fold that tall; the cloth
    would float that far off the body: a unit slip, 50 m for 50 mm)."""
    if settings.target != "ALL":
        f, h = settings.detection.fold_size, settings.detection.fold_height
        if f is not None and f < edge_length:
            raise ValueError(f"fold size {f:.4g} is under this cloth's edge length ({edge_length:.3g}): no fold that "
                             "narrow is on the mesh, so the layer would do nothing (raise the fold size)")
        detection_plan(settings.detection, edge_length)
        if f is not None and size is not None and f > size:
            raise ValueError(f"fold size {f:.4g} is over the cloth's size ({size:.3g}): no fold is that wide, and "
                             "smoothing that wide flattens the whole cloth (lower the fold size)")
        if h is not None and size is not None and h > 0.25 * size:
            raise ValueError(f"fold height {h:.4g} is over a quarter of the cloth's size ({size:.3g}): no fold is that "
                             "tall, so the layer would find nothing (lower the fold height)")
    w = settings.smooth_width
    if w is not None and w < edge_length:
        raise ValueError(f"smoothing width {w:.4g} is under this cloth's edge length ({edge_length:.3g}): the layer "
                         "would smooth nothing (raise the smoothing width)")
    if w is not None and size is not None and w > size:
        raise ValueError(f"smoothing width {w:.4g} is over the cloth's size ({size:.3g}): smoothing that wide "
                         "flattens the whole cloth (lower the smoothing width, or the fold size it follows)")
    c = settings.collision
    if c is not None and size is not None and c.thickness > 0.25 * size:
        raise ValueError(f"collision thickness {c.thickness:.4g} is over a quarter of the cloth's size ({size:.3g}): "
                         "the cloth would float that far off the body (lower the thickness)")


def run_stack(topo: Topology, positions, layers, rest=None, masks=None, states=None, frame=None,
              bodies=None, pinned=None) -> StackResult:
    """Layers top to bottom, each one's output the next one's input. ``masks`` and ``states``
    are lists parallel to ``layers`` (None entries allowed); ``bodies`` serve every layer whose
    collision is on; ``pinned`` (see ``run_layer``) holds in every layer."""
    p, r, _ = check_inputs(topo, positions, rest)
    masks = masks or [None] * len(layers)
    states = states or [None] * len(layers)
    edge_length = stack_edge_length(topo, p, r, states)
    results, new_states = [], []
    for layer, mask, st in zip(layers, masks, states):
        if not layer.enabled:
            results.append(None)
            new_states.append(st)
            continue
        res = run_layer(topo, p, layer, r, mask, st, frame, edge_length, bodies, pinned)
        p = res.positions
        results.append(res)
        new_states.append(res.state)
    return StackResult(p, results, new_states)
