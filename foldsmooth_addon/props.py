"""The stack of FoldSmooth layers on a source (simulated) object, as Blender properties.

Property names are the documented setting names (the panel's Python API and ``--set`` in the
headless bake). Defaults are the core's; hard limits are the closure of the core's valid ranges,
so an open bound (``leave_ratio = 1``) or a cross-field rule (μ < −λ) typed in Python reaches the
core's validation and shows as the layer's message. ``settings.py`` turns a layer into the core's
dataclasses; the read-only status comes from ``runtime`` (not saved in the .blend).
"""

import math
import re
import uuid

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from . import runtime
from .core import pipeline
from .core.collision import CollisionSettings
from .core.smoothing import MAX_ITERATIONS, SmoothSettings, taubin_stable

_LAYER = pipeline.LayerSettings()
_DET = pipeline.DetectionSettings()
_WEI = pipeline.WeightSettings()
_SMO = SmoothSettings()
_COL = CollisionSettings()

TARGET_ITEMS = (
    ("SMALL", "Small Folds", "Smooth the small wrinkles away, keep the detected big folds (w_s = 1 - w_f)"),
    ("BIG", "Big Folds", "Smooth the detected folds away, keep the small wrinkles (w_s = w_f)"),
    ("ALL", "Everything", "Smooth everywhere (or where painted): no detection"),
)
SMOOTH_ITEMS = (
    ("LAPLACIAN", "Laplacian", "Each vertex moves toward the mean of its neighbours"),
    ("FUJIWARA", "Fujiwara", "Neighbours weighted by inverse edge length: keeps uneven spacing better"),
    ("TAUBIN", "Taubin", "Alternating λ and μ steps: smooths without shrinking the cloth"),
    ("DELTA_MUSH", "Delta Mush", "Smooths the deformation, keeps the rest mesh's details"),
)
INNER_ITEMS = SMOOTH_ITEMS[:3]
BOUNDARY_ITEMS = (
    ("FREE", "Free", "Open borders (hems, cuffs) are smoothed like the rest and may shrink in"),
    ("PINNED", "Pinned", "Open borders stay where the simulation put them"),
    ("SLIDE", "Slide", "Open borders are smoothed along themselves only and stay on their outline"),
    ("ALONG", "Along", "Open borders are smoothed along themselves as the cloth beside them is, and may leave "
     "their outline: a hem loses its folds with the cloth above it"),
)
FALLOFF_ITEMS = (
    ("CONSTANT", "Constant", "Grown vertices get the full weight of the fold crest"),
    ("LINEAR", "Linear", "The weight fades with the ring distance from the fold crest"),
)
REFERENCE_ITEMS = (
    ("SMOOTHED", "Smoothed", "Compare face angles with the cloth smoothed on this frame"),
    ("REST", "Rest Mesh", "Compare face angles with the rest mesh (the stack's rest source)"),
)
REST_ITEMS = (
    ("MESH", "Source Mesh", "The source object's own mesh data, before its modifiers (the cloth's rest shape)"),
    ("OBJECT", "Object", "Another mesh object with the same vertex count (e.g. a T-pose garment)"),
)


def _length(name, description, default, minimum=0.0, **kw):
    return FloatProperty(name=name, description=description, default=default, min=minimum, subtype="DISTANCE",
                         unit="LENGTH", precision=4, **kw)


def _factor(name, description, default, minimum=0.0, maximum=1.0, update=None):
    return FloatProperty(name=name, description=description, default=default, min=minimum, max=maximum,
                         subtype="FACTOR", update=update)


def _iterations(name, description, default, minimum=1, maximum=MAX_ITERATIONS):
    return IntProperty(name=name, description=description, default=default, min=minimum, max=maximum,
                       soft_max=min(maximum, 200))


def _fold_size_update(self, context):
    from . import settings  # settings imports this module
    settings.derive_from_fold_size(self)


#: Taubin's pass band: the μ a layer takes where raising λ left its μ invalid or unstable; a
#: switch to Taubin whose λ and μ cannot make a stable pair (every preset's λ 0.8 with any valid μ
#: grows the finest wrinkles: the cloth blew up) takes the core's own pair instead (λ 0.5, μ -0.53).
TAUBIN_PASS_BAND = 0.1


