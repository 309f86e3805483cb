"""Collision resolution of smoothed cloth against one or several bodies (numpy only).

Use (``bodies``: a :class:`~.body.Body` or a list of them, e.g. from ``body_query.bodies_from``;
a vertex is inside if it is inside any of them)::

    resolver = CollisionResolver(topo, bodies, CollisionSettings(thickness=0.005))
    out = smoother.smooth(p, s, weight=w, on_iteration=resolver.on_iteration)
    out = resolver.final(out)           # (V, 3) float32, no vertex inside any body
    resolver.stats                      # CollisionStats (.as_dict()); resolver.pushed,
                                        # .last_pushed, .final_pushed (V,) bool; .collision_weight
    out, stats = resolve(topo, positions, bodies, settings)   # a layer without smoothing
    resolver.memory()                   # this frame's answers: CollisionResolver(..., memory=) next frame
    bodies, turned = face_the_cloth(bodies, simulated, open_depth)  # open bodies facing the cloth (run_layer)
    CollisionResolver(topo, bodies, settings, simulated=simulated)  # open bodies met from the cloth's side (kept_behind)

``CollisionResolver(topo, bodies, settings=None, memory=None, steps=None, pinned=None, simulated=None, left=None)``; ``on_iteration(k, x)`` takes the
smoothing's (3, V) float32 positions after iteration k and changes them in place; ``final(positions (V, 3))``
returns a new (V, 3) float32 array. One resolver serves one layer on one frame. ``steps``: how many
iterations the smoothing will report (the bodies keep only the last evaluation's query answers).
``pinned`` (V,) in [0, 1]: the cloth's pin weights; a pinned vertex takes (1 - pin) of the
thickness offsets spread to it (one the evaluation pushes takes them whole): pins stay put unless
they are inside a body. ``left`` (V,) bool: the vertices the smoothing leaves (``Smoother.left``:
weight 0, a mask, a protected fold, a pin, a border its rule holds), which it sets back to its
input before each evaluation (their offsets gone with it): they stay there, or go out to the
thickness where the input is inside a body (no offset spreads or is carried onto them). ``simulated`` (V, 3): the cloth as simulated; the cloth it has behind an
open body having come round its rim, or round the surface from its front (past the rim, below
it), is tested against the body from behind instead (``kept_behind``, ``Body.from_behind``); in
playback the cloth let go of after an exit eases over from where last frame's output and the
simulation's move put it (``_ease_release``).

Each evaluated iteration (every ``settings.every``-th, counted from 1):

1. The offsets added by the previous evaluation are taken off again (they are replaced, not
   accumulated).
2. The vertices inside a body are found (see *Speed*) and moved out: near a sharp edge of a closed
   body, cloth the simulation has outside every body goes back along the way the smoothing took it,
   to just before where that way meets a body (``BACK_NEAR_SHARP``); the rest leaves the union of
   the bodies by :class:`.exits.UnionExit` (projections onto the bodies, the nearest point of the crease
   where two surfaces meet, never through a body to its far side; within ``EXIT_HYSTERESIS``
   cloth edge lengths of the nearest exit, the side the vertex left by last frame and its
   trapped neighbours leave by). An exit is chosen once per frame: later in the frame the vertex
   keeps it (its *wedge*, the tangent planes of the one or two surfaces there) while that leads
   outside (``FRAME_HYSTERESIS`` when it must be chosen again), and it stays within
   ``TETHER_EDGES`` cloth edges of that first exit along the surface for the rest of the frame,
   wherever the smoothing drags it (``_tether``: pushed no further than needed). Each gets the offset vector
   ``thickness · n`` along its outward push direction ``n``, every other vertex 0.
3. Only the offsets are smoothed over the cloth: ``offset_iterations`` Laplacian steps of
   ``offset_lambda``, the pushed vertices held (they keep ``thickness``), computed on the rings
   the steps can reach. The cloth is displaced by them: the pushed region blends into its
   neighbourhood instead of forming a crater.

The final pass (:meth:`CollisionResolver.final`) tests every vertex exactly and pushes the ones
still inside to ``q + margin · n`` (``margin = final_margin``, at least 16 float32 steps of the
body's coordinates) without smoothing, re-testing the moved ones until none is inside any body.
Its exits are chosen the same way (each candidate checked outside every body exactly), preferring
the side the vertex left by during the iterations; after ``FINAL_ROUNDS`` rounds a vertex still
inside marches along its summed push directions until it is outside all bodies (at worst just
outside their common box) and bisects back towards the last inside point, keeping the outermost
point found outside. Then :func:`.penetration.measure` classifies every output vertex in a body's box
again, exactly and without the resolver's shortcuts (but for the support planes below, which are
exact too): ``stats.inside_after`` and ``stats.max_depth_after`` are what it finds (0 and 0 when
the guarantee holds).

Speed. The exact test (:meth:`.body.Body.classify`) is the costly part: one BVH query per vertex
near the surface. The resolver avoids most of them without weakening the final guarantee:

- only vertices in a body's box are looked at; between full scans (every ``RESCAN_EVERY``
  evaluations) only those that were near the surface;
- every exact answer holds within a radius of the point where it was given (the distance to the
  surface is 1-Lipschitz): a vertex found outside is not tested again until it has moved that
  far, and a cloth vertex reached along cloth edges from a vertex whose answer holds within r,
  at a straight distance e < r from it, gets the same answer, holding within r - e — so a batch
  is tested as a spread-out subset first (priority maxima within ``SEED_RINGS`` rings), the
  answers spread along the cloth's edges, and only the vertices left are tested;
- between the first and the last evaluation of a frame, a body's few vertices left for an exact
  test, or the few found inside that need an exit (fewer than ``DEFER_BATCH``: a query batch
  costs nearly as much for one vertex as for sixteen), wait for the next evaluation, unless the
  evaluation before left some (``DEFER_EVALS``): a vertex the smoothing drags into a body there
  is pushed an iteration later (the first evaluation and the last take every one). On the sleeve
  with smooth-big-folds, 15 evaluations a frame, a playback frame takes about 7 % less
  (``scripts/bench_ab.py``), with the same quality figures; leaving some two evaluations in a row
  saved a little more but let a vertex of the breathing bodies go 1.98 edges beyond its depth +
  thickness (1.79 with one);
- between evaluations (``reuse``, never in the final pass) a vertex keeps the tangent plane at
  its nearest surface point and is tested against it while it stays within the body's mean edge
  length (at most 5 % of the body's size), away from sharp edges of the nearest triangle, and
  no farther than the triangles beyond its other edges stay within ``PLANE_TOLERANCE`` of the
  plane; a vertex with an exit this frame is tested against that exit's wedge instead of the bodies
  while it stays that near to where the exit was chosen (no query);
- from one frame to the next (``memory``, as ``run_layer`` passes it in playback and bakes), the
  "outside" answers carry over, their radii shrunk by the largest move of the body's vertices
  (a body with other triangles, or none, starts afresh): a static body keeps them whole, and a
  body that moved as a whole (a rotation and a shift, found by a least-squares fit of its
  vertices, ``geometry.rigid_motion``: a collision proxy on an arm) carries them moved with it,
  shrunk by what the motion leaves unexplained. Such a body (or a static one) also carries the
  tangent planes of the shortcut between evaluations, moved with it: the frame's first
  evaluation tests a vertex that stayed near its plane against it, as the later ones do (with
  ``reuse``; at 100k vertices on a sphere it tests 1.3k vertices exactly instead of 3.6k). The
  memory also carries each pushed vertex's exit (point and wedge): the next frame takes that
  side again, without looking for others, where it leads outside and no exit can be more than
  the hysteresis nearer (none is nearer than the deepest body holding the vertex is deep), so a
  vertex trapped between two exits of about the same length does not flip between them. Where
  a body moved, those exits first move with it (moved as a whole: the exit and its planes with
  it, a crease of two such bodies where their moved planes meet), or else onto its surface as it
  is now (``_follow_bodies``). It carries the thickness offsets too: an offset rises or falls
  by at most ``OFFSET_STEP`` × the thickness a frame (``_follow_carried``), so cloth that
  touches or leaves a body goes out to its thickness or comes down without a pop (the push out
  of the body is never limited); and where each vertex ended: a vertex let go of after an exit
  (no evaluation of the frame pushes it) moves at most ``RELEASE_STEP`` cloth edges from where
  last frame's output and the simulation's move since put it, towards where the final pass puts
  it (``_ease_release``; the final pass runs again on the way), so cloth kept on a far side of a
  body goes over in a few frames when the smoothing lets go of it instead of jumping;
- a point is certified outside a body without a query when it lies beyond the body's extent
  along the normal of the triangle last found nearest its vertex or of a neighbour of it
  (``_beyond_support``: outside the body's convex hull): most exits offered on a convex part of
  a body, and in the final pass and its check most of the vertices pushed out there (at 100k
  vertices on a sphere, 2.5k queries of the final pass and 1.1k of the check a frame fewer). A
  vertex deep inside, which the grid answers without a triangle, keeps the one its push's exact
  search found, so that its exits are certified too (at 100k, 870 queries a frame fewer).

The cloth edges that cut a closed body after the final pass (``cutting_edges``: every edge near
a body, the smoothing's own cuts too) are lifted where they only cross a body's corner
(``_lift_cutting_edges``; in playback a vertex's lift changes by at most ``LIFT_RATE`` × the
thickness a frame, through the memory, so cloth sliding over a corner does not pop, or as fast
as the cloth moves over a body's sharp edge, ``LIFT_FOLLOW``) and counted in
``stats.edges_cutting``.

Painted weights are not used: a vertex inside the body is pushed whatever its smoothing weight.
"""


from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import numpy as np

from .body import Body, float32_bounds
from .exits import UnionExit, wedge
from .fields import RegionSmoother, ring_distance
from .geometry import rigid_motion
from .penetration import inside_mask, measure
from .triangles import _dot, _norm, _unit, component_labels, first_hit_numpy
from .topology import Topology

