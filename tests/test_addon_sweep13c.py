"""Cloth meshes and object set-ups nobody had tried (sweep 13c): a body that is a collection
instance (an empty instancing the character's collection, as a linked character sits in a shot);
a garment with an unwelded seam whose simulation kept it closed (an imported cache); a cloth with
no edge length (scaled to 0) given a preset.
Each test fails without the fix it guards (see the commit messages)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import enabled, local_positions, stack_on
from foldsmooth_addon.core import pointcache
from cloth_scene import bake_cache, build_cloth_scene
from scripts.demo_measure import winding_numbers

bpy = pytest.importorskip("bpy")

FRAMES = (1, 24)
ROOT = Path(__file__).resolve().parents[1]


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
    bake_cache(scn, cloth, *FRAMES)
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
    stack = stack_on(cloth, inst)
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


@pytest.fixture(scope="module")
def seam(scene, tmp_path_factory):
    """The baked cloth's frames as a PC2 for a copy of it split along its middle column (24
    coincident pairs, no sewing edges), played on that copy, 'Split', by a Mesh Cache modifier: an
    imported garment whose solver kept its unwelded seam closed. -> (.blend, pairs)."""
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    scn, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    frames = []
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scn.frame_set(frame)
        ev = cloth.evaluated_get(bpy.context.evaluated_depsgraph_get())
        frames.append(local_positions(ev.data))
    n, side, c = len(frames[0]), 24, 12
    column = np.arange(side) * side + c
    pairs = np.c_[column, n + np.arange(side)]
    remap = dict(pairs.tolist())
    faces = [[remap.get(i, i) if min(i % side for i in p.vertices) >= c else i for i in p.vertices]
             for p in cloth.data.polygons]
    order = np.r_[np.arange(n), column]
    tmp = tmp_path_factory.mktemp("seam")
    pointcache.write(tmp / "split.pc2", np.array([f[order] for f in frames]), start=float(FRAMES[0]))
    mesh = bpy.data.meshes.new("Split")
    mesh.from_pydata(local_positions(cloth.data)[order].tolist(), [], faces)
    split = bpy.data.objects.new("Split", mesh)
    split.matrix_world = cloth.matrix_world
    scn.collection.objects.link(split)
    mod = split.modifiers.new("Cache", "MESH_CACHE")
    mod.cache_format, mod.filepath, mod.frame_start = "PC2", str(tmp / "split.pc2"), float(FRAMES[0])
    bpy.data.objects.remove(cloth)
    path = tmp / "seam.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path, pairs


@pytest.mark.parametrize("preset", ["cleanup-crumpling", "smooth-big-folds"])
def test_an_unwelded_seam_the_simulation_kept_closed_stays_closed(addon, seam, preset):
    """Both sides of the seam keep the input's positions, as sewing ends do, so it stays closed
    (each panel's boundary slid on its own: 6 mm apart on frame 8 here with Smooth Big Folds;
    21 mm, half an edge, with Clean Up Crumpling on a 36 × 36 sheet); the panels are
    smoothed all the same and the cloth is out of the body."""
    path, pairs = seam
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scn, split = bpy.context.scene, bpy.data.objects["Split"]
    bpy.context.view_layer.objects.active = split
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    stack = split.foldsmooth
    moved = 0.0
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scn.frame_set(frame)
        assert stack.last_error == "", stack.last_error
        ev = split.evaluated_get(bpy.context.evaluated_depsgraph_get())
        p_in, p_out = local_positions(ev.data), local_positions(stack.output.data)
        assert np.abs(p_in[pairs[:, 0]] - p_in[pairs[:, 1]]).max() == 0.0  # closed in the input
        gap = np.linalg.norm(p_out[pairs[:, 0]] - p_out[pairs[:, 1]], axis=1).max()
        assert gap < 1e-6, (frame, gap)
        moved = max(moved, float(np.abs(p_out - p_in).max()))
    assert moved > 0.01  # the panels were smoothed


def _refused(op):
    with pytest.raises(RuntimeError) as raised:
        op(preset="smooth-small-folds")
    assert "'Cloth' has no edge length" in str(raised.value) and "Traceback" not in str(raised.value), raised.value


def test_a_preset_on_a_cloth_without_edge_length_says_why(addon, scene, tmp_path):
    """A cloth scaled to 0 (keyed away on this frame, say): Add Layer and Apply Preset report why
    and change nothing, Add FoldSmooth with a first layer keeps the stack, the bake's --setup is
    one error line (each raised the core's traceback, 'edge_length must be a positive length')."""
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    cloth = bpy.data.objects["Cloth"]
    cloth.scale = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    assert stack.uid and stack.output is not None and len(stack.layers) == 0
    _refused(bpy.ops.foldsmooth.layer_add)
    cloth.scale = (1.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    thickness = stack.layers[0].thickness
    cloth.scale = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    _refused(bpy.ops.foldsmooth.preset_apply)
    assert len(stack.layers) == 1 and stack.layers[0].preset == "smooth-all"
    assert stack.layers[0].thickness == thickness
    bpy.ops.foldsmooth.stack_remove(delete_output=True)
    path = tmp_path / "zero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "foldsmooth_bake.py"), "--blend", str(path),
                          "--setup", "Cloth", "--preset", "smooth-small-folds", "--output", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if "foldsmooth_bake: error:" in line]
    assert len(errors) == 1 and "'Cloth' has no edge length" in errors[0], out.stderr


def test_an_output_scaled_to_0_says_why(addon, scene):
    """An output keyed to scale 0 (hidden the animator's way) stops the stack on those frames with
    why, and plays again after (it was 'internal error: LinAlgError: Singular matrix', with a
    traceback in the console)."""
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    scn, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    output = stack.output
    for frame, scale in ((4, 1.0), (5, 0.0), (6, 1.0)):
        output.scale = (scale,) * 3
        output.keyframe_insert("scale", frame=frame)
    for frame in range(3, 9):
        scn.frame_set(frame)
        assert ("is scaled to 0 on frame" in stack.last_error) == (frame == 5), (frame, stack.last_error)
        assert "internal error" not in stack.last_error
    ev = cloth.evaluated_get(bpy.context.evaluated_depsgraph_get())
    m = np.array(ev.matrix_world)
    p_in = local_positions(ev.data) @ m[:3, :3].T + m[:3, 3]
    assert 0 < np.abs(_world(output) - p_in).max() < 0.05  # smoothed again
