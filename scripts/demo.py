"""The built-in demo: a simulated skirt on a character, cleaned up through the FoldSmooth add-on.

    .venv/bin/python scripts/demo.py [--out out/demo] [--frames 40] [--segments 64] [--docs]
                                     [--no-video] [--panel 420x500] [--strip-size 240x288]

Blender's cloth solver simulates a skirt pinned at the waist of a character made of primitives,
which sways and twists: big folds swing, small wrinkles gather at the hips, the cloth touches
the hips and legs. Then the demo does what an artist does in the panel: enables the add-on,
adds a FoldSmooth stack to the skirt, picks the body collection, adds a "Smooth Small Folds" and
a "Smooth Big Folds" layer, and plays the frames in order, so the frame handler computes every
frame with its history. It plays three times: small folds smoothed without collision, the same
with collision, and big folds reduced; then bakes (one operator call) and saves ``demo.blend``.

Written to ``--out``: ``sheet.png`` (the picture sheet: original, fold weights, smoothed without
and with collision with the vertices inside the body marked red, big folds reduced, figures),
``strip.png`` (frames side by side, before above after), ``before_after.mp4`` (if Blender's
FFmpeg is there), ``demo.blend`` and ``figures.json``. Vertices inside the body are counted by
the demo itself (winding numbers, ``demo_measure.py``), not by the add-on. ``--docs`` also copies
the sheet and the strip to ``docs/``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "scripts")]

import bpy  # noqa: E402  (first: it puts Blender's own modules such as addon_utils on the path)
import addon_utils  # noqa: E402

import demo_measure as measure  # noqa: E402
import demo_pictures as pictures  # noqa: E402
import demo_scene  # noqa: E402

SMALL, BIG = "smooth-small-folds", "smooth-big-folds"
#: The three plays: (key, label, small-folds layer on, its collision on, big-folds layer on).
PASSES = (
    ("no_collision", "small folds, no collision", True, False, False),
    ("collision", "small folds, collision", True, True, False),
    ("big_folds", "big folds, collision", False, True, True),
)
STAGES = ("detection_ms", "weights_ms", "smoothing_ms", "collision_ms")
IO = ("read_ms", "bodies_ms", "write_ms", "attributes_ms", "groups_ms", "total_ms")


#: Seconds each task took (by its progress label), for figures.json.
PHASES: dict = {}


class Progress:
    """One line per task: a bar redrawn in place on a terminal, else a line every quarter."""

    def __init__(self, label: str, total: int):
        self.label, self.total, self.t0 = label, total, time.perf_counter()
        self.tty = sys.stdout.isatty()
        self.shown = -1

    def __call__(self, k: int):
        elapsed = time.perf_counter() - self.t0
        bar = "#" * round(24 * k / self.total)
        line = f"  {self.label:<30} [{bar:<24}] {k:>3}/{self.total} {elapsed:5.1f} s"
        PHASES[self.label] = round(elapsed, 1)
        if self.tty:
            print("\r" + line, end="\n" if k == self.total else "", flush=True)
        elif k == self.total or 4 * k // self.total > self.shown:
            self.shown = 4 * k // self.total
            print(line, flush=True)


def enable_addon():
    """The add-on enabled as a legacy add-on from this checkout (the repository root is on
    sys.path); the extension zip installs the same package."""
    addon_utils.enable("foldsmooth_addon", default_set=True, handle_error=None)
    if "stack_add" not in dir(bpy.ops.foldsmooth):
        raise RuntimeError("the FoldSmooth add-on did not register its operators")


def op(result):
    if result != {"FINISHED"}:
        raise RuntimeError(f"operator returned {result}")


def set_up_stack(skirt, body):
    """What the artist clicks: select the skirt, Add FoldSmooth, pick the body collection, add a
    layer from each preset."""
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    skirt.select_set(True)
    bpy.context.view_layer.objects.active = skirt
    op(bpy.ops.foldsmooth.stack_add())
    stack = skirt.foldsmooth
    stack.body_collection = body
    op(bpy.ops.foldsmooth.layer_add(preset=SMALL))
    op(bpy.ops.foldsmooth.layer_add(preset=BIG))
    return stack, stack.layers[0], stack.layers[1]


def world(obj, mesh=None) -> np.ndarray:
    mesh = mesh or obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world, np.float64)
    return (co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)


def body_parts(body, depsgraph):
    """World-space (verts, triangles) of every body object, evaluated on this frame."""
    parts = []
    for obj in body.all_objects:
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.data
        mesh.calc_loop_triangles()
        tris = np.empty(len(mesh.loop_triangles) * 3, np.int64)
        mesh.loop_triangles.foreach_get("vertices", tris)
        parts.append((world(ev, mesh).astype(np.float64), tris.reshape(-1, 3)))
    return parts


def play(scene, stack, label, record_input=False):
    """Play the frames in order; the add-on's frame handler computes the stack on each. Returns
    the output's world positions, the fold weights of the first layer and the stack's statistics
    per frame (and the simulated cloth and the body, with ``record_input``)."""
    output, source = stack.output, bpy.data.objects["Skirt"]
    evaluate = sys.modules["foldsmooth_addon.evaluate"]  # the add-on's documented names
    fold_attr = evaluate.attribute_name(evaluate.group_names(stack.layers[0].name)[0])
    frames = range(scene.frame_start, scene.frame_end + 1)
    rec = {"positions": [], "w_f": [], "stats": [], "frame_ms": [], "cloth": [], "body": []}
    progress = Progress(label, len(frames))
    for k, f in enumerate(frames, start=1):
        t = time.perf_counter()
        scene.frame_set(f)
        rec["frame_ms"].append((time.perf_counter() - t) * 1e3)
        if stack.last_error:
            raise RuntimeError(f"FoldSmooth on frame {f}: {stack.last_error}")
        rec["stats"].append(json.loads(stack.last_stats))
        rec["positions"].append(world(output))
        attr = output.data.attributes.get(fold_attr)
        if attr is not None:
            w = np.empty(len(attr.data), np.float32)
            attr.data.foreach_get("value", w)
            rec["w_f"].append(w)
        if record_input:
            dg = bpy.context.evaluated_depsgraph_get()
            rec["cloth"].append(world(source.evaluated_get(dg), source.evaluated_get(dg).data))
            rec["body"].append(body_parts(stack.body_collection, dg))
        progress(k)
    rec["positions"] = np.array(rec["positions"])
    return rec


def bake(stack) -> dict:
    """The bake: one call of the add-on's bake operator, as the Bake button does (a PC2 under
    //foldsmooth/ and a Mesh Cache modifier on the output, which then plays it)."""
    op(bpy.ops.foldsmooth.bake())
    cache = next(m for m in stack.output.modifiers if m.type == "MESH_CACHE")
    return {"baked": True, "cache": bpy.path.relpath(cache.filepath), "live_after_bake": stack.live}