#: Points sampled on a cut edge for its deepest point (``CollisionResolver.cutting_edges``), and
#: the rounds of lifting cut edges out of the bodies after the final pass.
CUT_DEPTH_SAMPLES = 9
CUT_ROUNDS = 8
#: Triangles whose support (``CollisionResolver._support``) is computed in one product.
SUPPORT_CHUNK = 256
#: In playback, how far (× the thickness) a vertex's lift may change from last frame's. Measured on
#: the sheet settling on a cube (``bench_pipeline.py --motion``, thickness half an edge), jitter
#: with collision: ×1.008 cleanup-crumpling, ×0.974 smooth-all, ×1.093 smooth-big-folds, ×0.999
#: smooth-small-folds; lifting at once ×1.071, ×1.063, ×1.097, ×1.009; 0.25: ×1.002 for
#: smooth-small-folds. The cuts a lift still has to clear last a few frames (counted).
LIFT_RATE = 0.15
#: ... or, where the cut is at a sharp edge of its body, by up to this fraction of how far the
#: cloth moved there since last frame (before the lifts), if more: cloth sliding over a moving
#: body's edge needs a lift that changes as fast as it slides, and moving that fast hides the
#: change. Not at a round body's cuts: those are cloth caught in a crease between two bodies, and
#: following the arm there took a trapped vertex of a sleeve on a bending elbow (two capsules; a
#: scene outside the repository, measured once) 2.3 edges beyond its depth + thickness with
#: smooth-all, 1.98 at ``LIFT_RATE`` (``tests/test_overlap.py`` holds the sleeve's lifts to it).
#: Measured on the tablecloth on a sharp cube that slides and turns (``bench_pipeline.py
#: --motion``, thickness half an edge), cuts in the last 10 frames and jitter with collision,
#: without this (0) and with 1.0: cleanup-crumpling 219 ×0.988 / 4 ×0.996, smooth-all 177 ×0.960
#: / 3 ×0.971, smooth-big-folds 43 ×1.015 / 0 ×1.016, smooth-small-folds 1 / 0 ×0.973; the sheet
#: settling on a cube and the skirt: jitter within 0.004.
LIFT_FOLLOW = 1.0
#: Only cuts at most this deep (× the edge's length) are lifted: an edge across a body's corner.
CUT_LIFT_DEPTH = 0.5
#: At a round body's cut, a vertex pushed out during this frame's iterations is lifted no farther
#: than the thickness + this many cloth edges from its first exit: its exit lies within
#: ``EXIT_HYSTERESIS`` (1.5) edges of the nearest, so it ends within its depth + the thickness + 2
#: edges (issue 12's bound). On a sheet pulled through a bar (``scenes.two_bodies_sheet``, every
#: preset, from scratch and in playback) the lifts took such vertices 2.1-2.3 edges beyond; with
#: this 1.42-1.84, with 1 to 4 more edges cutting a frame (medians of 3-6); every figure of
#: ``bench_pipeline.py --motion`` and ``bench_collision.py --overlap`` the same. A sharp edge's
#: cuts are lifted as before (held to this too, the sheet settling on a cube kept 83 cuts in its
#: last 10 frames with smooth-big-folds instead of 2).
LIFT_REACH = 0.5
#: An edge whose push turns against its last lift in this many rounds in a row is left (counted).
CUT_FLIPS = 2
#: A cut this deep (× the thickness) is lifted clear by the whole thickness, a shallower one by
#: its share: the lift shrinks to nothing with its cut, so an edge grazing a corner from frame to
#: frame does not pop by the thickness (measured on a sheet settling on a cube: jitter ×1.08 →
#: ×0.98 for smooth-all, and fewer cuts, a full lift of a graze making new ones beside it) ...
CUT_CLEARANCE_DEPTH = 2.0
#: ... but by at least this share of the thickness: a graze thinner than the samples' spacing
#: (``CUT_DEPTH_SAMPLES``: depth 0) lifted by the margin alone stays cut round after round. On the
#: sheet settling on a cube (``bench_pipeline.py --motion``), cuts in the last 10 frames, without
#: it and with 0.1: cleanup-crumpling 77 / 7, smooth-all 91 / 34, smooth-big-folds 7 / 1,
#: smooth-small-folds 13 / 4, the jitter the same within 0.002.
CUT_MIN_CLEARANCE = 0.1
#: How much of the thickness a vertex's offset may gain or lose from one frame to the next in
#: playback (see ``_follow_carried``; on the skirt with smooth-big-folds, losing: jitter ×1.009 →
#: ×0.998; gaining too, with jitter with collision on the sheet settling on a cube and the
#: tablecloth on a sliding cube (``bench_pipeline.py --motion``): cleanup-crumpling 1.003 → 0.996
#: and 0.998 → 0.994, smooth-big-folds 1.065 → 1.048 and 1.016 → 1.004, smooth-small-folds
#: 0.988 → 0.974 on the cube; cuts in its last 10 frames 7 → 14, 34 → 21, 1 → 2 and 4 → 5).
OFFSET_STEP = 0.25
#: Final-pass rounds of the exit (each re-tested exactly) before the marching fallback.
FINAL_ROUNDS = 2
#: How much farther than the nearest exit a vertex may leave the union to keep the side it left
#: by before (this frame or the last) and its neighbours leave by, in cloth edge lengths.
EXIT_HYSTERESIS = 1.5
#: The same within a frame, for a vertex that has left by a side in an earlier evaluation (the
#: smoothing moves it between evaluations; the final pass keeps the bound).
FRAME_HYSTERESIS = 3.0
#: In playback, how far (in cloth edge lengths) a vertex let go of after an exit may move from
#: where last frame's output and the simulation's move put it (``_ease_release``). Measured with
#: ``bench_pipeline.py --motion``, jitter with collision on the sheet sliding over a proxy sphere,
#: without easing / 0.5 / 0.25 / 0.15: cleanup-crumpling 1.066 / 1.060 / 1.046 / 1.043, smooth-all
#: 1.016 / 1.014 / 1.006 / 1.004, smooth-big-folds 1.039 / 1.031 / 1.016 / 1.012,
#: smooth-small-folds 1.008 / 1.006 / 0.995 / 0.992; on the sheet settling on a cube, the edges
#: cutting it in the last 10 frames (cleanup-crumpling, smooth-all): 6, 15 / 6, 15 / 10, 19 / 11,
#: 93; every other jitter within 0.006. A tester's tablecloth corner kept on a table's side, then
#: let go of: a 53 mm jump in one frame (1.2 edges), 10 mm with 0.25.
RELEASE_STEP = 0.25
#: Cloth the simulation has outside the bodies, pushed out near a sharp edge, goes back along the
#: way the smoothing took it (``_back_to_simulation``) where its nearest surface point lies within
#: its depth + this many thicknesses of a sharp edge of its triangle (blended into the exits' choice
#: over the next thickness). A tester's two sheets draped over a box (1800 vertices,
#: smooth-big-folds, thickness half an edge; pushed onto the top, then dropped onto a side as they
#: slid over its edge), before / after: jitter ×1.087 / ×0.997 the simulation's, roughness ×1.46 /
#: ×0.80, vertex-frames popping over half an edge 814 / 73 (mirrored: ×1.123 / ×1.012, ×2.16 / ×1.02,
#: 906 / 70); on a solidified slab ×0.923 / ×0.937, 21 / 34; on the sheet settling on a cube
#: (``bench_pipeline.py --motion``) ×0.969 / ×1.004 (cuts in its last 10 frames 6 / 26), its other
#: presets and the sliding cube's the same or lower (Clean Up Crumpling ×0.986 / ×0.981, ×0.989 /
#: ×0.983). With 1: the box ×0.995, but 3 cuts on a settled frame of the drape over a box.
BACK_NEAR_SHARP = 2.0
#: How far (in cloth edge lengths) from its first exit of the frame a pushed vertex may go
#: during the rest of the frame's iterations (see ``_tether``).
TETHER_EDGES = 1.0
#: Cloth the smoothing dragged behind its exit's planes and through a closed body goes back to
#: its exit's side (``_through``); on a body with sharp edges only where the surface nearest to it
#: faces away from the exit by more than 120° (cos below this): the far side of a limb, not a
#: box's side past the edge it slid over (taken back on top, the sliding tablecloth of
#: ``bench_pipeline.py --motion`` cut its cube once in its last 10 frames). The sleeve in the armpit
#: (round capsules): the largest pop of Smooth Big Folds 5.48 → 3.35 edges; a tester's sleeve on a
#: thin arm it fell through: 8.32 → 7.06, the move beyond depth + thickness 4.08 → 2.36 edges.
FAR_SIDE_COS = -0.5
#: Rings around the held vertices that the offset smoothing's region may take in before it is
#: built again (``_offset_plan``; measured at 100k vertices: with 1 ring 30 builds in 48
#: evaluations, with 2 one in 8 frames), and the fall in held vertices from its building after
#: which it is built again (smaller: its region would cost more than the reach).
PLAN_RINGS = 2
PLAN_SHRINK = 4
#: Marching steps of the final fallback before leaving the bodies' common box, and the
#: bisection steps that bring a marched vertex back towards the surface.
MARCH_STEPS = 32
BISECT_STEPS = 12
#: Reuse of a known nearest triangle: at most this fraction of the body's diagonal.
REUSE_DIAGONAL_FRACTION = 0.05
#: How far the surface may depart from a vertex's kept tangent plane where the shortcut uses it,
#: × the thickness (or the cloth's edge, if longer): the plane is used only as far as the
#: triangles across its triangle's edges stay that near it (``Body.plane_reach``). On a coarse
#: body the plane of one facet lies above the next: a vertex pushed onto it went up to half the
#: thickness too far out, a little more or less from frame to frame as the cloth slid over the
#: facets (the proxy sphere of ``bench_pipeline.py --motion``, a 32 × 16 UV sphere).
PLANE_TOLERANCE = 0.1
#: Evaluations between full scans of the body's box; in between, only the vertices whose answers
#: were not known to hold ``ACTIVE_FRACTION`` of the near-surface distance further are looked at.
RESCAN_EVERY = 4
ACTIVE_FRACTION = 0.1
#: Rounds of the seeded exact test (the last one tests every vertex left), spreading steps per
#: round, and the batch size below which every vertex is simply tested.
COVER_ROUNDS = 2
SPREAD_STEPS = 3
COVER_MIN_BATCH = 64
#: Between the first and the last evaluation of a frame, fewer vertices than this left for a body's
#: exact test, or for exits, wait for the next evaluation, after at most this many evaluations in a
#: row that left some (see ``CollisionResolver._evaluate``).
DEFER_BATCH = 16
DEFER_EVALS = 1
#: About how many values ``_middle`` samples for its bounds (the cloth's median edge length).
MEDIAN_SAMPLE = 4096
#: Vertices near an open body that vote on which side of it the cloth is (``face_the_cloth``),
#: and how many times more of them must lie behind it than in front to turn it: cloth about as
#: much on either side (a tablecloth hanging in under a table top) keeps the body as it is, so
#: the vote does not turn it back and forth from frame to frame.
FACING_SAMPLE = 512
FACING_MAJORITY = 2
#: Cloth the simulation has closer to a body's surface than this share of the thickness, on either
#: side, rests on it (a solver leaves resting cloth a fraction of a millimetre into what it rests
#: on): in contact, not inside. It does not vote on an open body's side (a floor the cloth rested
#: 0.2-0.8 mm into was turned, and 1935 of its 1936 vertices went under it), the layer's
#: corrections are not held back there (``pipeline._held_share``: a bag's bottom 0.3 mm into the
#: floor rose 98 mm with smooth-big-folds, 36 mm without collision, then dropped 2 edges in a
#: frame), and near a sharp edge it does not go back to the simulation (``_back_to_simulation``:
#: its way back meets the body at once; cloth on stairs trailed its input 63-74 mm, then snapped
#: back, largest pop 2.66 → 2.37 edges). 0.1: the proxy sphere's jitter as before (within
#: 0.001), 0.5: smooth-all's 1.006 → 1.014 (tests/scenes.py ``sliding_sphere``); every other
#: scene within 0.006 either way.
CONTACT = 0.1
#: Seeds of the first round: maxima of a random priority within this many rings (1: about one
#: vertex in five on a quad grid; measured fewer queries and less time than 2 or 3).
SEED_RINGS = 1
#: The motion of a body that stood still since the last frame (see ``CollisionResolver._resume``).
_STILL = (np.eye(3), np.zeros(3), 0.0)


@dataclass(frozen=True)
class CollisionSettings:
    """Collision settings of one layer (lengths in scene units).

    ``thickness`` (o_b): distance kept from the surface by pushed vertices. ``every``: evaluate
    every n-th smoothing iteration. ``offset_iterations`` / ``offset_lambda``: smoothing of the
    offsets. ``final_margin``: how far outside the final pass puts a vertex. ``open_depth``: how
    far behind an open body's surface a vertex still counts as inside. ``reuse``: allow the
    tangent-plane and exit-wedge shortcuts between evaluations (the final pass never uses them)
    and the previous frame's exit sides; off, a frame's result does not depend on the frames
    before it.
    """

    thickness: float = 0.005
    every: int = 1
    offset_iterations: int = 4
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
    inside_before: int = 0  # vertices the simulation left inside a body (deeper than CONTACT)
    final_pushed: int = 0  # vertices the final pass moved
    max_depth_before: float = 0.0  # deepest penetration found before a push
    in_box_after: int = 0  # output vertices in a body's box, classified again after the final pass
    inside_after: int = 0  # of them, inside a body (measured on the output: 0)
    max_depth_after: float = 0.0  # deepest penetration of the output (measured: 0)
    kept_behind: int = 0  # vertices inside an open body's slab as simulated, come round its rim: left there (kept_behind)
    queries: int = 0  # points sent to a body query by the inside tests and exits (not the cut edges' tests)
    marched: int = 0  # vertices resolved by the marching fallback
    eased: int = 0  # vertices let go of after an exit, moved over gradually (playback, _ease_release)
    carried: int = 0  # vertices whose answer came from the previous frame (see CollisionMemory)
    edges_cutting: int = 0  # cloth edges through a body after the final pass (cutting_edges)
    ms: float = 0.0  # total time in the resolver
    ms_inside: float = 0.0  # inside tests (queries included)
    ms_offsets: float = 0.0  # offset smoothing
    ms_final: float = 0.0  # final pass
    ms_check: float = 0.0  # the classification of the output (inside_after, max_depth_after)
    bodies_turned: list = field(default_factory=list)  # open bodies taken the other way round (face_the_cloth)
    holes_closed: dict = field(default_factory=dict)  # body name -> its small holes closed by caps (Body.holes_closed)
    faces_turned: dict = field(default_factory=dict)  # body name -> its triangles wound against the rest, turned (Body.faces_turned)

    def as_dict(self) -> dict:
        return asdict(self)


class _BodyState:
    """Answers kept per cloth vertex for one body between evaluations (``anchor``, ``radius``,
    ``face``: last frame's, taken over as the state's own arrays; None: none yet)."""

    def __init__(self, n, anchor=None, radius=None, face=None):
        # exact answers: inside or not, holding within ``radius`` of ``anchor``
        self.anchor = np.zeros((n, 3), dtype=np.float32) if anchor is None else anchor
        self.radius = np.full(n, -1.0, dtype=np.float32) if radius is None else radius
        self.inside = np.zeros(n, dtype=bool)
        # the shortcut between evaluations: the tangent plane (point, outward normal) at the
        # nearest surface point found at ``plane_at``, and the nearest triangle. The plane's rows
        # are read only where ``has_plane`` (written with it): no need to clear them
        self.has_plane = np.zeros(n, dtype=bool)
        self.plane_q = np.empty((n, 3), dtype=np.float32)
        self.plane_n = np.empty((n, 3), dtype=np.float32)
        self.plane_at = np.empty((n, 3), dtype=np.float32)
        self.plane_r = np.empty(n, dtype=np.float32)  # the plane is used while within this of plane_at
        self.face = np.full(n, -1, dtype=np.int64) if face is None else face


@dataclass
class CollisionMemory:
    """A frame's answers for the next frame (see ``CollisionResolver``): the exact "outside"
    answers per body name, (its vertices, its triangles, anchors (V, 3) float32, radii (V,)
    float32, -1: none), ``exits``, the side each vertex pushed this frame left by: (pushed
    (V,) bool, exit points (V, 3), the normals g1, g2 (V, 3) of the one or two surfaces there;
    the rows of vertices not pushed are undefined), None: none, ``offsets`` (V, 3) float32, the
    thickness offsets the frame ended with (None: none), ``lifts``, how far the final pass's
    lifting of cut edges moved each vertex (V, 3) float32, None: not run, ``unlifted``, the
    positions they were added to (V, 3) float32, ``lifted_at_corner``, the vertices lifted for a
    cut at a body's sharp edge (V,) bool, ``faces``, per body name the triangle found nearest each
    vertex (V,) int64, -1: none (the cut edges' certificates, see ``_end_balls``, and the support
    planes', ``_beyond_support``; taken over with ``reuse`` only), and ``supports``, per
    body name (its vertices, its triangles, the extents ``_support`` found per triangle, NaN: not
    asked), taken over by a frame whose body has the same vertices and triangles, and ``plan``,
    the offset smoothing's region (topology, offset iterations, its set S (V,) bool, the held
    vertices it was built for, its ``RegionSmoother``; None: none), taken over by a frame on the
    same topology, and ``planes``, per body name the tangent planes of the shortcut between
    evaluations (has (V,) bool, points, normals, where found (V, 3) float32, radii (V,)
    float32), taken over by a frame whose body kept its shape (see ``_resume``), and
    ``released``, (the output (V, 3) float32, the cloth as simulated, the vertices eased (V,)
    bool; see ``_ease_release``), None: not known."""

    bodies: dict
    exits: tuple | None = None
    planes: dict | None = None
    offsets: np.ndarray | None = None
    lifts: np.ndarray | None = None
    unlifted: np.ndarray | None = None
    lifted_at_corner: np.ndarray | None = None
    faces: dict | None = None
    supports: dict | None = None
    plan: tuple | None = None
    released: tuple | None = None


