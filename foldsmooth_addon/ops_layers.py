"""Operators on a stack and its layers: add/remove, presets, recompute, paint the mask, freeze.

Every operator acts on the active object: the source itself, or an output, which finds its
source. Poll messages say why an operator is greyed out.
"""

from __future__ import annotations

import contextlib

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty

from . import bake, copies, evaluate, handlers, layer_animation, props, runtime, settings
from .core import presets
from .core.topology import topology_for
from .mesh_io import read_polygons, read_positions, read_vertex_group, write_positions, write_vertex_group
from .ops_modal import FrameLoop


def preset_items(self, context):
    return [(key, p.label, p.description) for key, p in presets.PRESETS.items()]


def active_source(context):
    return evaluate.source_of(getattr(context, "object", None))


class OnStack:
    """An operator on the active object's stack (``need_layer``: and its active layer;
    ``need_output``: and its output object)."""

    need_layer = False
    need_output = False
    #: the active layer is removed or moved: not one an override has from its library
    own_layer = False

    @classmethod
    def poll(cls, context):
        source = active_source(context)
        if source is None:
            cls.poll_message_set("The active object has no FoldSmooth stack (select the cloth and add one)")
            return False
        if linked_problem(source):
            cls.poll_message_set(linked_problem(source))
            return False
        if cls.need_layer and not source.foldsmooth.layers:
            cls.poll_message_set("The stack has no layers yet")
            return False
        if cls.need_layer and _active_layer(source) is None:
            cls.poll_message_set("No layer is active: select one in the list")
            return False
        if cls.need_output and source.foldsmooth.output is None:
            cls.poll_message_set("The stack has no output object")
            return False
        if cls.own_layer and from_library(source, _active_layer(source)):
            cls.poll_message_set(f"'{_active_layer(source).name}' comes from the library of this override: switch it "
                                 "off here (its eye), or remove or move it in the library")
            return False
        return True


def linked_problem(source) -> str:
    """Why the stack of ``source`` cannot be edited or baked here ('' when it can): it, or its
    output, is linked from a library (the stack is the library's: edits would be lost or refused)."""
    linked = next((o for o in (source, source.foldsmooth.output) if o is not None and o.library is not None), None)
    if linked is None:
        return ""
    return f"'{linked.name}' is linked from {linked.library.filepath}: make a library override of it to edit its stack"


def from_library(source, layer) -> bool:
    """Whether ``layer`` of an overridden cloth's stack is its library's (an override can change its
    settings, not remove or move it; it can add layers of its own)."""
    over = source.override_library
    reference = over.reference if over is not None else None
    return reference is not None and any(other.uid == layer.uid for other in reference.foldsmooth.layers)


def editable_collections(collections, scene) -> list:
    """The collections of ``collections`` an object can be linked into: Blender refuses a linked or
    overridden one (a character's collection from a library), so the scene's then."""
    own = [c for c in collections if c.library is None and c.override_library is None]
    return own or [scene.collection]


def _active_layer(source):
    stack = source.foldsmooth
    i = stack.active_layer_index
    return stack.layers[i] if 0 <= i < len(stack.layers) else None


def copy_modifiers(owner, mods, target) -> None:
    """Copies of ``owner``'s modifiers ``mods`` appended to ``target``'s, with every setting."""
    for mod in mods:
        with bpy.context.temp_override(object=owner, active_object=owner, selected_objects=[target],
                                       selected_editable_objects=[target]):
            bpy.ops.object.modifier_copy_to_selected(modifier=mod.name)


@contextlib.contextmanager
def simulated(source, depsgraph):
    """The evaluated object whose mesh is what the cloth simulates this frame, or None where that
    is the source's own mesh: where modifiers before the cloth change the vertex count (a
    Subdivision Surface), their result. With modifiers after the cloth too, the source's
    evaluation holds theirs: those before it are evaluated on a stand-in object sharing the cloth's
    mesh, and with it the vertex groups they read (switching those after it off would tag the
    cloth, its cache then outdated; the output was made of a tester's 300 mesh vertices, not the
    1320 simulated, and no Move Modifiers could mend it)."""
    cloth = evaluate.cloth_modifier(source)
    if source.mode == "EDIT" or cloth is None:  # (in Edit Mode a mesh without vertices: the rest mesh then)
        yield None
        return
    n = len(source.data.vertices)
    if not evaluate.modifiers_after_cloth(source):
        evaluated = source.evaluated_get(depsgraph)
        yield evaluated if len(evaluated.data.vertices) != n else None
        return
    mods = list(source.modifiers)
    before = [m for m in mods[:mods.index(cloth)] if m.show_viewport]
    if not before:  # (the usual Cloth then Subdivision: nothing before the cloth, no stand-in)
        yield None
        return
    stand_in = bpy.data.objects.new(f"{source.name} FoldSmooth stand-in", source.data)
    try:  # (its vertex groups are the mesh's: adding any would add it to the cloth's mesh)
        stand_in.matrix_world = source.matrix_world.copy()
        bpy.context.scene.collection.objects.link(stand_in)
        copy_modifiers(source, before, stand_in)
        depsgraph.update()
        evaluated = stand_in.evaluated_get(depsgraph)
        yield evaluated if len(evaluated.data.vertices) != n else None
    finally:
        bpy.data.objects.remove(stand_in)


