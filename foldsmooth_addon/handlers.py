"""Blender's handlers: recompute the live stacks on every frame change, forget runtime state on
file load, and recompute the frame when a weight-paint stroke on a mask ends.

Each handler is ``@persistent``, appended once (``register`` is idempotent, so re-enabling or
reloading never doubles it) and removed in ``unregister``. A stack's error is kept on the stack
and printed once, never raised: playback and renders go on.
"""

from __future__ import annotations

import re
import time
import traceback

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import bake, copies, evaluate, runtime

_busy = False  # re-entry guard: writing the output can make Blender call handlers again
_copies_reported: dict = {}  # copy's name -> the message printed for it
_mode = ""  # the interface's mode at the last depsgraph update
#: scene name -> its start frame as the file was opened (before ``-s`` / a script changed it):
#: where playback, and so a render's pre-roll, begins
_opened_start: dict = {}


def live_stacks(scene):
    """Source objects of the scene whose stack recomputes on frame changes."""
    return [obj for obj in scene.objects
            if obj.type == "MESH" and obj.foldsmooth.uid and obj.foldsmooth.live and obj.foldsmooth.layers]


def _once(message: str) -> str:
    """What is compared to print a problem once: its text without frame numbers (the same problem
    on every frame)."""
    return re.sub(r"frame -?\d+", "frame", message)


def run_stack_safely(scene, depsgraph, source, motion_step: bool = False) -> bool:
    """Evaluate one stack; an error goes on the stack (and once to the console), never out."""
    first = copies.original_of(source)
    if first is not None:  # the state under its ID is the original's: left alone
        message = copies.message(source, first)
        if _copies_reported.get(source.name) != message:
            print(f"FoldSmooth: {message}")
            _copies_reported[source.name] = message
        return False
    rt = runtime.get(source.foldsmooth.uid)
    try:
        evaluate.evaluate_frame(scene, depsgraph, source, motion_step=motion_step)
    except evaluate.StackError as exc:
        message = str(exc)
    except Exception as exc:  # a bug must not stop playback or a render: show it on the stack
        message = f"internal error: {type(exc).__name__}: {exc}"
        if rt.reported != _once(message):
            traceback.print_exc()
    else:
        rt.reported = ""
        return True
    rt.status = runtime.Status(frame=scene.frame_current, error=message)  # no stats of an earlier frame under it
    runtime.forget_history(source.foldsmooth.uid)
    once = _once(message)
    if rt.reported != once:
        print(f"FoldSmooth: {source.name}: {message}")
        rt.reported = once
    return False


@persistent
def on_frame_change(scene, depsgraph):
    global _busy
    if _busy:
        return
    _busy = True
    try:
        stacks = live_stacks(scene)
        # a motion-blurred render with a shutter of 2 evaluates the whole frames beside the one it
        # renders: shown, not kept (each was a jump, and every frame lost its history)
        rendering = _render_frame.get(scene.name) if depsgraph.mode == "RENDER" else None
        step = rendering is not None and scene.frame_current != rendering
        for source in stacks:
            run_stack_safely(scene, depsgraph, source, step)
        if stacks and depsgraph.mode == "RENDER":
            depsgraph.update()  # the render depsgraph takes the outputs' new positions
    finally:
        _busy = False


def _fix_copies():
    """Copied stacks made their own (not while a render runs: it would add their outputs to it)."""
    if not copies.shared() or bpy.app.is_job_running("RENDER"):
        return
    for copy, first in copies.fix_all():
        print(f"FoldSmooth: '{copy.name}' (a copy of '{first.name}') now has a stack of its own, output "
              f"'{copy.foldsmooth.output.name if copy.foldsmooth.output else '-'}'")


#: Linked cloth whose live stack was said not to run here: (name, library path), and the object
#: count when last looked (linking adds objects).
_linked_reported: set = set()
_linked_counted = -1


