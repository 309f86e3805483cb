"""Run by Debian's real Blender (3.4) under Xvfb with --enable-event-simulate: the panel's
Recompute from Start, modal. Esc midway stops it on the frame it reached, with that frame's
history; left to finish, it ends on the frame it started from, as the replay a script runs.
Prints RECOMPUTE-MODAL-OK; any failure prints RECOMPUTE-MODAL-FAIL and a traceback, and quits
with status 1."""

import sys

import addon_utils
import bpy
import numpy as np

args = sys.argv[sys.argv.index("--") + 1:]
root = args[0]
sys.path[:0] = [root, root + "/tests"]
from cloth_scene import build_cloth_scene  # noqa: E402
from window_steps import NEXT, run_steps, window_context  # noqa: E402

FRAMES = (1, 40)
state = {"polls": 0}


def local(obj):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def status():
    from foldsmooth_addon import runtime
    return runtime.status(bpy.data.objects["Cloth"].foldsmooth.uid)


def step_setup():
    assert addon_utils.enable("foldsmooth_addon", default_set=True) is not None
    scene, cloth, body = build_cloth_scene(res=32, frames=FRAMES, reset=False)
    for frame in range(FRAMES[0], FRAMES[1] + 1):  # the cloth simulated once
        scene.frame_set(frame)
    bpy.context.view_layer.objects.active = cloth
    with bpy.context.temp_override(**window_context()):
        bpy.ops.foldsmooth.stack_add()
        bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
        bpy.ops.foldsmooth.layer_add(preset="cleanup-crumpling")  # slower frames: Esc comes midway
    cloth.foldsmooth.body = body
    scene.frame_set(FRAMES[1])  # a jump: no history
    assert not status().history
    with bpy.context.temp_override(**window_context()):
        assert bpy.ops.foldsmooth.recompute_from_start() == {"FINISHED"}  # as a script runs it
    state["replayed"] = local(cloth.foldsmooth.output).copy()
    scene.frame_set(FRAMES[1] - 1)
    scene.frame_set(FRAMES[1])  # a frame after a jump: computed with one frame of history, unlike the replay
    assert not np.array_equal(local(cloth.foldsmooth.output), state["replayed"])
    with bpy.context.temp_override(**window_context()):
        assert bpy.ops.foldsmooth.recompute_from_start("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    return NEXT, 0.01


def step_cancel():
    """Esc once the replay is a few frames in."""
    frame = bpy.context.scene.frame_current
    if not (FRAMES[0] + 3 <= frame < FRAMES[1] - 10) and state["polls"] < 2000:
        state["polls"] += 1
        return 0.005
    assert FRAMES[0] + 3 <= frame < FRAMES[1] - 10, f"not replaying midway: frame {frame}"
    win = bpy.context.window_manager.windows[0]
    win.event_simulate(type="ESC", value="PRESS")
    win.event_simulate(type="ESC", value="RELEASE")
    state["polls"] = 0
    return NEXT, 0.05


def step_after_cancel():
    frame = bpy.context.scene.frame_current
    assert frame < FRAMES[1] - 5, f"Esc did not stop the replay: frame {frame}"
    state["stopped"] = frame
    return NEXT, 0.5


def step_still_stopped():
    """Half a second later the replay has not gone on, and the frame it stopped on has its history."""
    scene = bpy.context.scene
    frame = scene.frame_current
    assert frame == state["stopped"], f"the replay went on after Esc: frame {state['stopped']}, then {frame}"
    assert status().frame == frame and status().history, (status().frame, status().history)
    with bpy.context.temp_override(**window_context()):
        scene.frame_set(FRAMES[1])
        assert bpy.ops.foldsmooth.recompute_from_start("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    state["polls"] = 0
    return NEXT, 0.1


def step_finished():
    scene = bpy.context.scene
    if (scene.frame_current != FRAMES[1] or status().frame != FRAMES[1]) and state["polls"] < 2000:
        state["polls"] += 1
        return 0.05
    assert scene.frame_current == FRAMES[1] and status().history
    out = local(bpy.data.objects["Cloth"].foldsmooth.output)
    assert np.array_equal(out, state["replayed"]), float(np.abs(out - state["replayed"]).max())
    return NEXT, 0.0


run_steps([step_setup, step_cancel, step_after_cancel, step_still_stopped, step_finished], "RECOMPUTE-MODAL")
