"""Artist workflows (sweep 13d): animated layer settings (keyframes and drivers) render as they
play."""

import numpy as np
import pytest

from addon_fixtures import local_positions

bpy = pytest.importorskip("bpy")

FRAMES = range(1, 13)


def _keyed(path):
    """``path`` opened with a stack whose factor, iterations and enabled are keyframed and whose
    thickness is driven by the frame."""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    layer = cloth.foldsmooth.layers[0]
    for prop, first, last in (("factor", 1.0, 0.2), ("smooth_iterations", 40, 2), ("enabled", True, False)):
        setattr(layer, prop, first)
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=1)
        setattr(layer, prop, last)  # left on the last key's values: what a render must not use
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=11 if prop == "enabled" else 12)
    cloth.driver_add("foldsmooth.layers[0].thickness").driver.expression = "0.002 * frame"
    return scene, cloth.foldsmooth


def test_keyframed_and_driven_settings_render_as_they_play(addon, cloth_blend, tmp_path):
    """A render's depsgraph is not the active one: Blender animates its copies only, the original
    layers kept the values last set (factor 0.2, 2 iterations, disabled), so from frame 8 on (the
    cloth reaching the sphere) the render was up to 3 mm off playback."""
    scene, stack = _keyed(cloth_blend)
    played = {}
    for frame in FRAMES:
        scene.frame_set(frame)
        played[frame] = local_positions(stack.output.data)
    assert stack.layers[0].factor == pytest.approx(0.2) and stack.layers[0].thickness == pytest.approx(0.024)
    scene, stack = _keyed(cloth_blend)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 16, 12
    scene.camera = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(scene.camera)
    scene.render.filepath = str(tmp_path / "f_")
    rendered = {}

    def record(scn, depsgraph):
        if depsgraph.mode == "RENDER":
            rendered[scn.frame_current] = local_positions(stack.output.evaluated_get(depsgraph).data)

    bpy.app.handlers.frame_change_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.frame_change_post.remove(record)
    assert sorted(rendered) == list(FRAMES) and stack.last_error == ""
    moved = [f for f in FRAMES if np.abs(played[f] - played[f - 1 if f > 1 else f]).max() > 0]
    assert moved, "the cloth must move for the test to mean anything"
    for frame in FRAMES:
        np.testing.assert_allclose(rendered[frame], played[frame], atol=1e-6, err_msg=f"frame {frame}")
