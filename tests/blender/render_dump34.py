"""Run by ``blender -b FILE -a -P render_dump34.py -- FOLDER``: the output's positions as each
whole frame renders (read from the render's own depsgraph), saved to FOLDER/rendered.npy as rows
(frame, x0, y0, z0, x1, ...)."""

import sys

import bpy
import numpy as np

out = sys.argv[sys.argv.index("--") + 1]
rendered = {}


def record(scene, depsgraph):
    if depsgraph.mode == "RENDER" and scene.frame_subframe == 0.0:
        mesh = bpy.data.objects["Cloth FoldSmooth"].evaluated_get(depsgraph).data
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        rendered[scene.frame_current] = co
        np.save(out + "/rendered.npy", np.array([[k, *v] for k, v in sorted(rendered.items())]))


bpy.app.handlers.frame_change_post.append(record)