def _taubin_pair(lam: float, mu: float, switched: bool) -> tuple[float, float]:
    """(λ, μ) for a layer using Taubin: as they are when stable; else μ for this λ (its pass band,
    else just under -λ) when one is stable, else (a method just switched to Taubin) Taubin's pair."""
    if taubin_stable(lam, mu):
        return lam, mu
    for candidate in (lam / (TAUBIN_PASS_BAND * lam - 1.0), -lam - 0.01):
        if taubin_stable(lam, candidate):
            return lam, candidate
    return (_SMO.lam, _SMO.mu) if switched else (lam, mu)


def _taubin_update(prefix: str, switched: bool):
    """The update of a setting that can make the ``<prefix>_lambda`` / ``<prefix>_mu`` pair
    Taubin's or change it (``_taubin_pair``; ``switched``: the method's)."""
    def update(self, context):
        if prefix == "smooth":
            taubin = self.smooth_method == "TAUBIN" or (self.smooth_method == "DELTA_MUSH" and self.delta_inner == "TAUBIN")
        else:
            taubin = self.detection_method == "TAUBIN"
        now = (getattr(self, f"{prefix}_lambda"), getattr(self, f"{prefix}_mu"))
        pair = _taubin_pair(*now, switched) if taubin else now
        if pair != now:
            setattr(self, f"{prefix}_lambda", pair[0])
            setattr(self, f"{prefix}_mu", pair[1])
    return update


def _own_length(self, context):
    """A fold-size length set by hand is the artist's: an animated fold size no longer derives it."""
    self.derived_fold_size = 0.0


#: The most bytes a layer's name holds: its vertex groups ("<name> Smooth") and point attributes
#: ("fs_<name>_smooth") must fit Blender's 63 (longer, a group's name was cut to a prefix two
#: layers shared, and an attribute was not made at all: every frame failed). Cut by the rename,
#: on a character's boundary: the property's own ``maxlen`` cuts bytes, and a name cut inside a
#: character could not be read back.
NAME_BYTES = 48


#: The vertex group of the collision weight on the output (the stack's, over its layers).
COLLISION_GROUP = "FoldSmooth Collision"


def group_names(layer_name: str) -> tuple[str, str]:
    """Vertex groups of a layer's fold weight (w_f) and smoothing weight (w_s) on the output."""
    return f"{layer_name} Fold", f"{layer_name} Smooth"


def written_groups(stack) -> set:
    """The vertex groups a stack writes on its output every frame (its layers' and the collision's)."""
    return {COLLISION_GROUP, *(g for layer in stack.layers for g in group_names(layer.name))}


def _groups_switched(self, context):
    """Write Vertex Groups off: the groups written so far go (left, they held their last frame's
    weights while the attributes moved on, and a modifier masked by one used those)."""
    runtime.get(self.uid).group_levels.clear()
    output = self.output
    if self.write_vertex_groups or output is None or output.library is not None:
        return
    for name in written_groups(self):
        group = output.vertex_groups.get(name)
        if group is not None:
            output.vertex_groups.remove(group)


def attribute_name(group: str) -> str:
    """The float point attribute beside a vertex group (Blender refuses an attribute named like
    a vertex group): ``"Smooth Small Folds Fold"`` → ``"fs_smooth_small_folds_fold"``; lower
    case, runs of other characters than letters and digits one ``_``, no leading ``foldsmooth_``."""
    slug = re.sub(r"[^0-9a-z]+", "_", group.lower()).strip("_")
    return "fs_" + (slug[len("foldsmooth_"):] if slug.startswith("foldsmooth_") else slug)


def _name_key(name: str) -> str:
    """Two layer names with the same key would write the same attributes ("Skirt", "skirt" and
    "FoldSmooth Skirt"; "ééé" and "FoldSmooth": fs_fold)."""
    return attribute_name(group_names(name)[0])