def stage_ms(rec) -> dict:
    """Mean milliseconds per frame of each stage of the enabled layer, the add-on's reading and
    writing, and the whole frame change (Blender's depsgraph included)."""
    layers = [next(layer for layer in s["layers"]) for s in rec["stats"]]
    out = {k: round(float(np.mean([layer[k] for layer in layers])), 2) for k in STAGES}
    out.update({k: round(float(np.mean([s["io_ms"][k] for s in rec["stats"]])), 2) for k in IO})
    out["frame_change_ms"] = round(float(np.mean(rec["frame_ms"])), 2)
    return out


def inside_counts(frames, bodies, label) -> np.ndarray:
    progress = Progress(label, len(frames))
    counts = []
    for k, (p, parts) in enumerate(zip(frames, bodies), start=1):
        counts.append(int(measure.inside_body(p, parts).sum()))
        progress(k)
    return np.array(counts)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is WIDTHxHEIGHT in pixels, not {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"{text}: each side must be 16 to 4096 pixels")
    return w, h


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "demo")
    ap.add_argument("--frames", type=int, default=40, help="frames simulated and processed (at least 12)")
    ap.add_argument("--segments", type=int, default=64, help="skirt vertices around (at least 16; rows follow)")
    ap.add_argument("--panel", type=parse_size, default=(420, 500), help="size of each sheet panel")
    ap.add_argument("--strip-size", type=parse_size, default=(240, 288), help="size of each strip/video frame")
    ap.add_argument("--strip-frames", type=int, default=6, help="frames side by side in the strip")
    ap.add_argument("--no-video", action="store_true", help="no MP4 (render only the strip's frames)")
    ap.add_argument("--docs", action="store_true", help="also copy the sheet and the strip to docs/")
    args = ap.parse_args(argv)
    if args.frames < 12:
        ap.error("--frames must be at least 12 (the skirt settles, then the body moves)")
    if args.segments < 16:
        ap.error("--segments must be at least 16")
    if not 2 <= args.strip_frames <= args.frames:
        ap.error("--strip-frames must be between 2 and --frames")
    return args


