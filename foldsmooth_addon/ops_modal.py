"""The modal frame loop of the buttons that play many frames (Bake, Recompute from Start): a
timer runs frames for up to ``TICK`` seconds at a time, so the interface stays responsive; the
progress shows on the cursor and in the status bar, and Esc cancels."""

from __future__ import annotations

import time

#: Seconds of frames one timer tick may run before the interface gets its turn again.
TICK = 0.1


class FrameLoop:
    """Mixin of a modal operator. ``invoke`` calls ``_run_modal(context, total)``; the operator
    gives ``_finished()`` (every frame run), ``_step(context)`` (one frame; False: it cannot go on,
    said why), ``_progress()`` ((frames run, status text)) and ``_stop(context, cancelled)``
    (ends the work, reports, returns the operator's result)."""

    def _run_modal(self, context, total: int):
        wm = context.window_manager
        wm.progress_begin(0, total)
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            return self._end(context, cancelled=True)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        t0 = time.perf_counter()
        try:
            while not self._finished() and time.perf_counter() - t0 < TICK:
                if not self._step(context):
                    return self._end(context, cancelled=True)
        except BaseException:
            self._end(context, cancelled=True)
            raise
        if self._finished():
            return self._end(context)
        done, text = self._progress()
        context.window_manager.progress_update(done)
        if context.workspace is not None:
            context.workspace.status_text_set(f"FoldSmooth: {text}, Esc to cancel")
        return {"RUNNING_MODAL"}

    def _end(self, context, cancelled=False):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        return self._stop(context, cancelled)
