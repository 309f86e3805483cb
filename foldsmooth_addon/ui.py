"""The FoldSmooth panel: in the Properties editor's Physics tab (beside Cloth) and in the 3D View's
sidebar tab "FoldSmooth". A layer list like the modifier stack, the active layer's settings in
collapsible sub-panels, and the last frame's status. ``draw()`` only reads."""

from __future__ import annotations

import textwrap

import bpy

from . import bake, evaluate, runtime, settings
from .core.weights import TAUT_FROM


def _source(context):
    return evaluate.source_of(getattr(context, "object", None))


def _active_layer(stack):
    i = stack.active_layer_index
    return stack.layers[i] if 0 <= i < len(stack.layers) else None


class FOLDSMOOTH_UL_layers(bpy.types.UIList):
    """The stack's layers, top to bottom, each with its enable toggle (like modifiers)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        split = row.split(factor=0.65, align=True)  # the name first: two layers' names cut alike were one
        split.prop(item, "name", text="", emboss=False, icon="ERROR" if item.error else "MOD_SMOOTH")
        split.label(text=item.bl_rna.properties["target"].enum_items[item.target].name)
        row.prop(item, "enabled", text="", emboss=False, icon="HIDE_OFF" if item.enabled else "HIDE_ON")


class FOLDSMOOTH_MT_layer_add(bpy.types.Menu):
    bl_label = "Add Layer"
    bl_idname = "FOLDSMOOTH_MT_layer_add"

    def draw(self, context):
        from .core import presets
        for key, p in presets.PRESETS.items():
            self.layout.operator("foldsmooth.layer_add", text=p.label).preset = key


class _Base:
    bl_options = set()

    @classmethod
    def poll(cls, context):
        obj = getattr(context, "object", None)
        return obj is not None and obj.type == "MESH"


class _Layer(_Base):
    """A sub-panel of the active layer."""

    @classmethod
    def poll(cls, context):
        source = _source(context)
        return source is not None and _active_layer(source.foldsmooth) is not None

    def draw(self, context):
        self.layout.use_property_split = True
        self.layout.use_property_decorate = False
        self.draw_layer(self.layout, source := _source(context), _active_layer(source.foldsmooth))


def _wrap_width() -> int:
    """About how many characters a label of this editor holds (7 px a character at UI scale 1)."""
    region = getattr(bpy.context, "region", None)
    if region is None or region.width <= 1:
        return 40
    return max(20, int(region.width / (7.0 * bpy.context.preferences.system.ui_scale)) - 8)


def _lines(layout, text, icon="NONE"):
    """``text`` in labels wrapped to the editor's width (labels do not wrap: an error cut in the
    middle hid the name it was about), ``icon`` on the first line and the others indented under it."""
    for i, line in enumerate(textwrap.wrap(text, _wrap_width())):
        layout.label(text=line, icon=icon if i == 0 else ("NONE" if icon == "NONE" else "BLANK1"))


def _hint_box(layout, text, icon, alert=False):
    """A box with ``text`` wrapped to the editor's width, ``icon`` on its first line."""
    box = layout.box()
    box.alert = alert
    _lines(box, text, icon)


