"""Run by Debian's real ``blender -b`` (3.4): the legacy add-on installed from its zip, on a
simulated cloth, frames stepped through the handler, weights written to vertex groups, and a
Subdivision Surface after the cloth moved to the output, and the stack baked under it; a keyed
setting follows its layer up the stack. Prints LEGACY-STACK-OK."""

import sys
import tempfile

import addon_utils
import bpy
import numpy as np

root, legacy_zip = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path.insert(0, root + "/tests")
from cloth_scene import build_cloth_scene  # noqa: E402

assert bpy.ops.preferences.addon_install(filepath=legacy_zip) == {"FINISHED"}  # as Preferences > Install does
module = addon_utils.enable("foldsmooth_addon", default_set=True)
assert module is not None and not module.__file__.startswith(root), module
scene, cloth, body = build_cloth_scene(res=40, frames=(1, 30))
bpy.context.view_layer.objects.active = cloth
assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
stack = cloth.foldsmooth
stack.body = body
for frame in range(1, 31):
    scene.frame_set(frame)
assert stack.last_error == "", stack.last_error
assert stack.last_frame == 30 and stack.history
out = stack.output
names = {g.name for g in out.vertex_groups}
assert {"Smooth Small Folds Fold", "Smooth Small Folds Smooth", "FoldSmooth Collision"} <= names, names
fold = out.vertex_groups["Smooth Small Folds Fold"]
weights = [g.weight for v in out.data.vertices for g in v.groups if g.group == fold.index]
assert max(weights) == 1.0, max(weights)
co = np.empty(len(out.data.vertices) * 3, np.float32)
out.data.vertices.foreach_get("co", co)
dg = bpy.context.evaluated_depsgraph_get()
src = np.empty_like(co)
cloth.evaluated_get(dg).data.vertices.foreach_get("co", src)
assert np.abs(co - src).max() > 1e-3  # the output is the smoothed cloth, not a copy
# Cloth then Subdivision Surface: the stack says so, and Move Modifiers to Output mends it
subsurf = cloth.modifiers.new("Subdivision", "SUBSURF")
scene.frame_set(29)
assert "Move Modifiers to Output" in stack.last_error, stack.last_error
assert bpy.ops.foldsmooth.move_modifiers() == {"FINISHED"}
scene.frame_set(30)
assert stack.last_error == "" and [m.type for m in out.modifiers] == ["SUBSURF"], stack.last_error
assert not subsurf.show_viewport and not subsurf.show_render
# baked: the Mesh Cache goes under the moved Subdivision Surface (3.4 has no modifiers.move),
# else it gets the subdivided vertices and Blender plays nothing ("Vertex count mismatch")
stack.bake.filepath = tempfile.mkdtemp() + "/legacy.pc2"
assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
assert [m.type for m in out.modifiers] == ["MESH_CACHE", "SUBSURF"], [m.type for m in out.modifiers]
played = []
for frame in (10, 30):
    scene.frame_set(frame)
    ev = out.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.empty(len(ev.data.vertices) * 3, np.float32)
    ev.data.vertices.foreach_get("co", co)
    played.append(co)
assert len(played[0]) > 3 * len(out.data.vertices) and np.abs(played[1] - played[0]).max() > 1e-2  # it plays
# a keyed Factor stays with its layer when the layer moves (3.4's actions have no slots)
assert bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds") == {"FINISHED"}
big = stack.layers[1]
big.factor = 0.0
big.keyframe_insert("factor", frame=1)
big.factor = 1.0
big.keyframe_insert("factor", frame=30)
stack.active_layer_index = 1
assert bpy.ops.foldsmooth.layer_move(direction="UP") == {"FINISHED"}
scene.frame_set(1)
assert [(l.name, l.factor) for l in stack.layers] == [("Smooth Big Folds", 0.0), ("Smooth Small Folds", 1.0)], \
    [(l.name, l.factor) for l in stack.layers]
assert [fc.data_path for fc in cloth.animation_data.action.fcurves] == ["foldsmooth.layers[0].factor"]
print("LEGACY-STACK-OK", bpy.app.version_string, len(out.data.vertices), "vertices", len(weights), "in the fold group")
