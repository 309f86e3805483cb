"""The benchmark's and tests' drape: Blender's cloth solver drops a sheet on a sphere and a box.

Used by ``scripts/bench_pipeline.py`` (its simulated-cloth input) and ``tests/test_presets_cloth.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from foldsmooth_addon.core.topology import topology_for  # noqa: E402
from foldsmooth_addon.mesh_io import read_polygons, read_positions  # noqa: E402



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