class CollisionResolver:
    """Collision stage of one layer and one frame; see the module docstring."""

    def __init__(self, topo: Topology, bodies, settings: CollisionSettings | None = None,
                 memory: CollisionMemory | None = None, steps: int | None = None, pinned=None, simulated=None,
                 left=None):
        self.topo = topo
        self._simulated = None if simulated is None else np.asarray(simulated, dtype=np.float32).reshape(-1, 3)
        self._sim_inside = self._sim_depth = None
        self._free = None if pinned is None else np.float32(1.0) - np.clip(np.asarray(pinned, np.float32), 0.0, 1.0)
        self._left = np.asarray(left, dtype=bool) if left is not None and np.any(left) else None
        #: The smoothing steps that will call on_iteration (None: unknown): only the last
        #: evaluation's query answers are kept for the final pass (see _evaluate).
        self._steps = steps
        self.settings = s = settings if settings is not None else CollisionSettings()
        if not s.reuse:
            # nothing from the frame before, not even its exact answers: they decide which
            # vertices a query batch holds, and a batch of a few waits for the next evaluation
            # (DEFER_BATCH), so a chunk of a farm bake gave other positions than the whole shot
            memory = None
        if isinstance(bodies, Body):
            bodies = [bodies]
        self.bodies = [b for b in (bodies or []) if not b.empty]
        n = topo.n_verts
        kept = ([(None, 0)] * len(self.bodies) if simulated is None else
                kept_behind(topo, self.bodies, simulated, s.open_depth))
        behind = [(b.from_behind(), back) for b, (back, _) in zip(self.bodies, kept) if back is not None]
        self.stats = CollisionStats(bodies=len(self.bodies), kept_behind=sum(count for _, count in kept))
        #: Per body, the vertices not tested against it (None: none): an open body leaves the
        #: cloth that meets it from behind (kept_behind) to its ``from_behind`` body, which tests
        #: those alone, so that the smoothing takes no cloth through it either way.
        self.bodies += [b for b, _ in behind]
        self._exempt = [back for back, _ in kept] + [~back for _, back in behind]
        #: Per body: its motion since last frame (see _resume; None: not known) and its state.
        motions, self._states = [], []
        for body in self.bodies:
            motion, anchor, radius = self._resume(body, memory.bodies.get(body.name)) if memory is not None else (None,) * 3
            face = (memory.faces or {}).get(body.name) if memory is not None and s.reuse else None
            if face is not None and len(face) == n and face.max(initial=-1) < body.n_tris:
                # any triangle's normal serves (_beyond, _beyond_support); the inside tests renew
                # them. Not without reuse: which vertices the support planes certify would
                # depend on the frame before (the answers would not, the order of the tests would)
                face = np.array(face, dtype=np.int64)  # the memory's is only read
            else:
                face = None
            motions.append(motion)
            self._states.append(_BodyState(n, anchor, radius, face))
        self._reuse_radius = [min(b.mean_edge, REUSE_DIAGONAL_FRACTION * b.diag) for b in self.bodies]
        #: How far from where its exit was chosen a vertex is pushed into its wedge without a query.
        self._wedge_radius = min(self._reuse_radius, default=0.0)
        self._active_radius = [ACTIVE_FRACTION * (b.near_limit if b.closed else s.open_depth) for b in self.bodies]
        self._active = [None] * len(self.bodies)
        self._waited = 0  # evaluations in a row that left some vertices for the next (see DEFER_BATCH)
        #: How far outside its box a vertex can count as inside: open bodies reach open_depth.
        self._grow = [0.0 if b.closed else float(s.open_depth) for b in self.bodies]
        self._offset_idx = np.zeros(0, dtype=np.int64)  # the offsets added by the last evaluation
        self._last_idx = np.zeros(0, dtype=np.int64)  # the vertices it pushed
        self._offset_val = np.zeros((0, 3), dtype=np.float32)
        #: in playback, last frame's offsets (V, 3; None: none) and the vertices that have one
        self._carried = None
        #: Vertices pushed by any evaluation, by the last evaluation, by the final pass.
        self.pushed = np.zeros(n, dtype=bool)
        self.last_pushed = np.zeros(n, dtype=bool)
        self.final_pushed = np.zeros(n, dtype=bool)
        #: Offset of the last evaluation / thickness, in [0, 1] (1 where pushed): a weight to show.
        self.collision_weight = np.zeros(n, dtype=np.float32)
        self._plan = None  # the region of the offset smoothing (see _offset_plan)
        self._plan_held = None
        self._plan_built = 0  # how many held vertices it was built for
        self._loc = np.full(n + 1, -1, dtype=np.int64)  # slot n: the padding of padded_nbrs
        self._priority = _priority(n)
        #: Smallest distance from the surface a push leaves: twice the bodies' "on the surface"
        #: distance (8 float32 steps of their coordinates), so pushed vertices test as outside.
        self._margin = max([2.0 * b.eps for b in self.bodies], default=1e-12)
        self._exits = UnionExit(self.bodies, self._grow, s.open_depth, 0.5 * max(s.final_margin, self._margin),
                                self.stats, topo.padded_nbrs, beyond=self._beyond_support, exempt=self._exempt)
        self._edge = None  # the cloth's median edge length (see _measure_edge)
        self._supports = [np.full(b.n_tris, np.nan) for b in self.bodies]  # see _support
        #: How far the final pass's lifts moved each vertex (V, 3), this frame's and last frame's.
        self._lifts = self._unlifted = None  # and the positions they were added to
        #: the vertices this frame's lifts moved for a cut at a sharp edge of its body
        self._lifted_at_corner = np.zeros(n, dtype=bool)
        self._lifts_mem = self._unlifted_mem = self._corner_mem = None
        self._lifted_mem = None  # the vertices last frame's lifts moved
        #: Each vertex's exit this frame (has one, point, normals g1, g2; where the vertex was), and
        #: last frame's (from the memory; None: none): the side it keeps while it stays trapped.
        #: Only the rows of vertices with an exit are read (written with it): not cleared.
        self._side = (np.zeros(n, dtype=bool), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))
        self._side_at = np.empty((n, 3))
        #: The vertices whose exit this frame went back along the way the smoothing took them.
        self._back_rows = np.zeros(n, dtype=bool)
        #: The vertices with an exit this frame (those of _side[0]), their first exit's point and
        #: outward direction, in the order they got it (see _tether).
        self._first = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        self._side_mem = None
        #: (the output, the cloth as simulated, the vertices it kept from jumping off an exit
        #: (V,) bool) of this frame after ``final``, and last frame's (see _ease_release).
        self._released = None
        self._release_mem = None
        if memory is not None:
            if s.reuse and memory.planes is not None:
                for body, st, motion in zip(self.bodies, self._states, motions):
                    entry = memory.planes.get(body.name)
                    if entry is None or len(entry[0]) != n or not self._kept_shape(motion):
                        continue
                    rows = entry[0].nonzero()[0]  # only rows with a plane are written (and read)
                    rot, shift = motion[0].T.astype(np.float32), motion[1].astype(np.float32)
                    st.has_plane[rows] = True
                    q, nrm, at = (a.take(rows, axis=0) for a in entry[1:4])
                    if motion is not _STILL:
                        q, nrm, at = q @ rot + shift, nrm @ rot, at @ rot + shift
                    st.plane_q[rows], st.plane_n[rows], st.plane_at[rows] = q, nrm, at
                    st.plane_r[rows] = entry[4][rows]
            if s.reuse and memory.exits is not None and len(memory.exits[0]) == n:
                self._side_mem = memory.exits  # only read: shared with the memory, not copied
                if any(m is not _STILL for m in motions) or len(memory.bodies) != len(self.bodies):
                    self._side_mem = self._follow_bodies(memory.exits, motions)
            if s.reuse:  # playback: the offsets move from last frame's (none: 0, see _follow_carried)
                field = memory.offsets if memory.offsets is not None and memory.offsets.shape == (n, 3) else None
                rows = _nonzero_rows(field) if field is not None else np.zeros(0, dtype=np.int64)
                self._carried = (field if rows.size else None, rows)
            if s.reuse and memory.released is not None and len(memory.released[0]) == n:
                self._release_mem = memory.released
            if s.reuse and memory.lifts is not None and len(memory.lifts) == n:
                self._lifts_mem = memory.lifts
                self._lifted_mem = _nonzero_rows(memory.lifts)
                if (memory.unlifted is not None and memory.unlifted.shape == (n, 3)
                        and memory.lifted_at_corner is not None and memory.lifted_at_corner.shape == (n,)):
                    self._unlifted_mem, self._corner_mem = memory.unlifted, memory.lifted_at_corner
            for bi, body in enumerate(self.bodies):
                entry = (memory.supports or {}).get(body.name)
                if entry is not None and _same_mesh(entry[0], entry[1], body):
                    self._supports[bi] = entry[2]  # the same body: its extents hold (filled further, shared)
            plan = memory.plan
            if plan is not None and plan[0] is topo and plan[1] == int(s.offset_iterations):
                self._plan_held, self._plan_built, self._plan = plan[2:]  # only read: a new plan replaces them

    # -- public -------------------------------------------------------------------------------

    def memory(self) -> CollisionMemory:
        """This frame's exact "outside" answers, to pass to the next frame's resolver (after
        :meth:`final`: the memory shares the resolver's arrays, which it no longer changes, and
        the next frame's resolver only reads them)."""
        return CollisionMemory({body.name: (body.verts, body.tris, st.anchor,
                                            np.where(st.inside, np.float32(-1.0), st.radius))
                                for body, st in zip(self.bodies, self._states)},
                               self._kept_sides(), offsets=self._offset_field(), lifts=self._lifts,
                               unlifted=self._unlifted,
                               lifted_at_corner=self._lifted_at_corner,
                               faces={body.name: st.face for body, st in zip(self.bodies, self._states)},
                               supports={body.name: (body.verts, body.tris, sup)
                                         for body, sup in zip(self.bodies, self._supports)},
                               plan=None if self._plan is None else (self.topo, int(self.settings.offset_iterations),
                                                                     self._plan_held, self._plan_built, self._plan),
                               planes={body.name: (st.has_plane, st.plane_q, st.plane_n, st.plane_at, st.plane_r)
                                       for body, st in zip(self.bodies, self._states)},
                               released=self._released)

    def _kept_sides(self):
        """This frame's exits for the next (``_side``), with the plane of the nearest surface where a
        vertex went back along the way the smoothing took it (``_back_rows``), not the plane across
        that way: the next frame's choice met that as a wall across the body and took cloth on a
        thin slab out of its underside (a tester's sheet on a solidified plane: a dip of 1.2 edges)."""
        rows = self._back_rows.nonzero()[0]
        if rows.size == 0:
            return self._side
        has, y, g1, g2 = self._side
        g1, g2 = g1.copy(), g2.copy()
        best = np.full(rows.size, np.inf)
        for body in self.bodies:
            if body.closed:
                face, _, dist, normal = body.nearest(y[rows])
                near = ((face >= 0) & (dist < best)).nonzero()[0]
                best[near] = dist[near]
                g1[rows[near]] = g2[rows[near]] = normal[near]
        return has, y, g1, g2

    def _offset_field(self):
        if self._offset_idx.size == 0:
            return None
        field = np.zeros((self.topo.n_verts, 3), dtype=np.float32)
        field[self._offset_idx] = self._offset_val
        return field

    def _resume(self, body, entry):
        """Take over the previous frame's answers for ``body``, moved with it where it moved as a
        whole and shrunk by how far it moved otherwise. Returns the body's motion since: (R, t,
        tau), the rotation and shift that map last frame's body onto this one's within tau
        (``_STILL``: it did not move), or None (another body, or none last frame), and the
        answers' anchors and radii (new arrays; None, None: none).

        The body has the same triangles and every vertex moved at most ``delta``, so every point
        of its surface moved at most ``delta`` (a triangle's points move by blends of its corners'
        moves), continuously: a point farther than r from last frame's surface is farther than
        r - delta from every surface in between, so its side has not changed and it lies at
        least r - delta from this one. Where a rigid motion T (``geometry.rigid_motion``) leaves every
        vertex within tau < delta of where it is now, the surface is within tau of T(last
        frame's), and T keeps distances and sides: an answer at anchor a holds within r - tau of
        T(a) (a collision proxy turning with an arm keeps its answers about the sleeve on it).
        """
        if entry is None:
            return None, None, None
        verts, tris, anchor, radius = entry
        if (anchor.shape[0] != self.topo.n_verts or verts.shape != body.verts.shape
                or not (tris is body.tris or np.array_equal(tris, body.tris))):
            return None, None, None
        delta = 0.0 if verts is body.verts else float(_norm(verts - body.verts).max(initial=0.0))
        motion = _STILL if delta == 0.0 else rigid_motion(verts, body.verts)
        if motion is not None and 0.0 < motion[2] < delta:
            rot, shift, tau = motion
            anchor = (anchor.astype(np.float64) @ rot.T + shift).astype(np.float32)
            delta = tau + float(np.finfo(np.float32).eps) * float(np.abs(anchor).max(initial=0.0))  # its rounding
        else:
            anchor = np.array(anchor, dtype=np.float32)  # the memory's is only read
            if delta > 0.0:
                motion = (np.eye(3), np.zeros(3), delta)  # not rigid: every point of it moved at most delta
        shrunk = radius - np.float32(delta * (1 + 1e-6) + body.eps)
        radius = np.where((radius > 0) & (shrunk > 0), shrunk, np.float32(-1.0)).astype(np.float32, copy=False)
        self.stats.carried += int(np.count_nonzero(radius > 0))
        return motion, anchor, radius

    def _kept_shape(self, motion):
        """Whether a body's motion since last frame (``_resume``) kept its shape: it stood still or
        moved as a whole, within the margin pushes leave (not: another body, or it deformed)."""
        return motion is not None and motion[2] <= self._margin

    def _follow_bodies(self, side, motions):
        """Last frame's exits where the bodies have moved since (new arrays). An exit on the
        surface of a body that stood still or moved as a whole (``motions``, see ``_resume``; on
        it: within a few margins of it, moved with it) moves with it, its planes turned with it;
        an exit on two such bodies (a crease) goes to where its two moved planes meet, each
        plane turned with the body its normal matches. Any other exit goes onto the nearest
        surface now (of the point moved with each body that moved as a whole), its wedge that
        surface's tangent plane (the side is kept; a point and planes left where the body was
        would hold the cloth in the air there)."""
        has, y, g1, g2 = (a.copy() for a in side)
        v = has.nonzero()[0]
        if v.size == 0 or not self.bodies:
            has[:] = False
            return has, y, g1, g2
        y0, h1, h2 = y[v], g1[v], g2[v]
        near = 8.0 * max(self.settings.final_margin, self._margin)
        per_body = []  # (the exits moved with the body, on it, its rotation, nearest point, distance, normal)
        for body, motion in zip(self.bodies, motions):
            whole = self._kept_shape(motion)
            rot = motion[0] if whole else np.eye(3)
            z = y0 @ rot.T + motion[1] if whole else y0
            face, q, d, normal = body.nearest(z)
            self.stats.queries += v.size
            d = np.where(face >= 0, d, np.inf)
            per_body.append((z, whole & (d <= near + (motion[2] if whole else 0.0)), rot, q, d, normal))
        count = np.sum([b[1] for b in per_body], axis=0)
        done = count == 1
        for z, at, rot, *_ in per_body:
            one = (at & done).nonzero()[0]
            y[v[one]], g1[v[one]], g2[v[one]] = z[one], h1[one] @ rot.T, h2[one] @ rot.T
        for a in range(len(per_body)):
            for b in range(a + 1, len(per_body)):
                two = (per_body[a][1] & per_body[b][1] & ~done).nonzero()[0]
                if two.size:
                    done[two] = True
                    self._follow_crease(v[two], (y, g1, g2), h1[two], h2[two],
                                        [(o[0][two], o[2], o[5][two]) for o in (per_body[a], per_body[b])])
        rest = (~done).nonzero()[0]
        dist = np.stack([b[4][rest] for b in per_body])
        best = np.argmin(dist, axis=0)
        for k, (_, _, _, q, _, normal) in enumerate(per_body):
            rows = rest[best == k]
            y[v[rows]] = q[rows] + self._margin * normal[rows]
            g1[v[rows]] = g2[v[rows]] = normal[rows]
        has[v[rest[~np.isfinite(dist.min(axis=0, initial=np.inf))]]] = False
        return has, y, g1, g2

    @staticmethod
    def _follow_crease(rows, side, h1, h2, moved):
        """Crease exits of ``rows`` on two bodies, ``moved``: per body (the exit moved with it, its
        rotation, its normal there): each of the planes h1, h2 turns with the body whose normal it
        matches, and the exit goes to the nearest point of the line where they meet (planes too
        near parallel: the first body's plane alone)."""
        y, g1, g2 = side
        (pa, ra, na), (pb, rb, nb) = moved
        a1, b1, a2, b2 = h1 @ ra.T, h1 @ rb.T, h2 @ ra.T, h2 @ rb.T
        swap = (_dot(b1, nb) + _dot(a2, na) > _dot(a1, na) + _dot(b2, nb))[:, None]
        n1, q1 = np.where(swap, b1, a1), np.where(swap, pb, pa)
        n2, q2 = np.where(swap, a2, b2), np.where(swap, pa, pb)
        k = _dot(n1, n2)
        det = 1.0 - k * k
        ok = det > 1e-6
        m = 0.5 * (q1 + q2)
        d1, d2 = _dot(m - q1, n1), _dot(m - q2, n2)
        det = np.where(ok, det, 1.0)
        l1, l2 = (d1 - k * d2) / det, (d2 - k * d1) / det
        meet = m - l1[:, None] * n1 - l2[:, None] * n2
        y[rows] = np.where(ok[:, None], meet, pa)
        g1[rows] = np.where(ok[:, None], n1, a1)
        g2[rows] = np.where(ok[:, None], n2, a1)

    def on_iteration(self, k: int, x: np.ndarray) -> None:
        """Smoothing hook: ``x`` is the (3, V) float32 positions after iteration ``k``, changed in place."""
        if not self.bodies or (int(k) + 1) % self.settings.every:
            return
        t0 = time.perf_counter()
        self._measure_edge(x.T)
        self._evaluate(x, self._steps is None or int(k) + self.settings.every >= self._steps)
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
        self._measure_edge(out)
        self._final(out)
        eased = self._ease_release(out)
        self.stats.eased = int(np.count_nonzero(eased))
        if eased.any():  # the guarantee on the way over too
            self._final(out, eased.nonzero()[0])
        before = out.copy()
        lifted, cut = self._lift_cutting_edges(out)
        if self._lifts_mem is not None:
            lifted, cut = self._follow_lifts(out, before, cut, lifted)
        self._lifts, self._unlifted = out - before, before
        if lifted.size and self._final(out, lifted):  # the guarantee again, on the lifted vertices
            cut = self.cutting_edges(out)
        self.stats.edges_cutting = int(cut.size)
        t1 = time.perf_counter()
        after = measure(out, self.bodies, self.settings.open_depth, exempt=self._exempt, beyond=self._outside_hull)
        t2 = time.perf_counter()
        st = self.stats
        st.in_box_after, st.inside_after, st.max_depth_after = after.checked, after.inside, after.max_depth
        st.ms_final += (t1 - t0) * 1e3
        st.ms_check += (t2 - t1) * 1e3
        st.ms += (t2 - t0) * 1e3
        self.stats.pushed = int(np.count_nonzero(self.pushed | self.final_pushed))
        if self._simulated is not None:
            self.stats.inside_before = int(np.count_nonzero(self.simulated_depth() > CONTACT * self.settings.thickness))
        if self._simulated is not None and self.settings.reuse:  # copies: the caller owns both arrays
            self._released = (out.copy(), self._simulated.copy(), eased)
        return out

    def _ease_release(self, out):
        """In playback, a vertex that left by an exit last frame (or was eased then) and that no
        evaluation pushed this frame moves at most ``RELEASE_STEP`` cloth edges from where last
        frame's output and the simulation's move since put it, towards ``out`` (after the final
        pass: where the smoothing puts it, pushed out of any body): cloth the smoothing lets go of
        after keeping it on a far side of a body (a tablecloth's corner kept on a table's side
        while the simulation slid it onto the top) goes over in a few frames instead of jumping.
        Eased towards the smoothing's point before the final pass, a vertex whose point lay inside
        the table was pushed out, eased, pushed out again and drifted 5 cm off its side. The
        caller runs the final pass again on the vertices moved (returned, (V,) bool)."""
        n = self.topo.n_verts
        eased = np.zeros(n, dtype=bool)
        mem = self._release_mem
        if mem is None or self._side_mem is None or self._simulated is None or self._edge is None:
            return eased
        rows = ((self._side_mem[0] | mem[2]) & ~self.pushed).nonzero()[0]
        if rows.size == 0:
            return eased
        anchor = mem[0][rows].astype(np.float64) + (self._simulated[rows].astype(np.float64) - mem[1][rows])
        d = out[rows].astype(np.float64) - anchor
        far = _norm(d)
        step = RELEASE_STEP * self._edge
        k = (far > step).nonzero()[0]
        if k.size:
            out[rows[k]] = (anchor[k] + d[k] * (step / far[k])[:, None]).astype(np.float32)
            eased[rows[k]] = True
        return eased

    def _follow_lifts(self, out, before, cut, lifted):
        """In playback, each vertex's lift (``out - before``) moves at most ``LIFT_RATE`` × the
        thickness away from last frame's (or, where this frame or the last lifted it for a cut at a
        sharp edge, ``LIFT_FOLLOW`` × how far ``before`` moved there since last frame, if more), so
        an edge that starts or stops cutting a corner does not pop still cloth by the whole lift in
        one frame; its cut is counted meanwhile. Only the vertices lifted on this frame (``lifted``)
        or the last can move. Returns (the lifted vertices, the edges still cutting)."""
        rows = np.zeros(self.topo.n_verts, dtype=bool)
        rows[lifted] = True
        rows[self._lifted_mem] = True
        rows = rows.nonzero()[0]  # every other vertex has no lift now and had none: it stays
        o, b = out[rows], before[rows]
        prev = self._lifts_mem[rows].astype(np.float64)
        step = (o.astype(np.float64) - b) - prev
        rate = LIFT_RATE * max(self.settings.thickness, self._margin)
        if self._unlifted_mem is not None:  # following the cloth over a sharp edge only (see _lift_cutting_edges)
            follow = LIFT_FOLLOW * _norm(b - self._unlifted_mem[rows].astype(np.float64))
            corner = self._lifted_at_corner[rows] | self._corner_mem[rows]  # now or last frame
            rate = np.maximum(rate, np.where(corner, follow, 0.0))
        step *= np.minimum(1.0, rate / np.maximum(_norm(step), 1e-300))[:, None]
        limited = (b + prev + step).astype(np.float32)
        changed = (limited != o).any(axis=1).nonzero()[0]
        o[changed] = limited[changed]
        out[rows[changed]] = limited[changed]
        lifted = rows[(o != b).any(axis=1)]
        self.final_pushed[lifted] = True
        if changed.size == 0:
            return lifted, cut
        mark = np.zeros(self.topo.n_verts, dtype=bool)
        mark[rows[changed]] = True
        u, v = self.topo.edge_columns
        again = (mark.take(u) | mark.take(v)).nonzero()[0]  # the other edges kept their ends
        e = self.topo.edges
        cut = np.union1d(cut[~(mark[e[cut, 0]] | mark[e[cut, 1]])], self.cutting_edges(out, again))
        return lifted, cut

    def _lift_cutting_edges(self, out):
        """Cloth edges through a body (over a sharp body edge: a segment across the corner, both
        ends outside) are lifted: both ends move out along the push direction of the deepest
        inside point found on the edge, by its depth + a clearance, the thickness × depth /
        (``CUT_CLEARANCE_DEPTH`` × thickness) up to the thickness, at least ``CUT_MIN_CLEARANCE`` ×
        the thickness, so the segment clears the surface there; ``CUT_ROUNDS`` rounds (each traces
        again only the edges at vertices the round before lifted), no vertex lifted further in all
        than the thickness + ``CUT_LIFT_DEPTH`` × the edge's length, nor, at a round body, farther
        than the thickness + ``LIFT_REACH`` edges from its first exit of the frame (a pushed
        vertex). Cuts deeper than that (an edge through a body, e.g. cloth trapped between two;
        lengths count at most twice the median edge) are left: they are counted, not lifted; so
        is an edge whose push turned against its lift of the round before in ``CUT_FLIPS`` rounds
        in a row (caught between two surfaces, it went back and forth in every round: a
        stretched edge in the sleeve's crease). Returns (the lifted vertices, the edges still
        cutting)."""
        margin = max(self.settings.final_margin, self._margin)
        clearance = max(self.settings.thickness, margin)
        full_at = max(CUT_CLEARANCE_DEPTH * self.settings.thickness, 1e-12)
        total = np.zeros(self.topo.n_verts)  # how far each vertex has been lifted
        e = self.topo.edges
        typical = self._edge  # the cloth's median edge length
        edges = None  # the first round looks at every edge near a body
        cutting = np.zeros(len(e), dtype=bool)
        anchor = np.full((self.topo.n_verts, 3), np.nan)  # each pushed vertex's first exit (NaN: none)
        anchor[self._first[0]] = self._first[1]
        reach = clearance + LIFT_REACH * typical
        last_ids, last_dir, last_flips = np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        for rnd in range(CUT_ROUNDS + 1):
            last = rnd == CUT_ROUNDS
            cut, q, n, depth, sharp = self._cuts(out, edges, need_nearest=not last)
            cutting[slice(None) if edges is None else edges] = False
            cutting[cut] = True
            if last or cut.size == 0:
                break
            # an edge much longer than usual was stretched across a body (its ends pushed out on two
            # sides): lifting cannot mend it
            length = np.minimum(_norm(out[e[cut, 1]] - out[e[cut, 0]]), 2.0 * typical)
            corner = depth <= CUT_LIFT_DEPTH * length  # deeper: an edge through a body, not across its corner
            flips = np.zeros(cut.size, dtype=np.int64)  # rounds in a row its push turned against its last lift
            if last_ids.size:
                at = np.minimum(np.searchsorted(last_ids, cut), last_ids.size - 1)
                back = (last_ids[at] == cut) & (_dot(n, last_dir[at]) < 0)
                flips[back] = last_flips[at[back]] + 1
                corner &= flips < CUT_FLIPS  # back and forth: caught between two surfaces
            cut, n, depth, length, flips, sharp = (a[corner] for a in (cut, n, depth, length, flips, sharp))
            # only where both lifted ends land outside every body, within each vertex's allowance
            clear = np.maximum(clearance * np.minimum(1.0, depth / full_at), max(margin, CUT_MIN_CLEARANCE * clearance))
            lift = (depth + clear)[:, None] * n
            ends = [(out[e[cut, k]].astype(np.float64) + lift).astype(np.float32) for k in (0, 1)]
            cap = clearance + CUT_LIFT_DEPTH * length
            ok = (total[e[cut, 0]] + depth + clear <= cap) & (total[e[cut, 1]] + depth + clear <= cap)
            for k in (0, 1):  # at a round body, a vertex pushed this frame stays near its first exit
                ok &= sharp | ~(_norm(ends[k] - anchor[e[cut, k]]) > reach)
            within = ok.nonzero()[0]  # only these ends are tested
            blocked = self._exits.inside_any(np.concatenate([ends[0][within], ends[1][within]]).astype(np.float64),
                                             vertices=np.concatenate([e[cut[within], 0], e[cut[within], 1]]))
            ok[within] = ~blocked[:within.size] & ~blocked[within.size:]
            if not ok.any():
                break
            last_ids, last_dir, last_flips = cut[ok], n[ok], flips[ok]  # the lifted edges, sorted as cut is
            v = np.concatenate([e[cut[ok], 0], e[cut[ok], 1]])
            y = np.concatenate([ends[0][ok], ends[1][ok]])
            order = np.argsort(np.concatenate([depth[ok], depth[ok]]))  # a vertex of several cut edges: the largest lift
            out[v[order]] = y[order]
            this_round = np.zeros_like(total)
            np.maximum.at(this_round, v, np.concatenate([depth[ok] + clear[ok]] * 2))
            total += this_round
            self.final_pushed[v] = True
            self._lifted_at_corner[v] |= np.concatenate([sharp[ok], sharp[ok]])
            mark = this_round > 0
            edges = (mark[e[:, 0]] | mark[e[:, 1]]).nonzero()[0]
        return (total > 0).nonzero()[0], cutting.nonzero()[0]

    def _beyond(self, bi, a, b, face):
        """Whether both ends of each segment a-b (E, 3) lie farther than the body's ``eps`` beyond
        its extent (``_support``) along the normal of triangle ``face[0]`` or ``face[1]`` (2, E)
        (-1: none): then the segment is clear of the body (nearly always, near a convex part of
        the surface, where that extent is the triangle's own plane)."""
        body = self.bodies[bi]
        out = np.zeros(len(a), dtype=bool)
        for f in face:
            k = ((f >= 0) & ~out).nonzero()[0]
            if k.size == 0:
                continue
            n = body.face_normals[f[k]]
            top = self._support(bi, f[k]) + body.eps
            out[k] = (_dot(a[k], n) > top) & (_dot(b[k], n) > top)
        return out

    def _beyond_support(self, bi, vertices, pts, clearance=None, faces=None):
        """Points (N, 3) that lie beyond closed body ``bi``'s extent (``_support``) along the normal
        of the triangle last found nearest their cloth ``vertices`` (or of ``faces`` (N,), -1:
        none) or of one of its three neighbours, by more than ``clearance`` (None: the exits'
        ``close`` distance): outside the body's convex hull, so outside it and that far from it
        (an exit on a convex part of the surface nearly always is, and so is a vertex pushed out
        there), without a query."""
        body = self.bodies[bi]
        out = np.zeros(len(pts), dtype=bool)
        if not body.closed:
            return out
        f = self._states[bi].face[vertices] if faces is None else faces
        k = (f >= 0).nonzero()[0]
        if k.size == 0:
            return out
        faces, pk = body.face_ring.take(f[k], axis=0), pts.take(k, axis=0)  # (K, 4): its own and its neighbours
        lift = np.einsum("kj,kfj->kf", pk, body.face_normals.take(faces, axis=0)) - self._support(bi, faces.ravel()).reshape(faces.shape)
        highest = np.maximum(np.maximum(lift[:, 0], lift[:, 1]), np.maximum(lift[:, 2], lift[:, 3]))  # 20x max(axis=1)
        out[k] = highest > body.eps + (self._exits.close if clearance is None else clearance)
        return out

    def _outside_hull(self, bi, vertices, pts, faces):
        """``penetration.measure``'s ``beyond``: ``_beyond_support`` with no clearance."""
        return self._beyond_support(bi, vertices, pts, 0.0, faces)

    def _support(self, bi, faces):
        """The largest ``n · v`` over body ``bi``'s vertices for the normals ``n`` of ``faces``: the
        body lies within the convex hull of its vertices, so on the inner side of the plane
        ``n · x = support`` (kept per face for the resolver)."""
        body, known = self.bodies[bi], self._supports[bi]
        got = known.take(faces)
        miss = np.isnan(got)
        if not miss.any():
            return got
        todo = np.unique(faces[miss])
        for s in range(0, todo.size, SUPPORT_CHUNK):
            f = todo[s:s + SUPPORT_CHUNK]
            known[f] = (body.face_normals[f] @ body.verts.T).max(axis=1)
        return known.take(faces)

    def inside(self, positions) -> np.ndarray:
        """(V,) bool: the vertices at ``positions`` (V, 3) inside a body, exactly (``measure``; a
        vertex kept behind an open body, ``kept_behind``, is not tested against it)."""
        return self._depths(positions)[0]

    def _depths(self, positions):
        """``inside``, and each vertex's depth (0 outside)."""
        t0 = time.perf_counter()
        inside, found, depth = inside_mask(positions, self.bodies, self.settings.open_depth, exempt=self._exempt,
                                           beyond=self._outside_hull)
        self.stats.queries += found.queried
        ms = (time.perf_counter() - t0) * 1e3
        self.stats.ms_inside += ms
        self.stats.ms += ms
        return inside, depth

    def cutting_edges(self, positions, edges=None) -> np.ndarray:
        """Cloth edges (indices into ``topo.edges``, among ``edges``; None: all) that pass through a
        closed body at ``positions``: an end inside, or the segment crossing the surface (both ends
        outside: it goes in, so it comes out again). Each end is outside within the ball of an exact
        "outside" answer (kept from the inside tests, else tested); an edge two balls cover is clear,
        the part of the others between the balls is cast as a ray against the body's triangles
        (the query's ``first_hit``)."""
        return self._cuts(positions, edges)[0]

    def _cuts(self, positions, edges=None, need_nearest=False):
        """(cut edges among ``edges`` (None: all), the deepest inside point's nearest surface point,
        push direction and depth, and whether that point's nearest triangle has a sharp edge) per
        cut edge (see ``cutting_edges``)."""
        p = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        if edges is None:
            ids, codes = self._edges_near_bodies(np.ascontiguousarray(p.T))
        else:
            ids, codes = np.asarray(edges, dtype=np.int64), None
        eu, ev = (c.take(ids) for c in self.topo.edge_columns)
        if codes is None:  # a few edges: the codes of their ends only
            pu, pv = p.take(eu, axis=0).T, p.take(ev, axis=0).T
        hit_d = np.full(len(ids), -1.0)
        found = []  # (rows, nearest point, push direction) per body's cuts
        for bi, body in enumerate(self.bodies):
            if not body.closed:  # an open shell has no inside for an edge to pass through
                continue
            if codes is None:
                meets = (_box_codes(pu, body) & _box_codes(pv, body)) == 0
            else:
                meets = (codes[bi].take(eu) & codes[bi].take(ev)) == 0
            near = (meets & (hit_d < 0)).nonzero()[0]
            if near.size == 0:
                continue
            near, a, b, ln, slack, inside = self._end_balls(bi, p, np.stack([eu.take(near), ev.take(near)]), near)
            if near.size == 0:
                continue
            d = (b - a) / np.maximum(ln, 1e-300)[:, None]
            span = np.maximum(ln - slack[0] - slack[1], 0.0)  # the part of the edge the balls leave
            # both ends outside: a cut crosses the surface on the way in
            fwd = (~inside[0] & ~inside[1]).nonzero()[0]
            t_in = np.zeros(near.size)
            t_in[fwd] = slack[0, fwd] + _first_hit(body, a[fwd] + d[fwd] * slack[0, fwd, None], d[fwd], span[fwd])
            k = (inside[0] | inside[1] | np.isfinite(t_in)).nonzero()[0]
            if k.size == 0:
                continue
            rows = near[k]
            hit_d[rows] = 0.0
            if not need_nearest:
                continue
            # the deepest of a few points between where the edge enters and leaves the body
            back = (~inside[1, k]).nonzero()[0]
            t_out = ln[k].copy()
            kb = k[back]
            t_out[back] = ln[kb] - slack[1, kb] - _first_hit(body, b[kb] - d[kb] * slack[1, kb, None], -d[kb], span[kb])
            lo_t = t_in[k]
            hi_t = np.maximum(np.where(np.isfinite(t_out), t_out, lo_t), lo_t)
            f = np.linspace(0.0, 1.0, CUT_DEPTH_SAMPLES)
            tt = lo_t[:, None] + (hi_t - lo_t)[:, None] * f[None, :]
            pts = (a[k][:, None, :] + d[k][:, None, :] * tt[..., None]).reshape(-1, 3)
            cls = body.classify(pts, open_depth=self.settings.open_depth)
            # the deepest inside sample, or (a cut thinner than the samples' spacing) the one
            # nearest the surface, depth 0
            score = np.where(cls.inside, cls.depth, -cls.dist).reshape(-1, CUT_DEPTH_SAMPLES)
            best = np.argmax(score, axis=1)
            src = np.arange(k.size) * CUT_DEPTH_SAMPLES + best
            # a sharp edge on its nearest triangle: classify's margin to it is finite
            found.append((rows, cls.nearest[src], cls.normal[src], (cls.face[src] >= 0) & np.isfinite(cls.margin[src])))
            hit_d[rows] = np.maximum(score[np.arange(k.size), best], 0.0)
        cut = (hit_d >= 0).nonzero()[0]
        hit_q, hit_n, hit_s = np.zeros((len(ids), 3)), np.zeros((len(ids), 3)), np.zeros(len(ids), dtype=bool)
        for rows, q, n, sharp in found:
            hit_q[rows], hit_n[rows], hit_s[rows] = q, n, sharp
        return ids[cut], hit_q[cut], hit_n[cut], hit_d[cut], hit_s[cut]

    def _edges_near_bodies(self, cols):
        """The edges whose bounding boxes meet a closed body's box, found from their ends' box codes
        (``_box_codes`` of the positions' columns ``cols``, computed once per vertex), and those
        codes per closed body's index."""
        u, v = self.topo.edge_columns
        codes = {bi: _box_codes(cols, body) for bi, body in enumerate(self.bodies) if body.closed}
        mark = np.zeros(len(u), dtype=bool)
        for code in codes.values():
            mark |= (code.take(u) & code.take(v)) == 0
        return mark.nonzero()[0], codes

    def _end_balls(self, bi, p, ends, rows):
        """For edges ``rows`` near closed body ``bi`` with ends (2, E) at positions ``p`` (float32),
        those the tests below leave undecided, with their ends' coordinates (float64) and lengths,
        per end how far along the edge it is certainly outside (the ball of an exact "outside"
        answer around it) and whether it is inside: (rows, a, b, length, slack (2, K), inside
        (2, K)). An edge is
        clear when two balls cover it, or both ends lie beyond the body's extent along the normal
        of a triangle at one of them (``_beyond``), or the edge lies in grid cells no triangle
        reaches (``_in_empty_cells``) with an end outside. The state's answers first (the balls'
        cover in float32 first, with a margin, so only the edges it leaves are gathered in
        float64); the ends of the edges they leave undecided (in the box: outside it a closed body
        holds nothing) are tested."""
        body, st = self.bodies[bi], self._states[bi]
        seen = np.zeros(self.topo.n_verts, dtype=bool)
        seen[ends.ravel()] = True
        v = seen.nonzero()[0]  # each vertex once, however many edges it ends
        r = st.radius[v]
        gap = _norm(p.take(v, axis=0) - st.anchor.take(v, axis=0))
        sl = r * np.float32(1 - 1e-5) - gap
        ball = np.zeros(self.topo.n_verts, dtype=sl.dtype)  # float32, as the state keeps them
        ball[v] = np.where(~st.inside[v] & (r > 1e-15) & (sl > 0), sl, np.float32(0.0))
        slack = ball.take(ends)
        # float32 lengths round by a few 2^-24: a cover short of the length by 1e-6 of it is
        # looked at again in float64 below (the same answers as testing every edge in float64)
        seg = p.take(ends[0], axis=0) - p.take(ends[1], axis=0)
        k = ((slack[0] + slack[1]) * np.float32(1 - 1e-6) < _norm(seg)).nonzero()[0]
        rows, ends, slack = rows[k], ends[:, k], slack[:, k].astype(np.float64)
        a, b = p.take(ends[0], axis=0).astype(np.float64), p.take(ends[1], axis=0).astype(np.float64)
        length = _norm(b - a)
        inside = np.zeros(ends.shape, dtype=bool)
        face = st.face.take(ends)
        clear = slack[0] + slack[1] >= length
        k = (~clear).nonzero()[0]
        clear[k] = self._beyond(bi, a.take(k, axis=0), b.take(k, axis=0), face[:, k])
        k = k[~clear[k]]
        empty = np.zeros(len(length), dtype=bool)  # the segment meets no triangle: both ends on one side
        empty[k] = _in_empty_cells(body.grid, a.take(k, axis=0), b.take(k, axis=0))
        clear[k] = empty[k] & ((slack[0, k] > 0) | (slack[1, k] > 0))
        seen[:] = False
        seen[ends[:, ~clear].ravel()] = True
        vs = seen.nonzero()[0]
        pv = p.take(vs, axis=0).astype(np.float64)
        inb = body.in_box(pv)
        vs, pv = vs[inb], pv[inb]
        if vs.size:
            cls = body.classify(pv, open_depth=self.settings.open_depth, need_nearest=False)
            loc = self._loc  # -1 but at vs
            loc[vs] = np.arange(vs.size)
            for end in (0, 1):
                at = loc[ends[end]]
                got = (at >= 0).nonzero()[0]
                inside[end, got] = cls.inside[at[got]]
                slack[end, got] = np.where(cls.inside[at[got]], 0.0, np.maximum(slack[end, got], cls.radius[at[got]]))
                face[end, got] = np.where(cls.face[at[got]] >= 0, cls.face[at[got]], face[end, got])
            loc[vs] = -1
            k = (~clear).nonzero()[0]
            clear[k] = ~inside[:, k].any(axis=0) & ((slack[0, k] + slack[1, k] >= length[k]) | empty[k]
                                                    | self._beyond(bi, a.take(k, axis=0),
                                                                   b.take(k, axis=0), face[:, k]))
        k = (~clear).nonzero()[0]
        return rows[k], a.take(k, axis=0), b.take(k, axis=0), length[k], slack[:, k], inside[:, k]

    # -- evaluation during the iterations -----------------------------------------------------

    def _evaluate(self, x, remember=True):
        """One evaluation (see the module docstring) on x (3, V), in place. ``remember``: the
        bodies keep its query answers for points asked again (only the last evaluation's are: the
        final pass asks about the positions it leaves; the smoothing moves on from the others)."""
        s = self.settings
        t0 = time.perf_counter()
        # between the first and the last evaluation, and not after one that left some: a few
        # vertices left for an exact test, or for exits, wait for the next (a query batch costs
        # about as much for one vertex as for sixteen; they stay as they are, so they come again)
        may_wait = not remember and self.stats.evaluations > 0 and self._waited < DEFER_EVALS
        waited = False
        if self._offset_idx.size:  # the offsets of the last evaluation are replaced, not added to
            if self._left is None:
                _scatter(x, self._offset_idx, self._offset_val, np.subtract)
            else:  # the smoothing set the vertices it leaves back to its input: theirs are gone
                keep = (~self._left.take(self._offset_idx)).nonzero()[0]
                _scatter(x, self._offset_idx.take(keep), self._offset_val.take(keep, axis=0), np.subtract)
        full = self.stats.evaluations % RESCAN_EVERY == 0
        margin = max(s.final_margin, self._margin)
        self._tether(x)
        wi, wy, wn = self._wedge_pushes(x, margin)
        skip = np.zeros(self.topo.n_verts, dtype=bool)
        skip[wi] = True
        found = {}
        for bi, (body, st) in enumerate(zip(self.bodies, self._states)):
            cand = self._active[bi]
            if full or cand is None:
                cand = _in_box(x, body.lo - self._grow[bi], body.hi + self._grow[bi])
            cand = cand[~skip[cand]]
            if self._exempt[bi] is not None:
                cand = cand[~self._exempt[bi][cand]]
            if cand.size == 0:
                self._active[bi] = cand
                continue
            p = _gather(x, cand)  # float32: this choice need not be exact
            # an exact answer holds within its radius; the 1e-5 relative slack covers float32
            slack = st.radius[cand] * np.float32(1 - 1e-5) - _norm(p - st.anchor.take(cand, axis=0))
            todo = (~((slack > 0) & ~st.inside[cand])).nonzero()[0]  # not known to be outside
            ci, pc = cand[todo], p.take(todo, axis=0)  # take: several times quicker than fancy indexing for rows
            plane = np.zeros(ci.size, dtype=bool)
            if s.reuse:
                k = st.has_plane[ci].nonzero()[0]
                ck = ci[k]
                plane[k] = _norm(pc.take(k, axis=0) - st.plane_at.take(ck, axis=0)) < st.plane_r[ck]
            parts = []
            pi = plane.nonzero()[0]
            if pi.size:
                parts.append(self._plane_test(body, st, ci[pi], pc.take(pi, axis=0).astype(np.float64)))
            ei = (~plane).nonzero()[0]
            if ei.size:
                pe = pc.take(ei, axis=0).astype(np.float64)
                clear = self._beyond_support(bi, ci[ei], pe, 0.0)  # pushed out by the last evaluation, mostly
                if clear.any():
                    ei, pe = ei[~clear], pe[~clear]
            if may_wait and 0 < ei.size < DEFER_BATCH:
                ei, waited = ei[:0], True
            if ei.size:
                parts.append(self._inside_of(body, st, ci[ei], pe, exact_nearest=False, remember=remember))
                slack[todo[ei]] = st.radius[ci[ei]]
            if full:  # until the next full scan, look only at vertices that may come close
                self._active[bi] = np.concatenate([cand[slack < self._active_radius[bi]], wi])
            parts = [a for a in parts if a[0].size]
            if not parts:
                continue
            idx = np.concatenate([a[0] for a in parts])
            q = np.concatenate([a[1] for a in parts])
            n = np.concatenate([a[2] for a in parts])
            depth = np.concatenate([a[3] for a in parts])
            self.stats.max_depth_before = max(self.stats.max_depth_before, float(depth.max()))
            found[bi] = (idx, q, n, depth)
        self.last_pushed[self._last_idx] = False  # the last evaluation's (cleared where it set them)
        self.collision_weight[self._offset_idx] = 0.0
        self._last_idx = self._offset_idx = np.zeros(0, dtype=np.int64)
        if found:
            idx, per_body = self._group(found)
            if may_wait and idx.size < DEFER_BATCH:  # found inside, pushed at the next evaluation
                found, waited = {}, True
        if found:
            p = _gather(x, idx, np.float64)
            target, normal = self._exit(idx, p, per_body, margin, loose=True)
            idx, target, normal = np.concatenate([idx, wi]), np.concatenate([target, wy]), np.concatenate([normal, wn])
        else:
            idx, target, normal = wi, wy, wn
        self._waited = self._waited + 1 if waited else 0
        self.stats.ms_inside += (time.perf_counter() - t0) * 1e3
        if idx.size:
            _scatter(x, idx, target)
            self.last_pushed[idx] = True
            self._last_idx = idx
            self.pushed[idx] = True
        if s.thickness <= 0 or (idx.size == 0 and (self._carried is None or self._carried[1].size == 0)):
            return
        t1 = time.perf_counter()
        if idx.size:
            region, disp = self._smooth_offsets(idx, (s.thickness * normal).astype(np.float32))
        else:
            region, disp = idx, np.zeros((0, 3), dtype=np.float32)
        if self._free is not None and region.size:
            share = np.where(self.last_pushed.take(region), np.float32(1.0), self._free.take(region))
            disp = disp * share[:, None]
        region, disp = self._follow_carried(region, disp)
        if self._left is not None and region.size:  # no offset spreads or is carried onto them
            keep = (~self._left.take(region) | self.last_pushed.take(region)).nonzero()[0]
            region, disp = region.take(keep), disp.take(keep, axis=0)
        _scatter(x, region, disp, np.add)
        self._offset_idx, self._offset_val = region, disp
        self.collision_weight[region] = np.minimum(_norm(disp) / s.thickness, 1.0)
        self.stats.ms_offsets += (time.perf_counter() - t1) * 1e3

    def _exit(self, idx, p, per_body, margin, loose=False):
        """Exits of the vertices ``idx`` at ``p``: near a sharp edge, back towards the cloth as
        simulated where it is outside the bodies (``_back_to_simulation``, blended into the
        choice below over a thickness); else by :mod:`.exits`: the side chosen earlier this frame
        where it still leads outside (checked), else a choice preferring last frame's side;
        remembered for the rest of the frame and the next: (targets, outward directions)."""
        back, w, b_target, b_normal = self._back_to_simulation(idx, p, per_body, margin)
        target, normal = np.zeros((idx.size, 3)), np.zeros((idx.size, 3))
        g1, g2 = np.zeros((idx.size, 3)), np.zeros((idx.size, 3))
        found = np.zeros(idx.size, dtype=bool)
        chosen = (~back).nonzero()[0]
        bk = back.nonzero()[0]
        mixed = bk[w < 1.0]  # in the blend: the choice too
        rows = np.union1d(chosen, mixed)
        if rows.size:
            sub = [(bi, c[rows], q[rows], n[rows], d[rows]) for bi, c, q, n, d in per_body]
            ex = self._choice(idx[rows], p[rows], [t for t in sub if t[1].any()], margin, loose)
            target[rows], normal[rows], g1[rows], g2[rows], found[rows] = ex.target, ex.normal, ex.g1, ex.g2, ex.found
        if bk.size:
            wb = w[:, None]
            ok = found[bk]  # a blend only with a choice found
            wb = np.where(ok[:, None], wb, 1.0)
            target[bk] = wb * b_target + (1.0 - wb) * target[bk]
            normal[bk] = _unit(wb * b_normal + (1.0 - wb) * normal[bk])
            g1[bk] = g2[bk] = normal[bk]
            found[bk] = True
        f = found.nonzero()[0]
        keep = idx[f]
        fresh = ~self._side[0][keep]  # this frame's first exit of these
        self._side[0][keep] = True
        self._side[1][keep], self._side[2][keep], self._side[3][keep] = target[f], g1[f], g2[f]
        self._side_at[keep] = p[f]
        if fresh.any():
            self._first = tuple(np.concatenate([a, b]) for a, b in
                                zip(self._first, (keep[fresh], target[f][fresh], normal[f][fresh])))
        self._back_rows[idx[chosen]] = False
        self._back_rows[idx[bk]] = True
        return target, normal

    def _back_to_simulation(self, idx, p, per_body, margin):
        """Of the vertices ``idx`` at ``p`` inside closed bodies only, near a sharp edge, those the
        simulation has outside every body and not resting on one (within ``CONTACT``) go back
        along the way the smoothing took them, to
        ``margin`` before where the way from the simulated vertex first meets a body: (rows (M,)
        bool, their weights (1 within the vertex's depth + ``BACK_NEAR_SHARP`` thicknesses of a
        sharp edge of its nearest triangle, falling to 0 over the next thickness), targets,
        outward directions). The nearest surface point jumps from face to face where cloth
        slides over a sharp edge (a drape over a box's top edge: pushed up onto the top, then
        dropped onto the side, 2 edges at once, frame after frame); where the way back meets the
        surface moves with the cloth. Elsewhere the nearest point moves with the cloth too: on a
        polygonal sphere, taking the way back everywhere, the sliding sheet's jitter went ×1.006
        → ×1.012 with smooth-all."""
        m = idx.size
        none = np.zeros(m, dtype=bool), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        if self._simulated is None:
            return none
        rows = ~self.simulated_inside().take(idx)
        for bi, contains, *_ in per_body:
            if not self.bodies[bi].closed or self._exempt[bi] is not None:
                rows &= ~contains
        r = rows.nonzero()[0]
        if r.size == 0:
            return none
        w = self._near_sharp_edge(idx[r], r, per_body)
        r, w = r[w > 0], w[w > 0]
        if r.size == 0:
            return none
        x = self._simulated.take(idx[r], axis=0).astype(np.float64)
        # cloth the simulation has resting on a body: its way back meets the body at once, and
        # would undo the whole of the smoothing's slide along it (stairs: 72 mm in one frame)
        closed = [body for body in self.bodies if body.closed]
        clear = np.ones(r.size, dtype=bool)
        for body in closed:
            clear &= body.nearest(x, CONTACT * self.settings.thickness)[0] < 0
        r, x, w = r[clear], x[clear], w[clear]
        way = p[r] - x
        length = _norm(way)
        u = way / np.maximum(length, 1e-300)[:, None]
        t = np.full(r.size, np.inf)
        for body in closed:
            t = np.minimum(t, _first_hit(body, x, u, length))
        self.stats.queries += (clear.size + r.size) * len(closed)
        hit = np.isfinite(t) & (length > 0)
        r, x, u, t, w = r[hit], x[hit], u[hit], t[hit], w[hit]
        rows[:] = False
        rows[r] = True
        # the offsets go along the way back too: pushed off the face there instead, the offsets
        # turned over the edge with the face (the box: jitter x1.096)
        return rows, w, x + u * np.maximum(t - margin, 0.0)[:, None], -u

    def _near_sharp_edge(self, vertices, rows, per_body):
        """``_back_to_simulation``'s weights of ``rows`` (of cloth ``vertices``): by how far the
        nearest surface point in a body holding each lies from a sharp edge of its triangle."""
        out = np.zeros(rows.size)
        th = max(self.settings.thickness, self._margin)
        for bi, contains, q, _, depth in per_body:
            body = self.bodies[bi]
            k = contains[rows].nonzero()[0]
            if k.size == 0 or not body.any_sharp:
                continue
            face = self._states[bi].face.take(vertices[k])
            ok = (face >= 0).nonzero()[0]
            rk = rows[k[ok]]
            margin = body.interior_margin(face[ok], q[rk])
            near = np.clip((depth[rk] + (BACK_NEAR_SHARP + 1.0) * th - margin) / th, 0.0, 1.0)
            out[k[ok]] = np.maximum(out[k[ok]], near)
        return out

    def _choice(self, idx, p, per_body, margin, loose=False):
        """:mod:`.exits`' choice for ``_exit`` (an :class:`.exits.Exit`)."""
        now = self._side[0][idx]
        # this frame's exit, else last frame's, else none (0: rows without an exit are not cleared)
        mem = self._side_mem
        last = np.zeros(idx.size, dtype=bool) if mem is None else mem[0][idx] & ~now
        prefer = [now | last]
        for k in (1, 2, 3):
            rows = np.where(now[:, None], self._side[k].take(idx, axis=0), 0.0)
            if last.any():
                rows[last] = mem[k].take(idx[last], axis=0)
            prefer.append(rows)
        prefer = tuple(prefer)
        hysteresis = np.where(now, FRAME_HYSTERESIS, EXIT_HYSTERESIS) * self._edge
        return self._exits.choose(idx, p, per_body, margin, hysteresis, prefer, decided=now, loose=loose)

    def simulated_inside(self) -> np.ndarray:
        """(V,) bool: the cloth as simulated inside a body (``inside``, once a frame)."""
        if self._sim_inside is None:
            self._sim_inside, self._sim_depth = self._depths(self._simulated)
        return self._sim_inside

    def simulated_depth(self) -> np.ndarray:
        """(V,) the depth of the cloth as simulated in a body (0: outside)."""
        self.simulated_inside()
        return self._sim_depth

    def _tether(self, x):
        """Keeps each vertex pushed earlier this frame within ``TETHER_EDGES`` cloth edges of its
        first exit along the surface there (off the surface it is free): between pushes the
        smoothing pulls trapped cloth back in and each push keeps the pull's part along the
        surface, so without the tether a vertex in an overlap's crease slides along it, iteration
        after iteration, far beyond where it needed to go (smooth-big-folds on the sleeve: up to
        3.6 edges beyond its depth + thickness; 1.5 with it). The held positions are tested next,
        as every position is."""
        v, first, nv = self._first
        if v.size == 0:
            return
        d = _gather(x, v, np.float64) - first
        up = _dot(d, nv)
        t = d - up[:, None] * nv
        dist = _norm(t)
        reach = TETHER_EDGES * self._edge
        far = (dist > reach).nonzero()[0]
        held = first.take(far, axis=0) + up[far, None] * nv.take(far, axis=0) + t.take(far, axis=0) * (reach / dist[far])[:, None]
        _scatter(x, v[far], held)

    def _wedge_pushes(self, x, margin):
        """During the iterations, a vertex within the bodies' reuse radius (their mean edge, at most
        5 % of their size) of where its exit was chosen this frame is tested against that exit's wedge (the one or two tangent planes
        there) instead of the bodies, and pushed into it when behind one of them (no query: the
        final pass is exact): (its vertices, the targets, the outward directions) of those pushed."""
        has, y, g1, g2 = self._side
        v = has.nonzero()[0]
        if v.size == 0 or not self.settings.reuse:
            return v[:0], np.zeros((0, 3)), np.zeros((0, 3))
        p = _gather(x, v, np.float64)
        near = _norm(p - self._side_at.take(v, axis=0)) < self._wedge_radius
        through = self._through(v[~near], p[~near])
        if through.any():
            near[(~near).nonzero()[0][through]] = True
        near = near.nonzero()[0]
        v, p = v[near], p.take(near, axis=0)
        yv, g1v, g2v = (a.take(v, axis=0) for a in (y, g1, g2))
        r = p - yv
        behind = (np.minimum(_dot(r, g1v), _dot(r, g2v)) < margin).nonzero()[0]
        v, p, yv, g1v, g2v = v[behind], *(a.take(behind, axis=0) for a in (p, yv, g1v, g2v))
        return v, wedge(p, yv, g1v, g2v, margin), _unit(g1v + g2v)

    def _through(self, v, p):
        """Of the vertices ``v`` (with an exit this frame) at ``p``, far from where their exit was
        chosen: (len(v),) bool, those the smoothing dragged through a closed body to its far side
        (behind their exit's planes by more than the thickness, the way from their exit point to
        ``p`` meeting a closed body; on a body with sharp edges, its surface nearest to ``p``
        facing away from the exit, ``FAR_SIDE_COS``): they go back into their exit's wedge, as near
        ones do, instead of staying where the smoothing took them (a tester's sleeve on a thin arm:
        out on top, dragged under it by the cloth going out there, then on top again: 8-edge pops)."""
        out = np.zeros(v.size, dtype=bool)
        closed = [body for body in self.bodies if body.closed]
        if v.size == 0 or not closed:
            return out
        _, y, g1, g2 = self._side
        yv, g1v, g2v = y[v], g1[v], g2[v]
        r = p - yv
        deep = max(self.settings.thickness, self._margin)
        k = (np.minimum(_dot(r, g1v), _dot(r, g2v)) < -deep).nonzero()[0]
        if k.size == 0:
            return out
        way = r[k]
        length = _norm(way)
        u = way / np.maximum(length, 1e-300)[:, None]
        t = np.full(k.size, np.inf)
        for body in closed:
            t = np.minimum(t, _first_hit(body, yv[k], u, length))
        self.stats.queries += k.size * len(closed)
        k = k[np.isfinite(t)]
        if k.size == 0 or not any(body.any_sharp for body in closed):
            out[k] = True
            return out
        # on a body with sharp edges, on its far side, not round an edge: the surface nearest to it
        # faces away from the exit (cloth slid down a box's side past its edge is not dragged back
        # on top: a cut edge); round bodies have no edge to slide round
        best, facing = np.full(k.size, np.inf), np.full(k.size, -1.0)
        way_out = _unit(g1v[k] + g2v[k])
        for body in closed:
            face, _, dist, normal = body.nearest(p[k])
            nearer = (face >= 0) & (dist < best)
            best[nearer] = dist[nearer]
            facing[nearer] = _dot(normal[nearer], way_out[nearer]) if body.any_sharp else -1.0
        self.stats.queries += k.size * len(closed)
        out[k[facing < FAR_SIDE_COS]] = True
        return out

    def _measure_edge(self, pts):
        """The cloth's median edge length at ``pts`` (V, 3), once per resolver (the exits' scale)."""
        if self._edge is not None:
            return
        u, v = self.topo.edge_columns
        if len(u) == 0:
            self._edge = 0.0
            return
        cols = pts.T  # (3, V): the iterations' positions are contiguous this way
        grid = self.topo.quad_grid
        if grid is not None:  # a grid's edges are its rows' and columns' differences: strided views
            g = cols.reshape(3, *grid)
            sq = [np.einsum("ijk,ijk->jk", d, d).ravel() for d in (g[:, :, 1:] - g[:, :, :-1], g[:, 1:] - g[:, :-1])]
            sq = np.concatenate(sq)
        else:
            d = cols.take(v, axis=1) - cols.take(u, axis=1)
            sq = np.einsum("ij,ij->j", d, d)
        # the median of the lengths: the middle squares' roots (the same values as sorting the roots)
        self._edge = float(np.mean(np.sqrt(_middle(sq))))

    def _plane_test(self, body, st, idx, p):
        """The shortcut: inside the tangent plane kept for each vertex -> (idx, q, n, depth)."""
        n = st.plane_n.take(idx, axis=0).astype(np.float64)
        sd = _dot(p - st.plane_q.take(idx, axis=0), n)
        ins = sd < 0
        if not body.closed:
            ins &= sd >= -self.settings.open_depth
        k = ins.nonzero()[0]
        nk = n.take(k, axis=0)
        return idx[k], p.take(k, axis=0) - sd[k, None] * nk, nk, -sd[k]

    def _inside_of(self, body, st, idx, p, exact_nearest, remember=True):
        """Exact inside test of vertices ``idx`` at ``p``: the inside ones as (idx, q, n, depth).

        With ``exact_nearest`` their nearest points are exact; otherwise a vertex answered through
        a neighbour is pushed onto the neighbour's tangent plane.
        """
        before = st.face[idx]  # the triangles last found nearest (the cover renews them): bounds below
        c = self._cover(body, st, idx, p, self._reuse_radius[self.bodies.index(body)], remember)
        ins = c["inside"].nonzero()[0]
        if ins.size == 0:
            return idx[:0], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        # q, n, dist are kept for the near rows only; far inside rows get theirs below (not exact)
        row = np.full(idx.size, -1, dtype=np.int64)
        row[c["near"]] = np.arange(c["near"].size)
        ri = row[ins]
        has = ri >= 0
        q, n, depth = p[ins].copy(), np.zeros((ins.size, 3)), np.full(ins.size, np.inf)
        q[has], n[has], depth[has] = c["q"][ri[has]], c["n"][ri[has]], c["dist"][ri[has]]
        lack = ~c["exact"][ins]
        if lack.any() and not exact_nearest:
            li = (lack & c["plane"][ins]).nonzero()[0]
            sd = _dot(p[ins[li]] - q[li], n[li])
            ok = sd < 0
            li, sd = li[ok], sd[ok]
            q[li] = p[ins[li]] - sd[:, None] * n[li]
            depth[li] = -sd
            lack[li] = False
        li = lack.nonzero()[0]
        if li.size:
            hint = c["face"][ins[li]]
            hint = np.where(hint >= 0, hint, before[ins[li]])
            q[li], n[li], depth[li], face = self._exact_nearest(body, p[ins[li]], hint)
            st.face[idx[ins[li]]] = face  # deep inside, the grid's answer has none: the exits' certificate needs one
        return idx[ins], q, n, depth

    def _exact_nearest(self, body, pts, hint):
        """Nearest surface points of inside points by the query: (q, outward n, distance, triangle).

        The distance to a known triangle bounds each point's search where there is one.
        """
        bound = np.full(len(pts), np.inf)
        known = hint >= 0
        if known.any():
            _, dk, _ = body.nearest_on(pts[known], hint[known])
            bound[known] = dk * (1 + 1e-6) + 4 * body.eps
        q, n, dist = np.empty_like(pts), np.empty_like(pts), np.empty(len(pts))
        tri = np.empty(len(pts), dtype=np.int64)
        self.stats.queries += len(pts)
        for finite in (True, False):
            sel = (np.isfinite(bound) == finite).nonzero()[0]
            if sel.size == 0:
                continue
            face, qq, dd, nn = body.nearest(pts[sel], bound[sel] if finite else np.inf)
            miss = face < 0
            if miss.any():  # cannot happen with a true bound; be safe
                face[miss], qq[miss], dd[miss], nn[miss] = body.nearest(pts[sel][miss], np.inf)
            q[sel], dist[sel], tri[sel] = qq, dd, face
            out = qq - pts[sel]
            n[sel] = np.where((dd > body.eps)[:, None], out / np.maximum(dd, body.eps)[:, None], nn)
        n /= np.maximum(_norm(n), 1e-300)[:, None]
        return q, n, dist, tri

    def _cover(self, body, st, idx, p, reuse_radius, remember=True):
        """Exact inside answers for a batch, with as few queries as the geometry allows.

        The grid answers far points. Near points are answered in rounds: a spread-out subset
        (priority maxima within ``SEED_RINGS`` rings of the cloth) is tested exactly, then answers
        spread along cloth edges through the empty balls around the tested vertices (a vertex
        reached from one whose answer holds within r, at a straight distance e < r from it, gets
        the same answer, holding within r - e, and that vertex's tangent plane for the
        shortcut); the last round tests every vertex still unanswered. Remembers everything in
        the body state.
        """
        m = idx.size
        far, inside, radius = body.classify_far(p)
        near = (~far).nonzero()[0]
        nn = near.size
        # 1-D answers for the whole batch; points, normals and distances for the near part only
        # (far points have no nearest triangle: face -1, not exact, no plane)
        c = {
            "inside": inside, "radius": np.where(far, radius, -np.inf), "face": np.full(m, -1, dtype=np.int64),
            "exact": np.zeros(m, dtype=bool), "plane": np.zeros(m, dtype=bool), "plane_r": np.zeros(m),
            "near": near,
        }
        sub = {
            "inside": np.zeros(nn, dtype=bool), "radius": np.full(nn, -np.inf), "face": np.full(nn, -1, dtype=np.int64),
            "q": np.zeros((nn, 3)), "n": np.zeros((nn, 3)), "dist": np.full(nn, np.inf),
            "exact": np.zeros(nn, dtype=bool), "plane": np.zeros(nn, dtype=bool), "plane_r": np.zeros(nn),
        }
        if nn:
            known = np.zeros(nn, dtype=bool)
            nbs = None
            pn = p.take(near, axis=0)
            if nn > COVER_MIN_BATCH and body.plane is None:  # a plane answers most points without a query
                nbs = self._local_table(idx[near])
                prio = self._priority[idx[near]]
            for rnd in range(COVER_ROUNDS):
                unknown = ~known
                if not unknown.any():
                    break
                last = rnd == COVER_ROUNDS - 1 or nbs is None
                if last:
                    seeds = unknown.nonzero()[0]
                else:
                    seeds = (unknown & _is_local_max(np.where(unknown, prio, -1), nbs, SEED_RINGS)).nonzero()[0]
                cls = body.classify(pn[seeds], open_depth=self.settings.open_depth, near=True, remember=remember)
                self.stats.queries += cls.queried
                sub["inside"][seeds] = cls.inside
                sub["radius"][seeds] = cls.radius
                sub["face"][seeds] = cls.face
                sub["q"][seeds] = cls.nearest
                sub["n"][seeds] = cls.normal
                sub["dist"][seeds] = cls.dist
                sub["exact"][seeds] = cls.face >= 0
                # the tangent plane is a fair model only away from the triangle's sharp edges, and
                # only as far as the triangles beyond its other edges stay near it
                reach = np.minimum(cls.margin, reuse_radius)
                tol = self._plane_tolerance
                k = (cls.face >= 0).nonzero()[0]
                k = k[tol < reach[k] * body.face_bend.take(cls.face[k])]  # elsewhere the reach is longer
                if k.size:
                    reach[k] = np.minimum(reach[k], body.plane_reach(cls.face[k], cls.nearest[k], tol))
                sub["plane_r"][seeds] = reach
                sub["plane"][seeds] = (cls.face >= 0) & (sub["plane_r"][seeds] > 0)
                known[seeds] = True
                if last:
                    break
                self._spread(sub, known, nbs, pn)
            for k in ("inside", "radius", "face", "exact", "plane", "plane_r"):
                c[k][near] = sub[k]
        c["q"], c["n"], c["dist"] = sub["q"], sub["n"], sub["dist"]  # near rows only
        r = np.maximum(c["radius"], 0.0)
        st.anchor[idx] = p
        st.radius[idx] = r * np.float32(1 - 1e-6)
        st.inside[idx] = c["inside"]
        st.has_plane[idx] = c["plane"]
        st.face[idx] = c["face"]
        pl = sub["plane"].nonzero()[0]
        if pl.size:
            at = idx[near[pl]]
            st.plane_q[at] = sub["q"][pl]
            st.plane_n[at] = sub["n"][pl]
            st.plane_at[at] = pn[pl]
            st.plane_r[at] = sub["plane_r"][pl]
        return c

    @property
    def _plane_tolerance(self):
        return PLANE_TOLERANCE * max(self.settings.thickness, self._edge or 0.0)

    def _local_table(self, idx):
        """Neighbour slots of a batch in batch indices (sentinel ``m``: no neighbour in the batch)."""
        m = idx.size
        loc = self._loc
        loc[idx] = np.arange(m)
        nb = loc[self.topo.padded_nbrs[idx]]
        loc[idx] = -1
        return np.where(nb >= 0, nb, m)

    @staticmethod
    def _spread(c, known, nbs, p):
        """Answers spread to unanswered neighbours through the empty balls (see _cover).

        An answer tested exactly at ``s`` holds within ``r_s`` of it: a vertex ``u`` reached
        along cloth edges from ``s`` gets it with the radius ``r_s - |u - s|`` (the straight
        distance, not the path) when that is positive, the largest such among the answers that
        reach it. Each step goes out from the vertices reached in the step before (from the
        others nothing new can come).
        """
        radius = c["radius"]
        m = radius.size
        root = np.full(m, -1, dtype=np.int64)
        frontier = (known & (radius > 0)).nonzero()[0]
        root[frontier] = frontier
        k = nbs.shape[1]
        for _ in range(SPREAD_STEPS):
            if frontier.size == 0:
                break
            src = np.repeat(root[frontier], k)
            dst = nbs[frontier].ravel()
            keep = (dst < m).nonzero()[0]
            src, dst = src[keep], dst[keep]
            keep = (~known[dst]).nonzero()[0]
            src, dst = src[keep], dst[keep]
            cand = radius[src] - _norm(p.take(src, axis=0) - p.take(dst, axis=0))
            keep = (cand > 0).nonzero()[0]
            if keep.size == 0:
                break
            src, dst, cand = src[keep], dst[keep], cand[keep]
            best = np.full(m, -np.inf)
            np.maximum.at(best, dst, cand)
            win = cand == best[dst]
            root[dst[win]] = src[win]
            frontier = (best > 0).nonzero()[0]
            radius[frontier] = best[frontier]
            known[frontier] = True
        got = ((root >= 0) & (root != np.arange(m))).nonzero()[0]
        if got.size == 0:
            return
        src = root[got]
        for key in ("inside", "face", "q", "n", "plane"):
            c[key][got] = c[key].take(src, axis=0)
        # the answer's plane serves within plane_r of s: from u, |u - s| = r_s - r_u less far
        c["plane_r"][got] = np.maximum(c["plane_r"][src] - (radius[src] - radius[got]), 0.0)
        c["plane"][got] &= c["plane_r"][got] > 0

    # -- offsets --------------------------------------------------------------------------------

    def _smooth_offsets(self, held, vec):
        """Laplacian smoothing of offset vectors, ``vec`` held on ``held``: (region, offsets).

        Only the vertices the smoothing can reach are computed: the rings 1..offset_iterations
        around a set ``S`` of vertices that holds every held vertex (the region is kept between
        evaluations while the held vertices stay in ``S``). Every other vertex of the region
        starts at 0; a vertex farther than k rings from the held ones is still exactly 0 after
        step k, so the region may be larger than the reach.
        """
        s = self.settings
        iterations = int(s.offset_iterations)
        if iterations == 0:
            return held, vec
        plan = self._offset_plan(held)
        if plan is None:
            return held, vec
        field = np.zeros((3, plan.rows.size), dtype=np.float32)
        out = plan.smooth(field, plan.slot[held], np.ascontiguousarray(vec.T, dtype=np.float32), iterations,
                          s.offset_lambda)
        return plan.rows, out.T

    def _follow_carried(self, region, disp):
        """In playback, an offset moves from last frame's (0 where there was none) by at most
        ``OFFSET_STEP`` × the thickness a frame, so a vertex that enters or leaves the body, or
        flickers in and out of it, is pushed to its thickness or comes down over a few frames
        instead of by the thickness at once (it is outside the body either way: the push itself
        is not limited)."""
        if self._carried is None:
            return region, disp
        field, had = self._carried
        cap = np.float32(OFFSET_STEP * self.settings.thickness)
        old = field.take(region, axis=0) if field is not None else np.zeros_like(disp)
        delta = disp - old
        disp = old + delta * np.minimum(np.float32(1.0), cap / np.maximum(_norm(delta), np.float32(1e-30)))[:, None]
        if had.size == 0:
            return region, disp
        in_region = np.zeros(self.topo.n_verts, dtype=bool)
        in_region[region] = True
        gone = had[~in_region[had]]  # last frame's offsets outside this evaluation's region: they fall
        old = field.take(gone, axis=0)
        length = _norm(old)
        left = (length > cap).nonzero()[0]
        if left.size == 0:
            return region, disp
        # the fall above with disp 0 (the same roundings), so a vertex's offset does not depend
        # on whether the region holds it with 0 (see _offset_plan)
        ol = old.take(left, axis=0)
        kept = ol - ol * (cap / length[left])[:, None]
        return np.concatenate([region, gone[left]]), np.concatenate([disp, kept])

    def _offset_plan(self, held):
        """The RegionSmoother for the held vertices, reused while they stay in its set S (the held
        vertices it was built for and ``PLAN_RINGS`` rings around them, so pushes that move by a
        ring or two keep it, this frame and the next through the memory) and number at least
        1 / ``PLAN_SHRINK`` of those: a larger region gives the same offsets (0 beyond the reach)."""
        if (self._plan is not None and held.size * PLAN_SHRINK >= self._plan_built
                and self._plan_held[held].all()):
            return self._plan
        mark = np.zeros(self.topo.n_verts, dtype=bool)
        mark[held] = True
        dist = ring_distance(self.topo, mark, int(self.settings.offset_iterations) + PLAN_RINGS)
        if not (dist > 0).any():
            self._plan = None
            return None
        self._plan_held = (dist >= 0) & (dist <= PLAN_RINGS)
        self._plan_built = held.size
        self._plan = RegionSmoother(self.topo, (dist >= 0).nonzero()[0])
        return self._plan

    # -- final pass -----------------------------------------------------------------------------

    def _final(self, out, check=None):
        """The final pass on ``check`` (None: every vertex); returns whether it moved any."""
        margin = max(self.settings.final_margin, self._margin)
        first = check is None  # check: None, every vertex; else the vertices moved in the previous round
        moved = False
        for rnd in range(FINAL_ROUNDS + 1):
            found = self._final_inside(out, check)
            if not found:
                break
            idx, per_body = self._group(found)
            self.final_pushed[idx] = True
            moved = True
            if rnd == 0 and first:
                depth = np.max([d for *_, d in per_body], axis=0)
                self.stats.final_pushed = int(idx.size)
                self.stats.max_depth_before = max(self.stats.max_depth_before, float(depth.max()))
            p = out[idx].astype(np.float64)
            if rnd < FINAL_ROUNDS:
                out[idx] = self._exit(idx, p, per_body, margin)[0].astype(np.float32)
            else:
                self.stats.marched = int(idx.size)
                out[idx] = self._march_out(p, per_body, margin, idx)
            check = idx
        return moved

    def _final_inside(self, out, check):
        """Exact inside answers for the vertices to check: {body index: (idx, q, n, depth)}."""
        t0 = time.perf_counter()
        found = {}
        pts = out if check is None else out[check]  # float32
        cols = np.ascontiguousarray(pts.T).T  # (N, 3), its columns contiguous: quicker box tests
        for bi, (body, st) in enumerate(zip(self.bodies, self._states)):
            inb = body.in_box(cols, self._grow[bi]).nonzero()[0]
            if inb.size == 0:
                continue
            if self._exempt[bi] is not None:
                inb = inb[~self._exempt[bi][inb if check is None else check[inb]]]
            idx = inb if check is None else check[inb]
            p32 = pts.take(inb, axis=0)  # take: quicker than fancy indexing for rows
            # certified outside: within the radius of an exact "outside" answer. The distance is
            # taken in float32 (each operation rounds by at most 2^-24 relative), so the radius
            # is shortened by 1e-5 relative, and radii too small for float32 squares are not used.
            r = st.radius[idx]
            gap = _norm(p32 - st.anchor.take(idx, axis=0))
            cert = (gap < r * np.float32(1 - 1e-5)) & (r > 1e-15) & ~st.inside[idx]
            keep = (~cert).nonzero()[0]
            if keep.size == 0:
                continue
            idx, p = idx[keep], p32[keep].astype(np.float64)
            clear = self._beyond_support(bi, idx, p, 0.0)  # pushed out over a convex part, mostly
            if clear.any():
                idx, p = idx[~clear], p[~clear]
                if idx.size == 0:
                    continue
            vi, q, n, d = self._inside_of(body, st, idx, p, exact_nearest=True)
            if vi.size:
                found[bi] = (vi, q, n, d)
        self.stats.ms_inside += (time.perf_counter() - t0) * 1e3
        return found

    def _group(self, found):
        """Inside vertices and, per body holding some, (body index, contains, q, n, depth) aligned with them."""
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
            per_body.append((bi, contains, qq, nn, dd))
        return idx, per_body

    def _march_out(self, p, per_body, margin, idx):
        """Fallback of the final pass for vertices ``idx`` at ``p``: march along the summed push
        directions until outside every body, then bisect back towards the last inside point.
        Returns float32 points, each checked outside (at worst just outside the bodies' common box)."""
        m = len(p)
        d = np.zeros((m, 3))
        for _, contains, _, n, _ in per_body:
            d[contains] += n[contains]
        length = _norm(d)
        first = np.zeros((m, 3))
        for _, contains, _, n, _ in reversed(per_body):
            first[contains] = n[contains]
        d = np.where(length[:, None] > 1e-9, d / np.maximum(length, 1e-300)[:, None], first)
        lo = np.min([b.lo - g for b, g in zip(self.bodies, self._grow)], axis=0)
        hi = np.max([b.hi + g for b, g in zip(self.bodies, self._grow)], axis=0)
        span = float(np.linalg.norm(hi - lo)) + margin
        t_in = np.zeros(m)
        t_out = np.full(m, np.inf)
        y_out = np.zeros((m, 3), dtype=np.float32)
        t = np.max([dd for *_, dd in per_body], axis=0) + margin
        active = np.arange(m)
        for _ in range(MARCH_STEPS):
            y = (p[active] + d[active] * t[active, None]).astype(np.float32)
            ins, dep = self._exits.inside_any(y.astype(np.float64), need_depth=True, vertices=idx[active])
            done = active[~ins]
            t_out[done], y_out[done] = t[done], y[~ins]
            t_in[active[ins]] = t[active[ins]]
            t[active[ins]] += np.maximum(dep[ins], margin) + margin
            active = active[ins & (t[active] < 2 * span)]
            if active.size == 0:
                break
        left = (~np.isfinite(t_out)).nonzero()[0]
        if left.size:  # the exit of the common box: outside every body
            with np.errstate(divide="ignore", invalid="ignore"):
                dl = d[left]
                exit_t = np.where(dl > 0, (hi + margin - p[left]) / dl, np.where(dl < 0, (lo - margin - p[left]) / dl, np.inf))
            te = np.min(exit_t, axis=1) + margin
            te = np.where(np.isfinite(te), te, 0.0)
            y = (p[left] + dl * te[:, None]).astype(np.float32)
            outside_box = np.ones(left.size, dtype=bool)
            for b, grow in zip(self.bodies, self._grow):
                outside_box &= ~b.in_box(y.astype(np.float64), grow)
            y[~outside_box] = (hi + 2 * margin + 1.0).astype(np.float32)  # cannot happen; be safe
            t_out[left], y_out[left] = te, y
        for _ in range(BISECT_STEPS):  # back towards the surface, keeping a checked outside point
            mid = 0.5 * (t_in + t_out)
            y = (p + d * mid[:, None]).astype(np.float32)
            ins = self._exits.inside_any(y.astype(np.float64), vertices=idx)
            t_in = np.where(ins, mid, t_in)
            t_out = np.where(ins, t_out, mid)
            y_out[~ins] = y[~ins]
        return y_out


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


