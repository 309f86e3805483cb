"""Run by Debian's real ``blender -b`` (3.4): lib.blend, a baked cloth with a stack in collection
'Rig'; shot.blend, 'Rig' linked, instanced and overridden (fully editable), the override's stack
edited (factor 0.25, fold size 0.3) and played; live.npy: the output's local positions at the
last frame. Prints OVERRIDE34-OK."""

import sys

import addon_utils
import bpy
import numpy as np

root, out = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path[:0] = [root, root + "/tests"]
from cloth_scene import save_rig_library  # noqa: E402

FRAMES = (1, 12)
assert addon_utils.enable("foldsmooth_addon", default_set=False) is not None
save_rig_library(out + "/lib.blend", FRAMES)

bpy.ops.wm.read_homefile(use_empty=True)
with bpy.data.libraries.load(out + "/lib.blend", link=True) as (_, linked):
    linked.collections = ["Rig"]
empty = bpy.data.objects.new("Rig", None)
empty.instance_type, empty.instance_collection = "COLLECTION", linked.collections[0]
scene = bpy.context.scene
scene.collection.objects.link(empty)
scene.frame_start, scene.frame_end = FRAMES
linked.collections[0].override_hierarchy_create(scene, bpy.context.view_layer, reference=empty,
                                                do_fully_editable=True)
stack = bpy.data.objects[("Cloth", None)].foldsmooth
stack.layers[0].fold_size, stack.layers[0].factor = 0.3, 0.25
for frame in range(FRAMES[0], FRAMES[1] + 1):
    scene.frame_set(frame)
    assert stack.last_error == "", stack.last_error
output = stack.output
assert output.library is None and output.data.library is None, (output.library, output.data.library)
co = np.empty(len(output.data.vertices) * 3, np.float32)
output.data.vertices.foreach_get("co", co)
np.save(out + "/live.npy", co.reshape(-1, 3))
bpy.ops.wm.save_as_mainfile(filepath=out + "/shot.blend")
print("OVERRIDE34-OK")
