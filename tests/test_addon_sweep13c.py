"""Cloth meshes and object set-ups nobody had tried (sweep 13c): a body that is a collection
instance (an empty instancing the character's collection, as a linked character sits in a shot).
Each test fails without the fix it guards (see the commit messages)."""

import numpy as np
import pytest

from addon_fixtures import enabled, local_positions
from cloth_scene import build_cloth_scene
from scripts.demo_measure import winding_numbers

bpy = pytest.importorskip("bpy")

FRAMES = (1, 12)


def _world(obj):
    m = np.array(obj.matrix_world)
    return local_positions(obj.data) @ m[:3, :3].T + m[:3, 3]


def _triangles(obj, matrix):
    mesh = obj.data
    mesh.calc_loop_triangles()
    tris = np.array([tuple(t.vertices) for t in mesh.loop_triangles])
    return local_positions(mesh) @ matrix[:3, :3].T + matrix[:3, 3], tris


@pytest.fixture(scope="module")
def scene(installed_addon, tmp_path_factory):
    """A baked 576-vertex cloth on a sphere; the sphere also in collection 'Char', not in the
    scene, which an empty 'Char' instances 6 cm higher and 1.15 times larger (the cloth, simulated
    against the sphere, then sits partly inside the instance)."""
    enabled(installed_addon)
    scn, cloth, body = build_cloth_scene(res=24, frames=FRAMES)
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scn.frame_set(frame)
    with bpy.context.temp_override(scene=scn, point_cache=cloth.modifiers["Cloth"].point_cache):
        bpy.ops.ptcache.bake_from_cache()
    char = bpy.data.collections.new("Char")
    char.objects.link(body)
    inst = bpy.data.objects.new("Char", None)
    inst.instance_type, inst.instance_collection = "COLLECTION", char
    inst.location, inst.scale = (0.0, 0.0, 0.06), (1.15, 1.15, 1.15)
    scn.collection.objects.link(inst)
    path = tmp_path_factory.mktemp("sweep13c") / "instance.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_a_collection_instance_body_collides_where_it_is_instanced(addon, scene):
    """The body is the instancing empty: the cloth is pushed out of the sphere where the empty
    places it (it stopped with "the body 'Char' has no faces"; the collection itself collides at
    the library's place, the sphere the cloth was simulated against, and pushes nothing out)."""
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    scn, cloth, inst = bpy.context.scene, bpy.data.objects["Cloth"], bpy.data.objects["Char"]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add(find_body=False) == {"FINISHED"}
    stack = cloth.foldsmooth
    stack.body = inst
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack.layers[0].use_collision = True
    sphere = bpy.data.objects["Body"]
    verts, tris = _triangles(sphere, np.array(inst.matrix_world) @ np.array(sphere.matrix_world))
    inside_in = []
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scn.frame_set(frame)
        assert stack.last_error == "", stack.last_error
        dg = bpy.context.evaluated_depsgraph_get()
        ev = cloth.evaluated_get(dg)
        m = np.array(ev.matrix_world)
        p_in = local_positions(ev.data) @ m[:3, :3].T + m[:3, 3]
        inside_in.append(int((winding_numbers(p_in, verts, tris) > 0.5).sum()))
        assert int((winding_numbers(_world(stack.output), verts, tris) > 0.5).sum()) == 0, frame
    assert max(inside_in) > 100  # the instance is where the cloth was not simulated: much to push out