def face_the_cloth(bodies, positions, open_depth: float, contact: float = 0.0):
    """The bodies, each open one turned to face the cloth where ``positions`` (the simulated
    cloth) lies mostly behind it: (bodies, names of those turned). Cloth within ``contact`` of a
    body's surface rests on it and does not vote (``CONTACT``).

    An open body is one-sided, and its side is its normals'. A ground plane or a table top whose
    normals point down (a render mesh or an imported floor beside the simulation's collider) had
    the cloth resting on it behind it, within open_depth: every vertex was pushed through it.
    The simulation keeps cloth out of its colliders, so of the cloth within open_depth of an open
    body, the larger part is on its front; where most of it is behind (``FACING_MAJORITY``), the
    normals are the wrong way. Voted on at most ``FACING_SAMPLE`` of the vertices near the body,
    spread over the cloth."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    out, turned = [], []
    for body in bodies:
        if body.closed or body.empty or open_depth <= 0:
            out.append(body)
            continue
        near = body.in_box(p, open_depth).nonzero()[0]
        if near.size > FACING_SAMPLE:
            near = near[np.linspace(0, near.size - 1, FACING_SAMPLE).astype(np.int64)]
        cls = body.classify(p[near], open_depth=open_depth, need_nearest=False)
        clear = cls.dist > contact
        behind = int(np.count_nonzero(cls.inside & clear))
        front = int(np.count_nonzero(~cls.inside & clear & (cls.dist <= open_depth)))
        if behind > FACING_MAJORITY * front:
            body = body.flipped()
            turned.append(body.name)
        out.append(body)
    return out, turned


def kept_behind(topo: Topology, bodies, positions, open_depth: float):
    """Per body, (the vertices that meet an open body from behind (V,) bool, None: none, and for
    closed bodies; how many of them the simulated cloth ``positions`` has inside its slab).

    Blender's cloth collides with both sides of a plane, and a render mesh's table top overhangs
    the simulation's collider: a tablecloth hangs under the top, into the slab a one-sided open
    body counts as inside. Pushed out through the top or past the rim every frame, it popped. So
    cloth meets an open body from the side the simulation has it on (``Body.open_sides``): cloth
    round the surface (past its rim below it, or deeper behind it than the slab) and cloth
    inside the slab that came round the rim meet it from behind, the rest from the front. Of the
    cloth inside the slab, each connected patch came round the rim where more of the cloth edges
    leaving it go to cloth round the surface than to cloth in front of it (through it): a patch
    that sank in from the front is pushed out as before. On a body that is not one plane, cloth
    deeper than the slab counts where it borders such a patch (``_sides_from_the_rim``)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = topo.n_verts
    out = []
    for body in bodies:
        if body.closed or body.empty or open_depth <= 0:
            out.append((None, 0))
            continue
        near = body.in_box(p, 2.0 * open_depth).nonzero()[0]
        side = np.ones(n, dtype=np.int8)
        if body.plane is not None:  # a floor or a table top answers most points without a query
            side[near] = body.open_sides(p[near], open_depth)
        else:
            _sides_from_the_rim(topo, body, p, near, open_depth, side)
        behind = side < 0
        if behind.any():
            e = topo.edges
            bu, bv = behind[e[:, 0]], behind[e[:, 1]]
            label = component_labels(n, e[bu & bv])
            one = bu ^ bv
            first = bu[one]
            inner = np.where(first, e[one, 0], e[one, 1])
            through = side[np.where(first, e[one, 1], e[one, 0])] > 0
            patch = label[inner]
            came = np.bincount(patch, weights=~through, minlength=n) > np.bincount(patch, weights=through, minlength=n)
            behind &= came[label]
        back = behind | (side == 0)
        out.append((back if back.any() else None, int(np.count_nonzero(behind))))
    return out


