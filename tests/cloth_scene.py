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


def bake_cache(scene, cloth, first: int, last: int):
    """Bake the cloth's cache: played in order from ``first`` to ``last`` (which fills the memory
    cache), then baked from it."""
    import bpy

    for frame in range(first, last + 1):
        scene.frame_set(frame)
    with bpy.context.temp_override(scene=scene, point_cache=cloth.modifiers["Cloth"].point_cache):
        bpy.ops.ptcache.bake_from_cache()


def save_dropped_cloth(path, scene, cuts: int, size: float, height: float, frames: int):
    """Add a square cloth "Cloth" (a grid of ``cuts`` subdivisions, ``size`` across, quality 4)
    ``height`` above the origin (in its mesh: the object stays at the origin, so its baked pc2 is
    in world space) to ``scene``; save the file to ``path``, bake the cloth's cache over frames 1
    to ``frames`` and save it again."""
    import bpy
    from mathutils import Matrix

    bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=size)
    cloth = bpy.context.object
    cloth.name = "Cloth"
    cloth.data.transform(Matrix.Translation((0.0, 0.0, height)))
    mod = cloth.modifiers.new("Cloth", "CLOTH")
    mod.settings.quality = 4
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bake_cache(scene, cloth, 1, frames)
    bpy.ops.wm.save_mainfile()


def save_rig_library(path, frames, res: int = 32):
    """A library file for linking: the cloth and its body in a collection 'Rig', the cloth's cache
    baked, a stack (smooth-small-folds) on it; saved to ``path``. Returns (scene, cloth, body)."""
    import bpy

    scene, cloth, body = build_cloth_scene(res=res, frames=frames)
    rig = bpy.data.collections.new("Rig")
    scene.collection.children.link(rig)
    for obj in (cloth, body):
        scene.collection.objects.unlink(obj)
        rig.objects.link(obj)
    bake_cache(scene, cloth, *frames)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return scene, cloth, body