def _fitted(name: str, room: int) -> str:
    """``name`` cut to at most ``room`` bytes of UTF-8, never inside a character."""
    return name.encode()[:room].decode(errors="ignore")


def unique_layer_name(stack, base: str, skip=None) -> str:
    """``base`` (cut to ``NAME_BYTES``; empty: "Layer"), or ``base.001``, ``base.002``, ... when
    another layer of the stack has it, or one its attributes would share (``_name_key``): a
    layer's name prefixes the vertex groups and attributes it writes, which two layers must not
    share."""
    base = _fitted(base, NAME_BYTES) if base.strip() else "Layer"
    keys = {_name_key(layer.name) for layer in stack.layers if layer != skip}
    if _name_key(base) not in keys:
        return base
    # as Blender names copies: "Skirt.001" gives "Skirt.002"
    stem = _fitted(re.sub(r"\.\d{3}$", "", base), NAME_BYTES - 4)
    k = 1
    while _name_key(f"{stem}.{k:03d}") in keys:
        k += 1
    return f"{stem}.{k:03d}"


_renaming = False


def _layer_renamed(self, context):
    """A renamed layer stays unique, and its vertex groups and attributes on the output are
    renamed with it (else they would stay behind, frozen, beside the new ones)."""
    global _renaming
    if _renaming:
        return
    stack = self.id_data.foldsmooth
    old = self.written_name
    over = self.id_data.override_library
    library = next((other for other in (over.reference.foldsmooth.layers if over and over.reference else ())
                    if other.uid == self.uid), None)
    _renaming = True
    try:
        # a library layer of an override keeps its name: Blender matches the layers by name when it
        # reads the override, and would take a renamed one for a layer of the shot's own, beside it
        self.name = library.name if library is not None else unique_layer_name(stack, self.name, skip=self)
        self.written_name = self.name
    finally:
        _renaming = False
    if old and old != self.name and stack.output is not None:
        out = stack.output
        for a, b in zip(group_names(old), group_names(self.name)):
            group = out.vertex_groups.get(a)
            if group is not None and out.vertex_groups.get(b) is None:
                group.name = b
            attr = out.data.attributes.get(attribute_name(a))
            if attr is not None and out.data.attributes.get(attribute_name(b)) is None:
                attr.name = attribute_name(b)
        runtime.forget_written_groups()


