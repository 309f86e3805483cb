"""Whole frames through the add-on's handler against Blender's own Corrective Smooth + Shrinkwrap.

    .venv/bin/python scripts/bench_addon.py [--sizes 10k,100k] [--frames 12] [--warmup 2]
                                            [--preset smooth-small-folds] [--markdown]

An animated grid (a Wave modifier on a quad grid, so every frame is a new cloth shape) lies on a
9k-triangle sphere. Each frame is timed around ``scene.frame_set``, in playback order:

- native: a copy of the grid with Corrective Smooth (20 iterations) and Shrinkwrap (outside, on
  the sphere) after the wave, the FoldSmooth objects disabled;
- FoldSmooth: the stack on the grid (the preset, collision with the sphere at half an edge
  length), the native copy disabled; once with vertex groups written and once without.

The handler's own costs come from the stack's status of each frame (``last_stats``): reading
the evaluated cloth (and converting to world space), building the body, the core, and writing
positions, attributes and vertex groups. "overhead" is read + write + attributes (+ groups),
against the core's time. Warm-up frames are left out of every median.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import bpy  # noqa: E402

from bench_common import empty_scene, format_table, grid_mesh, machine_info, parse_sizes  # noqa: E402


def build(n_verts: int):
    scene = empty_scene()
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0.0, 0.0, -0.46), segments=96, ring_count=48)
    sphere = bpy.context.object
    sphere.name = "Body"

    def grid(name):
        obj = bpy.data.objects.new(name, grid_mesh(name, n_verts))
        scene.collection.objects.link(obj)
        wave = obj.modifiers.new("Wave", "WAVE")
        wave.height, wave.width, wave.speed, wave.narrowness = 0.04, 0.35, 0.05, 1.0
        return obj

    native = grid("Native")
    cs = native.modifiers.new("CorrectiveSmooth", "CORRECTIVE_SMOOTH")
    cs.iterations = 20
    sw = native.modifiers.new("Shrinkwrap", "SHRINKWRAP")
    sw.target, sw.wrap_mode, sw.wrap_method = sphere, "OUTSIDE", "NEAREST_SURFACEPOINT"
    cloth = grid("Cloth")
    bpy.context.view_layer.objects.active = cloth
    return scene, cloth, native, sphere


def play(scene, frames):
    """Seconds of each frame_set, in order."""
    out = []
    for f in frames:
        t0 = time.perf_counter()
        scene.frame_set(f)
        out.append(time.perf_counter() - t0)
    return out


def fs_frames(scene, cloth, frames, warmup):
    """(frame seconds, per-frame handler breakdowns) of the FoldSmooth stack, after warm-up."""
    stack = cloth.foldsmooth
    times, stats = [], []
    for f in frames:
        t0 = time.perf_counter()
        scene.frame_set(f)
        times.append(time.perf_counter() - t0)
        assert stack.last_error == "", stack.last_error
        stats.append(json.loads(stack.last_stats))
    return times[warmup:], stats[warmup:]


def med(values):
    return statistics.median(values) * 1e3 if values else float("nan")


def run_size(n_verts, frames, warmup, preset):
    scene, cloth, native, sphere = build(n_verts)
    seq = list(range(1, frames + 1))
    for obj in (cloth,):
        obj.hide_viewport = True
    native_ms = med(play(scene, seq)[warmup:])
    native.hide_viewport, cloth.hide_viewport = True, False
    import addon_utils  # enabled here: the factory reset of build() unloads add-ons
    addon_utils.enable("foldsmooth_addon", default_set=True)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset=preset)
    stack = cloth.foldsmooth
    stack.body = sphere
    rows = {}
    for groups in (True, False):
        stack.write_vertex_groups = groups
        scene.frame_set(frames + 5)  # start without history, like the native run
        times, stats = fs_frames(scene, cloth, seq, warmup)
        io = {k: statistics.median(s["io_ms"].get(k, 0.0) for s in stats)
              for k in ("read_ms", "bodies_ms", "core_ms", "write_ms", "attributes_ms", "groups_ms", "total_ms")}
        layer = stats[-1]["layers"][0]
        overhead = io["read_ms"] + io["write_ms"] + io["attributes_ms"] + io["groups_ms"]
        rows[groups] = dict(frame_ms=med(times), io=io, overhead=overhead, overhead_ratio=overhead / io["core_ms"],
                            pushed=layer.get("pushed", 0), inside_after=layer.get("inside_after", 0),
                            seeds=layer["seeds"])
    return dict(vertices=len(cloth.data.vertices), body_triangles=sum(len(p.vertices) - 2 for p in sphere.data.polygons),
                native_ms=native_ms, groups=rows[True], no_groups=rows[False])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--preset", default="smooth-small-folds")
    ap.add_argument("--markdown", action="store_true", help="print only the tables, as BENCHMARKS.md has them")
    args = ap.parse_args(argv)
    if args.frames <= args.warmup:
        ap.error("--frames must exceed --warmup")
    sys.path.insert(0, str(ROOT))
    results = [run_size(n, args.frames, args.warmup, args.preset) for n in parse_sizes(args.sizes)]
    rows = []
    for r in results:
        for label, key in (("groups on", "groups"), ("groups off", "no_groups")):
            x = r[key]
            io = x["io"]
            rows.append([f"{r['vertices']:,}", label, f"{r['native_ms']:.1f}", f"{x['frame_ms']:.1f}",
                         f"{x['frame_ms'] / r['native_ms']:.2f}", f"{io['core_ms']:.1f}", f"{io['bodies_ms']:.1f}",
                         f"{io['read_ms']:.1f}", f"{io['write_ms'] + io['attributes_ms']:.1f}", f"{io['groups_ms']:.1f}",
                         f"{100 * x['overhead_ratio']:.0f} %", x["seeds"], x["pushed"], x["inside_after"]])
    table = format_table(["vertices", "vertex groups", "native ms", "FoldSmooth ms", "ratio", "core ms", "body ms",
                          "read ms", "write ms", "groups ms", "overhead / core", "seeds", "pushed", "inside after"],
                         rows)
    if not args.markdown:
        print(json.dumps(machine_info()))
        print(f"preset {args.preset}, {args.frames} frames, the first {args.warmup} left out; "
              f"body {results[0]['body_triangles']} triangles")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
