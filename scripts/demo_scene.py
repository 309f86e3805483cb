"""The demo's scene, plain bpy: a skirt simulated by Blender's cloth solver on a character made
of primitives (waist, pelvis, torso, head, legs), which sways and twists so the skirt swings into big
folds, wrinkles where it gathers and touches the hips and legs.

``build(segments, frames)`` makes the scene (not yet simulated); ``simulate(scene, cloth, ...)``
plays it in frame order and bakes the cloth cache, so later passes read the same cloth.
"""

from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix



def capsule(radius, length, segments, rings):
    """Closed capsule along +z from 0 to ``length`` (hemispherical caps beyond both ends)."""
    theta = 2 * np.pi * np.arange(segments) / segments
    lats = np.linspace(-np.pi / 2, 0, rings + 1)[1:]
    verts = [(0.0, 0.0, -radius)]
    for z0, phis in ((0.0, lats), (length, -lats[::-1])):
        for phi in phis:
            r, z = radius * np.cos(phi), z0 + radius * np.sin(phi)
            verts += [(r * np.cos(t), r * np.sin(t), z) for t in theta]
    verts.append((0.0, 0.0, length + radius))
    last, n_rings, faces = len(verts) - 1, 2 * rings, []
    for k in range(segments):
        k1 = (k + 1) % segments
        faces.append((0, 1 + k1, 1 + k))
        for r in range(n_rings - 1):
            a, b = 1 + r * segments, 1 + (r + 1) * segments
            faces.append((a + k, a + k1, b + k1, b + k))
        a = 1 + (n_rings - 1) * segments
        faces.append((a + k, a + k1, last))
    return verts, faces


def flared_tube(r_top, r_bottom, z_top, z_bottom, segments, rows):
    """An open tube hanging from ``z_top`` (row 0, the waist) down to ``z_bottom`` (the hem)."""
    theta = 2 * np.pi * np.arange(segments) / segments
    verts = []
    for i in range(rows):
        s = i / (rows - 1)
        r, z = r_top + (r_bottom - r_top) * s, z_top + (z_bottom - z_top) * s
        verts += [(r * np.cos(t), r * np.sin(t), z) for t in theta]
    faces = []
    for i in range(rows - 1):
        a, b = i * segments, (i + 1) * segments
        faces += [(a + k, b + k, b + (k + 1) % segments, a + (k + 1) % segments) for k in range(segments)]
    return verts, faces


def _mesh_object(name, verts, faces, collection, parent=None, matrix=None):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in verts], [], faces)
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), bool))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    obj.parent = parent
    if matrix is not None:
        obj.matrix_parent_inverse = Matrix.Identity(4)
        obj.matrix_basis = matrix
    return obj


def _collider(obj):
    obj.modifiers.new("Collision", "COLLISION").settings.thickness_outer = 0.0015


def settle_frames(frames: int) -> int:
    """Frames the skirt falls and settles before the body starts to move."""
    return max(3, min(10, frames // 4))


def build(segments: int = 64, frames: int = 40):
    """The empty scene with the character (collection "Body", moving) and the skirt ("Skirt",
    cloth, its waist ring pinned to the hips). ``segments``: vertices around the skirt."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    body = bpy.data.collections.new("Body")
    scene.collection.children.link(body)
    hips = _mesh_object("Hips", *capsule(0.13, 0.30, 48, 10), body)  # the waist: z 0.57 .. 1.13
    hips.location = (0.0, 0.0, 0.7)
    hips.rotation_mode = "XYZ"
    parts = [hips]  # the pelvis, across: wider than the waist, the skirt drapes over it
    parts.append(_mesh_object("Pelvis", *capsule(0.135, 0.15, 40, 10), body, hips,
                              Matrix.Translation((-0.075, 0, 0.06)) @ Matrix.Rotation(math.pi / 2, 4, "Y")))
    parts.append(_mesh_object("Torso", *capsule(0.13, 0.30, 40, 8), body, hips, Matrix.Translation((0, 0, 0.42))))
    parts.append(_mesh_object("Head", *capsule(0.10, 0.04, 32, 8), body, hips, Matrix.Translation((0, 0, 1.0))))
    for side in (-1, 1):
        leg = Matrix.Translation((0.075 * side, 0.0, -0.72)) @ Matrix.Rotation(0.06 * side, 4, "Y")
        parts.append(_mesh_object(f"Leg.{'LR'[side > 0]}", *capsule(0.062, 0.62, 32, 6), body, hips, leg))
    for part in parts:
        _collider(part)

    rows = max(8, round(segments * 0.8))
    verts, faces = flared_tube(0.134, 0.36, 0.31, -0.36, segments, rows)  # in the hips' space
    skirt = _mesh_object("Skirt", verts, faces, scene.collection, hips, Matrix.Identity(4))
    pin = skirt.vertex_groups.new(name="Waist")
    pin.add(list(range(segments)), 1.0, "REPLACE")
    cloth = skirt.modifiers.new("Cloth", "CLOTH")
    cloth.settings.quality = 5
    cloth.settings.mass = 0.15
    cloth.settings.bending_stiffness = 0.01
    cloth.settings.vertex_group_mass = "Waist"
    cloth.collision_settings.distance_min = 0.0015
    cloth.collision_settings.use_self_collision = False
    cloth.point_cache.frame_start, cloth.point_cache.frame_end = 1, frames

    settle = settle_frames(frames)
    for f in range(1, frames + 1):  # sway and twist after the settling frames
        t = max(0.0, f - settle) / 24.0
        ramp = min(1.0, max(0.0, f - settle) / 6.0)
        hips.location = (0.06 * ramp * math.sin(2 * math.pi * t), 0.0, 0.7)
        hips.rotation_euler = (0.0, 0.08 * ramp * math.sin(2 * math.pi * t), 0.6 * ramp * math.sin(2 * math.pi * t))
        hips.keyframe_insert("location", frame=f)
        hips.keyframe_insert("rotation_euler", frame=f)
    return scene, skirt, body


def simulate(scene, cloth, progress=None):
    """Play the frames in order (the solver fills the cache) and bake the cache in memory."""
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        if progress is not None:
            progress(f - scene.frame_start + 1)
    cache = cloth.modifiers["Cloth"].point_cache
    with bpy.context.temp_override(scene=scene, point_cache=cache):
        bpy.ops.ptcache.bake_from_cache()
    if not cache.is_baked:
        raise RuntimeError("the cloth cache did not bake")