def _report_linked(again: bool = False) -> None:
    """A linked cloth's live stack (its collection instanced from a library) runs nowhere in this
    file: say so once, with the two ways that work (a stack baked in its library plays here).
    Looked for when objects were added (``again``: a file was opened)."""
    global _linked_counted
    if again:
        _linked_reported.clear()
    elif len(bpy.data.objects) == _linked_counted:
        return
    _linked_counted = len(bpy.data.objects)
    overridden = {o.override_library.reference for o in bpy.data.objects
                  if o.override_library is not None and o.override_library.reference is not None}
    for obj in bpy.data.objects:
        key = (obj.name, obj.library.filepath if obj.library is not None else "")
        if (obj.library is None or obj.type != "MESH" or not obj.foldsmooth.uid or not obj.foldsmooth.live
                or obj in overridden or key in _linked_reported):
            continue
        _linked_reported.add(key)
        print(f"FoldSmooth: '{obj.name}' is linked from {obj.library.filepath} with a live stack, which does not "
              "run in this file: bake the stack in its library (the bake plays here), or make a library override")


@persistent
def on_load(*_args):
    runtime.reset()
    _opened_start.clear()
    _opened_start.update((scene.name, scene.frame_start) for scene in bpy.data.scenes)
    copies.forget()
    _copies_reported.clear()
    _report_linked(again=True)
    _edited.clear()
    _painting.clear()
    _fix_copies()
    from . import body_query
    body_query.clear_cache()


@persistent
def on_undo(*_args):
    """After an undo or redo the output's groups may hold other weights (written whole next time),
    and the panel showed the undone state's messages and Last Frame until the next frame change:
    the frame is recomputed once the undo steps pause, as after an edit."""
    runtime.forget_written_groups()
    scene = getattr(bpy.context, "scene", None)
    if scene is None or bpy.app.is_job_running("RENDER") or _playing():
        return
    for source in live_stacks(scene):
        _queue_recompute(scene, source)


@persistent
def on_render_init(scene, *_args):
    """Frame handlers write meshes while a render runs: lock the interface as Blender advises, and
    ready the outputs for Cycles (``_for_live_render``). A baked output whose cache file is
    missing renders no bake: said in the render's log."""
    stacks = live_stacks(scene)
    if stacks:
        scene.render.use_lock_interface = True
        _for_live_render(scene, stacks)
    for obj in scene.objects:
        if obj.type == "MESH" and obj.foldsmooth.uid:
            missing = bake.missing_cache_message(obj)
            if missing:
                print(f"FoldSmooth: {missing}")


#: scene name -> the frame its render is rendering (from ``render_pre``; the others it evaluates
#: are motion-blur steps)
_render_frame: dict = {}
#: What ``_for_live_render`` changed for a render, put back when it ends: (scene name, its
#: Persistent Data turned off) and the outputs given the motion modifier.
_render_changes: dict = {}
MOTION_MODIFIER = "FoldSmooth Motion Blur"


def _for_live_render(scene, stacks) -> None:
    """A live output renders as its frames are written, which Cycles does not expect of a plain
    mesh: with Persistent Data it kept the first frame's all through the animation, and it gave
    the output no motion blur (a mesh without a modifier that changes with time is static to
    it). For this render only, Persistent Data is off and each output has an inert Wave modifier
    (height 0: it changes with time and moves nothing), so the sub-frames the handler writes
    blur it as the bake's Mesh Cache does."""
    outputs = [s.foldsmooth.output for s in stacks if s.foldsmooth.output is not None]
    if scene.render.use_persistent_data and scene.render.engine == "CYCLES":
        scene.render.use_persistent_data = False
        _render_changes["persistent"] = scene.name
        print("FoldSmooth: Persistent Data is off for this render: with it a live output ("
              + ", ".join(f"'{o.name}'" for o in outputs) + ") renders as on the first frame all through (a baked "
              "stack renders with it)")
    if scene.render.use_motion_blur:
        for output in outputs:
            if output.modifiers.get(MOTION_MODIFIER) is None:
                wave = output.modifiers.new(MOTION_MODIFIER, "WAVE")
                wave.height, wave.show_viewport = 0.0, False
                try:  # first: after an adaptive Subdivision Surface it turned that off
                    bake.move_first(output, wave)
                except (bake.BakeError, RuntimeError) as exc:
                    print(f"FoldSmooth: {exc}")
                _render_changes.setdefault("motion", []).append(output.name)