def main(argv=None):
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    print(f"demo: a {args.segments}-segment skirt, {args.frames} frames -> {args.out}")

    scene, skirt, body = demo_scene.build(args.segments, args.frames)
    t = time.perf_counter()
    demo_scene.simulate(scene, skirt, Progress("cloth simulation (Blender)", args.frames))
    sim_s = time.perf_counter() - t
    enable_addon()
    stack, small, big = set_up_stack(skirt, body)

    runs = {}
    for key, label, small_on, collide, big_on in PASSES:
        small.enabled, small.use_collision, big.enabled = small_on, collide, big_on
        runs[key] = play(scene, stack, label, record_input=key == PASSES[0][0])
    first = runs[PASSES[0][0]]
    cloth, bodies = np.array(first["cloth"]), first["body"]

    small.enabled, small.use_collision, big.enabled = True, True, False  # the file's set-up
    scene.frame_set(scene.frame_start)
    blend = args.out / "demo.blend"
    with pictures.quiet():
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    baked = bake(stack)
    with pictures.quiet():
        bpy.ops.wm.save_mainfile()
    blend.with_suffix(".blend1").unlink(missing_ok=True)  # Blender's backup of the first save

    inside = {"simulation": inside_counts(cloth, bodies, "inside test: simulated cloth")}
    for key, label, *_ in PASSES:
        inside[key] = inside_counts(runs[key]["positions"], bodies, f"inside test: {key}")
    figures = collect(args, skirt, sim_s, runs, cloth, inside, baked)

    stack.live = False  # the pictures show recorded frames; no recomputation on frame changes
    make_pictures(args, scene, stack, body, runs, cloth, bodies, inside, figures)
    figures["phase_s"] = PHASES
    figures["total_s"] = round(time.perf_counter() - t_start, 1)
    (args.out / "figures.json").write_text(json.dumps(figures, indent=2))
    print_summary(figures)
    if args.docs:
        docs = ROOT / "docs"
        shutil.copy(args.out / "sheet.png", docs / "demo_sheet.png")
        shutil.copy(args.out / "strip.png", docs / "demo_strip.png")
        print(f"demo: copied the sheet and the strip to {docs}")
    print(f"demo: done in {figures['total_s']} s; open {blend} in Blender")


def collect(args, skirt, sim_s, runs, cloth, inside, baked) -> dict:
    mesh = skirt.data
    faces = [tuple(p.vertices) for p in mesh.polygons]
    edges, boundary = measure.mesh_edges(faces)
    settle = demo_scene.settle_frames(args.frames)
    after = runs["collision"]
    seeds = [s["layers"][0]["seeds"] for s in after["stats"]]
    fig = {
        "cloth_vertices": len(mesh.vertices),
        "cloth_faces": len(mesh.polygons),
        "body_triangles": int(sum(len(t) for _, t in runs["no_collision"]["body"][0])),
        "frames": args.frames,
        "settle_frames": settle,
        "simulation_s": round(sim_s, 2),
        "fold_seeds_mean": round(float(np.mean(seeds)), 1),
        "fold_seeds_last_frame": int(seeds[-1]),
        "baked": baked["baked"],
        "inside_body": {k: {"max_per_frame": int(v.max()), "frames_with_any": int((v > 0).sum()),
                            "last_frame": int(v[-1])} for k, v in inside.items()},
        "jitter_m": {"simulation": round(measure.jitter(cloth), 7)},
        "roughness_m": {"simulation": round(float(np.mean([measure.roughness(edges, boundary, p) for p in cloth])), 7)},
        "mean_move_m": {},
        "ms_per_frame": {},
        "addon_inside_after_max": {},
    }
    for key, *_ in PASSES:
        rec = runs[key]
        fig["jitter_m"][key] = round(measure.jitter(rec["positions"]), 7)
        fig["roughness_m"][key] = round(float(np.mean([measure.roughness(edges, boundary, p) for p in rec["positions"]])), 7)
        fig["mean_move_m"][key] = round(float(np.linalg.norm(rec["positions"] - cloth, axis=2).mean()), 6)
        fig["ms_per_frame"][key] = stage_ms(rec)
        fig["addon_inside_after_max"][key] = max(int(s["layers"][0].get("inside_after", 0)) for s in rec["stats"])
    return fig


