"""Blender's handlers: recompute the live stacks on every frame change, forget runtime state on
file load, and recompute the frame when a weight-paint stroke on a mask ends.

Each handler is ``@persistent``, appended once (``register`` is idempotent, so re-enabling or
reloading never doubles it) and removed in ``unregister``. A stack's error is kept on the stack
and printed once, never raised: playback and renders go on.
"""

from __future__ import annotations

import time
import traceback

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import evaluate, runtime

_busy = False  # re-entry guard: writing the output can make Blender call handlers again


def live_stacks(scene):
    """Source objects of the scene whose stack recomputes on frame changes."""
    return [obj for obj in scene.objects
            if obj.type == "MESH" and obj.foldsmooth.uid and obj.foldsmooth.live and obj.foldsmooth.layers]


def run_stack_safely(scene, depsgraph, source) -> bool:
    """Evaluate one stack; an error goes on the stack (and once to the console), never out."""
    rt = runtime.get(source.foldsmooth.uid)
    try:
        evaluate.evaluate_frame(scene, depsgraph, source)
    except evaluate.StackError as exc:
        message = str(exc)
    except Exception as exc:  # a bug must not stop playback or a render: show it on the stack
        message = f"internal error: {type(exc).__name__}: {exc}"
        if rt.reported != message:
            traceback.print_exc()
    else:
        rt.reported = ""
        return True
    rt.status.error, rt.status.frame = message, scene.frame_current
    runtime.forget_history(source.foldsmooth.uid)
    if rt.reported != message:
        print(f"FoldSmooth: {source.name}: {message}")
        rt.reported = message
    return False


@persistent
def on_frame_change(scene, depsgraph):
    global _busy
    if _busy:
        return
    _busy = True
    try:
        stacks = live_stacks(scene)
        for source in stacks:
            run_stack_safely(scene, depsgraph, source)
        if stacks and depsgraph.mode == "RENDER":
            depsgraph.update()  # the render depsgraph takes the outputs' new positions
    finally:
        _busy = False


@persistent
def on_load(*_args):
    runtime.reset()
    from . import body_query
    body_query.clear_cache()


@persistent
def on_undo(*_args):
    runtime.forget_written_groups()


@persistent
def on_render_init(scene, *_args):
    """Frame handlers write meshes while a render runs: lock the interface as Blender advises."""
    if live_stacks(scene):
        scene.render.use_lock_interface = True


#: Stacks whose output is being painted: source name -> (scene name, time of the last update,
#: the masks before the stroke). One timer per stroke, fired once the updates stop.
_painting: dict = {}
STROKE_PAUSE = 0.25  # seconds without geometry updates that end a stroke


@persistent
def on_depsgraph_update(scene, depsgraph):
    """Weight painting on an output: once the stroke ends, re-read its masks and recompute."""
    if _busy or getattr(bpy.context, "mode", "") != "PAINT_WEIGHT":
        return
    painted = {u.id.original.name for u in depsgraph.updates
               if isinstance(u.id, bpy.types.Object) and u.is_updated_geometry}
    if not painted:
        return
    for source in live_stacks(scene):
        stack = source.foldsmooth
        if stack.output is None or stack.output.name not in painted:
            continue
        if not any(layer.mask_group and not layer.mask_on_source for layer in stack.layers):
            continue
        pending = _painting.get(source.name)
        before = pending[2] if pending else {k: v.copy() for k, v in runtime.get(stack.uid).masks.items()}
        _painting[source.name] = (scene.name, time.monotonic(), before)
        if pending is None:
            bpy.app.timers.register(lambda name=source.name: _stroke_ended(name), first_interval=STROKE_PAUSE)


def _stroke_ended(source_name):
    """Timer: recompute the painted stack once its updates stopped, if a mask really changed
    (the stack's own writes update the output too, so an unchanged mask is no stroke)."""
    if source_name not in _painting:  # the add-on was disabled meanwhile
        return None
    scene_name, last, before = _painting[source_name]
    wait = STROKE_PAUSE - (time.monotonic() - last)
    if wait > 0:
        return wait
    del _painting[source_name]
    scene, source = bpy.data.scenes.get(scene_name), bpy.data.objects.get(source_name)
    if scene is None or source is None or source.foldsmooth.output is None:
        return None
    rt = runtime.get(source.foldsmooth.uid)
    output = source.foldsmooth.output
    rt.masks.clear()
    changed = False
    for layer in source.foldsmooth.layers:
        if not layer.mask_group or layer.mask_on_source:
            continue
        try:
            new = evaluate.layer_mask(rt, layer, source, output, len(output.data.vertices))
        except ValueError:
            changed = True
            continue
        old = before.get((output.name, layer.mask_group))
        changed |= old is None or not np.array_equal(new, old)
    if changed:
        global _busy
        _busy = True
        try:
            run_stack_safely(scene, bpy.context.evaluated_depsgraph_get(), source)
        finally:
            _busy = False
    return None


_HANDLERS = (
    ("frame_change_post", on_frame_change),
    ("load_post", on_load),
    ("undo_post", on_undo),
    ("redo_post", on_undo),
    ("render_init", on_render_init),
    ("depsgraph_update_post", on_depsgraph_update),
)


def _remove(name):
    """Remove ours from a handler list, also copies left by an earlier load of this module."""
    handlers = getattr(bpy.app.handlers, name)
    for fn in list(handlers):
        if getattr(fn, "__module__", "") == __name__ and fn.__name__ in {f.__name__ for _, f in _HANDLERS}:
            handlers.remove(fn)


def register():
    for name, fn in _HANDLERS:
        _remove(name)
        getattr(bpy.app.handlers, name).append(fn)


def unregister():
    for name, _ in _HANDLERS:
        _remove(name)
    _painting.clear()
    runtime.reset()
