"""A small cloth simulation scene built with Blender's own solver, for the tests: plain bpy, no
pytest, so the real ``blender`` binary (Debian's 3.4) can build it too."""

FRAMES = (1, 30)


def build_cloth_scene(res: int = 48, frames=FRAMES, body_location=(0.0, 0.0, 0.0), reset=True):
    """A square of cloth (res × res vertices, 2 m) falling onto a sphere; not yet simulated.
    ``reset``: start from an empty file (else only the objects are removed, the UI stays)."""
    import bpy

    if reset:
        bpy.ops.wm.read_homefile(use_empty=True)
    else:
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = frames
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.55, location=body_location, segments=32, ring_count=16)
    body = bpy.context.object
    body.name = "Body"
    bpy.ops.object.modifier_add(type="COLLISION")
    body.collision.thickness_outer = 0.01
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=res - 1, y_subdivisions=res - 1, size=2.0, location=(0, 0, 0.75))
    cloth = bpy.context.object
    cloth.name = "Cloth"
    bpy.ops.object.modifier_add(type="CLOTH")
    mod = cloth.modifiers["Cloth"]
    mod.settings.quality = 4
    mod.collision_settings.distance_min = 0.005
    mod.point_cache.frame_start, mod.point_cache.frame_end = frames
    return scene, cloth, body
