"""A layer's Blender properties ↔ the core's frozen settings dataclasses, in one table.

``FIELDS`` maps every setting of ``LayerSettings`` (nested paths such as ``detection.smoothing.lam``)
to the layer property that holds it; an optional setting (None in the core) has a ``use_…``
toggle. ``layer_settings`` builds the dataclasses (the core validates them: its ``ValueError``
becomes the layer's message), ``fill_layer`` writes dataclasses back (presets), and
``derive_from_fold_size`` rescales a preset's dependent lengths when the artist changes the
fold size, as the panel and ``--set fold_size=…`` both do.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .core import presets
from .core.collision import CollisionSettings
from .core.pipeline import DetectionSettings, LayerSettings, WeightSettings
from .core.smoothing import SmoothSettings

#: (core path, layer property, toggle property for optional values or None)
FIELDS = (
    ("enabled", "enabled", None),
    ("target", "target", None),
    ("factor", "factor", None),
    ("invert_mask", "invert_mask", None),
    ("smooth_width", "smooth_width", "use_smooth_width"),
    ("smooth_keep", "smooth_keep", None),
    ("keep_shape", "keep_shape", None),
    ("detection.position", "detect_position", None),
    ("detection.angle", "detect_angle", None),
    ("detection.along_normal", "along_normal", None),
    ("detection.curvature_relief", "curvature_relief", None),
    ("detection.d_max", "d_max", None),
    ("detection.ang_max", "ang_max", None),
    ("detection.angle_reference", "angle_reference", None),
    ("detection.fold_size", "fold_size", "use_fold_size"),
    ("detection.fold_height", "fold_height", "use_fold_height"),
    ("detection.iterations_override", "iterations_override", None),
    ("detection.smoothing.method", "detection_method", None),
    ("detection.smoothing.iterations", "detection_iterations", None),
    ("detection.smoothing.lam", "detection_lambda", None),
    ("detection.smoothing.mu", "detection_mu", None),
    ("detection.smoothing.boundary", "detection_boundary", None),
    ("detection.smoothing.chebyshev", "detection_chebyshev", None),
    ("weights.spread_rings", "spread_rings", None),
    ("weights.spread_distance", "spread_distance", "use_spread_distance"),
    ("weights.falloff", "falloff", None),
    ("weights.smooth_iterations", "weight_iterations", None),
    ("weights.hysteresis", "hysteresis", None),
    ("weights.leave_ratio", "leave_ratio", None),
    ("weights.score_blend", "score_blend", None),
    ("weights.score_rise", "score_rise", None),
    ("weights.seed_softness", "seed_softness", None),
    ("weights.temporal_blend", "temporal_blend", None),
    ("weights.weight_step", "weight_step", None),
    ("weights.weight_rise", "weight_rise", None),
    ("move_step", "move_step", "use_move_step"),
    ("smoothing.method", "smooth_method", None),
    ("smoothing.iterations", "smooth_iterations", None),
    ("smoothing.lam", "smooth_lambda", None),
    ("smoothing.mu", "smooth_mu", None),
    ("smoothing.boundary", "boundary", None),
    ("smoothing.inner", "delta_inner", None),
    ("smoothing.chebyshev", "smooth_chebyshev", None),
    ("collision.thickness", "thickness", None),
    ("collision.every", "collision_every", None),
    ("collision.offset_iterations", "offset_iterations", None),
    ("collision.offset_lambda", "offset_lambda", None),
    ("collision.final_margin", "final_margin", None),
    ("collision.open_depth", "open_depth", None),
    ("collision.reuse", "collision_reuse", None),
)
#: Core settings with no property, and why: detection never uses Delta Mush, so no inner method.
UNEXPOSED = ("detection.smoothing.inner",)
#: Properties a preset fills from the fold size (re-derived when the fold size changes).
FOLD_LENGTHS = ("spread_distance", "smooth_width", "fold_height")
#: The move step a preset leaves ready (Limit Moves off) in edge lengths: trapped cloth in an armpit
#: popped at most 2 edges with it (``LayerSettings.move_step``, BENCHMARKS "Session 27"). Not on:
#: it holds back the layer's move where a fast body lets trapped cloth go, and folds that form on
#: impact (BENCHMARKS "Session 28"; cloth that turns as a whole it follows since session 29).
MOVE_STEP_EDGES = 0.5
#: A preset's final margin in edge lengths: the core's default 0.1 mm on a cloth of 4 cm edges.
FINAL_MARGIN_EDGES = 0.0025
#: A preset's open depth in edge lengths: cloth the simulation or the smoothing left deeper in an
#: open body than this is taken to be behind it (tests/test_addon_settings.py: a sleeve dented two
#: edges into an open arm comes out with three, not with one).
OPEN_DEPTH_EDGES = 3.0
#: Every settable property name (``--set`` and the README's reference), in panel order.
NAMES = ("name",) + tuple(prop for _, prop, _ in FIELDS) + tuple(
    t for _, _, t in FIELDS if t) + ("use_collision", "mask_group", "mask_on_source")
_CLASSES = {"detection": DetectionSettings, "weights": WeightSettings, "smoothing": SmoothSettings,
            "detection.smoothing": SmoothSettings, "collision": CollisionSettings}


def layer_settings(layer) -> LayerSettings:
    """The core settings of a layer's properties (raises the core's ValueError when invalid)."""
    values: dict = {}
    # keyframes and drivers call no update: an animated fold size rescales the preset's lengths here
    derived = fold_lengths(layer) if layer.derived_fold_size not in (0.0, layer.fold_size) else {}
    for path, prop, toggle in FIELDS:
        value = derived.get(prop, getattr(layer, prop))
        if toggle is not None and not getattr(layer, toggle):
            value = None
        values[path] = value
    for prefix in ("smoothing.", "detection.smoothing."):  # fast steps apply to Laplacian steps only,
        inner = values.get(prefix + "inner", "LAPLACIAN")  # so switching the method needs no second click
        if values[prefix + "method"] not in ("LAPLACIAN", "DELTA_MUSH") or inner != "LAPLACIAN":
            values[prefix + "chebyshev"] = False
    if not layer.use_collision:
        values = {k: v for k, v in values.items() if not k.startswith("collision.")}
    return _build(LayerSettings, "", values, name=layer.name)


def _build(cls, prefix, values, **extra):
    kwargs = dict(extra)
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if path in _CLASSES:
            sub = {k: v for k, v in values.items() if k.startswith(path + ".")}
            if sub:
                kwargs[f.name] = _build(_CLASSES[path], path + ".", sub)
            elif f.name == "collision":
                kwargs[f.name] = None
        elif path in values:
            kwargs[f.name] = values[path]
    return cls(**kwargs)


def _get(settings, path):
    for part in path.split("."):
        settings = getattr(settings, part)
    return settings


def fill_layer(layer, settings: LayerSettings) -> None:
    """Write core settings into a layer's properties. Settings without collision (presets)
    leave the layer's collision settings as they are."""
    for path, prop, toggle in FIELDS:
        if path.startswith("collision.") and settings.collision is None:
            continue
        value = _get(settings, path)
        if toggle is not None:
            setattr(layer, toggle, value is not None)
        if value is not None:
            setattr(layer, prop, value)
    if settings.collision is not None:
        layer.use_collision = True