class FOLDSMOOTH_PG_layer(bpy.types.PropertyGroup):
    """One layer: detection, weights, smoothing, mask and collision settings."""

    uid: StringProperty(name="ID", description="Identifies the layer's per-frame state (not its name)")
    name: StringProperty(name="Name", default="Layer", update=_layer_renamed,
                         description="The layer's label; its vertex groups on the output are named after it")
    written_name: StringProperty(options={"HIDDEN"}, description="The name its vertex groups were given")
    derived_fold_size: FloatProperty(options={"HIDDEN"}, description="The fold size the preset's lengths were last "
                                     "derived for: an animated fold size gets its frame's (0: never, or set by hand)")
    enabled: BoolProperty(name="Enabled", description="Evaluate this layer; a disabled layer passes the cloth on unchanged",
                          default=_LAYER.enabled)
    preset: StringProperty(name="Preset", description="The preset this layer was filled from: changing the fold "
                           "size re-derives its dependent lengths")
    target: EnumProperty(name="Smooth", description="Which folds the layer smooths away", items=TARGET_ITEMS,
                         default=_LAYER.target)
    factor: _factor("Factor", "Strength of the whole layer: 0 leaves the cloth as it came, 1 applies it fully",
                    _LAYER.factor)

    # -- detection --------------------------------------------------------------------------
    detect_position: BoolProperty(name="Position", default=_DET.position,
                                  description="Find folds by how far the cloth moves when it is smoothed")
    detect_angle: BoolProperty(name="Angle", default=_DET.angle,
                               description="Find folds and crumpling by how the angle between neighbouring faces changes")
    along_normal: BoolProperty(name="Along Normal", default=_DET.along_normal,
                               description="Measure the move along the smoothed normal only (ignores sliding in the surface)")
    curvature_relief: BoolProperty(name="Curvature Relief", default=_DET.curvature_relief,
                                   description="Measure the move against its average around each vertex, so that the "
                                   "garment's own curvature (a sleeve, a skirt over the hips) is not taken for a fold")
    d_max: _length("Threshold", "Without a fold size: a vertex that moves more than this when the cloth is "
                   "smoothed is a fold crest", _DET.d_max)
    ang_max: FloatProperty(name="Angle Threshold", subtype="ANGLE", default=_DET.ang_max, min=0.0, max=math.pi,
                           description="An edge whose face angle differs from the reference by more than this marks a fold")
    angle_reference: EnumProperty(name="Reference", items=REFERENCE_ITEMS, default=_DET.angle_reference,
                                  description="What the face angles are compared with")
    use_fold_size: BoolProperty(name="Use Fold Size", default=_DET.fold_size is not None,
                                description="Detect by fold width: folds wider than the fold size are big, narrower ones small")
    fold_size: _length("Fold Size", "Width (trough to trough) that separates small folds from big ones; changing "
                       "it rescales the preset's other lengths", 0.1, minimum=1e-6, update=_fold_size_update)
    use_fold_height: BoolProperty(name="Use Fold Height", default=_DET.fold_height is not None,
                                  description="Set the sensitivity as a length (off: 0.07 × the fold size)")
    fold_height: _length("Fold Height", "Sensitivity: a fold of the fold size's width counts as big from about "
                         "3 × this tall (peak to trough); lower finds lower folds", 0.01, minimum=1e-6,
                         update=_own_length)
    iterations_override: BoolProperty(name="Keep Iterations", default=_DET.iterations_override,
                                      description="Use the detection iterations below even when a fold size is set")
    detection_method: EnumProperty(name="Detection Smoothing", items=INNER_ITEMS, default=_DET.smoothing.method,
                                   description="How the detection mesh is smoothed", update=_taubin_update("detection", True))
    detection_iterations: _iterations("Detection Iterations", "Smoothing iterations of the detection mesh "
                                      "(without a fold size)", _DET.smoothing.iterations)
    detection_lambda: _factor("Detection λ", "Step of each detection smoothing iteration", _DET.smoothing.lam,
                              update=_taubin_update("detection", False))
    detection_mu: FloatProperty(name="Detection μ", default=_DET.smoothing.mu, min=-1.5, max=0.0,
                                description="Taubin's shrink-compensating step (must be below −λ)")
    detection_boundary: EnumProperty(name="Detection Borders", items=BOUNDARY_ITEMS, default=_DET.smoothing.boundary,
                                     description="How open borders move while the detection mesh is smoothed")
    detection_chebyshev: BoolProperty(name="Fast Detection Steps", default=_DET.smoothing.chebyshev,
                                      description="Same Laplacian result in about √N steps (Chebyshev acceleration; Laplacian only)")

    # -- weights & temporal -------------------------------------------------------------------
    spread_rings: IntProperty(name="Spread Rings", default=_WEI.spread_rings, min=0, max=100,
                              description="Grow each fold crest by this many rings of neighbours")
    use_spread_distance: BoolProperty(name="Spread by Distance", default=_WEI.spread_distance is not None,
                                      description="Grow the crests by a length instead of a ring count")
    spread_distance: _length("Spread Distance", "Grow each fold crest by this distance over the cloth", 0.05,
                             update=_own_length)
    falloff: EnumProperty(name="Falloff", items=FALLOFF_ITEMS, default=_WEI.falloff,
                          description="Weight of the grown vertices")
    weight_iterations: IntProperty(name="Weight Smoothing", default=_WEI.smooth_iterations, min=0, max=1000,
                                   description="Soften the fold weights' edges over the cloth (crests keep 1)")
    hysteresis: BoolProperty(name="Hysteresis", default=_WEI.hysteresis,
                             description="A fold crest stays until its score drops below the leave ratio: no flicker")
    leave_ratio: _factor("Leave Ratio", "With hysteresis: a crest leaves when its score falls below this "
                         "fraction of the threshold", _WEI.leave_ratio)
    score_blend: FloatProperty(name="Score Filter", default=_WEI.score_blend, min=0.0, max=1.0, subtype="FACTOR",
                               description="Low-pass the detection score over frames where it falls: a fold at the "
                               "threshold stops flickering and a fold that goes is let go slowly (0 = off)")
    score_rise: FloatProperty(name="Score Filter Rising", default=_WEI.score_rise, min=0.0, max=1.0, subtype="FACTOR",
                              description="The same low-pass where the score rises: keep it low so that a fold that "
                              "forms is smoothed as it grows, not after it has formed (0 = off)")
    seed_softness: FloatProperty(name="Seed Softness", default=_WEI.seed_softness, min=0.0, max=1.0, subtype="FACTOR",
                                 description="The fold weight rises with the score from (1 - softness) × the "
                                 "threshold up to it, instead of jumping at it: growing folds are smoothed "
                                 "progressively, without a pop (0 = off)")
    weight_step: FloatProperty(name="Weight Fall", default=_WEI.weight_step, min=0.0, max=1.0, subtype="FACTOR",
                               description="The most a fold weight falls per frame (1 = off): folds that go fade "
                               "out over 1 / step frames instead of popping")
    weight_rise: FloatProperty(name="Weight Rise", default=_WEI.weight_rise, min=0.0, max=1.0, subtype="FACTOR",
                               description="The most a fold weight rises per frame (1 = off: follow the score)")
    temporal_blend: _factor("Temporal Blend", "Mix in the previous frame's fold weights (0 = off): steadier, "
                            "with a lag", _WEI.temporal_blend)
    use_move_step: BoolProperty(name="Limit Moves", default=_LAYER.move_step is not None,
                                description="Limit how much the layer's move of each vertex changes per frame")
    move_step: _length("Move Step", "The most the layer's move of a vertex changes from one frame to the next: a "
                       "fold taken at once, or a push-out that changes side, comes in over a few frames instead of "
                       "popping (the final collision pass still pushes out of the bodies)", 0.01, minimum=1e-6)

    # -- smoothing ----------------------------------------------------------------------------
    smooth_method: EnumProperty(name="Method", items=SMOOTH_ITEMS, default=_SMO.method,
                                description="How the cloth is smoothed where the smoothing weight allows",
                                update=_taubin_update("smooth", True))
    smooth_iterations: _iterations("Iterations", "Smoothing iterations (without a smoothing width)", _SMO.iterations)
    smooth_lambda: _factor("λ", "Step of each smoothing iteration", _SMO.lam, update=_taubin_update("smooth", False))
    smooth_mu: FloatProperty(name="μ", default=_SMO.mu, min=-1.5, max=0.0,
                             description="Taubin's shrink-compensating step (must be below −λ)")
    boundary: EnumProperty(name="Borders", items=BOUNDARY_ITEMS, default=_SMO.boundary,
                           description="How open borders (hems, cuffs) move while smoothing")
    delta_inner: EnumProperty(name="Delta Mush Smoothing", items=INNER_ITEMS, default=_SMO.inner,
                              description="The smoothing Delta Mush applies to the rest and the deformed mesh",
                              update=_taubin_update("smooth", True))
    smooth_chebyshev: BoolProperty(name="Fast Steps", default=_SMO.chebyshev,
                                   description="Same Laplacian result in about √N steps (Chebyshev acceleration; Laplacian only)")
    use_smooth_width: BoolProperty(name="Use Smoothing Width", default=_LAYER.smooth_width is not None,
                                   description="Derive the iterations from the width of the folds to remove")
    smooth_width: _length("Smoothing Width", "Folds this wide are smoothed down to the kept fraction", 0.1,
                          minimum=1e-6, update=_own_length)
    smooth_keep: _factor("Keep", "Fraction of their height the smoothing-width folds keep", _LAYER.smooth_keep)
    keep_shape: BoolProperty(name="Keep Shape", default=_LAYER.keep_shape,
                             description="Smooth only the wrinkles: what is wider than the smoothing's reach (a "
                             "sleeve's roundness, cloth over a shoulder) keeps its shape instead of shrinking")

    # -- mask -----------------------------------------------------------------------------------
    mask_group: StringProperty(name="Mask", description="Vertex group that limits the layer (empty: everywhere); "
                               "painted on the output object unless 'On Source'")
    mask_on_source: BoolProperty(name="On Source", default=False,
                                 description="Read the mask from the source object's vertex groups instead of the output's")
    invert_mask: BoolProperty(name="Invert", default=_LAYER.invert_mask, description="Apply where the mask is 0")

    # -- collision ------------------------------------------------------------------------------
    use_collision: BoolProperty(name="Collision", default=True,
                                description="Push the smoothed cloth out of the stack's body")
    thickness: _length("Thickness", "Distance the pushed cloth keeps from the body's surface", _COL.thickness)
    collision_every: IntProperty(name="Every", default=_COL.every, min=1, max=MAX_ITERATIONS,
                                 description="Resolve collisions every n-th smoothing iteration")
    offset_iterations: IntProperty(name="Offset Smoothing", default=_COL.offset_iterations, min=0, max=1000,
                                   description="Blend the push-outs into the neighbourhood over this many iterations")
    offset_lambda: _factor("Offset λ", "Step of the push-out blending", _COL.offset_lambda)
    final_margin: _length("Final Margin", "How far outside the surface the final pass puts a vertex", _COL.final_margin)
    open_depth: _length("Open Depth", "Behind an open body's surface (no volume), how deep a vertex still counts "
                        "as inside", _COL.open_depth)
    collision_reuse: BoolProperty(name="Reuse Answers", default=_COL.reuse,
                                  description="Between iterations, test vertices against the last tangent plane or "
                                  "exit, and keep last frame's exit sides (the final pass always tests exactly)")

    # -- status (read-only, not saved) ------------------------------------------------------------
    error: StringProperty(name="Error", get=lambda self: runtime.layer_error(self.uid),
                          description="Why the layer did not run on the last frame")


