"""Bake throughput (frames per second) and the fixed start-up cost of a headless bake.

    .venv/bin/python scripts/bench_bake.py [--sizes 10k,100k] [--frames 10] [--repeats 3] [--markdown]

Throughput: the animated grid on a sphere of ``bench_addon.py`` (a Wave modifier, so every frame
is a new shape), the stack with the smooth-small-folds preset, baked through ``bake.bake_stacks``
(frame_set, evaluation, PC2 write) with collision on the sphere and without. Against it, Blender's
own Corrective Smooth (20 iterations) + Shrinkwrap on a copy of the grid, played over the same
frames in the same run (no file written: its cost per frame is the floor a native set-up pays).

Start-up: a tiny .blend (a 10 × 10 grid) baked for one frame with ``--setup``, against the same
program opening the same file and doing nothing: by Debian's ``blender -b`` and by this Python
with the bpy module. The difference is what the add-on and the bake script add to every farm task.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "scripts"), str(ROOT)]

import bpy  # noqa: E402

from bench_addon import build, play  # noqa: E402
from bench_common import format_table, machine_info, parse_sizes  # noqa: E402

SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
TINY = ("import bpy; bpy.ops.wm.read_homefile(use_empty=True); "
        "bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=9); bpy.context.object.name = 'Grid'; "
        "bpy.ops.wm.save_as_mainfile(filepath={path!r})")


def throughput(n_verts, frames, tmp):
    scene, cloth, native, sphere = build(n_verts)
    seq = list(range(1, frames + 1))
    cloth.hide_viewport = True
    native_s = sum(play(scene, seq))
    native.hide_viewport, cloth.hide_viewport = True, False
    import addon_utils  # enabled here: the factory reset of build() unloads add-ons
    addon_utils.enable("foldsmooth_addon", default_set=True)
    from foldsmooth_addon import bake
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    stack = cloth.foldsmooth
    rows = []
    for collision in (True, False):
        stack.body = sphere if collision else None
        pushed = []
        t0 = time.perf_counter()
        job = bake.bake_stacks(scene, [cloth], 1, frames, [str(Path(tmp) / f"bench_{n_verts}.pc2")], preroll=0,
                               progress=lambda _, r: pushed.append(sum(l["pushed"] for l in r["stacks"][0]["layers"])))
        seconds = time.perf_counter() - t0
        assert job.total == frames
        bake.free(cloth)
        stack.live = False
        rows.append(dict(vertices=len(cloth.data.vertices), collision=collision, fps=frames / seconds,
                         native_fps=frames / native_s, pushed=max(pushed)))
    return rows


def _seconds(command, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = subprocess.run(command, capture_output=True, text=True, timeout=600)
        times.append(time.perf_counter() - t0)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return statistics.median(times)


def startup(tmp, repeats):
    tiny = str(Path(tmp) / "tiny.blend")
    subprocess.run(["blender", "-b", "--factory-startup", "--python-expr", TINY.format(path=tiny)],
                   capture_output=True, check=True, timeout=600)
    bake_args = ["--setup", "Grid", "--preset", "smooth-all", "--set", "use_collision=false", "--frames", "1-1",
                 "--output", str(Path(tmp) / "out")]  # no body in the tiny file
    rows = []
    for label, bare, baking in (
            ("blender -b (Debian)", ["blender", "-b", "--factory-startup", tiny, "--python-expr", "pass"],
             ["blender", "-b", "--factory-startup", tiny, "-P", str(SCRIPT), "--", *bake_args]),
            ("bpy module", [sys.executable, "-c", f"import bpy; bpy.ops.wm.open_mainfile(filepath={tiny!r})"],
             [sys.executable, str(SCRIPT), "--blend", tiny, *bake_args])):
        version = subprocess.run(bare[:1] + (["--version"] if bare[0] == "blender" else
                                             ["-c", "import bpy; print(bpy.app.version_string)"]),
                                 capture_output=True, text=True).stdout.split("\n")[0]
        b, k = _seconds(bare, repeats), _seconds(baking, repeats)
        rows.append(dict(program=f"{label} {version.replace('Blender ', '')}", bare=b, bake=k))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each start-up command (median)")
    ap.add_argument("--markdown", action="store_true", help="print only the tables, as BENCHMARKS.md has them")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        bakes = [r for n in parse_sizes(args.sizes) for r in throughput(n, args.frames, tmp)]
        starts = startup(tmp, args.repeats)
    if not args.markdown:
        print(json.dumps(machine_info()))
        print(f"{args.frames} frames baked per row (no pre-roll); start-up: median of {args.repeats} runs; "
              f"load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    print(format_table(["vertices", "collision", "bake fps", "native fps", "bake / native", "pushed (max)"],
                       [[f"{r['vertices']:,}", "on" if r["collision"] else "off", f"{r['fps']:.2f}",
                         f"{r['native_fps']:.2f}", f"{r['fps'] / r['native_fps']:.2f}", r["pushed"]] for r in bakes]))
    print()
    print(format_table(["program", "open only s", "open + add-on + 1-frame bake s", "start-up cost s"],
                       [[r["program"], f"{r['bare']:.2f}", f"{r['bake']:.2f}", f"{r['bake'] - r['bare']:.2f}"]
                        for r in starts], align="lrrr"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