def cloth_scale(source, depsgraph) -> tuple[float, float]:
    """Mean edge length of the cloth in world units (what presets scale with) and its size (the
    diagonal of its box, the largest fold size a preset can take): of its rest mesh, or, where
    modifiers before the cloth change the vertex count, of the mesh the cloth simulates
    (``simulated``: this frame's, a cloth's edges stretch little)."""
    with simulated(source, depsgraph) as evaluated:
        mesh = source.data if evaluated is None else evaluated.data
        topo = topology_for(*read_polygons(mesh))
        p = read_positions(mesh)
    m = np.asarray(source.matrix_world, dtype=np.float32)
    p = p @ m[:3, :3].T
    length = topo.mean_edge_length(p)
    if not length > 0.0 or not np.isfinite(length):  # (the core's message names no object)
        raise ValueError(f"'{source.name}' has no edge length to scale a preset to ({length:g}: its vertices all "
                         "at one place, or the object scaled to 0 on this frame)")
    return length, float(np.linalg.norm(np.ptp(p, axis=0)))


def new_layer(source, preset: str):
    """Append a layer filled with ``preset`` (ValueError for an unknown one) and make it active."""
    stack = source.foldsmooth
    layer = stack.layers.add()
    layer.uid = props.new_uid()
    try:
        settings.apply_preset(layer, preset, *cloth_scale(source, bpy.context.evaluated_depsgraph_get()))
    except ValueError:
        stack.layers.remove(len(stack.layers) - 1)
        raise
    stack.active_layer_index = len(stack.layers) - 1
    return layer


def refresh(context, source):
    """Recompute the current frame of ``source``'s stack (its message goes on the stack)."""
    return handlers.run_stack_safely(context.scene, context.evaluated_depsgraph_get(), source)


def create_output(source, depsgraph):
    """The output object, in the source's collections: a copy of the source's mesh, or of what
    its cloth simulates when modifiers before the cloth change the vertex count (``simulated``:
    the cloth then is that mesh; modifiers after it are the user's, see ``move_modifiers``)."""
    with simulated(source, depsgraph) as evaluated:
        mesh = source.data.copy() if evaluated is None else bpy.data.meshes.new_from_object(
            evaluated, preserve_all_data_layers=True, depsgraph=depsgraph)
    mesh.name = f"{source.data.name} FoldSmooth"
    output = bpy.data.objects.new(f"{source.name} FoldSmooth", mesh)
    output.matrix_world = source.matrix_world.copy()
    for collection in editable_collections(source.users_collection, bpy.context.scene):
        collection.objects.link(output)
    if mesh.shape_keys is not None:  # the result is written to the mesh, not through keys
        output.shape_key_clear()
    for slot, src in zip(output.material_slots, source.material_slots):
        if src.link == "OBJECT":
            slot.link, slot.material = "OBJECT", src.material
    return output


def default_body(source, scene):
    """What the cloth collides with, as (object, collection, message): the cloth's own collision
    collection, else the scene's one collision object; several or none: nothing, and why."""
    cloth = evaluate.cloth_modifier(source)
    if cloth is not None and cloth.collision_settings.collection is not None:
        coll = cloth.collision_settings.collection
        return None, coll, f"Bodies: '{coll.name}', the cloth's collision collection"
    colliders = [o for o in scene.objects if o != source and o.type == "MESH"
                 and any(m.type == "COLLISION" for m in o.modifiers)]
    if len(colliders) == 1:
        return colliders[0], None, f"Body: '{colliders[0].name}', the scene's collision object"
    if colliders:
        return None, None, f"{len(colliders)} collision objects in the scene: pick the body (or a collection)"
    return None, None, "No collision object in the scene: pick a body for the collision layers"


