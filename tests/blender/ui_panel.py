"""Run by Debian's real Blender (3.4) under Xvfb, with its window: a two-layer stack on a
simulated cloth, undo of layer_add / preset_apply, a weight-paint edit of the mask recomputing
the frame, and a screenshot of the Physics tab with the FoldSmooth panel.
Prints UI-OK; any failure prints UI-FAIL and a traceback, and quits with status 1."""

import sys
import traceback

import addon_utils
import bpy
import numpy as np

args = sys.argv[sys.argv.index("--") + 1:]
root, shot = args[0], args[1]
sys.path[:0] = [root, root + "/tests"]
from cloth_scene import build_cloth_scene  # noqa: E402
from window_steps import window_context  # noqa: E402

state = {}


def positions(obj):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def step_setup():
    assert addon_utils.enable("foldsmooth_addon", default_set=True) is not None
    scene, cloth, body = build_cloth_scene(res=40, frames=(1, 30), reset=False)
    bpy.context.view_layer.objects.active = cloth
    cloth.select_set(True)
    with bpy.context.temp_override(**window_context()):
        bpy.ops.foldsmooth.stack_add()
        bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
        bpy.ops.foldsmooth.layer_add(preset="cleanup-crumpling")
    cloth.foldsmooth.body = body
    for frame in range(1, 31):
        scene.frame_set(frame)
    stack = cloth.foldsmooth
    assert stack.last_error == "" and len(stack.layers) == 2
    # undo: an operator called with undo=True pushes an undo step, as a click does
    with bpy.context.temp_override(**window_context()):
        bpy.ops.ed.undo_push(message="before")
        bpy.ops.foldsmooth.layer_add("EXEC_DEFAULT", True, preset="smooth-all")
        assert len(bpy.data.objects["Cloth"].foldsmooth.layers) == 3
        bpy.ops.ed.undo()
    stack = bpy.data.objects["Cloth"].foldsmooth
    assert len(stack.layers) == 2, len(stack.layers)
    stack.active_layer_index = 0
    before = stack.layers[0].target
    with bpy.context.temp_override(**window_context()):
        bpy.ops.ed.undo_push(message="before preset")
        bpy.ops.foldsmooth.preset_apply("EXEC_DEFAULT", True, preset="smooth-big-folds")
        assert bpy.data.objects["Cloth"].foldsmooth.layers[0].target == "BIG"
        bpy.ops.ed.undo()
    assert bpy.data.objects["Cloth"].foldsmooth.layers[0].target == before
    return step_paint


def step_paint():
    cloth = bpy.data.objects["Cloth"]
    stack = cloth.foldsmooth
    stack.active_layer_index = 0
    with bpy.context.temp_override(**window_context()):
        assert bpy.ops.foldsmooth.paint_mask() == {"FINISHED"}
    out = stack.output
    assert bpy.context.mode == "PAINT_WEIGHT", bpy.context.mode
    group = out.vertex_groups[stack.layers[0].mask_group]
    assert out.vertex_groups.active_index == group.index
    state["painted"] = positions(out).copy()
    # a "stroke": half the cloth gets weight 0 (what the brush would write), then the mesh updates
    half = [v.index for v in out.data.vertices if v.co.x < 0]
    group.add(half, 0.0, "REPLACE")
    out.data.update()
    state["half"] = half
    return step_check_paint


def step_check_paint():
    cloth = bpy.data.objects["Cloth"]
    out = cloth.foldsmooth.output
    now = positions(out)
    half = state["half"]
    moved = np.abs(now[half] - state["painted"][half]).max()
    assert moved > 1e-4, f"the masked-out half did not change after the stroke ({moved})"
    with bpy.context.temp_override(**window_context()):
        bpy.ops.object.mode_set(mode="OBJECT")
    # the output is active: its Physics tab has no cloth panels, FoldSmooth's comes first
    bpy.context.view_layer.objects.active = out
    screen = bpy.context.window_manager.windows[0].screen
    view = window_context()["area"]
    known = set(screen.areas[:])
    with bpy.context.temp_override(window=bpy.context.window_manager.windows[0], screen=screen, area=view):
        bpy.ops.screen.area_split(direction="VERTICAL", factor=0.55)  # a wide Properties editor beside the view
    new = next(a for a in screen.areas if a not in known)
    new.type = "PROPERTIES"
    view = window_context()["area"]
    cloth.hide_set(True)  # as an artist would: the output stands in for the source
    out.vertex_groups.active_index = out.vertex_groups["Smooth Small Folds Fold"].index
    with bpy.context.temp_override(**window_context()):
        bpy.ops.view3d.view_selected()
        bpy.ops.object.mode_set(mode="WEIGHT_PAINT")  # the fold weights as Weight Paint shows them
    return step_physics_tab


def step_physics_tab():
    for area in bpy.context.window_manager.windows[0].screen.areas:
        if area.type == "PROPERTIES":  # its tabs exist once it has been drawn
            area.spaces.active.context = "PHYSICS"
    return step_screenshot


def step_screenshot():
    with bpy.context.temp_override(**window_context()):
        bpy.ops.screen.screenshot(filepath=shot)
    print("UI-OK")
    bpy.ops.wm.quit_blender()


def run(step):
    def tick():
        try:
            nxt = step()
        except Exception:
            traceback.print_exc()
            print("UI-FAIL")
            sys.stdout.flush()
            import os
            os._exit(1)
        if nxt is not None:
            bpy.app.timers.register(run(nxt), first_interval=0.5)
        return None
    return tick


bpy.app.timers.register(run(step_setup), first_interval=1.0)
