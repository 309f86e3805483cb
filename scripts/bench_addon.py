"""Whole frames through the add-on's handler against Blender's own Corrective Smooth + Shrinkwrap.

    .venv/bin/python scripts/bench_addon.py [--sizes 10k,100k] [--frames 12] [--warmup 2] [--rounds 3]
                                            [--wave-offset -20] [--preset smooth-small-folds] [--fs-only]
                                            [--markdown]

An animated grid (a Wave modifier on a quad grid, so every frame is a new cloth shape; with the
default wave offset every vertex moves on every frame) lies on a 9k-triangle sphere. Each frame
is timed around ``scene.frame_set``, in playback order:

- native: a copy of the grid with Corrective Smooth (20 iterations) and Shrinkwrap (outside, on
  the sphere) after the wave, the FoldSmooth objects disabled (the stack not live);
- FoldSmooth: the stack on the grid (the preset, collision with the sphere at half an edge
  length), the native copy disabled; once with vertex groups written and once without.

The machine is shared, and other work slows the two sides differently, so they take turns: each
of ``--rounds`` rounds plays the frames natively, then with FoldSmooth (groups on, then off),
each FoldSmooth pass from an empty body cache (a body keeps answers for vertex positions it was
asked about, and the passes replay the same frames).
Every time is the median over all rounds' frames after warm-up; "ratio" is the median over the
rounds of that round's FoldSmooth median / native median, with the lowest and highest beside it.

The handler's own costs come from the stack's status of each frame (``last_stats``): reading
the evaluated cloth (and converting to world space), building the body, the core, and writing
positions, attributes and vertex groups. "overhead" is read + write + attributes (+ groups),
against the core's time.

``--fs-only``: FoldSmooth alone (groups off), ``--rounds`` passes, each pass's medians of the frame,
the core and the points sent to the body's BVH tree per frame: run it on two versions of the code
one after the other to compare them without the native pair's noise.

Below the table: the body's BVH trees (built by Blender from the object, or from the world-space
triangles) and the time of a nearest-triangle query on points near the sphere on each
(``body_query.WORLD_TREE_AFTER``).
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

import numpy as np  # noqa: E402
from bench_common import empty_scene, format_table, grid_mesh, load_average, machine_info, parse_sizes  # noqa: E402


def build(n_verts: int, wave_offset: float = 0.0):
    """The scene: (scene, cloth, native copy, sphere); ``wave_offset``: the Wave's time offset (at
    0 the wave starts at frame 0 from the middle, and the cloth over the sphere still rests for
    the first frames; at -20 every vertex moves on every frame)."""
    scene = empty_scene()
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0.0, 0.0, -0.46), segments=96, ring_count=48)
    sphere = bpy.context.object
    sphere.name = "Body"

    def grid(name):
        obj = bpy.data.objects.new(name, grid_mesh(name, n_verts))
        scene.collection.objects.link(obj)
        wave = obj.modifiers.new("Wave", "WAVE")
        wave.height, wave.width, wave.speed, wave.narrowness = 0.04, 0.35, 0.05, 1.0
        wave.time_offset = wave_offset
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


def run_size(n_verts, frames, warmup, preset, rounds, wave_offset):
    scene, cloth, native, sphere = build(n_verts, wave_offset)
    seq = list(range(1, frames + 1))
    import addon_utils  # enabled here: the factory reset of build() unloads add-ons
    addon_utils.enable("foldsmooth_addon", default_set=True)
    from foldsmooth_addon import body_query
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset=preset)
    stack = cloth.foldsmooth
    stack.body = sphere
    native_t, fs_t, fs_stats, ratios = [], {True: [], False: []}, {True: [], False: []}, {True: [], False: []}
    for _ in range(rounds):
        stack.live = False
        cloth.hide_viewport, native.hide_viewport = True, False
        nat = play(scene, seq)[warmup:]
        native_t += nat
        stack.live = True
        native.hide_viewport, cloth.hide_viewport = True, False
        for groups in (True, False):
            stack.write_vertex_groups = groups
            body_query.clear_cache()  # fresh bodies: nothing kept from the same frames' last pass
            scene.frame_set(frames + 5)  # start without history, like the native run
            times, stats = fs_frames(scene, cloth, seq, warmup)
            fs_t[groups] += times
            fs_stats[groups] += stats
            ratios[groups].append(med(times) / med(nat))
    rows = {}
    for groups in (True, False):
        stats = fs_stats[groups]
        io = {k: statistics.median(s["io_ms"].get(k, 0.0) for s in stats)
              for k in ("read_ms", "bodies_ms", "core_ms", "write_ms", "attributes_ms", "groups_ms", "total_ms")}
        layers = [s["layers"][0] for s in stats]
        overhead = io["read_ms"] + io["write_ms"] + io["attributes_ms"] + io["groups_ms"]
        rows[groups] = dict(frame_ms=med(fs_t[groups]), io=io, overhead=overhead, overhead_ratio=overhead / io["core_ms"],
                            ratio=statistics.median(ratios[groups]), ratio_lo=min(ratios[groups]),
                            ratio_hi=max(ratios[groups]), pushed=layers[-1].get("pushed", 0),
                            inside_after=max(x.get("inside_after", 0) for x in layers), seeds=layers[-1]["seeds"])
    return dict(vertices=len(cloth.data.vertices), body_triangles=sum(len(p.vertices) - 2 for p in sphere.data.polygons),
                native_ms=med(native_t), groups=rows[True], no_groups=rows[False], trees=tree_times(sphere))


def fs_passes(n_verts, frames, warmup, preset, passes, wave_offset):
    """FoldSmooth alone (groups off), ``passes`` times over the frames, each pass from an empty body
    cache and without history: per pass the medians of the frame, the core and the BVH queries."""
    scene, cloth, native, sphere = build(n_verts, wave_offset)
    native.hide_viewport = True
    import addon_utils
    addon_utils.enable("foldsmooth_addon", default_set=True)
    from foldsmooth_addon import body_query
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset=preset)
    stack = cloth.foldsmooth
    stack.body, stack.write_vertex_groups = sphere, False

    def queried():  # points sent to the bodies' trees so far (None: a query without a count)
        counts = {id(b.query): getattr(b.query, "queried", None) for e in body_query._cache.values() for b in e.bodies}
        return None if None in counts.values() else counts

    out = []
    for _ in range(passes):
        body_query.clear_cache()
        scene.frame_set(frames + 5)
        times, cores, asked = [], [], []
        for f in range(1, frames + 1):
            before = queried() or {}
            t0 = time.perf_counter()
            scene.frame_set(f)
            times.append(time.perf_counter() - t0)
            assert stack.last_error == "", stack.last_error
            cores.append(json.loads(stack.last_stats)["io_ms"]["core_ms"])
            after = queried()
            asked.append(None if after is None else sum(v - before.get(k, 0) for k, v in after.items()))
        asked = asked[warmup:]
        out.append((med(times[warmup:]), statistics.median(cores[warmup:]),
                    None if None in asked else statistics.median(asked)))
    return len(cloth.data.vertices), out


def tree_times(sphere, n_points=20000, repeats=5):
    """Build ms of the sphere's object tree and world tree, and µs per nearest-triangle query
    (the resolver's near-surface limit) on points within 5 mm of its surface, on each."""
    from foldsmooth_addon import body_query
    from foldsmooth_addon.core.body import NEAR_LIMIT_CELLS

    depsgraph = bpy.context.evaluated_depsgraph_get()
    verts, tris, source = body_query.object_triangles(sphere, depsgraph)
    body = body_query.body_from_arrays(verts.astype(np.float32).astype(np.float64), tris)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(n_points, 3))
    centre, radius = np.array(sphere.location), 0.5
    pts = centre + d / np.linalg.norm(d, axis=1)[:, None] * (radius + rng.uniform(-0.005, 0.005, (n_points, 1)))
    limit = NEAR_LIMIT_CELLS * body.grid.h

    def best(fn):
        out = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return min(out)

    out = {}
    for label, make in (("object", lambda: body_query.BVHQuery.from_object(sphere, depsgraph, *source, body.verts,
                                                                            body.tris)),
                        ("world", lambda: body_query.BVHQuery(body.verts, body.tris))):
        query = make()
        assert query is not None
        build_s = best(make)
        query.queried = -(1 << 62)  # timed as built: no switch to the world tree
        query_s = best(lambda: query.nearest_face(pts, limit))
        out[label] = (build_s * 1e3, query_s / n_points * 1e6)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3, help="native and FoldSmooth take turns this many times")
    ap.add_argument("--preset", default="smooth-small-folds")
    ap.add_argument("--wave-offset", type=float, default=-20.0,
                    help="the Wave's time offset: -20, every vertex moves on every frame; 0, the wave starts "
                         "from the middle at frame 0 and the cloth over the sphere rests for the first frames")
    ap.add_argument("--fs-only", action="store_true",
                    help="FoldSmooth alone (groups off), --rounds passes: to compare two versions of the code "
                         "run one after the other")
    ap.add_argument("--markdown", action="store_true", help="print only the tables, as BENCHMARKS.md has them")
    args = ap.parse_args(argv)
    if args.frames <= args.warmup:
        ap.error("--frames must exceed --warmup")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    sys.path.insert(0, str(ROOT))
    load = load_average()
    if args.fs_only:
        rows = []
        for n in parse_sizes(args.sizes):
            verts, passes = fs_passes(n, args.frames, args.warmup, args.preset, args.rounds, args.wave_offset)
            rows.append([f"{verts:,}", " / ".join(f"{p[0]:.1f}" for p in passes), " / ".join(f"{p[1]:.1f}" for p in passes),
                         f"{min(p[1] for p in passes):.1f}",
                         " / ".join("n/a" if p[2] is None else f"{p[2]:.0f}" for p in passes)])
        print(f"FoldSmooth alone, groups off, {args.rounds} passes of {args.frames} frames (the first {args.warmup} "
              f"left out), wave offset {args.wave_offset:g}; load average {load} at the start")
        print(format_table(["vertices", "frame ms (passes)", "core ms (passes)", "best core ms", "BVH queries / frame"],
                           rows))
        print(f"load average {load_average()} at the end")
        return 0
    results = [run_size(n, args.frames, args.warmup, args.preset, args.rounds, args.wave_offset)
               for n in parse_sizes(args.sizes)]
    rows = []
    for r in results:
        for label, key in (("groups on", "groups"), ("groups off", "no_groups")):
            x = r[key]
            io = x["io"]
            rows.append([f"{r['vertices']:,}", label, f"{r['native_ms']:.1f}", f"{x['frame_ms']:.1f}",
                         f"{x['ratio']:.2f} ({x['ratio_lo']:.2f}–{x['ratio_hi']:.2f})", f"{io['core_ms']:.1f}",
                         f"{io['bodies_ms']:.1f}",
                         f"{io['read_ms']:.1f}", f"{io['write_ms'] + io['attributes_ms']:.1f}", f"{io['groups_ms']:.1f}",
                         f"{100 * x['overhead_ratio']:.0f} %", x["seeds"], x["pushed"], x["inside_after"]])
    table = format_table(["vertices", "vertex groups", "native ms", "FoldSmooth ms", "ratio (rounds)", "core ms", "body ms",
                          "read ms", "write ms", "groups ms", "overhead / core", "seeds", "pushed", "inside after"],
                         rows)
    if not args.markdown:
        print(json.dumps(machine_info()))
        print(f"preset {args.preset}, {args.frames} frames, the first {args.warmup} left out, {args.rounds} rounds, "
              f"wave offset {args.wave_offset:g}; "
              f"body {results[0]['body_triangles']} triangles; load average {load} at the start")
    print(table)
    trees = results[-1]["trees"]
    print()
    print("body trees: " + "; ".join(f"{label} tree built in {b:.1f} ms, {q:.2f} µs a query near the surface"
                                     for label, (b, q) in trees.items()))
    if not args.markdown:
        print(f"load average {load_average()} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