class FOLDSMOOTH_OT_stack_add(bpy.types.Operator):
    """Add a FoldSmooth stack to the simulated cloth: results go to a new output object"""

    bl_idname = "foldsmooth.stack_add"
    bl_label = "Add FoldSmooth"
    bl_options = {"REGISTER", "UNDO"}

    preset: EnumProperty(name="First Layer", items=[("NONE", "None", "No layer yet")] + [
        (k, p.label, p.description) for k, p in presets.PRESETS.items()], default="NONE")
    #: off when the caller sets the bodies itself (the bake script's --body): no body is taken from
    #: the scene and no message about the scene's colliders is given
    find_body: BoolProperty(name="Find Body", default=True, options={"HIDDEN", "SKIP_SAVE"},
                            description="Take the body from the cloth's collision collection or the scene's one collision object")

    @classmethod
    def poll(cls, context):
        obj = getattr(context, "object", None)
        problem = evaluate.check_source(obj)
        if not problem and evaluate.source_of(obj) is not None:
            problem = f"'{obj.name}' already has a stack or is a stack's output"
        if problem:
            cls.poll_message_set(problem)
        return not problem

    def execute(self, context):
        source = context.object
        stack = source.foldsmooth
        stack.uid = props.new_uid()
        copies.forget()
        stack.output = create_output(source, context.evaluated_depsgraph_get())
        if self.find_body:
            stack.body, stack.body_collection, message = default_body(source, context.scene)
            self.report({"INFO"}, message)
        if evaluate.cloth_modifier(source) is None and any(m.type == "COLLISION" for m in source.modifiers):
            self.report({"WARNING"}, f"'{source.name}' is a collision object without a Cloth modifier: is it the body? "
                        "FoldSmooth goes on the simulated cloth (Remove FoldSmooth, select the cloth, Add FoldSmooth)")
        context.scene.render.use_lock_interface = True  # frame handlers write meshes during renders
        if self.preset != "NONE":
            try:
                new_layer(source, self.preset)
            except ValueError as exc:  # the stack stays, without the layer
                self.report({"WARNING"}, str(exc))
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_stack_remove(OnStack, bpy.types.Operator):
    """Remove the FoldSmooth stack from the cloth (the output object stays unless asked)"""

    bl_idname = "foldsmooth.stack_remove"
    bl_label = "Remove FoldSmooth"
    bl_options = {"REGISTER", "UNDO"}

    delete_output: BoolProperty(name="Delete Output", default=False, description="Delete the output object too")

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        source = active_source(context)
        reference = source.override_library.reference if source.override_library is not None else None
        if reference is not None and reference.foldsmooth.uid:
            cls.poll_message_set(f"The stack of '{source.name}' comes from its library: turn Live off here, or "
                                 "remove it in the library")
            return False
        return True

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        first = copies.original_of(source)
        if first is None:  # a copy's ID and output are its original's: they stay
            runtime.forget(stack.uid)
        output = stack.output
        layer_animation.renumber(source, dict.fromkeys(range(len(stack.layers))))
        stack.layers.clear()
        stack.output = None
        stack.uid = ""
        copies.forget()
        if first is not None and output == first.foldsmooth.output:
            output = None
        if self.delete_output and output is not None:
            mesh = output.data
            bpy.data.objects.remove(output)
            if mesh.users == 0:
                bpy.data.meshes.remove(mesh)
        return {"FINISHED"}


class FOLDSMOOTH_OT_output_new(OnStack, bpy.types.Operator):
    """Make a new output object from the cloth as it is now, the layers kept (after the output was
    deleted, or the cloth's vertex count changed); the old output, if still in the scene, is hidden"""

    bl_idname = "foldsmooth.output_new"
    bl_label = "New Output"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        old = stack.output
        baked = bake.is_baked(stack)
        output = create_output(source, context.evaluated_depsgraph_get())
        kept = _copy_masks(stack, old, output)
        carried = _copy_modifiers(old, output)
        stack.output = output
        if baked:  # (its bake stays the old output's)
            stack.live = True
        runtime.forget(stack.uid)
        copies.forget()
        refresh(context, source)
        text = f"New output '{output.name}'"
        if kept:
            text += f", with the masks {', '.join(kept)}"
        if carried:
            text += f", with the modifiers {', '.join(carried)}"
        if baked:
            text += ", live (bake it again)"
        if old is not None and old.name in context.scene.objects:  # (two cloths in the render, one frozen)
            old.hide_set(True)
            old.hide_render = True
            text += f"; '{old.name}' is hidden (viewport and render), as it was otherwise"
        elif old is not None:
            text += f"; '{old.name}' is left as it was"
        self.report({"INFO"}, text)
        return {"FINISHED"}