def _stack_panel_draw(self, context):
    layout = self.layout
    obj = context.object
    source = _source(context)
    if source is None:
        problem = evaluate.check_source(obj)
        if problem:
            layout.label(text=problem, icon="INFO")
        else:
            layout.operator("foldsmooth.stack_add", icon="ADD")
        return
    stack = source.foldsmooth
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    if source != obj:
        col.label(text=f"Output of '{source.name}'", icon="LINKED")
    after = evaluate.modifiers_after_cloth(source)
    if after:
        box = col.box()
        box.label(text="After the cloth: " + ", ".join(m.name for m in after), icon="MODIFIER")
        box.label(text="FoldSmooth smooths the cloth after them", icon="BLANK1")
        box.operator("foldsmooth.move_modifiers", icon="FORWARD")
    for hint, icon in ((evaluate.unbaked_cache(source), "INFO"), (bake.missing_cache_message(source), "ERROR"),
                       (bake.after_collision(source), "INFO"),
                       (bake.groups_read_after(source) if bake.is_baked(stack) else "", "INFO")):
        if hint:
            _hint_box(col, hint[0].upper() + hint[1:], icon)
    row = col.row(align=True)
    row.prop(stack, "output")
    row.operator("foldsmooth.output_new", text="", icon="ADD")
    col.prop(stack, "body")
    col.prop(stack, "body_collection", text="Bodies")
    col.prop(stack, "close_holes")
    col.prop(stack, "rest_source")
    if stack.rest_source == "OBJECT":
        col.prop(stack, "rest_object")
    row = col.row(heading="Live")
    row.prop(stack, "live", text="Recompute on Frame Change")
    col.prop(stack, "keep_pins")
    if evaluate.cloth_modifier(source) is None:  # (Alembic, PC2: a Cloth modifier's pin group otherwise)
        sub = col.column()
        sub.active = stack.keep_pins
        sub.prop_search(stack, "pin_group", source, "vertex_groups")
    col.prop(stack, "write_vertex_groups")

    row = layout.row()
    row.template_list("FOLDSMOOTH_UL_layers", "", stack, "layers", stack, "active_layer_index", rows=3)
    side = row.column(align=True)
    side.menu("FOLDSMOOTH_MT_layer_add", icon="ADD", text="")
    side.operator("foldsmooth.layer_remove", icon="REMOVE", text="")
    side.separator()
    side.operator("foldsmooth.layer_duplicate", icon="DUPLICATE", text="")
    side.operator("foldsmooth.layer_move", icon="TRIA_UP", text="").direction = "UP"
    side.operator("foldsmooth.layer_move", icon="TRIA_DOWN", text="").direction = "DOWN"

    layer = _active_layer(stack)
    if layer is not None:
        row = layout.row(align=True)
        row.operator_menu_enum("foldsmooth.preset_apply", "preset", text="Apply Preset", icon="PRESET")
        row.operator("foldsmooth.paint_mask", icon="BRUSH_DATA")
        if layer.error:
            _hint_box(layout, f"{layer.name}: {layer.error}", "ERROR", alert=True)
    row = layout.row(align=True)
    row.operator("foldsmooth.recompute", icon="FILE_REFRESH")
    row.operator("foldsmooth.recompute_from_start", icon="PREV_KEYFRAME")
    row = layout.row(align=True)
    row.operator("foldsmooth.freeze", text="Freeze as Object").target = "OBJECT"
    row.operator("foldsmooth.freeze", text="Freeze as Shape Key").target = "SHAPE_KEY"
    layout.operator("foldsmooth.stack_remove", icon="X")

    status = runtime.status(stack.uid)
    if status.error:
        _hint_box(layout, f"Frame {status.frame}: {status.error}", "ERROR", alert=True)