class FOLDSMOOTH_PG_bake(bpy.types.PropertyGroup):
    """Where and which frames the Bake operator writes (see ``bake.py``)."""

    filepath: StringProperty(name="Cache File", subtype="FILE_PATH",
                             description="The PC2 file the bake writes (empty: //foldsmooth/<output object>.pc2, "
                             "next to the .blend)")
    use_scene_range: BoolProperty(name="Scene Range", default=True,
                                  description="Bake the scene's frame range (off: the range below)")
    frame_start: IntProperty(name="Start", default=1, description="First frame to bake")
    frame_end: IntProperty(name="End", default=250, description="Last frame to bake")
    weights: BoolProperty(name="Bake Weights", default=False,
                          description="Also write <file>.weights.pc2: per vertex x = fold weight, y = smoothing "
                          "weight, z = collision weight")
    is_baked: BoolProperty(name="Baked", get=lambda self: _is_baked(self),
                           description="The output plays a bake through its Mesh Cache modifier")


def _is_baked(bake_settings):
    from . import bake  # imported when first read: bake.py pulls in the evaluation modules
    return bake.is_baked(bake_settings.id_data.foldsmooth)


def _picked(name):
    def update(self, context):
        picked = getattr(self, name)
        setattr(self, f"{name}_picked", picked.name if picked is not None else "")
    return update