def _sides_from_the_rim(topo, body, p, near, open_depth, side):
    """``Body.open_sides`` into ``side`` for the cloth ``near`` (in the body's box) that lies near
    its rim, and for the cloth inside its slab connected to that (grown ring by ring): the cloth
    inside the slab that came round the rim, and the cloth around it (the rest is taken as in
    front). Classifying all the cloth in the box took 130 ms a frame at 100k vertices."""
    rim = near[body.near_rim(p[near], 2.0 * open_depth)]
    side[rim] = body.open_sides(p[rim], open_depth)
    known = np.ones(topo.n_verts, dtype=bool)  # outside the box: farther than 2 open_depth, in front
    known[near] = False
    known[rim] = True
    grow = rim[side[rim] < 0]
    while grow.size:
        nb = topo.neighbours_of(grow)
        ring = np.unique(nb[~known[nb]])
        side[ring] = body.open_sides(p[ring], open_depth)
        known[ring] = True
        grow = ring[side[ring] < 0]


@lru_cache(maxsize=4)
def _priority(n):
    """The seeds' random priority of ``n`` vertices (a fixed permutation; read-only, shared by
    the resolvers of every frame)."""
    out = np.random.default_rng(0x5EED).permutation(n).astype(np.int64)
    out.flags.writeable = False
    return out