def _draw_status(self, context):
    layout = self.layout
    stack = _source(context).foldsmooth
    status = runtime.status(stack.uid)
    if not status.layers:
        _lines(layout, f"Frame {status.frame}: not computed (the stack's message above)" if status.error
               else "Not computed yet (change frame or Recompute)")
        return
    _lines(layout, f"Frame {status.frame}" + (f" — {status.note}" if status.note else ""),
           "TIME" if status.history else "INFO")
    io = status.io_ms
    _lines(layout, f"Total {io.get('total_ms', 0):.1f} ms: read {io.get('read_ms', 0):.1f}, bodies "
           f"{io.get('bodies_ms', 0):.1f}, core {io.get('core_ms', 0):.1f}, write "
           f"{io.get('write_ms', 0) + io.get('attributes_ms', 0) + io.get('groups_ms', 0):.1f}")
    for st in status.layers:
        box = layout.box()
        box.label(text=st["layer"], icon="MOD_SMOOTH")
        _lines(box, f"detect {st['detection_ms']:.1f} ms, weights {st['weights_ms']:.1f} ms, "
                    f"smooth {st['smoothing_ms']:.1f} ms, collide {st['collision_ms']:.1f} ms")
        _lines(box, f"seeds {st['seeds']}, smoothed {st['smoothed']}")
        if st.get("taut"):
            _lines(box, f"stretched over {TAUT_FROM:g}× its rest, smoothed less {st['taut']}", icon="INFO")
        if "pushed" in st:
            _lines(box, f"pushed {st['pushed']}, inside after {st['inside_after']}, "
                        f"depth left {length_text(context.scene, st['max_depth_after'])}")
            _lines(box, f"cloth edges through the body {st['edges_cutting']}")
            if st.get("inside_before", 0) > SIMULATED_INSIDE * st.get("vertices", 0):
                _lines(box, f"{st['inside_before']} of {st['vertices']} vertices are inside the body as simulated: "
                            "check its collision (its normals, its Collision modifier)", icon="ERROR")
            if st.get("eased"):
                _lines(box, f"let go of by the body, going over gradually {st['eased']}")
            if st.get("kept_behind"):
                _lines(box, f"left behind open bodies as simulated {st['kept_behind']}")
            for name, count in st.get("holes_closed", {}).items():
                _lines(box, f"'{name}': {count} small hole{'s' if count > 1 else ''} closed (a cap across each rim)",
                       icon="INFO")
            for name, count in st.get("faces_turned", {}).items():
                _lines(box, f"'{name}': {count} triangle{'s' if count > 1 else ''} wound against the rest, turned "
                       "(Recalculate Normals fixes the mesh)", icon="INFO")
            for name in st.get("bodies_turned", ()):
                _lines(box, f"'{name}' faces away from the cloth: taken the other way (flip its normals)",
                       icon="ERROR")


def length_text(scene, value: float) -> str:
    """A length (Blender units) as the panel's fields show lengths: in the scene's units."""
    units = scene.unit_settings
    if units.system == "NONE":
        return f"{value:.2g}"
    return bpy.utils.units.to_string(units.system, "LENGTH", value * units.scale_length, precision=2)


def keyed_lengths_text(scene, layer) -> str:
    """The lengths a keyed or driven Fold Size gives on this frame ('' where they are the fields'):
    keys call no update, so the fields keep the values of the fold size last typed (a tester saw
    Smoothing Width 0.197 where this frame's fold size applied 0.394)."""
    if not layer.use_fold_size or layer.derived_fold_size in (0.0, layer.fold_size):
        return ""
    names = {"smooth_width": "Smoothing Width", "fold_height": "Fold Height", "spread_distance": "Spread"}
    lengths = settings.fold_lengths(layer)
    return "This frame's Fold Size applies " + ", ".join(
        f"{names[prop]} {length_text(scene, value)}" for prop, value in lengths.items() if prop in names)


def _optional(col, layer, heading, toggle, prop, active=True):
    """An optional setting: its use_… checkbox and its value on one row."""
    row = col.row(heading=heading)
    row.active = active
    row.prop(layer, toggle, text="")
    row.prop(layer, prop, text="")