def _copy_modifiers(old, output) -> list:
    """The ``old`` output's modifiers (those Move Modifiers to Output put there, say: left behind,
    the new output showed the smoothed cloth without its Subdivision Surface) copied to ``output``,
    but its bake's Mesh Cache (the new output is live: its cache was of the old one's vertices):
    their names."""
    if old is None:
        return []
    copy_modifiers(old, [m for m in old.modifiers if m.name != bake.MODIFIER], output)
    return [mod.name for mod in output.modifiers]


def _copy_masks(stack, old, output) -> list:
    """The painted masks of the layers copied from the ``old`` output to ``output`` where both have
    the same vertices (a mask of other vertices cannot be carried over: the layer says it is missing)."""
    if old is None or len(old.data.vertices) != len(output.data.vertices):
        return []
    names = sorted({layer.mask_group for layer in stack.layers if layer.mask_group and not layer.mask_on_source})
    kept = []
    for name in names:
        weights = read_vertex_group(old, name)
        if weights is not None and output.vertex_groups.get(name) is None:
            write_vertex_group(output, name, weights)
            kept.append(name)
    return kept


class FOLDSMOOTH_OT_layer_add(OnStack, bpy.types.Operator):
    """Add a layer filled from a preset, scaled to this cloth's edge length"""

    bl_idname = "foldsmooth.layer_add"
    bl_label = "Add Layer"
    bl_options = {"REGISTER", "UNDO"}

    preset: EnumProperty(name="Preset", items=preset_items)

    def execute(self, context):
        source = active_source(context)
        try:
            new_layer(source, self.preset)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        refresh(context, source)
        return {"FINISHED"}


def _remove_layer_data(output, name):
    """The vertex groups and attributes a layer wrote on the output."""
    if output is None:
        return
    for group in evaluate.group_names(name):
        vg = output.vertex_groups.get(group)
        if vg is not None:
            output.vertex_groups.remove(vg)
        attr = output.data.attributes.get(evaluate.attribute_name(group))
        if attr is not None:
            output.data.attributes.remove(attr)


class FOLDSMOOTH_OT_layer_remove(OnStack, bpy.types.Operator):
    """Remove the active layer (and the weights it wrote on the output)"""

    bl_idname = "foldsmooth.layer_remove"
    bl_label = "Remove Layer"
    bl_options = {"REGISTER", "UNDO"}
    need_layer = True
    own_layer = True

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        i = min(stack.active_layer_index, len(stack.layers) - 1)
        _remove_layer_data(stack.output, stack.layers[i].name)
        runtime.set_layer_error(stack.layers[i].uid, "")
        layer_animation.renumber(source, {k: None if k == i else k - 1 for k in range(i, len(stack.layers))})
        stack.layers.remove(i)
        stack.active_layer_index = max(0, i - 1)
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_layer_duplicate(OnStack, bpy.types.Operator):
    """Duplicate the active layer below itself"""

    bl_idname = "foldsmooth.layer_duplicate"
    bl_label = "Duplicate Layer"
    bl_options = {"REGISTER", "UNDO"}
    need_layer = True

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        i = stack.active_layer_index
        src = stack.layers[i]
        copy = stack.layers.add()
        preset = src.preset
        for prop in src.bl_rna.properties:
            key = prop.identifier
            if key not in {"rna_type", "uid", "preset", "error", "name", "written_name"} and not prop.is_readonly:
                setattr(copy, key, getattr(src, key))
        copy.preset = preset
        copy.uid = props.new_uid()
        copy.name = src.name  # made unique: "<name>.001"
        stack.layers.move(len(stack.layers) - 1, i + 1)
        layer_animation.renumber(source, {k: k + 1 for k in range(i + 1, len(stack.layers) - 1)})
        layer_animation.copy_keys(source, i, i + 1)
        stack.active_layer_index = i + 1
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_layer_move(OnStack, bpy.types.Operator):
    """Move the active layer up or down the stack (layers run top to bottom)"""

    bl_idname = "foldsmooth.layer_move"
    bl_label = "Move Layer"
    bl_options = {"REGISTER", "UNDO"}
    need_layer = True
    own_layer = True

    direction: EnumProperty(items=(("UP", "Up", "Earlier in the stack"), ("DOWN", "Down", "Later in the stack")))

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        i = stack.active_layer_index
        j = i - 1 if self.direction == "UP" else i + 1
        if not 0 <= j < len(stack.layers):
            return {"CANCELLED"}
        stack.layers.move(i, j)
        layer_animation.renumber(source, {i: j, j: i})
        stack.active_layer_index = j
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_preset_apply(OnStack, bpy.types.Operator):
    """Fill the active layer from a preset, scaled to this cloth (mask and collision switch kept)"""

    bl_idname = "foldsmooth.preset_apply"
    bl_label = "Apply Preset"
    bl_options = {"REGISTER", "UNDO"}
    need_layer = True

    preset: EnumProperty(name="Preset", items=preset_items)

    def execute(self, context):
        source = active_source(context)
        try:
            settings.apply_preset(_active_layer(source), self.preset,
                                  *cloth_scale(source, context.evaluated_depsgraph_get()), rename=False)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_recompute(OnStack, bpy.types.Operator):
    """Recompute this frame of the stack (with the history of the previous frame, if any)"""

    bl_idname = "foldsmooth.recompute"
    bl_label = "Recompute Frame"

    def execute(self, context):
        source = active_source(context)
        runtime.get(source.foldsmooth.uid).forget_weights()
        if not refresh(context, source):
            self.report({"WARNING"}, runtime.status(source.foldsmooth.uid).error)
        return {"FINISHED"}


