"""Per-stage cost of a FoldSmooth layer for each preset, beside Blender's Corrective Smooth.

    .venv/bin/python scripts/bench_pipeline.py [--sizes 10k,100k,400k] [--repeats 7] [--quick]
                                               [--no-cloth] [--no-collision] [--plain]
    .venv/bin/python scripts/bench_pipeline.py --motion     (jitter ratios beside the times, below)

``--plain`` also times every preset with Chebyshev acceleration off (the plain loop).

Two inputs, both timed in one process against Corrective Smooth (Simple, 20 iterations, through
depsgraph evaluation minus a baseline without it), which is timed between every two presets: each
row's ratio uses the mean of the Corrective Smooth runs just before and after it:

- **grid**: at every size, a quad grid moved by a Wave modifier, with waves and edge-scale noise
  (the smoothing benchmark's mesh). Its noise is a worst case for the crumpling preset.
- **cloth**: at 100k vertices, a real Blender cloth simulation: the demo's scene (a sheet dropped
  on a sphere and a box) at 317 x 317 vertices, 40 frames; its last frames are the input, one per
  run. Simulated once (about a minute) and kept in ``out/bench_cache``.

Every preset runs as a whole layer: read the evaluated mesh, detect, weights, smooth, write the
output mesh, depsgraph update; with its per-stage milliseconds. Then the collision stage
(scripts/bench_collision.py).
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

import bench_common as bc
from bench_smoothing import Bench

CS_ITERATIONS = 20
CLOTH_RES = 316  # grid subdivisions: 317 x 317 = 100,489 vertices
CLOTH_FRAMES = 40
CLOTH_QUALITY = 3  # solver steps per frame (the demo uses 6; the drape is alike, twice as fast)
CLOTH_KEPT = 8  # the last frames, used as input in turn
CACHE = bc.ROOT / "out" / "bench_cache"


def simulated_cloth():
    """(positions (CLOTH_KEPT, V, 3) float32, rest (V, 3), polygons) of the demo's simulation at
    CLOTH_RES, from the cache or simulated now (this resets the Blender session)."""
    path = CACHE / f"cloth_{CLOTH_RES}_{CLOTH_FRAMES}_{CLOTH_QUALITY}.npz"
    if path.exists():
        data = np.load(path)
        return data["frames"], data["rest"], (int(data["n"]), data["start"], data["size"], data["corners"])
    import bpy
    import demo

    scene, cloth, _ = demo.build_scene(CLOTH_RES, CLOTH_FRAMES)
    cloth.modifiers["Cloth"].settings.quality = CLOTH_QUALITY
    print(f"  simulating the {CLOTH_RES + 1}² cloth ({CLOTH_FRAMES} frames, cached in {CACHE}) ...",
          file=sys.stderr, flush=True)
    frames = []
    for f in range(1, CLOTH_FRAMES + 1):
        scene.frame_set(f)
        if f == 1 or f > CLOTH_FRAMES - CLOTH_KEPT:
            frames.append(demo.evaluated_world(cloth, bpy.context.evaluated_depsgraph_get()))
    n, start, size, corners = bc.read_polygons(cloth.data)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, frames=np.stack(frames[1:]), rest=frames[0], n=n, start=start, size=size, corners=corners)
    return np.stack(frames[1:]), frames[0], (n, start, size, corners)


class ClothInput:
    """The simulated frames as the evaluated source mesh of the layer: a mesh object whose
    positions are set to the next frame before each run (untimed), read back in the run."""

    def __init__(self, frames, rest, polygons):
        import bpy
        from foldsmooth_addon.core.topology import Topology

        self.bpy = bpy
        self.frames, self.rest = frames, rest
        n, start, size, corners = polygons
        self.topo = Topology.from_polygons(n, start, size, corners)
        self.src_mesh = self._mesh("FS_bench_cloth", rest, start, corners)
        self.src = bpy.data.objects.new("FS_bench_cloth", self.src_mesh)
        self.out_mesh = self.src_mesh.copy()
        self.out = bpy.data.objects.new("FS_bench_cloth_out", self.out_mesh)
        for obj in (self.src, self.out):
            bpy.context.scene.collection.objects.link(obj)
        self.dg = bpy.context.evaluated_depsgraph_get()
        self.buf = np.empty((n, 3), dtype=np.float32)
        self._frame = 0
        self.n = n

    def _mesh(self, name, verts, start, corners):
        mesh = self.bpy.data.meshes.new(name)
        mesh.vertices.add(len(verts))
        mesh.loops.add(len(corners))
        mesh.polygons.add(len(start))
        mesh.attributes["position"].data.foreach_set("vector", np.asarray(verts, np.float32).ravel())
        mesh.polygons.foreach_set("loop_start", np.asarray(start, np.int32))
        mesh.attributes[".corner_vert"].data.foreach_set("value", np.asarray(corners, np.int32))
        mesh.update(calc_edges=True)
        return mesh

    def next_frame(self):
        self._frame = (self._frame + 1) % len(self.frames)
        self.src_mesh.attributes["position"].data.foreach_set("vector", self.frames[self._frame].ravel())
        self.src_mesh.update()
        self.dg.update()

    def evaluated_positions(self, obj, out=None):
        return bc.read_positions(obj.evaluated_get(self.dg).data, out)

    def close(self):
        for obj in (self.src, self.out):
            self.bpy.data.objects.remove(obj)
        for mesh in (self.src_mesh, self.out_mesh):
            self.bpy.data.meshes.remove(mesh)


def plain_steps(layer):
    """The layer with Chebyshev acceleration off (detection and smoothing): the plain loop."""
    from dataclasses import replace

    det = layer.detection
    return replace(layer, smoothing=replace(layer.smoothing, chebyshev=False),
                   detection=replace(det, smoothing=replace(det.smoothing, chebyshev=False)))


def time_presets(source, topo, rest, repeats, label, cs, plain=False):
    """Rows of (input, verts, preset, per-stage ms, layer total ms, Corrective Smooth ms) for
    every preset; with ``plain``, each preset a second time without Chebyshev acceleration.
    ``cs()`` times Corrective Smooth: it runs between the presets, and each row keeps the mean of
    the runs just before and after it, so that a row and its reference meet the same machine."""
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import PRESETS, preset_layer

    rows = []
    attr = source.out_mesh.attributes["position"].data
    cases = [(name, False) for name in PRESETS] + ([(name, True) for name in PRESETS] if plain else [])
    before = cs()
    for name, no_acceleration in cases:
        layer = preset_layer(name, topo.mean_edge_length(rest))
        if no_acceleration:
            layer = plain_steps(layer)
            name = f"{name} (plain)"
        stages = {}

        def run(_):
            source.evaluated_positions(source.src, source.buf)
            res = run_layer(topo, source.buf, layer, rest=rest)
            attr.foreach_set("vector", res.positions.ravel())
            source.out_mesh.update()
            source.dg.update()
            for k, v in res.stats.items():
                if k.endswith("_ms") or k in ("seeds", "smoothed", "iterations", "steps"):
                    stages.setdefault(k, []).append(v)

        samples = bc.time_calls(run, repeats, warmup=1, setup=lambda i: source.next_frame())
        total, best = bc.median_ms(samples), min(samples) * 1e3
        after = cs()
        med = {k: statistics.median(v) for k, v in stages.items()}
        rows.append((label, topo.n_verts, name, med, (total, best), tuple(0.5 * (b + a) for b, a in zip(before, after))))
        print(f"  {label} {topo.n_verts} {name}: {total:.1f} ms (Corrective Smooth {before[0]:.1f}, {after[0]:.1f} ms)",
              file=sys.stderr, flush=True)
        before = after
    return rows


def corrective_smooth_ms(bench):
    """(median, best) ms of Corrective Smooth's share of a frame evaluation: the runs with it
    minus the runs without it (timed before and after)."""
    base = bench.baseline()
    ref = (7, bench.reference_frame(7))
    samples, ok, _ = bench.corrective_smooth("SIMPLE", CS_ITERATIONS, False, ref)
    base += bench.baseline()
    if not ok:
        print("  warning: Corrective Smooth did not recompute or change the mesh", file=sys.stderr)
    return (max(bc.median_ms(samples) - bc.median_ms(base), 0.0), max((min(samples) - min(base)) * 1e3, 0.0))


def run_size(n_target, repeats, cloth, plain=False):
    bench = Bench(n_target, repeats)
    bench.topology()
    topo = bench.smoother.topo
    cs = lambda: corrective_smooth_ms(bench)  # noqa: E731
    rows = time_presets(bench, topo, bench.rest, repeats, "grid", cs, plain)
    if cloth is not None:
        source = ClothInput(*cloth)
        rows += time_presets(source, source.topo, source.rest, repeats, "cloth", cs, plain)
        source.close()
    bench.close()
    return [[label, n, name, f"{med.get('iterations', 0):.0f} ({med.get('steps', 0):.0f})",
             f"{med.get('detection_ms', 0):.1f}", f"{med.get('weights_ms', 0):.1f}",
             f"{med.get('smoothing_ms', 0):.1f}", f"{total:.1f}", f"{cs_ms:.1f}",
             f"{total / cs_ms:.2f}" if cs_ms > 0 else "n/a", f"{best / cs_best:.2f}" if cs_best > 0 else "n/a",
             int(med.get("seeds", 0)), int(med.get("smoothed", 0))]
            for label, n, name, med, (total, best), (cs_ms, cs_best) in rows]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k,400k")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="one small size, few repeats, no cloth")
    ap.add_argument("--no-cloth", action="store_true", help="skip the simulated cloth input")
    ap.add_argument("--no-collision", action="store_true")
    ap.add_argument("--plain", action="store_true", help="also time every preset without Chebyshev acceleration")
    args = ap.parse_args(argv)
    sizes = [5000] if args.quick else bc.parse_sizes(args.sizes)
    repeats = 2 if args.quick else args.repeats
    cloth_size = min(sizes, key=lambda n: abs(n - 100_000))
    cloth = None if (args.quick or args.no_cloth or abs(cloth_size - 100_000) > 20_000) else simulated_cloth()
    info = bc.machine_info()
    print(f"FoldSmooth pipeline benchmark — {info['cpu']}, {info['cores']} cores; python {info['python']}, "
          f"numpy {info['numpy']}, bpy {info['bpy']}; median of {repeats} runs")
    rows = []
    for n in sizes:
        rows += run_size(n, repeats, cloth if n == cloth_size else None, args.plain)
    print(bc.format_table(["input", "verts", "preset", "smooth it (steps)", "detect ms", "weights ms", "smooth ms",
                           "layer total ms", f"Corrective Smooth {CS_ITERATIONS} it ms", "ratio FS/CS",
                           "ratio of bests", "seeds", "smoothed"], rows))
    print("layer total = read evaluated mesh + detection + weights + smoothing + write output + depsgraph update;\n"
          "ms and 'ratio FS/CS' are medians; 'ratio of bests' divides the fastest runs of each (less exposed to a\n"
          "busy machine)")
    if not args.no_collision:
        try:
            from bench_collision import bench_collision
        except ImportError:
            print("collision: scripts/bench_collision.py not found")
        else:
            res = bench_collision(cloth_verts=5000 if args.quick else 100_000, body_tris=2000 if args.quick else 20_000)
            print("collision stage:", ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in res.items()))


# -- cloth in motion: jitter beside the times (issue 12) --------------------------------------------

def motion_rows():
    """Every preset over the skirt of ``tests/scenes.py`` (Blender's cloth solver, 32 frames in
    order, as in playback), without and with collision (thickness half an edge): median ms per
    frame and output jitter over the input's (mean |x(t+1) - 2 x(t) + x(t-1)|), with the presets'
    stabilisation and with it switched off."""
    import time
    from dataclasses import replace
    sys.path.insert(0, str(bc.ROOT / "tests"))
    import scenes
    from foldsmooth_addon.core.collision import CollisionSettings
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    scene = scenes.skirt()
    bodies = scene.all_bodies()
    j_in = scenes.jitter(scene.frames)
    rows = []
    for name in sorted(PRESETS):
        for collision in (False, True):
            layer = preset_layer(name, scene.edge)
            if collision:
                layer = replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge))
            t0 = time.perf_counter()
            res = scenes.play(scene, layer, bodies if collision else None)
            ms = (time.perf_counter() - t0) * 1e3 / len(scene.frames)
            off = scenes.play(scene, scenes.unstabilised(layer), bodies if collision else None)
            rows.append((name, "on" if collision else "off", ms, scenes.jitter([r.positions for r in res]) / j_in,
                         scenes.jitter([r.positions for r in off]) / j_in, scenes.seed_flips(res), scenes.seed_flips(off)))
    print(f"\ncloth in motion: skirt {scene.topo.n_verts} vertices, {len(scene.frames)} frames (tests/scenes.py)")
    print("| preset | collision | ms/frame | jitter × | jitter × unstabilised | seed flips | seed flips unstabilised |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.3f} | {r[6]:.3f} |")


if __name__ == "__main__":
    if "--motion" in sys.argv:
        motion_rows()
    else:
        main()