def _draw_detection(self, layout, source, layer):
    disabled = layer.target == "ALL"
    col = layout.column()
    col.active = not disabled
    if disabled:
        col.label(text="The layer smooths everything: no detection", icon="INFO")
    col.prop(layer, "target")
    col.prop(layer, "detect_position")
    col.prop(layer, "detect_angle")
    _optional(col, layer, "Fold Size", "use_fold_size", "fold_size")
    _optional(col, layer, "Fold Height", "use_fold_height", "fold_height", active=layer.use_fold_size)
    keyed = keyed_lengths_text(bpy.context.scene, layer)
    if keyed:
        col.label(text=keyed, icon="KEYFRAME")
    sub = col.column()
    sub.active = not layer.use_fold_size
    sub.prop(layer, "d_max")
    col.prop(layer, "along_normal")
    sub = col.column()
    sub.active = layer.detect_position and layer.along_normal
    sub.prop(layer, "curvature_relief")
    sub = col.column()
    sub.active = layer.detect_angle
    sub.prop(layer, "ang_max")
    sub.prop(layer, "angle_reference")
    col.separator()
    col.prop(layer, "detection_method")
    sub = col.column()
    sub.active = not layer.use_fold_size or layer.iterations_override
    sub.prop(layer, "detection_iterations")
    col.prop(layer, "iterations_override")
    col.prop(layer, "detection_lambda")
    sub = col.column()
    sub.active = layer.detection_method == "TAUBIN"
    sub.prop(layer, "detection_mu")
    col.prop(layer, "detection_boundary")
    sub = col.column()
    sub.active = layer.detection_method == "LAPLACIAN"
    sub.prop(layer, "detection_chebyshev")


def _draw_weights(self, layout, source, layer):
    col = layout.column()
    col.active = layer.target != "ALL"
    _optional(col, layer, "Spread Distance", "use_spread_distance", "spread_distance")
    sub = col.column()
    sub.active = not layer.use_spread_distance
    sub.prop(layer, "spread_rings")
    col.prop(layer, "falloff")
    col.prop(layer, "weight_iterations")
    col.separator()
    col.prop(layer, "hysteresis")
    sub = col.column()
    sub.active = layer.hysteresis
    sub.prop(layer, "leave_ratio")
    col.prop(layer, "score_blend")
    col.prop(layer, "score_rise")
    col.prop(layer, "seed_softness")
    col.prop(layer, "weight_step")
    col.prop(layer, "weight_rise")
    col.prop(layer, "temporal_blend")
    _optional(col, layer, "Move Step", "use_move_step", "move_step")


def _draw_smoothing(self, layout, source, layer):
    col = layout.column()
    col.prop(layer, "smooth_method")
    if layer.smooth_method == "DELTA_MUSH":
        col.prop(layer, "delta_inner")
    _optional(col, layer, "Smoothing Width", "use_smooth_width", "smooth_width")
    sub = col.column()
    sub.active = layer.use_smooth_width
    sub.prop(layer, "smooth_keep")
    sub = col.column()
    sub.active = not layer.use_smooth_width
    sub.prop(layer, "smooth_iterations")
    col.prop(layer, "keep_shape")
    col.prop(layer, "smooth_lambda")
    sub = col.column()
    sub.active = "TAUBIN" in (layer.smooth_method, layer.delta_inner)
    sub.prop(layer, "smooth_mu")
    col.prop(layer, "boundary")
    sub = col.column()
    sub.active = layer.smooth_method in ("LAPLACIAN", "DELTA_MUSH") and layer.delta_inner == "LAPLACIAN"
    sub.prop(layer, "smooth_chebyshev")
    col.prop(layer, "factor", slider=True)


def _draw_mask(self, layout, source, layer):
    col = layout.column()
    obj = source if layer.mask_on_source else source.foldsmooth.output
    if obj is not None:
        col.prop_search(layer, "mask_group", obj, "vertex_groups", text="Mask Group")
    else:
        col.prop(layer, "mask_group")
    col.prop(layer, "mask_on_source")
    col.prop(layer, "invert_mask")
    col.operator("foldsmooth.paint_mask", icon="BRUSH_DATA")


def _draw_collision(self, layout, source, layer):
    stack = source.foldsmooth
    col = layout.column()
    col.prop(layer, "use_collision")
    if layer.use_collision and stack.body is None and stack.body_collection is None:
        col.label(text="Pick a body on the stack above", icon="INFO")
    sub = col.column()
    sub.active = layer.use_collision
    for name in ("thickness", "offset_iterations", "offset_lambda", "collision_every", "final_margin", "open_depth",
                 "collision_reuse"):
        sub.prop(layer, name)


