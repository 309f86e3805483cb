"""Run by Debian's real ``blender -b`` (3.4): ``-P render_shot34.py -- ROOT FOLDER [keyed]``. A
576-vertex cloth with a smooth-small-folds stack and a tiny Cycles render set up, saved unbaked
(FOLDER/unbaked.blend), played over frames 1-13 (the output's positions in FOLDER/ref.npy), its
cloth baked and saved (FOLDER/shot.blend). ``keyed``: the layer's factor, iterations and enabled
are keyframed from 1 to 12 and its thickness is driven by the frame; saved on frame 12, where the
originals hold the last keys' values (else on frame 1)."""

import sys

import addon_utils
import bpy
import numpy as np

args = sys.argv[sys.argv.index("--") + 1:]
root, out, keyed = args[0], args[1], args[2:] == ["keyed"]
sys.path.insert(0, root + "/tests")
from cloth_scene import build_cloth_scene  # noqa: E402

assert addon_utils.enable("foldsmooth_addon", default_set=False) is not None
scene, cloth, body = build_cloth_scene(res=24, frames=(1, 13))
bpy.context.view_layer.objects.active = cloth
bpy.ops.foldsmooth.stack_add()
bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
if keyed:
    layer = cloth.foldsmooth.layers[0]
    for prop, a, b in (("factor", 1.0, 0.1), ("smooth_iterations", 40, 1), ("enabled", True, False)):
        setattr(layer, prop, a)
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=1)
        setattr(layer, prop, b)
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=12)
    cloth.driver_add("foldsmooth.layers[0].thickness").driver.expression = "0.002 * frame"
scene.render.engine = "CYCLES"
scene.cycles.samples, scene.cycles.use_denoising = 1, False
scene.render.resolution_x = scene.render.resolution_y = 8
scene.camera = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
scene.collection.objects.link(scene.camera)
scene.render.filepath = "//f_"
bpy.ops.wm.save_as_mainfile(filepath=out + "/unbaked.blend")
ref = []
for f in range(1, 14):
    scene.frame_set(f)
    co = np.empty(len(cloth.foldsmooth.output.data.vertices) * 3, np.float32)
    cloth.foldsmooth.output.data.vertices.foreach_get("co", co)
    ref.append(co)
np.save(out + "/ref.npy", np.array(ref))
with bpy.context.temp_override(scene=scene, point_cache=cloth.modifiers["Cloth"].point_cache):
    bpy.ops.ptcache.bake_from_cache()
scene.frame_set(12 if keyed else 1)
bpy.ops.wm.save_as_mainfile(filepath=out + "/shot.blend")
