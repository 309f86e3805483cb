"""Per-stage cost of a FoldSmooth layer for each preset, beside Blender's Corrective Smooth.

    .venv/bin/python scripts/bench_pipeline.py [--sizes 10k,100k,400k] [--repeats 7] [--quick]
                                               [--no-cloth] [--cloth-res 316] [--no-collision] [--plain]
    .venv/bin/python scripts/bench_pipeline.py --motion [--rest] [--move-step EDGES]  (jitter ratios beside the
                                                             times, below; with --rest the layers get the cloth's
                                                             rest mesh, with --move-step that move step, 0: off)
    .venv/bin/python scripts/bench_pipeline.py --shape      (plain tubes thinned, with and without Keep Shape;
                                                             a skirt's hem with the presets' border and with SLIDE)
    .venv/bin/python scripts/bench_pipeline.py --slide      (fold-free cloth at rest moved by the smoothing, and
                                                             the cost of taking the rest mesh's moves off)

``--plain`` also times every preset with Chebyshev acceleration off (the plain loop).

Two inputs, each timed in one process against Corrective Smooth (Simple, 20 iterations, default
mode, rest ORCO) on the same mesh, through a depsgraph evaluation minus the same without it.
Corrective Smooth is timed between every two presets: each row's ratio uses the mean of the runs
just before and after it:

- **grid**: at every size, a quad grid moved by a Wave modifier, with waves and edge-scale noise
  (the smoothing benchmark's mesh). Its noise is a worst case for the crumpling preset.
- **cloth**: a real Blender cloth simulation: the drape (scripts/drape_scene.py: a sheet dropped on a sphere and a
  box) at ``--cloth-res`` subdivisions (316: 317 x 317 = 100,489 vertices), 40 frames; its last
  frames are the input, one per run, played from a PC2 cache by a Mesh Cache modifier (as a baked
  cloth cache is), so the modifier's rest stays the undeformed sheet. Simulated once and kept in
  ``out/bench_cache``.

Every preset runs as a whole layer: read the evaluated mesh, detect, weights, smooth, write the
output mesh, depsgraph update; with its per-stage milliseconds, all medians over the timed runs
(the warm-up run excluded). Then the collision stage (scripts/bench_collision.py). The last line
says whether the script's own checks held (exit status 1 if not).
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


def simulated_cloth(res=CLOTH_RES):
    """(positions (CLOTH_KEPT, V, 3) float32, rest (V, 3), polygons) of the demo's simulation at
    ``res``, from the cache or simulated now (this resets the Blender session)."""
    path = CACHE / f"cloth_{res}_{CLOTH_FRAMES}_{CLOTH_QUALITY}.npz"
    if path.exists():
        data = np.load(path)
        return data["frames"], data["rest"], (int(data["n"]), data["start"], data["size"], data["corners"])
    import bpy
    import drape_scene

    scene, cloth, _ = drape_scene.build_scene(res, CLOTH_FRAMES)
    cloth.modifiers["Cloth"].settings.quality = CLOTH_QUALITY
    print(f"  simulating the {res + 1}² cloth ({CLOTH_FRAMES} frames, cached in {CACHE}) ...",
          file=sys.stderr, flush=True)
    frames = []
    for f in range(1, CLOTH_FRAMES + 1):
        scene.frame_set(f)
        if f == 1 or f > CLOTH_FRAMES - CLOTH_KEPT:
            frames.append(drape_scene.evaluated_world(cloth, bpy.context.evaluated_depsgraph_get()))
    n, start, size, corners = bc.read_polygons(cloth.data)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, frames=np.stack(frames[1:]), rest=frames[0], n=n, start=start, size=size, corners=corners)
    return np.stack(frames[1:]), frames[0], (n, start, size, corners)


def write_pc2(path, frames):
    """The frames (F, V, 3) as a PC2 point cache (what a baked cloth cache is to Mesh Cache)."""
    frames = np.ascontiguousarray(frames, dtype="<f4")
    header = b"POINTCACHE2\0" + np.array([1, frames.shape[1]], "<i4").tobytes() + np.array([0.0, 1.0], "<f4").tobytes()
    path.write_bytes(header + np.array([frames.shape[0]], "<i4").tobytes() + frames.tobytes())


class ClothInput(Bench):
    """The simulated frames as the evaluated source mesh of the layer: the undeformed sheet read
    through a Mesh Cache modifier (PC2 file, frame k of the scene = cached frame k), as a baked
    cloth cache is played; Corrective Smooth sits after it on the same object, its ORCO rest the
    undeformed sheet. The next frame is set before each run (untimed) and read back in the run."""

    def __init__(self, frames, rest, polygons, repeats):
        import bpy
        from foldsmooth_addon.core.topology import Topology

        self.bpy, self.repeats = bpy, repeats
        self.frames, self.rest = frames, rest
        self.scene = bpy.context.scene
        n, start, size, corners = polygons
        self.topo = Topology.from_polygons(n, start, size, corners)
        self.src_mesh = self._mesh("FS_bench_cloth", rest, start, corners)
        self.out_mesh = self.src_mesh.copy()
        self.src = bpy.data.objects.new("FS_bench_cloth", self.src_mesh)
        self.out = bpy.data.objects.new("FS_bench_cloth_out", self.out_mesh)
        for obj in (self.src, self.out):
            self.scene.collection.objects.link(obj)
        CACHE.mkdir(parents=True, exist_ok=True)
        pc2 = CACHE / f"cloth_{n}.pc2"
        write_pc2(pc2, np.concatenate([rest[None], frames]))  # sample 0: the rest, then the frames
        cache = self.src.modifiers.new("MeshCache", "MESH_CACHE")
        cache.cache_format, cache.filepath, cache.interpolation, cache.frame_start = "PC2", str(pc2), "NONE", 0.0
        self.cs = self.src.modifiers.new("CorrectiveSmooth", "CORRECTIVE_SMOOTH")
        self.cs.factor, self.cs.rest_source, self.cs.show_viewport = 0.5, "ORCO", False
        self.dg = bpy.context.evaluated_depsgraph_get()
        self.buf = np.empty((n, 3), dtype=np.float32)
        self.n = n
        self._frame = 0
        self.input_ok = True
        for k in range(len(frames)):
            self._show(k)
            self.input_ok &= bool(np.array_equal(self.evaluated_positions(self.src), frames[k]))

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

    def _show(self, index):
        self._frame = index % len(self.frames)
        self.scene.frame_set(self._frame + 1)

    def next_frame(self):
        self._show(self._frame + 1)

    def reference_frame(self, frame):
        self._show(frame)
        return self.evaluated_positions(self.src).copy()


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

        def run(i):
            source.evaluated_positions(source.src, source.buf)
            res = run_layer(topo, source.buf, layer, rest=rest)
            attr.foreach_set("vector", res.positions.ravel())
            source.out_mesh.update()
            source.dg.update()
            if i < 0:  # the warm-up run
                return
            for k, v in res.stats.items():
                if k.endswith("_ms") or k in ("seeds", "smoothed", "iterations", "steps"):
                    stages.setdefault(k, []).append(v)

        samples = bc.time_calls(run, repeats, warmup=1, setup=lambda i: source.next_frame())
        total, best = bc.median_ms(samples), min(samples) * 1e3
        after = cs()
        med = {k: statistics.median(v) for k, v in stages.items()}
        counted = all(len(v) == repeats for v in stages.values()) and len(samples) == repeats
        rows.append((label, topo.n_verts, name, med, (total, best), tuple(0.5 * (b + a) for b, a in zip(before[:2], after[:2])),
                     counted and before[2] and after[2]))
        print(f"  {label} {topo.n_verts} {name}: {total:.1f} ms (Corrective Smooth {before[0]:.1f}, {after[0]:.1f} ms)",
              file=sys.stderr, flush=True)
        before = after
    return rows


def corrective_smooth_ms(bench):
    """(median ms, best ms, recomputed and changed the mesh) of Corrective Smooth's share of a
    frame evaluation of ``bench``'s source object: the runs with it minus the runs without it
    (timed before and after)."""
    base = bench.baseline()
    ref = (7, bench.reference_frame(7))
    samples, ok, _ = bench.corrective_smooth("SIMPLE", CS_ITERATIONS, False, ref)
    base += bench.baseline()
    if not ok:
        print("  warning: Corrective Smooth did not recompute or change the mesh", file=sys.stderr)
    return (max(bc.median_ms(samples) - bc.median_ms(base), 0.0), max((min(samples) - min(base)) * 1e3, 0.0), ok)


def format_rows(rows):
    return [[label, n, name, f"{med.get('iterations', 0):.0f} ({med.get('steps', 0):.0f})",
             f"{med.get('detection_ms', 0):.1f}", f"{med.get('weights_ms', 0):.1f}",
             f"{med.get('smoothing_ms', 0):.1f}", f"{total:.1f}", f"{cs_ms:.1f}",
             f"{total / cs_ms:.2f}" if cs_ms > 0 else "n/a", f"{best / cs_best:.2f}" if cs_best > 0 else "n/a",
             int(med.get("seeds", 0)), int(med.get("smoothed", 0))]
            for label, n, name, med, (total, best), (cs_ms, cs_best), _ in rows]


def grid_rows(n_target, repeats, plain=False):
    bench = Bench(n_target, repeats)
    bench.topology()
    rows = time_presets(bench, bench.smoother.topo, bench.rest, repeats, "grid", lambda: corrective_smooth_ms(bench), plain)
    bench.close()
    return rows


def cloth_rows(cloth, repeats, plain=False):
    """The presets on the simulated cloth, Corrective Smooth on the same cloth object."""
    source = ClothInput(*cloth, repeats)
    rows = time_presets(source, source.topo, source.rest, repeats, "cloth", lambda: corrective_smooth_ms(source), plain)
    ok = source.input_ok
    source.close()
    return [r[:-1] + (r[-1] and ok,) for r in rows]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,100k,400k")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="a 5k grid and a 41 x 41 cloth, 2 repeats, small collision scene")
    ap.add_argument("--no-cloth", action="store_true", help="skip the simulated cloth input")
    ap.add_argument("--cloth-res", type=int, default=CLOTH_RES, help="cloth subdivisions per side (316: 100k vertices)")
    ap.add_argument("--no-collision", action="store_true")
    ap.add_argument("--plain", action="store_true", help="also time every preset without Chebyshev acceleration")
    args = ap.parse_args(argv)
    sizes = [5000] if args.quick else bc.parse_sizes(args.sizes)
    repeats = 2 if args.quick else args.repeats
    cloth = None if args.no_cloth else simulated_cloth(40 if args.quick else args.cloth_res)
    info = bc.machine_info()
    print(bc.command_line())
    print(f"\n{info['cpu']}, {info['cores']} cores; python {info['python']}, numpy {info['numpy']}, bpy {info['bpy']}; "
          f"medians of {repeats} runs after one warm-up run; load average {bc.load_average()} at the start\n")
    rows = []
    for n in sizes:
        rows += grid_rows(n, repeats, args.plain)
    if cloth is not None:
        rows += cloth_rows(cloth, repeats, args.plain)
    print(bc.format_table(["input", "verts", "preset", "smooth it (steps)", "detect ms", "weights ms", "smooth ms",
                           "layer total ms", f"Corrective Smooth {CS_ITERATIONS} it ms", "ratio FS/CS",
                           "ratio of bests", "seeds", "smoothed"], format_rows(rows)))
    print("\nlayer total = read evaluated mesh + detection + weights + smoothing + write output + depsgraph update;\n"
          "Corrective Smooth (Simple, default mode) runs on the row's own input object; ms and 'ratio FS/CS' are\n"
          "medians; 'ratio of bests' divides the fastest runs of each (less exposed to a busy machine)")
    ok = all(r[-1] for r in rows)
    print(f"\nload average {bc.load_average()} at the end")
    print(f"\nchecks: every median over {repeats} timed runs, warm-up excluded; Corrective Smooth recomputed and "
          f"changed each row's own input; the cloth input is the simulated frames: {ok}")
    if not args.no_collision:
        from bench_collision import bench_collision

        res = bench_collision(cloth_verts=5000 if args.quick else 100_000, body_tris=2000 if args.quick else 20_000,
                              repeats=repeats)
        print("\ncollision stage (bench_collision.py, medians):", ", ".join(
            f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in res.items()))
    return 0 if ok else 1


# -- cloth in motion: jitter beside the times (issue 12) --------------------------------------------

def motion_rows(with_rest=False, move_step=None):
    """Every preset over the scenes of ``tests/scenes.py`` (Blender's cloth solver, frames in
    order, as in playback): the swinging skirt, the sheet settling on a cube (measured from
    ``scenes.BOX_SETTLE``, after it hit the cube) and the tablecloth on a cube that slides and
    turns, the sheet sliding over a proxy sphere it sinks into, and the sliding cube's tablecloth
    again with the body a one-sided table top overhanging the cube (``scenes.overhanging_top``:
    the cloth hangs under it), the sleeve on an arm bending into the torso, and that sleeve
    again with the arm without its hand (``scenes.without_hand``), and the cape on a walking torso
    draping over the hips (``scenes.cape``), without and with collision
    (thickness half an edge): median ms per frame and output jitter over the input's (mean
    |x(t+1) - 2 x(t) + x(t-1)|), with the presets' stabilisation and with it switched off, the
    output's roughness over the input's (``scenes.roughness``, mean over the frames: what a
    stabilisation that lags leaves of the folds), the
    seed flips (and those of the unstabilised seeds, each kept from the frame it is first found:
    ``scenes.kept_seed_flips``: no stabilisation that admits every seed the frames find, however
    late, flips less), the mean fold weight at the unstabilised seeds (``_followed``: how closely the
    stabilised weights follow the folds the frames find), and with collision the cloth edges cutting a body
    (``stats["collision"]["edges_cutting"]``) summed over the last 10 frames and how much farther
    the farthest-moved vertex went than on the same frame computed without history (the largest
    over the frames, × the thickness: what the carried state adds), and the pops: the largest
    |x(t+1) - 2 x(t) + x(t-1)| of a vertex beyond the input's there, in cloth edges, and how many
    vertex-frames go over half an edge (``_pops``; a mean jitter hides them). Beside the settling cube and
    the proxy sphere, whose bodies have exact shapes, the jitter of the least push out of them
    (``_least_push``). ``with_rest``: each layer is given the scene's rest mesh (``Scene.rest``, the
    cloth on its first frame), as the add-on gives it the cloth's mesh. ``move_step``: the layers'
    ``LayerSettings.move_step`` in cloth edges (None: the presets', off; 0: off too)."""
    sys.path.insert(0, str(bc.ROOT / "tests"))
    import scenes
    for label, scene, first in (("skirt", scenes.skirt(), 0),
                                ("sheet settling on a cube", scenes.box_drape(), scenes.BOX_SETTLE - 1),
                                ("tablecloth on a sliding cube", scenes.sliding_box(), 0),
                                ("sheet sliding over a proxy sphere", scenes.sliding_sphere(), 0),
                                ("tablecloth on a sliding cube, the body its overhanging top (one-sided)",
                                 scenes.sliding_box(), 0),
                                ("sleeve on an arm bending into the torso", scenes.sleeve(), 0),
                                ("sleeve on an arm bending into the torso, the arm without its hand (open)",
                                 scenes.without_hand(scenes.sleeve()), 0),
                                ("cape on a walking torso, over the hips", scenes.cape(), 0)):
        bodies = scenes.overhanging_top(scene)[1] if "overhanging" in label else scene.all_bodies()
        rest = scene.rest if with_rest else None
        rows = _motion_scene(scenes, scene, first, bodies, rest, move_step)
        print(f"\ncloth in motion: {label}, {scene.topo.n_verts} vertices, {len(scene.frames)} frames, jitter from "
              f"frame {first + 1}{', with its rest mesh' if with_rest else ''}{'' if move_step is None else f', move step {move_step:g} edges'} (tests/scenes.py)")
        print("| preset | collision | ms/frame | jitter × | jitter × unstabilised | roughness × | seed flips | seed flips unstabilised "
              "| seed flips unstabilised, kept from first | fold weight at the unstabilised seeds "
              "| edges cutting, last 10 frames | move over the frame alone (× thickness) | largest pop (edges) "
              "| vertex-frames popping over ½ edge |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.3f} | {r[6]:.3f} | {r[7]:.3f} "
                  f"| {r[8]:.3f} | {r[9]} | {r[10]} | {r[11]} | {r[12]:.2f} | {r[13]} |")
        if label in LEAST_PUSH:
            _least_push(scenes, scene, first, LEAST_PUSH[label], rest)


def _motion_scene(scenes, scene, first, bodies, rest=None, move_step=None):
    import time
    from dataclasses import replace
    from foldsmooth_addon.core.collision import CollisionSettings
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    j_in = scenes.jitter(scene.frames[first:])
    r_in = np.mean([scenes.roughness(scene.topo, p) for p in scene.frames[first:]])
    rows = []
    for name in sorted(PRESETS):
        for collision in (False, True):
            layer = preset_layer(name, scene.edge)
            if move_step is not None:
                layer = replace(layer, move_step=move_step * scene.edge or None)
            if collision:
                layer = replace(layer, collision=CollisionSettings(thickness=0.5 * scene.edge))
            t0 = time.perf_counter()
            res = scenes.play(scene, layer, bodies if collision else None, rest)
            ms = (time.perf_counter() - t0) * 1e3 / len(scene.frames)
            off = scenes.play(scene, scenes.unstabilised(layer), bodies if collision else None, rest)
            rows.append((name, "on" if collision else "off", ms,
                         scenes.jitter([r.positions for r in res][first:]) / j_in,
                         scenes.jitter([r.positions for r in off][first:]) / j_in,
                         np.mean([scenes.roughness(scene.topo, r.positions) for r in res[first:]]) / r_in,
                         scenes.seed_flips(res[first:]), scenes.seed_flips(off[first:]),
                         scenes.kept_seed_flips(off[first:]), _followed(res[first:], off[first:]),
                         sum(r.stats["collision"]["edges_cutting"] for r in res[-10:]) if collision else "-",
                         f"{_over_alone(scene, layer, bodies, res, rest) / layer.collision.thickness:.2f}" if collision else "-",
                         *_pops(scenes, scene, [r.positions for r in res], first)))
    return rows


def _pops(scenes, scene, outputs, first):
    """The largest pop (``scenes.pops``) over the frames from ``first``, in cloth edges, and the
    vertex-frames over half an edge."""
    over = scenes.pops(scene.frames[first:], outputs[first:], scene.edge)
    return float(over.max()), int((over > 0.5).sum())


def _followed(results, unstabilised):
    """The mean fold weight of the stabilised results at the seeds the unstabilised ones find,
    vertex by vertex and frame by frame (how closely the stabiliser follows the folds; '-': none)."""
    found = np.array([r.state.seeds for r in unstabilised])
    return f"{np.array([r.w_f for r in results])[found].mean():.2f}" if found.any() else "-"


def _over_alone(scene, layer, bodies, results, rest=None):
    """The largest, over the frames, of how much farther the farthest-moved vertex of the played
    frame went than on the same frame computed without history."""
    from foldsmooth_addon.core.pipeline import run_layer
    worst = 0.0
    for f, (p, res) in enumerate(zip(scene.frames, results), start=1):
        alone = run_layer(scene.topo, p, layer, rest=rest, frame=f, bodies=bodies[f - 1])
        moved, moved_alone = (np.linalg.norm(q.astype(np.float64) - p, axis=1).max() for q in (res.positions, alone.positions))
        worst = max(worst, moved - moved_alone)
    return worst


def _onto_sphere(scenes, scene, out, th):
    """The proxy sphere (round, on the origin): every point closer than ``th`` to it, or inside,
    moved radially out to ``th`` from it."""
    radius = scenes.SLIDE_BODY + th
    r = np.linalg.norm(out, axis=-1, keepdims=True)
    return np.where(r < radius, out * radius / r, out)


def _onto_box(scenes, scene, out, th):
    """The cube (axis-aligned, its box the body's): every point closer than ``th`` to it moved out
    to ``th`` from its nearest point, every point inside out of its nearest face to ``th``."""
    lo, hi = scene.body_arrays[0][0][1].min(axis=0), scene.body_arrays[0][0][1].max(axis=0)
    out = out.copy()
    q = np.clip(out, lo, hi)
    d = np.linalg.norm(out - q, axis=-1)
    near = (d > 0) & (d < th)
    out[near] = q[near] + th * (out[near] - q[near]) / d[near, None]
    inside = d == 0
    p = out[inside]
    gap = np.concatenate([p - lo, hi - p], axis=-1)  # to the six faces
    k = gap.argmin(axis=-1)
    p[np.arange(len(p)), k % 3] = np.where(k >= 3, hi[k % 3] + th, lo[k % 3] - th)
    out[inside] = p
    return out


def _onto_mesh(scenes, scene, out, th):
    """The body as given (its triangles on each frame, closed): every point closer than ``th`` to
    it, or inside, moved out along the way to its nearest surface point to ``th`` from it (the
    body's exact nearest-point query and inside test)."""
    from foldsmooth_addon.body_query import body_from_arrays
    out = np.array(out, np.float64, copy=True)
    for f, p in enumerate(out, start=1):
        (_, verts, tris), = scene.body_arrays[f - 1]
        body = body_from_arrays(verts, tris)
        inside = body.classify(p, need_nearest=False).inside
        _, q, dist, _ = body.nearest(p)
        signed = np.where(inside, -dist, dist)
        way = np.where(inside[:, None], q - p, p - q) / np.maximum(dist, 1e-300)[:, None]
        near = signed < th
        p[near] += way[near] * (th - signed[near])[:, None]
    return out


#: The motion scenes whose body has a shape known exactly, and the least pushes out of it
LEAST_PUSH = {"sheet settling on a cube": {"the cube": _onto_box},
              "sheet sliding over a proxy sphere": {"the round sphere": _onto_sphere, "its polygonal mesh": _onto_mesh}}


def _least_push(scenes, scene, first, pushes, rest=None):
    """What a push that holds the thickness exactly adds: each preset's output without collision,
    every vertex closer than the thickness to the body (or inside it) moved straight out to the
    thickness (``pushes``: by what the body is taken to be): the jitter of the least push (none
    further than needed, no smoothing of it, no lag), against the input's."""
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    j_in = scenes.jitter(scene.frames[first:])
    outs = {name: np.array([r.positions for r in scenes.play(scene, preset_layer(name, scene.edge), rest=rest)],
                           np.float64) for name in sorted(PRESETS)}
    for body, push in pushes.items():
        cells = [f"{name} {scenes.jitter(push(scenes, scene, out, 0.5 * scene.edge)[first:]) / j_in:.3f}"
                 for name, out in outs.items()]
        print(f"jitter × of the output without collision pushed straight out to the thickness from {body} "
              "(the least push): " + ", ".join(cells))


# -- a garment's own shape: plain tubes (Keep Shape) ------------------------------------------

def shape_rows(radii=(6, 8, 12, 20)):
    """The presets that smooth a plain tube (a sleeve without folds, 1 cm edges, 0.6 m long; the
    others find no fold on it) at each radius in edge lengths: how much thinner its middle comes
    out, in mm, as the preset has it (Keep Shape) and with Keep Shape off, and the layer's ms
    (median of 5). Then the skirt (``hem_rows``)."""
    import time
    from dataclasses import replace
    sys.path.insert(0, str(bc.ROOT / "tests"))
    from scenes import tube
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import preset_layer
    from foldsmooth_addon.core.topology import topology_for
    h = 0.01
    print("\nplain tubes, 1 cm edges, 0.6 m long: thinning of the middle in mm (Keep Shape on / off), ms per frame")
    print("| preset | radius (edges) | vertices | thinning mm, Keep Shape | thinning mm, off | ms, Keep Shape | ms, off |")
    print("|---|---|---|---|---|---|---|")
    for name in ("smooth-all", "smooth-small-folds"):
        for re in radii:
            r = re * h
            verts, faces = tube(r, r, 0.6, int(round(2 * np.pi * r / h)), 61)
            topo = topology_for(len(verts), np.arange(len(faces)) * 4, np.full(len(faces), 4), np.ravel(faces))
            p = np.asarray(verts, np.float32)
            middle = (p[:, 0] > 0.15) & (p[:, 0] < 0.45)
            on = preset_layer(name, topo.mean_edge_length(p))
            figures = []
            for layer in (on, replace(on, keep_shape=False)):
                times = []
                for _ in range(5):
                    t0 = time.perf_counter()
                    out = run_layer(topo, p, layer).positions
                    times.append((time.perf_counter() - t0) * 1e3)
                thin = r - np.linalg.norm(out[middle, 1:].astype(np.float64), axis=1).mean()
                figures.append((thin * 1e3, statistics.median(times)))
            print(f"| {name} | {re} | {topo.n_verts} | {figures[0][0]:.3f} | {figures[1][0]:.3f} | "
                  f"{figures[0][1]:.1f} | {figures[1][1]:.1f} |")
    hem_rows()


def hem_rows():
    """The skirt of ``tests/scenes.py`` (64 × 48 vertices, the hem its last row), every preset over
    its frames in order, as it is (border ALONG, Keep Shape), with SLIDE, and with SLIDE and no
    Keep Shape (the presets before session 15): how much the skirt's radius changed half-way down
    (row 30, mm), how much more the hem's did than the row two above's (a lip, mm), the hem's
    height change (mm), the sawtooth along it (mean |second difference| along the ring, output
    over input) and the radial spread of the hem and of the row above (their folds, output over
    input); means over the frames."""
    from dataclasses import replace
    import scenes
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    scene, around, rows = scenes.skirt(), 64, 48

    print(f"\nskirt hem, {scene.topo.n_verts} vertices, {len(scene.frames)} frames (tests/scenes.py), edge "
          f"{scene.edge * 1000:.1f} mm: means over the frames")
    print("| preset | border | Keep Shape | radius mm, row 30 | lip mm | hem height mm | hem sawtooth × | hem folds × "
          "| folds two rows above × |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in sorted(PRESETS):
        for border, keep in (("ALONG", True), ("SLIDE", True), ("SLIDE", False)):
            layer = preset_layer(name, scene.edge)
            layer = replace(layer, smoothing=replace(layer.smoothing, boundary=border), keep_shape=keep)
            results = scenes.play(scene, layer)
            hem, above, half = (scenes.ring_figures(scene, results, k, around) for k in (rows - 1, rows - 3, 30))
            lip = (hem[:, 1, 0] - hem[:, 0, 0]).mean() - (above[:, 1, 0] - above[:, 0, 0]).mean()
            print(f"| {name} | {border} | {'on' if keep else 'off'} | {(half[:, 1, 0] - half[:, 0, 0]).mean() * 1e3:+.1f} "
                  f"| {lip * 1e3:+.1f} | {(hem[:, 1, 1] - hem[:, 0, 1]).mean() * 1e3:+.1f} | "
                  f"{hem[:, 1, 2].mean() / hem[:, 0, 2].mean():.2f} | {hem[:, 1, 3].mean() / hem[:, 0, 3].mean():.2f} | "
                  f"{above[:, 1, 3].mean() / above[:, 0, 3].mean():.2f} |")


def cone_rows(sizes=((40, 18), (64, 48), (96, 40))):
    """Fold-free flared skirts (``tests/meshes.flared_tube``, at rest, the waist pinned), every
    preset with the detection mesh's border as the presets smooth it (ALONG) and freely (FREE,
    before session 21): the seeds found and how much the hem's radius changed (mm). Without the
    rest mesh (given, the layer takes its moves off, ``core.drift``: the hem stays with either)."""
    from dataclasses import replace
    from meshes import flared_tube
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    from foldsmooth_addon.core.topology import topology_for
    print("\nfold-free flared skirts (a cone, radius 0.32 to 0.55 over 0.7, the waist pinned), at rest, no rest mesh given: "
          "seeds, hem radius")
    print("| preset | around × rows | seeds, border ALONG | hem mm, ALONG | seeds, FREE | hem mm, FREE |")
    print("|---|---|---|---|---|---|")
    for name in sorted(PRESETS):
        if PRESETS[name].target == "ALL":
            continue
        for around, rows in sizes:
            pos, *polygons = flared_tube(around, rows)
            topo = topology_for(len(pos), *polygons)
            pinned = np.zeros(len(pos), np.float32)
            pinned[:around] = 1.0
            base = preset_layer(name, topo.mean_edge_length(pos))
            cells = []
            for border in ("ALONG", "FREE"):
                det = replace(base.detection, smoothing=replace(base.detection.smoothing, boundary=border))
                res = run_layer(topo, pos, replace(base, detection=det), pinned=pinned)
                radius = [np.linalg.norm(x[-around:, :2], axis=1).mean() for x in (pos, res.positions)]
                cells += [int(res.stats["seeds"]), (radius[1] - radius[0]) * 1e3]
            print(f"| {name} | {around} × {rows} | {cells[0]} | {cells[1]:+.1f} | {cells[2]} | {cells[3]:+.1f} |")


# -- the rest mesh moved by the smoothing (core.drift) ---------------------------------------

def _rest_meshes(sides):
    """(label, positions, topology) of the meshes ``slide_rows`` smooths at rest."""
    from meshes import flared_tube, irregular_sheet
    from foldsmooth_addon.core.topology import topology_for
    for n in sides:
        pos, tris = irregular_sheet(n, 0.01 * n)
        yield (f"flat irregular sheet, {n * n}", pos.astype(np.float32),
               topology_for(n * n, np.arange(len(tris)) * 3, np.full(len(tris), 3), tris.ravel()))
    for around, rows in ((40, 18), (64, 48)):
        pos, *polygons = flared_tube(around, rows)
        yield f"flared skirt {around} × {rows}", pos, topology_for(len(pos), *polygons)


def slide_rows(sides=(100, 317), repeats=5):
    """Fold-free cloth at rest, the frame the rest mesh: flat irregular sheets
    (``tests/meshes.irregular_sheet``: random diagonals, inner vertices jittered by a third of an
    edge; 10k and 100k vertices) and coarse flared skirts (``tests/meshes.flared_tube``). Per
    preset the largest move, in edges, with the rest mesh's moves taken off (``core.drift``, as
    the add-on runs) and without (``pipeline._rest_move`` replaced by none here),
    and the median ms of ``run_layer`` of each (the two in turn, after a warm-up round; the rest's
    moves computed afresh each time, as on a playback frame whose weights changed)."""
    sys.path.insert(0, str(bc.ROOT / "tests"))
    import time
    from foldsmooth_addon.core import drift, pipeline
    from foldsmooth_addon.core.presets import PRESETS, preset_layer
    taken = pipeline._rest_move
    print("| cloth, vertices | preset | largest move, rest's moves taken off (edges) | without (edges) | ms | ms without |")
    print("|---|---|---|---|---|---|")
    for label, p, topo in _rest_meshes(sides):
        edge = topo.mean_edge_length(p)
        for name in sorted(PRESETS):
            layer = preset_layer(name, edge)
            moves, times = [0.0, 0.0], [[], []]
            for k in range(repeats + 1):  # the two in turn, the first round a warm-up
                for mode, correct in enumerate((taken, lambda *args: None)):
                    pipeline._rest_move = correct
                    drift._cache.clear()
                    t0 = time.perf_counter()
                    out = pipeline.run_layer(topo, p, layer, rest=p).positions
                    if k:
                        times[mode].append((time.perf_counter() - t0) * 1e3)
                    moves[mode] = np.linalg.norm(out - p, axis=1).max() / edge
            pipeline._rest_move = taken
            print(f"| {label} | {name} | {moves[0]:.3f} | {moves[1]:.3f} | {statistics.median(times[0]):.1f} "
                  f"| {statistics.median(times[1]):.1f} |")
    print(f"\nload average {bc.load_average()} at the end")


if __name__ == "__main__":
    if "--slide" in sys.argv:
        print(bc.command_line())
        slide_rows()
    elif "--shape" in sys.argv:
        print(bc.command_line())
        shape_rows()
        cone_rows()
    elif "--motion" in sys.argv:
        print(bc.command_line())
        step = sys.argv[sys.argv.index("--move-step") + 1] if "--move-step" in sys.argv else None
        motion_rows("--rest" in sys.argv, None if step is None else float(step))
    else:
        sys.exit(main())