def _draw_bake(self, context):
    layout = self.layout
    layout.use_property_split = True
    layout.use_property_decorate = False
    stack = _source(context).foldsmooth
    settings = stack.bake
    col = layout.column()
    col.prop(settings, "filepath")
    if not settings.filepath and stack.output is not None:
        col.label(text=f"Writes {bake.default_path(stack)}", icon="FILE")
    col.prop(settings, "use_scene_range")
    sub = col.column(align=True)
    sub.active = not settings.use_scene_range
    sub.prop(settings, "frame_start")
    sub.prop(settings, "frame_end")
    col.prop(settings, "weights")
    outside = bake.outside_cache(_source(context), *bake.frame_range(context.scene, stack))
    if outside:
        _hint_box(col, outside, "INFO")
    row = layout.row(align=True)
    row.operator("foldsmooth.bake", icon="RENDER_ANIMATION", text="Bake Again" if settings.is_baked else "Bake")
    row.operator("foldsmooth.bake_free", icon="TRASH")
    if settings.is_baked:
        layout.label(text="Baked: the output plays its cache (live is off)", icon="CHECKMARK")


#: A body the simulation left more than this share of the cloth inside is named in the panel: the
#: cloth fell through it (a sphere with its normals turned in held 94 % of a sheet) and FoldSmooth
#: pushes all of that out, far from what was simulated.
SIMULATED_INSIDE = 0.25
SUBPANELS = (
    ("detection", "Detection", _draw_detection),
    ("weights", "Weights & Temporal", _draw_weights),
    ("smoothing", "Smoothing", _draw_smoothing),
    ("mask", "Mask", _draw_mask),
    ("collision", "Collision", _draw_collision),
)
OPEN = ("detection", "smoothing")  # the sub-panels open in a new file; the others start closed
SPACES = (
    ("", {"bl_space_type": "PROPERTIES", "bl_region_type": "WINDOW", "bl_context": "physics"}),
    ("_view3d", {"bl_space_type": "VIEW_3D", "bl_region_type": "UI", "bl_category": "FoldSmooth"}),
)


def _panels():
    """The panel and its sub-panels for each place they appear (one class per space)."""
    out = []
    for suffix, space in SPACES:
        parent = f"FOLDSMOOTH_PT_stack{suffix}"
        out.append(type(parent, (_Base, bpy.types.Panel), {
            **space, "bl_idname": parent, "bl_label": "FoldSmooth", "draw": _stack_panel_draw,
            "__doc__": "The FoldSmooth stack of the active cloth"}))
        for key, label, fn in SUBPANELS:
            name = f"FOLDSMOOTH_PT_{key}{suffix}"
            out.append(type(name, (_Layer, bpy.types.Panel), {
                **space, "bl_idname": name, "bl_label": label, "bl_parent_id": parent, "draw_layer": fn,
                "bl_options": set() if key in OPEN else {"DEFAULT_CLOSED"}}))
        name = f"FOLDSMOOTH_PT_status{suffix}"
        out.append(type(name, (_Base, bpy.types.Panel), {
            **space, "bl_idname": name, "bl_label": "Last Frame", "bl_parent_id": parent, "draw": _draw_status,
            "poll": classmethod(lambda cls, context: _source(context) is not None)}))
        name = f"FOLDSMOOTH_PT_bake{suffix}"
        out.append(type(name, (_Base, bpy.types.Panel), {
            **space, "bl_idname": name, "bl_label": "Bake", "bl_parent_id": parent, "draw": _draw_bake,
            "bl_options": {"DEFAULT_CLOSED"},
            "poll": classmethod(lambda cls, context: _source(context) is not None)}))
    return tuple(out)


classes = (FOLDSMOOTH_UL_layers, FOLDSMOOTH_MT_layer_add) + _panels()

register, unregister = bpy.utils.register_classes_factory(classes)
