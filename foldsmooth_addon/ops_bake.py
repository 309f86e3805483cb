"""Bake and Free Bake: the active stack to its PC2 cache, played back by Mesh Cache.

From the interface the bake is modal (``ops_modal.FrameLoop``): Esc cancels, the previous cache
stays. Called from
Python without a window (``bpy.ops.foldsmooth.bake()`` in a script or ``blender -b``) it runs
to the end at once. Both drive ``bake.Bake``, as the headless script does.
"""

from __future__ import annotations

import bpy

from . import bake, ops_layers
from .ops_modal import FrameLoop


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


def _baked(op, context, job):
    """Report a finished bake; with the headless bake's note where its range reaches past the
    cloth cache (the frames there hold the cloth frozen, or unsimulated)."""
    text = f"Baked frames {job.start}-{job.end} to {job.jobs[0].path}"
    outside = bake.outside_cache(ops_layers.active_source(context), job.start, job.end)
    op.report({"WARNING"} if outside else {"INFO"}, f"{text}; {outside}" if outside else text)


def _start(op, context):
    """The Bake of the active stack (its path and range), or None after reporting why not."""
    source = ops_layers.active_source(context)
    stack = source.foldsmooth
    try:
        start, end = bake.frame_range(context.scene, stack)
        path = bake.absolute(bake.default_path(stack))
        for other in bpy.data.objects:  # (output names that differ only where a file name cannot)
            if (other != source and other.foldsmooth.uid and other.foldsmooth.output not in (None, stack.output)
                    and other.library is None and bake.absolute(bake.default_path(other.foldsmooth)) == path):
                raise bake.BakeError(f"'{other.name}' bakes to the same file {path}: rename one of the outputs, "
                                     "or set a Cache File")
        return bake.Bake(context.scene, [source], start, end, [path], bake_weights=stack.bake.weights)
    except (bake.BakeError, ValueError) as exc:
        op.report({"ERROR"}, str(exc))
        return None


class FOLDSMOOTH_OT_bake(FrameLoop, bpy.types.Operator):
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
        _baked(self, context, job)
        return {"FINISHED"}

    def invoke(self, context, event):
        self._job = _start(self, context)
        if self._job is None:
            return {"CANCELLED"}
        self._frame = context.scene.frame_current
        return self._run_modal(context, self._job.total)

    def _finished(self):
        return self._job.done

    def _step(self, context):
        try:
            self._job.step()
        except bake.BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return False
        return True

    def _progress(self):
        job = self._job
        return job.index, f"baking frame {job.frame} ({job.index}/{job.total})"

    def _stop(self, context, cancelled):
        job = self._job
        try:
            if cancelled:
                job.abort()  # the temporary cache goes, any previous one stays
            else:
                job.finish()
        except bake.BakeError as exc:
            self.report({"ERROR"}, str(exc))
            cancelled = True
        finally:
            context.scene.frame_set(self._frame)
        if cancelled:
            self.report({"WARNING"}, "Bake cancelled: the previous cache (if any) is unchanged")
            return {"CANCELLED"}
        _baked(self, context, job)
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