class FOLDSMOOTH_OT_recompute_from_start(OnStack, FrameLoop, bpy.types.Operator):
    """Replay the frames from the scene's start to this one, so temporal stabilisation has its history"""

    bl_idname = "foldsmooth.recompute_from_start"
    bl_label = "Recompute from Start"

    def _begin(self, context):
        scene = context.scene
        source = active_source(context)
        self._name, self._uid = source.name, source.foldsmooth.uid
        runtime.forget_history(self._uid)
        current = scene.frame_current
        self._frames = range(min(scene.frame_start, current), current + 1)
        self._done = 0

    def _finished(self):
        return self._done == len(self._frames)

    def _step(self, context):
        """Play the next frame (the handler computes live stacks); False: the cloth is gone."""
        source = bpy.data.objects.get((self._name, None))
        if source is None or source.foldsmooth.uid != self._uid:
            self.report({"WARNING"}, f"'{self._name}' is gone: Recompute from Start stopped")
            return False
        context.scene.frame_set(self._frames[self._done])
        if not source.foldsmooth.live:
            refresh(context, source)
        self._done += 1
        return True

    def _progress(self):
        return self._done, f"replaying frame {self._frames[self._done - 1]} ({self._done}/{len(self._frames)})"

    def _stop(self, context, cancelled):
        if cancelled:
            self.report({"WARNING"}, f"Recompute from Start cancelled at frame {context.scene.frame_current} "
                                     "(the frames up to it have their history)")
            return {"CANCELLED"}
        error = runtime.status(self._uid).error
        if error:
            self.report({"WARNING"}, error)
        return {"FINISHED"}

    def execute(self, context):
        self._begin(context)
        wm = context.window_manager
        wm.progress_begin(0, len(self._frames))
        try:
            while not self._finished() and self._step(context):
                wm.progress_update(self._done)
        finally:
            wm.progress_end()
        return self._stop(context, not self._finished())

    def invoke(self, context, event):
        """From the interface, modal (``FrameLoop``), so Esc cancels a long replay."""
        self._begin(context)
        return self._run_modal(context, len(self._frames))