@persistent
def on_render_done(*_args):
    """Put back what ``_for_live_render`` changed (the render completed or was cancelled)."""
    _render_frame.clear()
    scene = bpy.data.scenes.get(_render_changes.pop("persistent", ""))
    if scene is not None:
        scene.render.use_persistent_data = True
    for name in _render_changes.pop("motion", []):
        output = bpy.data.objects.get(name)
        wave = output.modifiers.get(MOTION_MODIFIER) if output is not None else None
        if wave is not None:
            output.modifiers.remove(wave)


def _has_history(rt, frame: int) -> bool:
    return rt.last_frame == frame - 1 or (rt.last_frame == frame and rt.status.history)


@persistent
def on_render_pre(scene, *_args):
    """A render frame without history (a farm chunk's first, ``-s 11``, ``-f N``, a range a script
    set) would be computed from scratch, unlike playback: the frames before it are played first
    (from the last frame computed, else from the start frame the file was opened with, at most the
    bake's pre-roll), so it renders as playback gives it. An unbaked cloth exists only as played
    in order (the render reads the frames the view layer simulated into its cache): it is played
    from its cache's first frame, then every rendered frame too. Only headless: a window renders
    in a thread, where frames cannot be set."""
    _render_frame[scene.name] = scene.frame_current
    if not bpy.app.background or _busy:
        return
    frame = scene.frame_current
    stacks = live_stacks(scene)
    # (a stack in error keeps no history: replaying for it would repeat before every frame)
    runtimes = [rt for rt in (runtime.get(s.foldsmooth.uid) for s in stacks) if not rt.status.error]
    lasts = {rt.last_frame for rt in runtimes}
    last = lasts.pop() if len(lasts) == 1 else None
    simulated = [f for f in map(bake.simulation_start, stacks) if f is not None and f < frame]
    if all(_has_history(rt, frame) for rt in runtimes) and not (simulated and last != frame):
        return
    start = _opened_start.get(scene.name)
    start = min(_cache_start(stacks, scene) if start is None else start, scene.frame_start)
    first = min([max(start, frame - bake.default_preroll(stacks))] + simulated)
    if last is not None and first <= last < frame:  # the next frame, or a frame step: carry on from the last
        first = last + 1
    if first >= frame and not simulated:
        return
    for f in range(first, frame + 1):  # ending on the frame the render loop is at
        scene.frame_set(f)


def _cache_start(stacks, scene) -> int:
    """Where a render's pre-roll may begin when the file's start frame is not known (the add-on
    enabled after the file was opened, by a farm's ``-P`` script before ``-s 11``: the chunk
    skipped its pre-roll): the first frame of the stacks' cloth caches."""
    firsts = [known[0] for known in map(evaluate.cache_range, stacks) if known is not None]
    return min(firsts) if firsts else scene.frame_start


#: Stacks whose output is being painted: source name -> (scene name, time of the last update,
#: the masks before the stroke). One timer per stroke, fired once the updates stop.
_painting: dict = {}
STROKE_PAUSE = 0.25  # seconds without geometry updates that end a stroke


#: Live stacks whose source was edited (a layer's setting, the body, the cloth itself) on a still
#: frame: source name -> (scene name, time of the last update). One timer per burst of edits (a
#: dragged slider updates many times) recomputes the frame once they pause.
_edited: dict = {}
EDIT_PAUSE = 0.15


def _playing() -> bool:
    wm = getattr(bpy.context, "window_manager", None)
    return wm is not None and any(w.screen is not None and w.screen.is_animation_playing for w in wm.windows)


