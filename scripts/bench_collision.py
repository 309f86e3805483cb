"""Cost of the collision stage per frame, beside Blender's Shrinkwrap modifier (Outside mode).

    .venv/bin/python scripts/bench_collision.py [--cloth 100k] [--tris 20k] [--repeats 5] [--every 1] [--quick] [--floor]
    .venv/bin/python scripts/bench_collision.py --overlap [preset ...] [--deforming] [--two-bodies] [--open-arm]
    .venv/bin/python scripts/bench_collision.py --rigid-parts

(``--overlap``: the sleeve in an armpit instead, see ``bench_overlap``; with ``--two-bodies`` the
sheet on a ball and a bar through it, ``scenes.two_bodies_sheet``; ``--rigid-parts``: the demo's
character, its bodies built per frame, see ``bench_rigid_parts``.)

Scene: a closed, deforming UV-sphere body of about ``body_tris`` triangles and a cloth sheet of about
``cloth_verts`` vertices draped over it, 1.5 cm off the surface (Blender cloth's default
collision distance) with 2 cm folds whose troughs dip into it; the sheet is larger than the body, so part of it lies in the body's box and
part hangs outside. One frame of a collision layer is: build the body (evaluated mesh, world
space, pseudo-normals, grid, BVH), then a 10-iteration Laplacian smoothing (which sinks the cap
into the body) with the resolver on every iteration, then the final pass. The folds travel from
frame to frame; every frame is resolved twice, from scratch and with the previous frame's
answers (``CollisionMemory``, as in playback). Reported: body build,
inside tests (queries included), offset smoothing, final pass, the resolver's classification of
its output (``CollisionStats.inside_after``), total (build + resolver; the smoothing itself is not
counted), points sent to the BVH; every figure is the median over the timed frames of that row's
own mode (the warm-up frame excluded). "inside after" comes from an independent test written
here: the body is convex, so a point is inside exactly when it lies behind every face plane.

Comparison: Blender's Shrinkwrap (Nearest Surface Point, wrap mode 'OUTSIDE': moves only the
vertices inside the target to its surface + offset) on the smoothed cloth, timed through a
depsgraph update minus the same update without it; both cases re-evaluate the body too, as an
animated body does every frame. Shrinkwrap does one push, without offset smoothing, blending or
a final guarantee, on all cores; FoldSmooth runs the push every iteration.

``--floor``: the body is a ground plane instead (two triangles, normals up: an open body, whose
slab ``open_depth`` deep under it counts as inside), the sheet lying flat on it with the same gap
and folds; "inside after (convex test)" is then the independent count of points under the plane,
within the slab and over the plane's square.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_common as bc  # noqa: E402

SMOOTH_ITERATIONS = 10
THICKNESS = 0.005
BODY_RADIUS = 0.5
#: The sheet lies this far off the body (Blender cloth's default collision distance), with folds
#: of this amplitude: the fold troughs dip up to 5 mm into the body.
CLOTH_GAP = 0.015
FOLD_AMPLITUDE = 0.02
#: Phase step of the folds per frame: their crests travel, moving the cloth up to 5 mm a frame.
PHASE_STEP = 0.25


def uv_sphere(n_tris: int, radius: float = BODY_RADIUS):
    """Closed UV sphere with about ``n_tris`` triangles: (verts (N, 3), tris (T, 3))."""
    seg = max(4, int(round(np.sqrt(n_tris / 2.0))))
    rings = seg + 1  # latitude lines including the poles -> 2 seg (rings - 2) + 2 seg = 2 seg^2
    theta = np.linspace(0, np.pi, rings)[1:-1]
    phi = np.arange(seg) * 2 * np.pi / seg
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    verts = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius
    nr = rings - 2
    idx = 1 + np.arange(nr * seg).reshape(nr, seg)
    nxt = np.roll(idx, -1, axis=1)
    top = np.stack([np.zeros(seg, int), idx[0], nxt[0]], axis=1)
    bottom = np.stack([np.full(seg, len(verts) - 1), nxt[-1], idx[-1]], axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    quads = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3), np.stack([a, c, b], -1).reshape(-1, 3)])
    return verts.astype(np.float64), np.concatenate([top, quads, bottom]).astype(np.int64)


def convex_inside(points, verts, tris, chunk: int = 512):
    """Independent inside test for a convex closed mesh: (inside count, max depth). A point is
    inside when it lies behind every face plane by more than 1e-7 (float rounding); its depth
    is its distance to the nearest plane. Checks the convexity first (ValueError if not)."""
    v = np.asarray(verts, dtype=np.float64)
    a, b, c = (v[tris[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = np.einsum("ij,ij->i", n, a)
    if np.einsum("ij,ij->i", n, a - v.mean(axis=0)).min() <= 0:
        raise ValueError("convex_inside: faces must point away from the centre")
    for s in range(0, len(v), chunk):
        if (v[s:s + chunk] @ n.T - d).max() > 1e-7:  # coplanar triangles of a quad, rounded to float32
            raise ValueError("convex_inside: the mesh is not convex")
    p = np.asarray(points, dtype=np.float64)
    p = p[np.all((p >= v.min(axis=0)) & (p <= v.max(axis=0)), axis=1)]
    count, depth = 0, 0.0
    for s in range(0, len(p), chunk):
        far = (p[s:s + chunk] @ n.T - d).max(axis=1)  # signed distance to the farthest-out plane
        inside = far < -1e-7
        count += int(inside.sum())
        depth = max(depth, float(-far[inside].min(initial=0.0)) if inside.any() else 0.0)
    return count, depth


def draped_sheet(n_verts: int, radius: float = BODY_RADIUS, seed: int = 0, gap: float = None, folds: float = None,
                 phase: float = 0.0, flat: bool = False):
    """A square sheet over the sphere (``flat``: on the plane z = 0): (positions (V, 3) float32,
    loop_start, corner_verts); ``phase`` shifts the folds along the sheet (the cloth moving from
    frame to frame)."""
    side = bc.grid_side(n_verts)
    half = 1.2 * radius
    u = np.linspace(-half, half, side)
    x, y = np.meshgrid(u, u, indexing="xy")
    r = np.hypot(x, y)
    r0 = 0.9 * radius
    cap = np.sqrt(np.maximum(radius ** 2 - np.minimum(r, r0) ** 2, 0.0))
    slope = r0 / np.sqrt(radius ** 2 - r0 ** 2)
    z = np.zeros_like(r) if flat else np.where(r <= r0, cap, cap - slope * (r - r0))
    rng = np.random.default_rng(seed)
    spacing = 2 * half / (side - 1)
    gap = CLOTH_GAP if gap is None else gap
    amplitude = FOLD_AMPLITUDE if folds is None else folds
    z = z + gap + amplitude * np.sin(60 * x + 3 * np.sin(9 * y) + phase) * np.cos(47 * y)
    z = z + 0.2 * spacing * rng.standard_normal(z.shape)
    pos = np.stack([x, y, np.maximum(z, -1.2 * radius)], axis=-1).reshape(-1, 3).astype(np.float32)
    q = (np.arange(side - 1)[:, None] * side + np.arange(side - 1)[None, :]).ravel()
    corner_verts = np.stack([q, q + 1, q + side + 1, q + side], axis=1).ravel().astype(np.int32)
    return pos, (np.arange(q.size) * 4).astype(np.int32), corner_verts


def floor_plane(half: float = 1.5 * BODY_RADIUS):
    """A square ground plane at z = 0, normals up: (verts (4, 3), tris (2, 3))."""
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def floor_inside(points, half: float, open_depth: float):
    """Independent inside test for ``floor_plane``: (count, max depth) of the points under it,
    within ``open_depth``, over its square."""
    p = np.asarray(points, dtype=np.float64)
    ins = (p[:, 2] < 0) & (p[:, 2] >= -open_depth) & (np.abs(p[:, 0]) < half) & (np.abs(p[:, 1]) < half)
    return int(ins.sum()), float(-p[ins, 2].min(initial=0.0)) if ins.any() else 0.0


def _mesh(name, verts, loop_start, corner_verts):
    import bpy

    corner_verts = np.asarray(corner_verts, np.int32).ravel()
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.loops.add(len(corner_verts))
    mesh.polygons.add(len(loop_start))
    mesh.attributes["position"].data.foreach_set("vector", np.asarray(verts, np.float32).ravel())
    mesh.polygons.foreach_set("loop_start", np.asarray(loop_start, np.int32))
    mesh.attributes[".corner_vert"].data.foreach_set("value", np.asarray(corner_verts, np.int32).ravel())
    mesh.update(calc_edges=True)
    return mesh


def query_costs(body, cloth, sample: int = 20_000) -> dict:
    """Microseconds per point of the body query on cloth vertices near its surface (within the
    resolver's query limit), as the resolver calls it: with that limit and without one; and the
    bare Python loop over the same points."""
    from foldsmooth_addon.core.collision import CollisionSettings
    limit = body.near_limit if body.closed else 2.0 * CollisionSettings().open_depth  # an open body's query limit
    p = cloth[body.in_box(cloth.astype(np.float64), 0.0 if body.closed else limit)].astype(np.float64)
    _, _, dist, _ = body.nearest(p)
    p = p[np.flatnonzero(dist < limit)[:sample]]
    pts = p.tolist()

    def per_point(fn):
        fn()
        t0 = time.perf_counter()
        fn()
        return (time.perf_counter() - t0) / len(p) * 1e6

    return {"query_limited_us": per_point(lambda: body.query.nearest_face(p, limit)),
            "query_unlimited_us": per_point(lambda: body.query.nearest_face(p, np.inf)),
            "python_loop_us": per_point(lambda: [q for q in pts])}


def bench_collision(cloth_verts: int = 100_000, body_tris: int = 20_000, repeats: int = 5,
                    gap: float = CLOTH_GAP, folds: float = FOLD_AMPLITUDE, every: int = 1,
                    thickness: float = THICKNESS, floor: bool = False) -> dict:
    """Median per-frame figures of the collision stage, per mode, and of Shrinkwrap (see module
    docstring).

    ``gap``/``folds``: how far the sheet lies off the body and its fold amplitude; the cost grows
    with the number of cloth vertices within a few millimetres of the surface. ``every``: the
    collision step on every n-th smoothing iteration; ``thickness``: the collision thickness (with
    0 and ``every`` > 1 the iterations after the last evaluation sink pushed cloth again, and the
    final pass has work). ``floor``: a ground plane instead of the sphere (see the module docstring).
    """
    import bpy

    from foldsmooth_addon.body_query import bodies_from
    from foldsmooth_addon.core.collision import CollisionResolver, CollisionSettings
    from foldsmooth_addon.core.smoothing import SmoothSettings, Smoother
    from foldsmooth_addon.core.topology import Topology

    scene = bc.empty_scene()
    bv, bt = floor_plane() if floor else uv_sphere(body_tris)
    body_obj = bpy.data.objects.new("FS_bench_body", _mesh("FS_bench_body", bv, np.arange(len(bt)) * 3, bt))
    scene.collection.objects.link(body_obj)
    pos, loop_start, corner_verts = draped_sheet(cloth_verts, gap=gap, folds=folds, flat=floor)
    topo = Topology.from_polygons(len(pos), loop_start, np.full(len(loop_start), 4), corner_verts)
    smoother = Smoother(topo)
    smooth = SmoothSettings("LAPLACIAN", iterations=SMOOTH_ITERATIONS, lam=0.5)
    settings = CollisionSettings(thickness=thickness, every=every)
    dg = bpy.context.evaluated_depsgraph_get()

    samples = {}
    body_attr = body_obj.data.attributes["position"].data
    memory = []

    def record(key, value):
        samples.setdefault(key, []).append(value)

    def frame(i):
        # a deforming body (it breathes by 0.1 %): its bodies are rebuilt on every frame; the
        # cloth's folds travel (up to 5 mm per frame). Frame -1 is the warm-up: not recorded.
        scaled = (bv * (1.0 + 0.001 * np.sin(i))).astype(np.float32)
        body_attr.foreach_set("vector", scaled.ravel())
        body_obj.data.update()
        dg.update()
        cloth = draped_sheet(cloth_verts, gap=gap, folds=folds, phase=PHASE_STEP * i, flat=floor)[0]
        t0 = time.perf_counter()
        bodies = bodies_from(body_obj, dg)
        build = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        bodies_from(body_obj, dg)  # the same geometry again: what a static body costs per frame
        static = (time.perf_counter() - t0) * 1e3
        if i >= 0:
            record("build_ms", build)
            record("build_static_ms", static)
        # from scratch (a first frame, or a fast body) and in playback (last frame's answers)
        for mode, mem in (("scratch", None), ("playback", memory[-1] if memory else None)):
            resolver = CollisionResolver(topo, bodies, settings, memory=mem)
            out = resolver.final(smoother.smooth(cloth, smooth, on_iteration=resolver.on_iteration))
            st = resolver.stats
            if mode == "playback":
                memory[:] = [resolver.memory()]
            if i < 0:
                continue
            # untimed, independent of the add-on
            inside, depth = (floor_inside(out, scaled[:, 0].max(), settings.open_depth) if floor
                             else convex_inside(out, scaled, bt))
            for key, value in (("inside_ms", st.ms_inside), ("offsets_ms", st.ms_offsets), ("final_ms", st.ms_final),
                               ("check_ms", st.ms_check), ("resolver_ms", st.ms), ("total_ms", build + st.ms),
                               ("queries", st.queries), ("carried", st.carried), ("pushed", st.pushed),
                               ("final_pushed", st.final_pushed), ("in_box", st.in_box_after),
                               ("max_depth_before", st.max_depth_before)):
                record(f"{mode}_{key}", value)
            for key, value in (("inside_after", st.inside_after), ("max_depth_after", st.max_depth_after),
                               ("independent_inside_after", inside), ("independent_max_depth_after", depth)):
                record(f"{mode}_{key}", value)

    bc.time_calls(frame, repeats, warmup=1)
    res = {"cloth_verts": int(topo.n_verts), "body_tris": int(len(bt)), "gap": gap, "folds": folds, "every": every,
           "frames": repeats, "samples_ok": all(len(v) == repeats for v in samples.values())}
    for key, values in samples.items():  # the worst frame for what is left inside, medians otherwise
        res[key] = max(values) if key.endswith("_after") else statistics.median(values)
    res["total_ms"] = res["scratch_total_ms"]
    body = bodies_from(body_obj, dg)[0]
    res.update(query_costs(body, pos))

    # Shrinkwrap on the smoothed cloth (without collision), timed as depsgraph update minus baseline.
    smoothed = smoother.smooth(pos, smooth)
    cloth_obj = bpy.data.objects.new("FS_bench_cloth", _mesh("FS_bench_cloth", smoothed, loop_start, corner_verts))
    scene.collection.objects.link(cloth_obj)
    mod = cloth_obj.modifiers.new("Shrinkwrap", "SHRINKWRAP")
    mod.target = body_obj
    mod.wrap_method = "NEAREST_SURFACEPOINT"
    mod.wrap_mode = "OUTSIDE"
    mod.offset = thickness
    buf = np.empty((topo.n_verts, 3), dtype=np.float32)

    def update(_):
        cloth_obj.data.update()
        body_obj.data.update()
        dg.update()
        bc.read_positions(cloth_obj.evaluated_get(dg).data, buf)

    times = {}
    for rnd in range(2):  # interleave, so that load drifts hit both
        for on in (False, True):
            mod.show_viewport = on
            times.setdefault(on, []).extend(bc.time_calls(update, repeats, warmup=1))
    base = bc.median_ms(times[False])
    shrink = max(bc.median_ms(times[True]) - base, 0.0)
    res["shrinkwrap_ms"] = shrink
    res["shrinkwrap_baseline_ms"] = base
    res["ratio_foldsmooth_to_shrinkwrap"] = res["total_ms"] / shrink if shrink > 0 else float("nan")
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cloth", default="100k", help="cloth vertex count (k/m suffix allowed)")
    ap.add_argument("--tris", default="20k", help="body triangle count")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--gap", type=float, default=CLOTH_GAP, help="sheet distance off the body (m)")
    ap.add_argument("--folds", type=float, default=FOLD_AMPLITUDE, help="fold amplitude (m)")
    ap.add_argument("--every", type=int, default=1, help="collision step on every n-th smoothing iteration")
    ap.add_argument("--thickness", type=float, default=THICKNESS, help="collision thickness (m)")
    ap.add_argument("--quick", action="store_true", help="5k cloth, 2k triangles, 2 repeats")
    ap.add_argument("--floor", action="store_true", help="the sheet on a ground plane (an open body) instead of the sphere")
    args = ap.parse_args(argv)
    cloth, tris, repeats = (5000, 2000, 2) if args.quick else (bc.parse_sizes(args.cloth)[0], bc.parse_sizes(args.tris)[0], args.repeats)
    info = bc.machine_info()
    print(bc.command_line())
    print(f"\n{info['cpu']}, {info['cores']} cores; python {info['python']}, numpy {info['numpy']}, bpy {info['bpy']}; "
          f"medians of {repeats} frames after one warm-up frame; load average {bc.load_average()} at the start\n")
    r = bench_collision(cloth, tris, repeats, gap=args.gap, folds=args.folds, every=args.every,
                        thickness=args.thickness, floor=args.floor)
    rows = []
    for mode, label in (("scratch", "from scratch"), ("playback", "in playback")):
        m = lambda key: r[f"{mode}_{key}"]  # noqa: E731
        rows.append([label, r["cloth_verts"], r["body_tris"], int(m("in_box")), int(m("queries")), int(m("carried")),
                     int(m("pushed")), int(m("final_pushed")), f"{r['build_ms']:.1f}", f"{m('inside_ms'):.1f}",
                     f"{m('offsets_ms'):.1f}", f"{m('final_ms'):.1f}", f"{m('check_ms'):.1f}", f"{m('total_ms'):.1f}",
                     f"{r['shrinkwrap_ms']:.1f}", f"{m('total_ms') / r['shrinkwrap_ms']:.2f}" if r["shrinkwrap_ms"] > 0 else "n/a",
                     int(m("inside_after")), int(m("independent_inside_after"))])
    print(bc.format_table(["frame", "cloth verts", "body tris", "in box", "BVH queries", "carried", "pushed",
                           "final pushed", "build ms", "inside ms", "offsets ms", "final ms", "check ms", "total ms",
                           "Shrinkwrap ms", "ratio", "inside after (resolver)", "inside after (convex test)"], rows))
    print(f"""
- in box: output vertices in the body's box; pushed: distinct vertices pushed (iterations and final pass);
  final pushed: by the final pass alone.
- inside ms: inside tests and BVH queries of the {SMOOTH_ITERATIONS // args.every} evaluations and the final pass; final ms: the
  final pass alone (included in inside ms); check ms: the resolver's exact classification of its output
  (inside after (resolver)); total = build + resolver (check included).
- inside after (convex test): the worst frame, by the independent test ({'under the floor, within open_depth, over its square' if args.floor else 'behind every face plane of the convex body'});
  max depth after {r['scratch_independent_max_depth_after']:.2g} m from scratch, \
{r['playback_independent_max_depth_after']:.2g} m in playback (resolver: {r['scratch_max_depth_after']:.2g}, \
{r['playback_max_depth_after']:.2g}); max depth before {r['scratch_max_depth_before']:.4f} m.
- from scratch: no answers from the previous frame (a first frame, a cut, or a fast body); in playback: the
  previous frame's answers carried over (the body breathes by under 0.5 mm a frame).
- sheet {args.gap * 100:g} cm off the body, folds of {args.folds * 100:g} cm travelling up to \
{PHASE_STEP * args.folds * 1000:.0f} mm a frame; {SMOOTH_ITERATIONS} Laplacian iterations, collision on every \
{'' if args.every == 1 else str(args.every) + '-th '}iteration, thickness {args.thickness * 1000:g} mm; body build for a static body {r['build_static_ms']:.1f} ms.
- body query (BVHTree.find_nearest per point) on cloth vertices near the surface: {r['query_limited_us']:.2f} µs \
with the resolver's distance limit, {r['query_unlimited_us']:.2f} µs without; the bare Python loop \
{r['python_loop_us']:.3f} µs.""")
    print(f"\nload average {bc.load_average()} at the end")
    print(f"\nchecks: every median over {repeats} timed frames, warm-up excluded: {r['samples_ok']}")
    return 0 if r["samples_ok"] else 1


# -- overlapping bodies: a sleeve in an armpit (issue 12) ------------------------------------------

#: How much the bodies breathe in ``--overlap --deforming`` (a scale about each body's centre).
DEFORM_SCALE = 0.003


def bench_overlap(presets=("smooth-small-folds",), deforming=False, scene_name="sleeve", open_arm=False):
    """The sleeve of ``tests/scenes.py`` (Blender's cloth solver, 4.5k vertices, on an arm capsule
    lowering into a torso capsule, 2.9k and 4k triangles; the arm turns as a whole, the torso
    stands): per frame, the bodies' build (as the add-on builds them: the torso, the same every
    frame, is the same body; the arm's is built anew, sharing its edge tables and BVH tree),
    then one layer of each preset with collision (thickness half an edge), from scratch (no
    state) and in playback (the state carried). Medians over the frames that hold cloth inside
    the bodies, in ms (see ``print_overlap`` for what each column holds); the largest move of a
    vertex the input had inside beyond its depth in the union (``scenes.union_depth``) + the
    thickness, in edge lengths; jitter and roughness of the resolved region (ever inside + 2
    rings) over the input's, and the largest pop: the largest second difference of a vertex over
    the input's there, in edge lengths (``scenes.pops``). ``deforming``: each body also breathes, scaled about its centre by
    ``1 + DEFORM_SCALE sin(...)`` (its own phase), so that neither stands still nor moves as a
    whole (both built anew every frame, no answer carried moved with a body); the move and
    quality columns are then measured against the bodies as simulated, 0.3 % from these. Each
    pass starts with no body kept (``body_query.clear_cache``): none answers from an earlier
    pass's cloth. ``scene_name``: the scene of ``tests/scenes.py`` instead (``two_bodies_sheet``: a
    sheet, 4.6k vertices, on a ball and a bar, 2.2k and 1.3k triangles, the bar sliding and turning).
    ``open_arm``: the sleeve's arm without its hand (``scenes.without_hand``: its far cap deleted,
    an open body the add-on closes, ``core.holes``); the move and quality columns as before, against
    the closed capsules (the same where the sleeve is)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from dataclasses import replace
    import scenes
    from foldsmooth_addon.body_query import body_from_arrays, clear_cache
    from foldsmooth_addon.core.collision import CollisionSettings
    from foldsmooth_addon.core.fields import ring_distance
    from foldsmooth_addon.core.pipeline import run_layer
    from foldsmooth_addon.core.presets import preset_layer
    scene = getattr(scenes, scene_name)()
    if open_arm:
        scene = scenes.without_hand(scene)
    th = 0.5 * scene.edge

    def bodies_of(f, like):
        if not deforming:
            return scene.bodies(f)
        like = like or [None] * len(scene.body_arrays[f - 1])
        out = []
        for k, ((name, v, t), lk) in enumerate(zip(scene.body_arrays[f - 1], like)):
            c = v.mean(axis=0)
            out.append(body_from_arrays(c + (v - c) * (1.0 + DEFORM_SCALE * np.sin(0.7 * f + 2.0 * k)), t,
                                        name=name, like=lk))
        return out

    depth = [scenes.union_depth(scene, f, p) for f, p in enumerate(scene.frames, start=1)]
    region = ring_distance(scene.topo, np.any([d > 0 for d in depth], axis=0), 2) >= 0
    j_in = scenes.jitter_per_vertex(scene.frames)[region].mean()
    r_in = np.mean([scenes.roughness(scene.topo, p, region) for p in scene.frames])
    rows = {}
    for preset in presets:
        layer = replace(preset_layer(preset, scene.edge), collision=CollisionSettings(thickness=th))
        for mode in ("from scratch", "in playback"):
            clear_cache()
            state, like, outs, fig, extra = None, None, [], [], 0.0
            for f, p in enumerate(scene.frames, start=1):
                t0 = time.perf_counter()
                bodies = bodies_of(f, like)
                t1 = time.perf_counter()
                res = run_layer(scene.topo, p, layer, state=state if mode == "in playback" else None, frame=f,
                                bodies=bodies)
                t2 = time.perf_counter()
                like, state = bodies, res.state
                c = res.stats["collision"]
                outs.append(res.positions)
                ins = depth[f - 1] > 0
                if ins.any():
                    move = np.linalg.norm(res.positions[ins] - p[ins], axis=1)
                    extra = max(extra, float(((move - depth[f - 1][ins] - th) / scene.edge).max()))
                if c["max_depth_before"] > 0:
                    fig.append(((t1 - t0) * 1e3, c["ms_inside"], c["ms_offsets"], c["ms_final"], c["ms_check"],
                                c["ms"], (t2 - t1) * 1e3 - c["ms"], (t2 - t0) * 1e3,
                                c["pushed"], c["edges_cutting"], c["inside_after"]))
            j = scenes.jitter_per_vertex(outs)[region].mean() / j_in
            r = np.mean([scenes.roughness(scene.topo, o, region) for o in outs]) / r_in
            pop = float(scenes.pops(scene.frames, outs, scene.edge).max())
            med = [statistics.median(col) for col in zip(*fig)]
            rows[preset, mode] = med + [extra, j, r, pop, len(fig)]
    return scene, rows


def print_overlap(presets, deforming=False, scene_name="sleeve", open_arm=False):
    print(bc.command_line())
    scene, rows = bench_overlap(presets, deforming, scene_name, open_arm)
    cloth = "sleeve" if scene_name == "sleeve" else "sheet"
    print(f"\noverlapping bodies: {cloth} {scene.topo.n_verts} vertices, bodies "
          + ", ".join(f"{n} {len(t)} tris" for n, _, t in scene.body_arrays[0])
          + (f", both breathing by {DEFORM_SCALE:.1%}" if deforming else ""))
    print("| preset | mode | body build ms | inside ms | offsets ms | final ms | check ms | collision ms | rest ms "
          "| frame ms | pushed | edges cutting | inside after | move beyond depth + thickness (edges) | region jitter × "
          "| region roughness × | largest pop (edges) | frames |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (preset, mode), r in rows.items():
        print(f"| {preset} | {mode} | " + " | ".join(f"{v:.1f}" for v in r[:8]) + f" | {r[8]:.0f} | "
              f"{r[9]:.0f} | {r[10]:.0f} | {r[11]:.2f} | {r[12]:.2f} | {r[13]:.2f} | {r[14]:.2f} | {r[15]} |")
    print("\nframe = body build + run_layer; collision = the resolver's whole time (inside tests of the iterations and\n"
          "the final pass, offsets, the final pass's lifts, check); inside includes the final pass's inside tests;\n"
          "final = the final pass without check; check = the exact classification of the output (inside after);\n"
          "rest = run_layer without the resolver (detection, weights, smoothing); each column its own median;\n"
          "largest pop = the largest |x(t+1) - 2 x(t) + x(t-1)| of a vertex beyond the input's there (a mean hides it).")
    print(f"load average {bc.load_average()} at the end")


# -- a character of rigid parts: the body build per frame --------------------------------------

def bench_rigid_parts(frames: int = 40) -> dict:
    """The demo's character (``demo_scene.build``: six capsules parented to the hips, 7360
    triangles, swaying and twisting after the settling frames: every part moves as a whole), its
    bodies built as the add-on builds them each frame (``body_query.bodies_from`` on the
    collection, in playback order), beside Blender's ``BVHTree.FromObject`` of every part on the
    same frame (what a tree per part per frame costs Blender alone). Medians over the moving
    frames in ms, and how many bodies kept last frame's tree."""
    import bpy
    from mathutils.bvhtree import BVHTree
    import demo_scene
    from foldsmooth_addon import body_query
    scene, skirt, body = demo_scene.build(64, frames)
    body_query.clear_cache()
    ours, native, kept, last = [], [], [], None
    for f in range(1, frames + 1):
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        t0 = time.perf_counter()
        bodies = body_query.bodies_from(body, dg, exclude=(skirt,))
        t1 = time.perf_counter()
        for part in body.all_objects:
            BVHTree.FromObject(part, dg)
        t2 = time.perf_counter()
        if f > demo_scene.settle_frames(frames) + 1:
            ours.append((t1 - t0) * 1e3)
            native.append((t2 - t1) * 1e3)
            kept.append(sum(b.query.tree is a.query.tree for b, a in zip(bodies, last)))
        last = bodies
    return {"bodies": len(last), "triangles": sum(b.n_tris for b in last), "frames": len(ours),
            "ms": statistics.median(ours), "native_ms": statistics.median(native),
            "kept": statistics.median(kept)}


def print_rigid_parts():
    print(bc.command_line())
    r = bench_rigid_parts()
    print(f"\nthe demo's character, {r['bodies']} rigid parts, {r['triangles']} triangles, {r['frames']} moving frames "
          f"(medians): body build {r['ms']:.1f} ms a frame, BVHTree.FromObject of every part {r['native_ms']:.1f} ms, "
          f"ratio {r['ms'] / r['native_ms']:.2f}; trees kept from the last frame {r['kept']:.0f} of {r['bodies']}")
    print(f"load average {bc.load_average()} at the end")


if __name__ == "__main__":
    if "--rigid-parts" in sys.argv:
        print_rigid_parts()
    elif "--overlap" in sys.argv:
        args = [a for a in sys.argv[sys.argv.index("--overlap") + 1:] if a not in ("--deforming", "--two-bodies", "--open-arm")]
        print_overlap(args or ["smooth-small-folds", "smooth-big-folds"], "--deforming" in sys.argv,
                      "two_bodies_sheet" if "--two-bodies" in sys.argv else "sleeve", "--open-arm" in sys.argv)
    else:
        sys.exit(main())
