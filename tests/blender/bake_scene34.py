"""Run by Debian's real ``blender -b`` (3.4): a simulated cloth with a stack played live (the
output's local positions of every frame saved to LIVE.npy), saved to BLEND for the bake script
(a .blend from the bpy 5.0 module cannot be opened by 3.4). The source is hidden from renders,
as artists do, so a render shows the output. Prints BAKE-SCENE-OK."""

import sys

import addon_utils
import bpy
import numpy as np

root, blend, live = sys.argv[sys.argv.index("--") + 1:]
sys.path[:0] = [root, root + "/tests"]
from cloth_scene import build_cloth_scene  # noqa: E402

assert addon_utils.enable("foldsmooth_addon", default_set=True) is not None
scene, cloth, body = build_cloth_scene(res=24, frames=(1, 12))
for frame in range(1, 13):  # fill the cloth cache in order
    scene.frame_set(frame)
scene.frame_set(1)
bpy.context.view_layer.objects.active = cloth
assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
cloth.foldsmooth.body = body
cloth.hide_render = True
out = cloth.foldsmooth.output
frames = []
for frame in range(1, 13):
    scene.frame_set(frame)
    co = np.empty(len(out.data.vertices) * 3, np.float32)
    out.data.vertices.foreach_get("co", co)
    frames.append(co.reshape(-1, 3))
assert cloth.foldsmooth.last_error == "", cloth.foldsmooth.last_error
np.save(live, np.array(frames))
scene.render.engine = "BLENDER_WORKBENCH"
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 48, 100
scene.render.image_settings.file_format = "PNG"
cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(cam)
cam.location, cam.rotation_euler = (0.0, -3.2, 2.2), (0.95, 0.0, 0.0)
scene.camera = cam
scene.frame_set(1)
bpy.ops.wm.save_as_mainfile(filepath=blend)
print("BAKE-SCENE-OK", bpy.app.version_string, len(out.data.vertices))
