"""The built-in demo: a real cloth simulation on a body, processed by FoldSmooth.

    .venv/bin/python scripts/demo.py [--out out/demo] [--frames 40] [--res 64] [--preset smooth-small-folds]
                                     [--thickness 0.5] [--collide-every 1]

Blender's own cloth solver drapes a sheet over a sphere and a box; every frame of the cached
simulation then goes through one FoldSmooth layer (the chosen preset, with collision against
both bodies), in frame order so the temporal state is used as in playback. It writes
before/after renders (Workbench) and the fold-weight map of the last frame to ``--out``, and
prints the figures (fold seeds, smoothed vertices, roughness, penetration, milliseconds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from foldsmooth_addon.body_query import bodies_from  # noqa: E402
from foldsmooth_addon.core.collision import CollisionSettings  # noqa: E402
from foldsmooth_addon.core.pipeline import run_layer  # noqa: E402
from foldsmooth_addon.core.presets import PRESETS, preset_layer  # noqa: E402
from foldsmooth_addon.core.topology import topology_for  # noqa: E402
from foldsmooth_addon.mesh_io import read_polygons, read_positions, write_positions  # noqa: E402


def build_scene(res: int, frames: int):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.45, location=(-0.25, 0, 0.45), segments=48, ring_count=24)
    sphere = bpy.context.object
    sphere.name = "Body_Sphere"
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(0.45, 0.1, 0.25), rotation=(0, 0, 0.5))
    box = bpy.context.object
    box.name = "Body_Box"
    bpy.ops.mesh.primitive_plane_add(size=0.1, location=(0, 0, -0.005))
    floor = bpy.context.object
    floor.name = "Floor"
    floor.scale = (40, 40, 1)
    bodies = bpy.data.collections.new("Bodies")
    scene.collection.children.link(bodies)
    for body in (sphere, box):
        scene.collection.objects.unlink(body)
        bodies.objects.link(body)
    for obj in (sphere, box, floor):
        obj.modifiers.new("Collision", "COLLISION").settings.thickness_outer = 0.01
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=res, y_subdivisions=res, size=1.8, location=(0, 0, 1.1))
    cloth = bpy.context.object
    cloth.name = "Cloth"
    bpy.ops.object.shade_smooth()
    mod = cloth.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 6
    mod.settings.mass = 0.3
    mod.settings.bending_stiffness = 0.05
    mod.collision_settings.distance_min = 0.01
    mod.collision_settings.use_self_collision = False
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames
    return scene, cloth, bodies


def evaluated_world(obj, depsgraph):
    co = read_positions(obj.evaluated_get(depsgraph).data)
    m = np.array(obj.matrix_world, dtype=np.float64)
    return (co @ m[:3, :3].T + m[:3, 3]).astype(np.float32)


def topology_of(mesh):
    return topology_for(*read_polygons(mesh))


def roughness(topo, p):
    """Mean |uniform Laplacian| over interior vertices: how crumpled the surface is."""
    lap = np.stack([topo.neighbour_mean(p[:, c]) for c in range(3)], axis=1) - p
    return float(np.linalg.norm(lap[~topo.boundary], axis=1).mean())


def output_object(name, source, positions, weights=None):
    mesh = source.data.copy()
    mesh.name = name
    write_positions(mesh, positions)
    if weights is not None:
        color = mesh.color_attributes.new("fold_weight", "FLOAT_COLOR", "POINT")
        rgba = np.stack([weights, 0.25 + 0 * weights, 1 - weights, np.ones_like(weights)], axis=1)
        color.data.foreach_set("color", rgba.astype(np.float32).ravel())
    mesh.update()
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), bool))
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def render(scene, path: Path, show, colour_by_attribute=False):
    for obj in scene.objects:
        if obj.type == "MESH":
            obj.hide_render = obj.name not in show
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "VERTEX" if colour_by_attribute else "OBJECT"
    shading.show_cavity = True
    scene.render.resolution_x, scene.render.resolution_y = 960, 640
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def side_by_side(paths, out: Path):
    """One picture of the renders next to each other (Blender's image API, no extra package)."""
    images = [bpy.data.images.load(str(p)) for p in paths]
    w, h = images[0].size
    rows = []
    for img in images:
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
        rows.append(px.reshape(h, w, 4))
    joined = np.concatenate(rows, axis=1)
    result = bpy.data.images.new("FoldSmooth_compare", w * len(images), h, alpha=True)
    result.pixels.foreach_set(joined.ravel())
    result.filepath_raw = str(out)
    result.file_format = "PNG"
    result.save()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "demo")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--res", type=int, default=64, help="cloth grid subdivisions per side")
    ap.add_argument("--preset", default="smooth-small-folds", choices=sorted(PRESETS))
    ap.add_argument("--thickness", type=float, default=0.5,
                    help="collision thickness in cloth edge lengths: under about half an edge, a cloth edge "
                         "between vertices pushed to two faces of a sharp body edge cuts through it")
    ap.add_argument("--collide-every", type=int, default=1, help="run the collision step every n-th smoothing iteration")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    scene, cloth, body_collection = build_scene(args.res, args.frames)
    topo = topology_of(cloth.data)
    frames = []
    for f in range(1, args.frames + 1):
        scene.frame_set(f)
        frames.append(evaluated_world(cloth, bpy.context.evaluated_depsgraph_get()))
    sim_s = time.perf_counter() - t0
    print(f"demo: simulated {args.frames} frames of a {topo.n_verts}-vertex cloth in {sim_s:.1f} s")

    edge = topo.mean_edge_length(frames[0])
    layer = replace(preset_layer(args.preset, edge), collision=CollisionSettings(thickness=args.thickness * edge,
                                                                                      every=args.collide_every))
    state, results, ms = None, [], []
    for f, positions in enumerate(frames, start=1):
        scene.frame_set(f)
        bodies = bodies_from(body_collection, bpy.context.evaluated_depsgraph_get())
        t = time.perf_counter()
        res = run_layer(topo, positions, layer, state=state, frame=f, bodies=bodies)
        ms.append((time.perf_counter() - t) * 1e3)
        state = res.state
        results.append(res)
    last, before = results[-1], frames[-1]
    col = last.stats.get("collision", {})
    figures = {
        "preset": args.preset,
        "cloth_vertices": topo.n_verts,
        "frames": args.frames,
        "simulation_s": round(sim_s, 2),
        "mean_edge_length_m": round(edge, 4),
        "foldsmooth_ms_per_frame_median": round(float(np.median(ms)), 2),
        "last_frame_seeds": last.stats["seeds"],
        "last_frame_smoothed_vertices": last.stats["smoothed"],
        "roughness_before": round(roughness(topo, before), 6),
        "roughness_after": round(roughness(topo, last.positions), 6),
        "max_move_m": round(float(np.linalg.norm(last.positions - before, axis=1).max()), 4),
        "collision_pushed_last_frame": col.get("pushed"),
        "collision_pushed_all_frames": int(sum(r.stats.get("collision", {}).get("pushed", 0) for r in results)),
        "max_penetration_before_m": round(max(r.stats.get("collision", {}).get("max_depth_before", 0.0) for r in results), 5),
        "collision_final_pushed_all_frames": int(sum(r.stats.get("collision", {}).get("final_pushed", 0) for r in results)),
        "collision_inside_after_max": max(r.stats.get("collision", {}).get("inside_after", 0) for r in results),
        "max_penetration_after_m": round(max(r.stats.get("collision", {}).get("max_depth_after", 0.0) for r in results), 5),
    }
    scene.frame_set(args.frames)
    after_obj = output_object("Cloth_FoldSmooth", cloth, last.positions)
    weight_obj = output_object("Cloth_FoldWeight", cloth, last.positions, last.w_f)
    cloth.hide_render = False
    bpy.ops.object.camera_add(location=(2.0, -2.3, 1.8))
    scene.camera = bpy.context.object
    target = bpy.data.objects.new("CameraTarget", None)
    target.location = (0.05, 0.0, 0.3)
    scene.collection.objects.link(target)
    aim = scene.camera.constraints.new("TRACK_TO")
    aim.target, aim.track_axis, aim.up_axis = target, "TRACK_NEGATIVE_Z", "UP_Y"
    keep = {"Body_Sphere", "Body_Box", "Floor"}
    render(scene, args.out / "before.png", keep | {"Cloth"})
    render(scene, args.out / "after.png", keep | {after_obj.name})
    render(scene, args.out / "fold_weight.png", keep | {weight_obj.name}, colour_by_attribute=True)
    side_by_side([args.out / "before.png", args.out / "after.png"], args.out / "before_after.png")
    (args.out / "figures.json").write_text(json.dumps(figures, indent=2))
    width = max(len(k) for k in figures)
    for k, v in figures.items():
        print(f"  {k:<{width}}  {v}")
    print(f"demo: before/after renders and fold weights in {args.out}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