def _middle(values):
    """The middle value of ``values`` (N,) in sorted order, or the middle two for even N, as
    ``np.partition`` puts them: partitioned among the values between two bounds from a sample
    (``MEDIAN_SAMPLE``) when the ranks fall between them, as they nearly always do (every value
    is compared with the bounds: exact; at 200k values, a quarter of partitioning them all)."""
    n = values.size
    ranks = [n // 2 - 1, n // 2] if n % 2 == 0 else [n // 2]
    step = n // MEDIAN_SAMPLE
    if step >= 4:
        sample = np.sort(values[::step])
        mid, width = sample.size // 2, 3 * int(np.sqrt(sample.size))  # ~6 deviations of the sample median's rank
        lo, hi = sample[max(mid - width, 0)], sample[min(mid + width, sample.size - 1)]
        below = int(np.count_nonzero(values < lo))
        inner = values >= lo
        inner &= values <= hi
        between = values[inner]  # ranks below .. below + size - 1 (NaN, after every number, not among them)
        if below <= ranks[0] and below + between.size > ranks[-1]:
            return np.partition(between, [r - below for r in ranks])[ranks[0] - below:ranks[-1] + 1 - below]
    return np.partition(values, ranks)[ranks[0]:ranks[-1] + 1]


def _box_codes(cols, body):
    """Per point of ``cols`` (3, N) float32, six bits: below and above ``body``'s box along each
    axis. A segment's bounding box meets the body's box exactly when its ends share no bit. (The
    bounds rounded to float32 by ``float32_bounds``: the same answers as in float64.)"""
    lo, hi = float32_bounds(body.lo, body.hi)
    code = np.zeros(cols.shape[1], dtype=np.uint8)
    for k in range(3):
        code |= (cols[k] < lo[k]).view(np.uint8) << np.uint8(2 * k)
        code |= (cols[k] > hi[k]).view(np.uint8) << np.uint8(2 * k + 1)
    return code


def _in_empty_cells(grid, a, b):
    """Whether each segment a-b (E, 3) float64 lies within cells of a body's ``ColumnGrid`` that
    are all unmarked: then it meets no triangle of the body (every triangle's box, padded, is
    marked, and both boxes' cells come from the same monotone rounding, so boxes that meet share
    a cell). Segments reaching more than two cells along an axis are not looked at (False)."""
    i0, i1 = grid.ijk(np.minimum(a, b)), grid.ijk(np.maximum(a, b))
    ny, nz = int(grid.dims[1]), int(grid.dims[2])
    hit = np.any(i1 - i0 > 1, axis=1)
    for dx in (0, 1):  # the eight corners of at most 2 x 2 x 2 cells cover them
        ix = np.minimum(i0[:, 0] + dx, i1[:, 0]) * ny
        for dy in (0, 1):
            ixy = (ix + np.minimum(i0[:, 1] + dy, i1[:, 1])) * nz
            for dz in (0, 1):
                hit |= grid.marked[ixy + np.minimum(i0[:, 2] + dz, i1[:, 2])]
    return ~hit


def _nonzero_rows(a):
    """Indices of the rows of ``a`` (V, 3) with a nonzero entry (column by column: ``any(axis=1)``
    over three columns is several times slower)."""
    m = a != 0
    return (m[:, 0] | m[:, 1] | m[:, 2]).nonzero()[0]


def _same_mesh(verts, tris, body):
    """Whether ``body`` has exactly these vertices and triangles (the same arrays, or equal ones)."""
    return ((verts is body.verts or (verts.shape == body.verts.shape and np.array_equal(verts, body.verts)))
            and (tris is body.tris or (tris.shape == body.tris.shape and np.array_equal(tris, body.tris))))


def _first_hit(body, origins, directions, max_dist):
    """Distance along each ray to the first triangle of ``body`` within ``max_dist``, inf where
    none: the query's ``first_hit`` (``body_query.BVHQuery``), else the numpy reference."""
    if len(origins) == 0:
        return np.zeros(0)
    hit = getattr(body.query, "first_hit", None)
    if hit is not None:
        return np.asarray(hit(origins, directions, max_dist), dtype=np.float64)
    return first_hit_numpy(body.verts, body.tris, origins, directions, max_dist)


def _is_local_max(values, nbs, rings):
    """values[i] is the largest within ``rings`` rings (nbs: batch neighbour slots, sentinel last)."""
    cur = values
    for _ in range(rings):
        ext = np.concatenate([cur, [np.iinfo(np.int64).min]])
        for j in range(nbs.shape[1]):  # column by column: max(axis=1) over a few slots is much slower
            cur = np.maximum(cur, ext.take(nbs[:, j]))
    return (values == cur) & (values >= 0)


def _gather(x, idx, dtype=np.float32):
    """``x[:, idx].T`` of the iterations' positions x (3, V) as a new (M, 3) array of ``dtype``: a
    take per coordinate (about 3x quicker than indexing both axes, the same values)."""
    out = np.empty((len(idx), 3), dtype=dtype)
    for k in range(3):
        out[:, k] = x[k].take(idx)
    return out


def _scatter(x, idx, rows, op=None):
    """``x[:, idx] = rows.T`` (rows (M, 3), cast to x's type), or with ``op`` (np.add, np.subtract)
    ``x[:, idx] op= rows.T``: per coordinate, about twice as quick, the same values (the same
    last-written-wins for repeated indices)."""
    for k in range(3):
        xk = x[k]
        xk[idx] = rows[:, k] if op is None else op(xk.take(idx), rows[:, k])


def _in_box(x, lo, hi):
    """Indices of the columns of x (3, V) inside the box [lo, hi]."""
    m = (x[0] >= lo[0]) & (x[0] <= hi[0])
    m &= (x[1] >= lo[1]) & (x[1] <= hi[1])
    m &= (x[2] >= lo[2]) & (x[2] <= hi[2])
    return m.nonzero()[0]