class FOLDSMOOTH_OT_paint_mask(OnStack, bpy.types.Operator):
    """Paint where the active layer applies: Weight Paint on the output with the layer's mask group"""

    bl_idname = "foldsmooth.paint_mask"
    bl_label = "Paint Mask"
    bl_options = {"REGISTER", "UNDO"}
    need_output = True
    need_layer = True

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        source = active_source(context)
        if _active_layer(source).mask_on_source:
            cls.poll_message_set("The mask is read from the source: painting there would reset its cloth cache")
            return False
        return True

    def execute(self, context):
        source = active_source(context)
        layer = _active_layer(source)
        output = source.foldsmooth.output
        evaluate.own_mesh(output)  # (an override's output, before its first frame)
        if context.object is not None and context.object.mode != "OBJECT":  # (no weights written in Edit Mode)
            bpy.ops.object.mode_set(mode="OBJECT")
        if not layer.mask_group:
            layer.mask_group = f"{layer.name} Mask"
        group = output.vertex_groups.get(layer.mask_group)
        if group is None:
            write_vertex_group(output, layer.mask_group, np.ones(len(output.data.vertices), np.float32))
            group = output.vertex_groups[layer.mask_group]
        output.vertex_groups.active_index = group.index
        for obj in context.view_layer.objects.selected:
            obj.select_set(False)
        output.hide_set(False)
        output.select_set(True)
        context.view_layer.objects.active = output
        bpy.ops.object.mode_set(mode="WEIGHT_PAINT")
        runtime.get(source.foldsmooth.uid).masks.clear()
        refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_live_toggle(OnStack, bpy.types.Operator):
    """Turn live recomputation on frame changes on or off for this stack"""

    bl_idname = "foldsmooth.live_toggle"
    bl_label = "Toggle Live"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        source = active_source(context)
        stack = source.foldsmooth
        stack.live = not stack.live
        if stack.live:
            context.scene.render.use_lock_interface = True
            refresh(context, source)
        return {"FINISHED"}


class FOLDSMOOTH_OT_freeze(OnStack, bpy.types.Operator):
    """Keep the current result: as a new object, or as a shape key on the output"""

    bl_idname = "foldsmooth.freeze"
    bl_label = "Freeze Result"
    bl_options = {"REGISTER", "UNDO"}
    need_output = True

    target: EnumProperty(items=(("OBJECT", "New Object", "A new object with this frame's result"),
                                ("SHAPE_KEY", "Shape Key", "A shape key on the output holding this frame's result")))

    def execute(self, context):
        source = active_source(context)
        output = source.foldsmooth.output
        evaluate.own_mesh(output)  # (an override's output, before its first frame)
        frame = context.scene.frame_current
        positions = read_positions(output.data)
        if self.target == "OBJECT":
            frozen = bpy.data.objects.new(f"{output.name} Frame {frame}", output.data.copy())
            frozen.data.name = frozen.name
            frozen.matrix_world = output.matrix_world.copy()
            for collection in editable_collections(output.users_collection, context.scene):
                collection.objects.link(frozen)
            if frozen.data.shape_keys is not None:
                frozen.shape_key_clear()
            write_positions(frozen.data, positions)
        else:
            if output.data.shape_keys is None:
                output.shape_key_add(name="Basis", from_mix=False)
            key = output.shape_key_add(name=f"FoldSmooth Frame {frame}", from_mix=False)
            key.data.foreach_set("co", positions.ravel())
            key.value = 0.0  # kept, not shown: playback goes on showing the live result
        return {"FINISHED"}


class FOLDSMOOTH_OT_move_modifiers(OnStack, bpy.types.Operator):
    """Move the modifiers after the cloth (a Subdivision Surface, say) to the output: FoldSmooth then
    smooths the cloth as simulated and they apply to the smoothed cloth. On the cloth they are
    switched off, not deleted"""

    bl_idname = "foldsmooth.move_modifiers"
    bl_label = "Move Modifiers to Output"
    bl_options = {"REGISTER", "UNDO"}
    need_output = True

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        source = active_source(context)
        if not evaluate.modifiers_after_cloth(source):
            cls.poll_message_set("No enabled modifier after the cloth")
            return False
        return True

    def execute(self, context):
        source = active_source(context)
        output = source.foldsmooth.output
        moved = evaluate.modifiers_after_cloth(source)
        copy_modifiers(source, moved, output)
        for mod in moved:
            mod.show_viewport = mod.show_render = False
        runtime.forget(source.foldsmooth.uid)
        refresh(context, source)
        self.report({"INFO"}, f"Moved to '{output.name}': {', '.join(m.name for m in moved)} (off on '{source.name}')")
        return {"FINISHED"}


classes = (FOLDSMOOTH_OT_stack_add, FOLDSMOOTH_OT_stack_remove, FOLDSMOOTH_OT_output_new, FOLDSMOOTH_OT_layer_add, FOLDSMOOTH_OT_layer_remove,
           FOLDSMOOTH_OT_layer_duplicate, FOLDSMOOTH_OT_layer_move, FOLDSMOOTH_OT_preset_apply, FOLDSMOOTH_OT_recompute,
           FOLDSMOOTH_OT_recompute_from_start, FOLDSMOOTH_OT_paint_mask, FOLDSMOOTH_OT_live_toggle,
           FOLDSMOOTH_OT_freeze, FOLDSMOOTH_OT_move_modifiers)

register, unregister = bpy.utils.register_classes_factory(classes)
