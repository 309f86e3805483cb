"""Run by Debian's real Blender (3.4) under Xvfb with --enable-event-simulate: the Bake button's
modal bake. A bake cancelled with Esc midway leaves the previous cache and live mode as they
were; a bake left to finish writes every frame, equal to the live results, and turns live off.
Prints BAKE-MODAL-OK; any failure prints BAKE-MODAL-FAIL and a traceback, and quits with status 1."""

import os
import sys

import addon_utils
import bpy
import numpy as np

args = sys.argv[sys.argv.index("--") + 1:]
root, folder = args[0], args[1]
sys.path[:0] = [root, root + "/tests"]
from cloth_scene import build_cloth_scene  # noqa: E402
from window_steps import NEXT, run_steps, window_context  # noqa: E402

FRAMES = (1, 30)
PREVIOUS = b"the previous bake"
target = os.path.join(folder, "cloth.pc2")
state = {"polls": 0}


def local(obj):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def temporary_size():
    temps = [f for f in os.listdir(folder) if f.endswith(".tmp")]
    return os.path.getsize(os.path.join(folder, temps[0])) if temps else -1


def step_setup():
    assert addon_utils.enable("foldsmooth_addon", default_set=True) is not None
    scene, cloth, body = build_cloth_scene(res=32, frames=FRAMES, reset=False)
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scene.frame_set(frame)
    scene.frame_set(FRAMES[0])
    bpy.context.view_layer.objects.active = cloth
    with bpy.context.temp_override(**window_context()):
        bpy.ops.foldsmooth.stack_add()
        bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
        bpy.ops.foldsmooth.layer_add(preset="cleanup-crumpling")  # a slower bake: Esc comes midway
    stack = cloth.foldsmooth
    stack.body = body
    live = []
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scene.frame_set(frame)
        live.append(local(stack.output))
    state["live"] = np.array(live)
    scene.frame_set(5)
    stack.bake.filepath = target
    with open(target, "wb") as f:
        f.write(PREVIOUS)
    with bpy.context.temp_override(**window_context()):
        assert bpy.ops.foldsmooth.bake("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    assert not stack.live  # the bake evaluates the stack itself meanwhile
    return NEXT, 0.02


def step_cancel():
    """Esc once frames are in the temporary file (the header is written with the first frame)."""
    size = temporary_size()
    if size <= 0 and state["polls"] < 500:
        state["polls"] += 1
        return 0.01
    frame_bytes = 3 * 4 * len(bpy.data.objects["Cloth"].data.vertices)
    assert 0 < size < 32 + frame_bytes * (FRAMES[1] - FRAMES[0]), f"not baking midway: {size} bytes"
    win = bpy.context.window_manager.windows[0]
    win.event_simulate(type="ESC", value="PRESS")
    win.event_simulate(type="ESC", value="RELEASE")
    state["polls"] = 0
    return NEXT, 0.02


def step_after_cancel():
    stack = bpy.data.objects["Cloth"].foldsmooth
    if not stack.live and state["polls"] < 1000:  # until the modal bake has handled the Esc
        state["polls"] += 1
        return 0.02
    with open(target, "rb") as f:
        assert f.read() == PREVIOUS, "the cancelled bake replaced the previous cache"
    assert os.listdir(folder) == ["cloth.pc2"], os.listdir(folder)
    assert stack.live and not stack.bake.is_baked
    assert bpy.context.scene.frame_current == 5  # the frame the artist was on
    with bpy.context.temp_override(**window_context()):
        assert bpy.ops.foldsmooth.bake("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    state["polls"] = 0
    return NEXT, 0.1


def step_finished():
    stack = bpy.data.objects["Cloth"].foldsmooth
    if not stack.bake.is_baked and state["polls"] < 600:
        state["polls"] += 1
        return 0.1
    assert stack.bake.is_baked and not stack.live
    from foldsmooth_addon.core import pointcache  # the enabled add-on's package
    header, data = pointcache.read(target)
    assert (header.start, header.samples) == (FRAMES[0], FRAMES[1] - FRAMES[0] + 1), header
    assert np.array_equal(data, state["live"]), (np.abs(data - state["live"]).max(), [(k, float(np.abs(data[k] - state["live"][k]).max()), int((data[k] != state["live"][k]).any(axis=1).sum())) for k in range(len(data)) if not np.array_equal(data[k], state["live"][k])])
    assert bpy.context.scene.frame_current == 5
    return NEXT, 0.0


run_steps([step_setup, step_cancel, step_after_cancel, step_finished], "BAKE-MODAL")