class FOLDSMOOTH_PG_stack(bpy.types.PropertyGroup):
    """The FoldSmooth stack of a source object: layers evaluated top to bottom into the output."""

    uid: StringProperty(name="ID", description="Identifies the stack's runtime state (survives renames)")
    output: PointerProperty(name="Output", type=bpy.types.Object,
                            poll=lambda self, obj: obj.type == "MESH" and obj != self.id_data,
                            description="The object that shows the result (same topology as the source)")
    #: an override may add layers of its own (the library's it can switch off, not remove or move)
    layers: CollectionProperty(type=FOLDSMOOTH_PG_layer, override={"LIBRARY_OVERRIDABLE", "USE_INSERTION"})
    active_layer_index: IntProperty(name="Active Layer", min=0)
    live: BoolProperty(name="Live", default=True, update=lambda self, context: runtime.forget(self.uid),
                       description="Recompute the stack on every frame change")
    keep_pins: BoolProperty(name="Keep Pins", default=True,
                            description="Vertices of the cloth's pin group keep the simulation's positions: "
                            "smoothing leaves them where the cloth is attached (collision still pushes any "
                            "found inside a body)")
    pin_group: StringProperty(name="Pin Group", default="",
                              description="Cloth played from a file (Alembic, PC2: no Cloth modifier, so no pin group "
                              "of its own): the vertex group of the source whose vertices Keep Pins holds")
    write_vertex_groups: BoolProperty(name="Write Vertex Groups", default=True, update=_groups_switched,
                                      description="Write the fold, smoothing and collision weights into vertex groups "
                                      "of the output every frame (attributes are written either way); off, the "
                                      "groups written so far are removed")
    body: PointerProperty(name="Body", type=bpy.types.Object, update=_picked("body"),
                          description="The body the cloth is pushed out of (its evaluated mesh of each frame)")
    body_collection: PointerProperty(name="Body Collection", type=bpy.types.Collection, update=_picked("body_collection"),
                                     description="Every object of this collection is a body too")
    close_holes: BoolProperty(name="Close Small Holes", default=True,
                              description="Close an open body's small holes (an arm without its hand, a neck: each "
                              "at most a tenth of the closed surface) by a cap across each rim, and weld its split "
                              "seams, so that it has an inside; off, an open body is a one-sided shell (cloth going "
                              "through a hole)")
    #: the names picked above: a body deleted is None once the file is opened again, and the
    #: stack says so instead of resolving nothing
    body_picked: StringProperty(options={"HIDDEN"})
    body_collection_picked: StringProperty(options={"HIDDEN"})
    rest_source: EnumProperty(name="Rest", items=REST_ITEMS, default="MESH",
                              description="The undeformed cloth: for Delta Mush, rest-angle detection and edge lengths")
    rest_object: PointerProperty(name="Rest Object", type=bpy.types.Object,
                                 poll=lambda self, obj: obj.type == "MESH",
                                 description="The rest shape when Rest is 'Object'")
    bake: PointerProperty(type=FOLDSMOOTH_PG_bake)

    # -- status (read-only, not saved) ------------------------------------------------------------
    last_frame: IntProperty(name="Last Frame", get=lambda self: runtime.status(self.uid).frame,
                            description="The frame the stack last computed")
    last_error: StringProperty(name="Error", get=lambda self: runtime.status(self.uid).error,
                               description="Why the stack did not run on the last frame")
    last_stats: StringProperty(name="Statistics", get=lambda self: runtime.status(self.uid).stats_json(),
                               description="The last frame's statistics as JSON (per layer: ms per stage, seeds, "
                               "smoothed, pushed, penetration left)")
    history: BoolProperty(name="History", get=lambda self: runtime.status(self.uid).history,
                          description="Whether the last frame followed the previous one (temporal state carried)")


def new_uid() -> str:
    return uuid.uuid4().hex


classes = (FOLDSMOOTH_PG_layer, FOLDSMOOTH_PG_bake, FOLDSMOOTH_PG_stack)


#: Saved properties are library-overridable: on an override of a linked cloth (an editable one),
#: the stack's edits and its pointers to overridden objects (the output) are kept in the shot
#: file; without it Blender resets them to the library's on every reload.
OVERRIDABLE = {"LIBRARY_OVERRIDABLE"}


def _overridable(cls):
    for name, prop in cls.__annotations__.items():
        if "get" not in prop.keywords and "override" not in prop.keywords:  # the read-only status is not saved
            cls.__annotations__[name] = prop.function(**{**prop.keywords, "override": OVERRIDABLE})


def register():
    for cls in classes:
        _overridable(cls)
        bpy.utils.register_class(cls)
    bpy.types.Object.foldsmooth = PointerProperty(type=FOLDSMOOTH_PG_stack, override=OVERRIDABLE)


def unregister():
    del bpy.types.Object.foldsmooth
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
