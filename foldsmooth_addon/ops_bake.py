"""Bake and Free Bake: the active stack to its PC2 cache, played back by Mesh Cache.

From the interface the bake is modal: a timer steps the frames, the progress shows on the
cursor and the frame in the status bar, Esc cancels (the previous cache stays). Called from
Python without a window (``bpy.ops.foldsmooth.bake()`` in a script or ``blender -b``) it runs
to the end at once. Both drive ``bake.Bake``, as the headless script does.
"""

from __future__ import annotations

import time

import bpy

from . import bake, ops_layers

#: Seconds of frames one timer tick may evaluate before the interface gets its turn again.
_TICK = 0.1


def _poll(cls, context, baked=None):
    """Whether the active object's stack can be baked (``baked``: or freed); says why not."""
    source = ops_layers.active_source(context)
    if source is None:
        problem = "The active object has no FoldSmooth stack (select the cloth and add one)"
    elif source.foldsmooth.output is None:
        problem = "The stack has no output object"
    elif ops_layers.linked_problem(source):
        problem = ops_layers.linked_problem(source)
    elif baked is None and not any(map(bake.may_run, source.foldsmooth.layers)):
        problem = "The stack has no enabled layer"
    elif baked and not bake.is_baked(source.foldsmooth):
        problem = "The stack is not baked"
    else:
        return True
    cls.poll_message_set(problem)
    return False


def _start(op, context):
    """The Bake of the active stack (its path and range), or None after reporting why not."""
    source = ops_layers.active_source(context)
    stack = source.foldsmooth
    try:
        start, end = bake.frame_range(context.scene, stack)
        path = bake.absolute(bake.default_path(stack))
        return bake.Bake(context.scene, [source], start, end, [path], bake_weights=stack.bake.weights)
    except (bake.BakeError, ValueError) as exc:
        op.report({"ERROR"}, str(exc))
        return None


class FOLDSMOOTH_OT_bake(bpy.types.Operator):
    """Bake the stack over the frame range to a PC2 point cache, played back by a Mesh Cache modifier
    on the output (renders then need no Python); live recomputation turns off"""

    bl_idname = "foldsmooth.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return _poll(cls, context)

    def execute(self, context):
        job = _start(self, context)
        if job is None:
            return {"CANCELLED"}
        frame = context.scene.frame_current
        try:
            while not job.done:
                job.step()
            job.finish()
        except bake.BakeError as exc:
            job.abort()
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except BaseException:
            job.abort()
            raise
        finally:
            context.scene.frame_set(frame)
        self.report({"INFO"}, f"Baked frames {job.start}-{job.end} to {job.jobs[0].path}")
        return {"FINISHED"}

    def invoke(self, context, event):
        self._job = _start(self, context)
        if self._job is None:
            return {"CANCELLED"}
        self._frame = context.scene.frame_current
        wm = context.window_manager
        wm.progress_begin(0, self._job.total)
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            return self._end(context, cancelled=True)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        job = self._job
        t0 = time.perf_counter()
        try:
            while not job.done and time.perf_counter() - t0 < _TICK:
                job.step()
            if job.done:
                job.finish()
                return self._end(context)
        except bake.BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return self._end(context, cancelled=True)
        except BaseException:
            self._end(context, cancelled=True)
            raise
        context.window_manager.progress_update(job.index)
        if context.workspace is not None:
            context.workspace.status_text_set(f"FoldSmooth: baking frame {job.frame} ({job.index}/{job.total}), "
                                              "Esc to cancel")
        return {"RUNNING_MODAL"}

    def _end(self, context, cancelled=False):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        if cancelled:
            self._job.abort()  # the temporary cache goes, any previous one stays
        context.scene.frame_set(self._frame)
        if cancelled:
            self.report({"WARNING"}, "Bake cancelled: the previous cache (if any) is unchanged")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Baked frames {self._job.start}-{self._job.end} to {self._job.jobs[0].path}")
        return {"FINISHED"}


class FOLDSMOOTH_OT_bake_free(bpy.types.Operator):
    """Remove the bake's Mesh Cache modifier from the output and turn live recomputation back on
    (the cache file stays on disk)"""

    bl_idname = "foldsmooth.bake_free"
    bl_label = "Free Bake"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _poll(cls, context, baked=True)

    def execute(self, context):
        source = ops_layers.active_source(context)
        bake.free(source)
        context.scene.render.use_lock_interface = True
        ops_layers.refresh(context, source)
        return {"FINISHED"}


classes = (FOLDSMOOTH_OT_bake, FOLDSMOOTH_OT_bake_free)

register, unregister = bpy.utils.register_classes_factory(classes)