def make_pictures(args, scene, stack, body, runs, cloth, bodies, inside, figures):
    output = stack.output
    output.hide_render = True
    stage = pictures.Stage(scene, output.data, list(body.all_objects), args.panel)
    n = sheet_frame(args.frames, inside["no_collision"])
    f_sheet = scene.frame_start + n
    heat = pictures.heat_colours(runs["collision"]["w_f"][n])

    def marks(p, parts):
        return p[measure.inside_body(p, parts)]

    panels = [
        ("Simulated cloth (Blender's solver)", cloth[n], None, inside["simulation"][n]),
        ("Fold weights w_f: red = big folds (kept)", cloth[n], heat, None),
        ("Small folds smoothed, NO collision", runs["no_collision"]["positions"][n], None, inside["no_collision"][n]),
        ("Small folds smoothed + collision", runs["collision"]["positions"][n], None, inside["collision"][n]),
        ("Big folds reduced (+ collision)", runs["big_folds"]["positions"][n], None, inside["big_folds"][n]),
    ]
    cells, texts = [], []
    progress = Progress("pictures: sheet", len(panels))
    for k, (title, p, colours, count) in enumerate(panels, start=1):
        img = stage.render(args.out / f"panel_{k}.png", f_sheet, p, colours,
                           marks(p, bodies[n]) if count is not None else None)
        if colours is not None:
            pictures.colour_bar(img)
        cells.append(img)
        texts.append((title, None if count is None else f"{count} vertices inside the body (red)"))
        progress(k)
    cells.append(np.ones_like(cells[0]))
    sheet, spots = pictures.grid(cells, 3)
    labels = []
    bx, by = spots[1]
    h = cells[1].shape[0]
    labels += [(bx + 8, by + pictures.LABEL_HEIGHT + h - 52, "w_f = 0", 13, (0.1, 0.1, 0.1)),
               (bx + 8 + pictures.BAR[0] - 14, by + pictures.LABEL_HEIGHT + h - 52, "1", 13, (0.1, 0.1, 0.1))]
    for (x, y), (title, sub) in zip(spots, texts):
        labels.append((x + 6, y + 6, title, 17, (0.05, 0.05, 0.05)))
        if sub is not None:
            labels.append((x + 8, y + pictures.LABEL_HEIGHT + 8, sub, 15, pictures.INSIDE_COLOUR))
    x, y = spots[-1]
    labels.append((x + 6, y + 6, "FoldSmooth demo: the figures", 17, (0.05, 0.05, 0.05)))
    labels.append((x + 10, y + pictures.LABEL_HEIGHT + 10, figures_text(figures, f_sheet), 14, (0.1, 0.1, 0.1)))
    pictures.write_labelled(sheet, args.out / "sheet.png", labels)
    for k in range(1, len(panels) + 1):
        (args.out / f"panel_{k}.png").unlink()
    timeline(args, scene, stage, runs, cloth)


def sheet_frame(frames, inside_without_collision) -> int:
    """The sheet shows the moving frame where smoothing without collision left the most
    vertices inside the body (the last frame if none): what collision resolution is for."""
    settle = demo_scene.settle_frames(frames)
    counts = np.asarray(inside_without_collision[settle:])
    return settle + int(len(counts) - 1 - np.argmax(counts[::-1]))