def apply_preset(layer, name: str, edge_length: float, size: float | None = None, rename: bool = True) -> None:
    """Fill ``layer`` with preset ``name`` scaled to a cloth of this mean edge length, its fold
    size lowered where its lengths would be over the cloth's ``size`` (a coarse 8 × 8 sheet: Smooth
    Big Folds' smoothing width 1.5 × the sheet, the new layer failed at once); the
    collision thickness becomes half an edge length (cloth edges then stay clear of a body's
    sharp edges), the open depth ``OPEN_DEPTH_EDGES`` of one, the final margin ``FINAL_MARGIN_EDGES`` of one (fixed
    lengths would make one cloth collide otherwise modelled in centimetres than in metres), the move
    step (off) ``MOVE_STEP_EDGES`` of one, ready for Limit Moves; the mask and the collision switch
    stay as they were."""
    settings = presets.preset_layer(name, edge_length)  # ValueError for an unknown name
    widest = max(settings.detection.fold_size or 0.0, settings.smooth_width or 0.0)
    if size is not None and widest > size:
        fitted = 0.99 * settings.detection.fold_size * size / widest
        settings = presets.preset_layer(name, edge_length, max(fitted, edge_length))  # (no fold is narrower)
    layer.preset = ""  # no re-derivation while the fold size is written
    fill_layer(layer, settings)
    layer.thickness = 0.5 * edge_length
    layer.open_depth = OPEN_DEPTH_EDGES * edge_length
    layer.final_margin = FINAL_MARGIN_EDGES * edge_length
    layer.move_step = MOVE_STEP_EDGES * edge_length
    if rename:
        layer.name = settings.name
    layer.preset = name
    layer.derived_fold_size = layer.fold_size


def fold_lengths(layer) -> dict:
    """{property: value} of the preset's fold-size-dependent lengths for the layer's fold size
    ({} for a layer without a preset or a fold size)."""
    preset = presets.PRESETS.get(layer.preset)
    if preset is None or not layer.use_fold_size:
        return {}
    scaled = presets.preset_layer(layer.preset, layer.fold_size / preset.fold_edges, layer.fold_size)
    values = {prop: _get(scaled, path) for path, prop, _ in FIELDS if prop in FOLD_LENGTHS}
    # as the float properties hold them: the same fold size typed or keyed gives the same lengths
    return {prop: float(np.float32(value)) for prop, value in values.items() if value is not None}


def derive_from_fold_size(layer) -> None:
    """The preset's fold-size-dependent lengths for the layer's new fold size."""
    lengths = fold_lengths(layer)
    for prop, value in lengths.items():
        setattr(layer, prop, value)
    if lengths:
        layer.derived_fold_size = layer.fold_size
