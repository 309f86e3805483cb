"""For scripts that Debian's real Blender (3.4) runs with its window under Xvfb: the context of
the window's 3D View, and a list of steps run from a timer (the window draws between them)."""

import os
import sys
import traceback

import bpy

#: A step returns the seconds until it runs again, or (NEXT, seconds) to go on to the next one.
NEXT = "next"


def window_context():
    win = bpy.context.window_manager.windows[0]
    area = max(win.screen.areas, key=lambda a: a.width * a.height if a.type == "VIEW_3D" else 0)
    return {"window": win, "screen": win.screen, "area": area, "region": area.regions[-1]}


def run_steps(steps, label: str) -> None:
    """Run ``steps`` in turn from a timer; prints ``<label>-OK <version>`` and quits after the
    last, or a traceback and ``<label>-FAIL`` and quits with status 1 on any failure."""
    steps = list(steps)

    def tick():
        try:
            delay = steps[0]()
            if isinstance(delay, tuple):
                steps.pop(0)
                delay = delay[1]
            if not steps:
                print(f"{label}-OK", bpy.app.version_string)
                sys.stdout.flush()
                bpy.ops.wm.quit_blender()
                return None
            return delay
        except Exception:
            traceback.print_exc()
            print(f"{label}-FAIL")
            sys.stdout.flush()
            os._exit(1)

    bpy.app.timers.register(tick, first_interval=1.0)