def timeline(args, scene, stage, runs, cloth):
    """Before (the simulation) and after (small folds smoothed with collision) per frame: the
    strip's frames side by side, and every frame in the MP4."""
    scene.render.resolution_x, scene.render.resolution_y = args.strip_size
    settle = demo_scene.settle_frames(args.frames)
    strip_idx = np.unique(np.linspace(settle, args.frames - 1, args.strip_frames).round().astype(int))
    video = not args.no_video and bpy.app.build_options.codec_ffmpeg
    todo = range(args.frames) if video else strip_idx
    tmp = args.out / "frames"
    tmp.mkdir(exist_ok=True)
    before, after = {}, {}
    progress = Progress("pictures: timeline" + (" + video" if video else ""), len(todo))
    for k, i in enumerate(todo, start=1):
        f = scene.frame_start + int(i)
        before[i] = stage.render(tmp / f"before_{f:04d}.png", f, cloth[i])
        after[i] = stage.render(tmp / f"after_{f:04d}.png", f, runs["collision"]["positions"][i])
        progress(k)
    cells = [before[i] for i in strip_idx] + [after[i] for i in strip_idx]
    sheet, spots = pictures.grid(cells, len(strip_idx), label_height=26)
    labels = [(x + 6, y + 5, f"frame {scene.frame_start + int(i)}: " + ("simulated" if r == 0 else "FoldSmooth"),
               14, (0.05, 0.05, 0.05)) for r, row in enumerate((strip_idx, strip_idx))
              for (x, y), i in zip(spots[r * len(strip_idx):], row)]
    pictures.write_labelled(sheet, args.out / "strip.png", labels)
    if video:
        paths = []
        for i in range(args.frames):
            pair, spots = pictures.grid([before[i], after[i]], 2, label_height=26)
            path = tmp / f"pair_{i:04d}.png"
            f = scene.frame_start + i
            pictures.write_labelled(pair, path, [(spots[0][0] + 6, 5, f"simulated, frame {f}", 14, (0, 0, 0)),
                                                 (spots[1][0] + 6, 5, "FoldSmooth (small folds + collision)", 14,
                                                  (0, 0, 0))])
            paths.append(path)
        h, w = pair.shape[:2]
        pictures.encode_mp4(paths, args.out / "before_after.mp4", (w - w % 2, h - h % 2))
    shutil.rmtree(tmp)


def figures_text(fig, frame) -> str:
    ms = fig["ms_per_frame"]["collision"]
    ins = fig["inside_body"]
    lines = [
        f"skirt: {fig['cloth_vertices']} vertices, {fig['frames']} frames",
        f"body: {fig['body_triangles']} triangles (5 parts)",
        f"sheet: frame {frame}",
        f"fold seeds per frame: {fig['fold_seeds_mean']:.0f} (mean)",
        "",
        "vertices inside the body (winding number),",
        "most in one frame:",
        f"  simulation          {ins['simulation']['max_per_frame']}",
        f"  smoothed, no coll.  {ins['no_collision']['max_per_frame']}",
        f"  smoothed + coll.    {ins['collision']['max_per_frame']}",
        f"  big folds + coll.   {ins['big_folds']['max_per_frame']}",
        "",
        f"roughness (mean |Laplacian|, mm): {1e3 * fig['roughness_m']['simulation']:.2f}"
        f" -> {1e3 * fig['roughness_m']['collision']:.2f}",
        f"jitter (mm/frame^2): {1e3 * fig['jitter_m']['simulation']:.3f} -> {1e3 * fig['jitter_m']['collision']:.3f}",
        "",
        "ms per frame (small folds + collision):",
        f"  detection {ms['detection_ms']:.1f}  weights {ms['weights_ms']:.1f}",
        f"  smoothing {ms['smoothing_ms']:.1f}  collision {ms['collision_ms']:.1f}",
        f"  add-on total {ms['total_ms']:.1f}  frame change {ms['frame_change_ms']:.1f}",
    ]
    return "\n".join(lines)


def print_summary(fig):
    print("demo: figures (also in figures.json)")
    print(f"  cloth: {fig['cloth_vertices']} vertices, {fig['frames']} frames ({fig['settle_frames']} settling); "
          f"body: {fig['body_triangles']} triangles; simulation {fig['simulation_s']} s")
    print(f"  fold seeds per frame: mean {fig['fold_seeds_mean']}, last frame {fig['fold_seeds_last_frame']}")
    print("  vertices inside the body (demo's own winding-number test; most in one frame / frames with any):")
    for k, v in fig["inside_body"].items():
        print(f"    {k:<14} {v['max_per_frame']:>6} / {v['frames_with_any']}")
    print(f"  {'':<14} {'jitter m/f²':>12} {'roughness m':>12} {'mean move m':>12}")
    for k in fig["jitter_m"]:
        print(f"  {k:<14} {fig['jitter_m'][k]:>12.7f} {fig['roughness_m'][k]:>12.7f} "
              f"{fig['mean_move_m'].get(k, 0.0):>12.6f}")
    print("  ms per frame (mean): " + " ".join(f"{k[:-3]:>10}" for k in STAGES + IO + ("frame_change_ms",)))
    for k, ms in fig["ms_per_frame"].items():
        print(f"    {k:<16}   " + " ".join(f"{ms[s]:>10.2f}" for s in STAGES + IO + ("frame_change_ms",)))
    print(f"  baked: {fig['baked']}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