@persistent
def on_depsgraph_update(scene, depsgraph):
    """A copied stack (Shift+D on the cloth) is made its own (``copies``); a source or its body
    edited on a still frame is recomputed once the edits pause, as a modifier would be; weight painting on an
    output: once the stroke ends, re-read its masks and recompute."""
    if _busy:
        return
    _fix_copies()
    _report_linked()
    global _mode
    mode = getattr(bpy.context, "mode", "")
    if mode != _mode:  # leaving Edit Mode, say, where mask weights can change: read them again
        runtime.forget_masks()
        _mode = mode
    if not bpy.app.is_job_running("RENDER") and not _playing():  # (playback recomputes every frame)
        edited = {u.id.original.name for u in depsgraph.updates if isinstance(u.id, bpy.types.Object)}
        for source in live_stacks(scene) if edited else ():
            if not edited.isdisjoint(_inputs(source)):
                _queue_recompute(scene, source)
    if mode != "PAINT_WEIGHT":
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


def _queue_recompute(scene, source) -> None:
    """Recompute ``source``'s frame once its updates pause (one timer per burst)."""
    pending = source.name in _edited
    _edited[source.name] = (scene.name, time.monotonic())
    if not pending:
        bpy.app.timers.register(lambda name=source.name: _edits_paused(name), first_interval=EDIT_PAUSE)


def _inputs(source) -> set:
    """Names of the objects a stack's frame is computed from: the cloth and its bodies (a proxy
    body moved on a still frame left the cloth inside it until the next frame change)."""
    stack = source.foldsmooth
    names = {source.name}
    if stack.body is not None:
        names.add(stack.body.name)
    if stack.body_collection is not None:
        names.update(o.name for o in stack.body_collection.all_objects)
    return names


def _after_pause(pending: dict, name: str, pause: float):
    """For a timer on ``pending[name]`` = (scene name, time of its last update, ...): (seconds
    still to wait, None) while its updates go on, else (None, the entry, taken out); (None, None)
    when it is gone (the add-on was disabled meanwhile)."""
    entry = pending.get(name)
    if entry is None:
        return None, None
    wait = pause - (time.monotonic() - entry[1])
    if wait > 0:
        return wait, None
    del pending[name]
    return None, entry


def _recompute(scene, source):
    global _busy
    _busy = True
    try:
        run_stack_safely(scene, bpy.context.evaluated_depsgraph_get(), source)
    finally:
        _busy = False


def _edits_paused(source_name):
    """Timer: recompute an edited stack's frame once its edits paused (not while a render runs or
    playback goes on: those compute every frame themselves)."""
    wait, entry = _after_pause(_edited, source_name, EDIT_PAUSE)
    if entry is None:
        return wait
    scene, source = bpy.data.scenes.get(entry[0]), bpy.data.objects.get((source_name, None))
    if (scene is not None and source is not None and not _busy and not bpy.app.is_job_running("RENDER")
            and not _playing() and source in live_stacks(scene)):
        _recompute(scene, source)
    return None


def _stroke_ended(source_name):
    """Timer: recompute the painted stack once its updates stopped, if a mask really changed
    (the stack's own writes update the output too, so an unchanged mask is no stroke)."""
    wait, entry = _after_pause(_painting, source_name, STROKE_PAUSE)
    if entry is None:
        return wait
    scene_name, _, before = entry
    scene, source = bpy.data.scenes.get(scene_name), bpy.data.objects.get((source_name, None))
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
        _recompute(scene, source)
    return None


_HANDLERS = (
    ("frame_change_post", on_frame_change),
    ("load_post", on_load),
    ("undo_post", on_undo),
    ("redo_post", on_undo),
    ("render_init", on_render_init),
    ("render_pre", on_render_pre),
    ("render_complete", on_render_done),
    ("render_cancel", on_render_done),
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
    _edited.clear()
    _opened_start.clear()
    _render_frame.clear()
    runtime.reset()
