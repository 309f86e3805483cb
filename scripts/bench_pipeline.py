"""Per-stage cost of a FoldSmooth layer for each preset, beside Blender's Corrective Smooth.

    .venv/bin/python scripts/bench_pipeline.py [--sizes 10k,100k,400k] [--repeats 5] [--quick]

For each grid size it times, in one process: every preset as a whole layer (read the evaluated
mesh, detect, weights, smooth, write the output mesh) with its per-stage milliseconds, and
Corrective Smooth (Simple, 20 iterations) through depsgraph evaluation minus a baseline without
it. Then the collision stage (scripts/bench_collision.py), when present.
"""

from __future__ import annotations

import argparse
import statistics
import sys


import bench_common as bc
from bench_smoothing import Bench

CS_ITERATIONS = 20


def run_size(n_target, repeats):
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import PRESETS, preset_layer

    bench = Bench(n_target, repeats)
    bench.topology()
    topo = bench.smoother.topo
    base = bench.baseline()
    ref = (7, bench.reference_frame(7))
    cs_total, ok, _ = bench.corrective_smooth("SIMPLE", CS_ITERATIONS, False, ref)
    cs_ms = max(cs_total - statistics.median([base, bench.baseline()]), 0.0)
    rows = []
    attr = bench.out_mesh.attributes["position"].data
    for name in PRESETS:
        layer = preset_layer(name, topo.mean_edge_length(bench.rest))
        stages = {}

        def run(_):
            bench.evaluated_positions(bench.src, bench.buf)
            res = run_layer(topo, bench.buf, layer, rest=bench.rest)
            attr.foreach_set("vector", res.positions.ravel())
            bench.out_mesh.update()
            bench.dg.update()
            for k, v in res.stats.items():
                if k.endswith("_ms") or k in ("seeds", "smoothed", "iterations"):
                    stages.setdefault(k, []).append(v)

        total = bc.median_ms(bc.time_calls(run, repeats, warmup=1, setup=lambda i: bench.next_frame()))
        med = {k: statistics.median(v) for k, v in stages.items()}
        rows.append([bench.n, name, med.get("iterations", 0), f"{med.get('detection_ms', 0):.1f}",
                     f"{med.get('weights_ms', 0):.1f}", f"{med.get('smoothing_ms', 0):.1f}", f"{total:.1f}",
                     f"{cs_ms:.1f}", f"{total / cs_ms:.2f}" if cs_ms > 0 else "n/a", int(med.get("seeds", 0))])
        print(f"  {bench.n} {name}: {total:.1f} ms (Corrective Smooth {cs_ms:.1f} ms, recomputed={ok})",
              file=sys.stderr, flush=True)
    bench.close()
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k,400k")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="one small size, few repeats")
    ap.add_argument("--no-collision", action="store_true")
    args = ap.parse_args(argv)
    sizes = [5000] if args.quick else bc.parse_sizes(args.sizes)
    repeats = 2 if args.quick else args.repeats
    info = bc.machine_info()
    print(f"FoldSmooth pipeline benchmark — {info['cpu']}, {info['cores']} cores; python {info['python']}, "
          f"numpy {info['numpy']}, bpy {info['bpy']}; median of {repeats} runs")
    rows = []
    for n in sizes:
        rows += run_size(n, repeats)
    print(bc.format_table(["verts", "preset", "smooth it", "detect ms", "weights ms", "smooth ms", "layer total ms",
                           f"Corrective Smooth {CS_ITERATIONS} it ms", "ratio FS/CS", "seeds"], rows))
    print("layer total = read evaluated mesh + detection + weights + smoothing + write output + depsgraph update")
    if not args.no_collision:
        try:
            from bench_collision import bench_collision
        except ImportError:
            print("collision: scripts/bench_collision.py not found")
        else:
            res = bench_collision(cloth_verts=5000 if args.quick else 100_000, body_tris=2000 if args.quick else 20_000)
            print("collision stage:", ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in res.items()))


if __name__ == "__main__":
    main()
