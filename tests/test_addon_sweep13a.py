"""Cloth set-ups nobody had tried (sweep 13a): a cloth with its stack in a library, linked into a
shot and overridden there; a cloth resting on a shape key; lengths given to ``--set`` in a
centimetre scene. Each test fails without the fix it guards (see the commit messages)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import evaluated_positions, local_positions
from cloth_scene import build_cloth_scene, save_rig_library

bpy = pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
FRAMES = (1, 12)


def _world(obj):
    m = np.array(obj.matrix_world)
    return local_positions(obj.data) @ m[:3, :3].T + m[:3, 3]


@pytest.fixture(scope="module")
def linked(installed_addon, tmp_path_factory):
    """lib.blend: collection 'Rig' holding a baked 1024-vertex cloth with a stack, its body and
    output; shot.blend: 'Rig' linked and instanced by an empty."""
    from addon_fixtures import enabled
    enabled(installed_addon)
    tmp = tmp_path_factory.mktemp("linked")
    lib = tmp / "lib.blend"
    save_rig_library(lib, FRAMES)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(lib), link=True) as (_, dst):
        dst.collections = ["Rig"]
    empty = bpy.data.objects.new("Rig", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", dst.collections[0]
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = FRAMES
    shot = tmp / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(shot))
    return {"lib": lib, "shot": shot, "tmp": tmp}


def _bake(tmp, *args):
    """The bake script in a fresh Python with user resources of its own: the add-on not enabled
    (as on a farm node), so the script enables it from this checkout."""
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp / "user")}
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=300,
                          env=env)


def test_an_override_keeps_its_stack_edits_writes_its_own_output_and_bakes_with_them(addon, linked):
    bpy.ops.wm.open_mainfile(filepath=str(linked["shot"]))
    scene = bpy.context.scene
    rig = bpy.data.collections["Rig"]
    rig.override_hierarchy_create(scene, bpy.context.view_layer, reference=bpy.data.objects["Rig"],
                                  do_fully_editable=True)
    source = bpy.data.objects[("Cloth", None)]
    library_mesh = next(m for m in bpy.data.meshes if m.library is not None and m.name.endswith("FoldSmooth"))
    library_positions = local_positions(library_mesh).copy()
    stack = source.foldsmooth
    stack.layers[0].fold_size = 0.3
    stack.layers[0].factor = 0.25  # (what the output shows depends on it at once)
    for frame in range(FRAMES[0], FRAMES[1] + 1):  # draped over the body by the end: folds to smooth
        scene.frame_set(frame)
        assert stack.last_error == "", stack.last_error
    out = stack.output
    assert out.library is None and out.data.library is None  # the override writes a mesh of this file
    assert np.abs(local_positions(out.data) - library_positions).max() > 1e-3  # it was written (not dropped)
    assert np.array_equal(local_positions(library_mesh), library_positions)  # the library's is untouched
    live = _world(out)
    edited = linked["tmp"] / "shot_edited.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(edited))

    bpy.ops.wm.open_mainfile(filepath=str(edited))
    source = bpy.data.objects[("Cloth", None)]
    layer = source.foldsmooth.layers[0]
    assert (layer.fold_size, layer.factor) == pytest.approx((0.3, 0.25))  # were the library's 0.387 and 1 again
    assert source.foldsmooth.output.library is None  # the override's output, not the library's
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        bpy.context.scene.frame_set(frame)
        assert source.foldsmooth.last_error == "", source.foldsmooth.last_error
    np.testing.assert_allclose(_world(source.foldsmooth.output), live, atol=1e-5)

    # headless: the add-on is enabled before the file is read, so the override's edits hold
    done = _bake(linked["tmp"], "--blend", edited, "--frames", f"{FRAMES[1] - 2}-{FRAMES[1]}", "--output", linked["tmp"] / "bake")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    from foldsmooth_addon.core import pointcache
    _, frames = pointcache.read(linked["tmp"] / "bake" / "Cloth FoldSmooth.pc2")
    m = np.array(source.foldsmooth.output.matrix_world)
    np.testing.assert_allclose(frames[-1] @ m[:3, :3].T + m[:3, 3], live, atol=1e-5)


def test_a_linked_cloth_says_why_it_cannot_run_and_the_bake_says_so_in_one_line(addon, linked):
    bpy.ops.wm.open_mainfile(filepath=str(linked["shot"]))
    scene = bpy.context.scene
    cloth = bpy.data.objects["Cloth"]
    assert cloth.library is not None
    scene.collection.objects.link(cloth)  # linked straight into the scene, not overridden
    scene.frame_set(2)
    assert "linked from" in cloth.foldsmooth.last_error and "library override" in cloth.foldsmooth.last_error
    bpy.context.view_layer.objects.active = cloth
    assert not bpy.ops.foldsmooth.stack_add.poll()
    # its stack is the library's: no operator edits it (they did, in memory: layers added, the stack
    # removed, a shape key and a mask group on the linked output, and Freeze/Paint Mask raised)
    for name in ("layer_add", "layer_duplicate", "layer_remove", "layer_move", "preset_apply", "recompute",
                 "recompute_from_start", "paint_mask", "live_toggle", "freeze", "move_modifiers", "stack_remove",
                 "bake"):
        assert not getattr(bpy.ops.foldsmooth, name).poll(), name
    with pytest.raises(RuntimeError, match="'Cloth' is linked from .*make a library override of it"):
        bpy.ops.foldsmooth.layer_add(preset="smooth-all")
    stack = cloth.foldsmooth
    assert len(stack.layers) == 1 and stack.uid and stack.live and stack.output.data.shape_keys is None
    fsbake = sys.modules[type(stack).__module__.rsplit(".", 1)[0] + ".bake"]
    with pytest.raises(fsbake.BakeError, match="'Cloth' is linked from"):
        fsbake.bake_stacks(scene, [cloth], 1, 3, [str(linked["tmp"] / "linked.pc2")])
    assert not (linked["tmp"] / "linked.pc2").exists()
    done = _bake(linked["tmp"], "--blend", linked["shot"], "--frames", "1-3", "--output", linked["tmp"] / "no-bake")
    assert done.returncode == 2, done.stdout[-2000:] + done.stderr[-2000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("foldsmooth_bake: error:")]
    assert len(errors) == 1 and "'Cloth' is linked from" in errors[0] and "library override" in errors[0], done.stderr
    assert not (linked["tmp"] / "no-bake").exists() or not any((linked["tmp"] / "no-bake").iterdir())


def test_a_cloth_resting_on_a_shape_key_has_it_as_the_stacks_rest(addon):
    from foldsmooth_addon.core.pipeline import run_stack
    from foldsmooth_addon.core.topology import topology_for
    from foldsmooth_addon.mesh_io import read_polygons

    scene, cloth, _ = build_cloth_scene(res=24, frames=(1, 6))
    cloth.shape_key_add(name="Basis", from_mix=False)
    key = cloth.shape_key_add(name="Bulge", from_mix=False)
    co = local_positions(cloth.data)
    bulge = co.copy()
    bulge[:, 2] += 0.2 * np.exp(-(co[:, 0] ** 2 + co[:, 1] ** 2) / 0.1)
    key.data.foreach_set("co", bulge.ravel())
    cloth.modifiers["Cloth"].settings.rest_shape_key = key  # the cloth's springs rest on the bulge
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    layer = stack.layers[0]
    layer.smooth_method, layer.use_collision = "DELTA_MUSH", False  # Delta Mush keeps the rest's details
    for frame in range(1, 5):
        scene.frame_set(frame)
    scene.frame_set(2)  # a jump: computed without history, as the core alone computes it
    assert stack.last_error == "" and not stack.history, stack.last_error
    from foldsmooth_addon import settings
    p = evaluated_positions(cloth, 2)
    m = np.array(cloth.matrix_world, np.float32)
    expected = run_stack(topology_for(*read_polygons(cloth.data)), p, [settings.layer_settings(layer)],
                         rest=bulge @ m[:3, :3].T + m[:3, 3], frame=2)
    got = _world(stack.output)
    np.testing.assert_allclose(got, expected.positions, atol=2e-5)
    basis_rest = run_stack(topology_for(*read_polygons(cloth.data)), p, [settings.layer_settings(layer)],
                           rest=co @ m[:3, :3].T + m[:3, 3], frame=2)
    assert np.abs(basis_rest.positions - got).max() > 1e-3  # (the Basis as rest would differ: the test bites)
    keys = cloth.data.shape_keys.key_blocks
    assert np.array_equal(np.array([v.co[:] for v in keys["Bulge"].data], np.float32), bulge)  # never written
    assert np.array_equal(np.array([v.co[:] for v in keys["Basis"].data], np.float32), co)


def test_set_reads_lengths_in_the_scenes_length_unit_as_the_panel(addon, cloth_blend):
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    layer = cloth.foldsmooth.layers[0]
    fsbake = sys.modules[type(cloth.foldsmooth).__module__.rsplit(".", 1)[0] + ".bake"]
    units = scene.unit_settings
    units.scale_length, units.length_unit = 0.01, "CENTIMETERS"  # 1 Blender unit = 1 cm, shown in cm
    fsbake.set_layer_value(scene, layer, "thickness", "0.4")  # the panel reads a typed 0.4 as 0.4 cm
    assert layer.thickness == pytest.approx(0.4)
    fsbake.set_layer_value(scene, layer, "fold_size", "30")
    assert layer.fold_size == pytest.approx(30.0)
    units.length_unit = "MILLIMETERS"
    fsbake.set_layer_value(scene, layer, "thickness", "4")
    assert layer.thickness == pytest.approx(0.4)
    units.length_unit = "METERS"
    fsbake.set_layer_value(scene, layer, "thickness", "0.004")
    assert layer.thickness == pytest.approx(0.4)
    # with a unit, as typed in the panel: whatever the Length unit shown
    fsbake.set_layer_value(scene, layer, "fold_size", "12cm")
    assert layer.fold_size == pytest.approx(12.0)
    fsbake.set_layer_value(scene, layer, "thickness", "5 mm")
    assert layer.thickness == pytest.approx(0.5)
    for bad in ("12 parsecs", "abs(3)", "1e400cm", "cm"):
        with pytest.raises(ValueError, match="a length with a unit"):
            fsbake.set_layer_value(scene, layer, "thickness", bad)
    assert layer.thickness == pytest.approx(0.5)
    with pytest.raises(ValueError, match="is not a whole number$"):  # counts take no unit
        fsbake.set_layer_value(scene, layer, "offset_iterations", "4cm")
    # the panel's depth left, in Blender units in the status, is shown in the scene's units
    ui = sys.modules[type(cloth.foldsmooth).__module__.rsplit(".", 1)[0] + ".ui"]
    assert ui.length_text(scene, 1.2) == "1.2 cm"  # 1.2 Blender units at 0.01 m each
    units.scale_length = 1.0
    assert ui.length_text(scene, 0.0012) == "1.2 mm"


def test_one_cloth_in_metres_and_in_centimetres_gives_one_result_on_an_open_body(addon, cloth_blend, tmp_path):
    """The session's draped cloth played by Mesh Cache as it is and 100× larger in a scene whose
    unit scale is 0.01 (the same cloth modelled in centimetres), pushed out of the sphere with its
    lower half removed (an open body: open depth and final margin count): a preset scaled to the
    cloth's edge length gives the same result at either scale, and whatever the order of the
    body's faces (a bmesh edit reorders them: the sim's cloth hanging below the open rim, in the
    wedge behind its boundary edges, was pushed or not by a tie of float rounding, 17 cm apart)."""
    import bmesh
    from mathutils import Matrix

    from foldsmooth_addon.core import pointcache

    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    scene, cloth, body = bpy.context.scene, bpy.data.objects["Cloth"], bpy.data.objects["Body"]
    bm = bmesh.new()
    bm.from_mesh(body.data)
    bmesh.ops.delete(bm, geom=[v for v in bm.verts if v.co.z < -0.05], context="VERTS")
    bm.to_mesh(body.data)
    bm.free()
    frames = range(1, 31)
    played = np.array([evaluated_positions(cloth, f) for f in frames])
    outputs = {}
    for scale in (1.0, 100.0):
        path = tmp_path / f"cloth{scale:g}.pc2"
        pointcache.write(path, played * scale, start=1)
        mesh = cloth.data.copy()
        mesh.transform(Matrix.Scale(scale, 4) @ Matrix.Translation(cloth.location))  # the object at the origin
        sheet = bpy.data.objects.new(f"Sheet{scale:g}", mesh)
        scene.collection.objects.link(sheet)
        cache = sheet.modifiers.new("Played", "MESH_CACHE")
        cache.cache_format, cache.filepath, cache.frame_start = "PC2", str(path), 1
        collider = body.copy()
        collider.data = body.data.copy()
        collider.data.transform(Matrix.Scale(scale, 4))
        if scale != 1.0:  # its faces in the other order too: the result must not depend on it
            bm = bmesh.new()
            bm.from_mesh(collider.data)
            bm.faces.sort(key=lambda face: -face.index)
            bm.to_mesh(collider.data)
            bm.free()
        scene.collection.objects.link(collider)
        bpy.context.view_layer.objects.active = sheet
        assert bpy.ops.foldsmooth.stack_add(find_body=False) == {"FINISHED"}
        assert bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds") == {"FINISHED"}
        sheet.foldsmooth.layers[0].target = "ALL"  # its wide smoothing everywhere, no seeds (see below)
        sheet.foldsmooth.body = collider
        outputs[scale] = sheet.foldsmooth
    cloth.hide_viewport = body.hide_viewport = True
    scene.unit_settings.scale_length = 0.01
    pushed = {}
    for frame in (10, 20, 30):  # jumps: each computed without history (no float32 drift carried)
        scene.frame_set(frame)
        for scale, stack in outputs.items():
            assert stack.last_error == "", stack.last_error
            pushed.setdefault(scale, []).append(runtime_pushed(stack))
    apart = np.linalg.norm(_world(outputs[100.0].output) / 100.0 - _world(outputs[1.0].output), axis=1)
    assert sum(pushed[1.0]) > 50  # the open body is touched (120 pushes in the 3 frames; over 500
    # when the collision was shown the smoothing without Keep Shape's correction, which lifts this
    # cloth off it)
    # float32 at 100× the coordinates: now and then a vertex at a threshold goes the other way
    assert abs(sum(pushed[100.0]) - sum(pushed[1.0])) <= 0.01 * sum(pushed[1.0]), pushed
    # (a vertex on a threshold, pushed at one scale and not at the other, moves its neighbours. The
    # layer smooths everywhere: a seed on the detection's threshold at one scale and not at the
    # other spreads over the fold size (with smooth-big-folds' seeds 5 % of the cloth moved 0.7 mm
    # apart in one full suite run). The session's simulated cloth differs from run to run: with
    # noise of 0.2 mm added to it, 24 runs gave 0.24 µm at the 99th percentile in 16 of them and
    # 0.14-0.52 mm in 8 (an exit or push decided the other way, then smoothed into its
    # neighbours), 13 mm at most; the open body's wedge, before its slab ended at its boundary,
    # 15 mm and 17 cm)
    assert np.percentile(apart, 99) < 1e-3 and apart.max() < 0.03


def runtime_pushed(stack) -> int:
    import json
    return sum(layer["pushed"] for layer in json.loads(stack.last_stats)["layers"])


def test_a_farm_bake_of_an_overridden_cloth_bakes_the_overrides_edits(tmp_path):
    """``blender -b shot.blend -P foldsmooth_bake.py`` reads the file before the script enables the
    add-on: the override's edits (and its output) are read again once the add-on's properties
    exist (without: the library's output, so 'cannot be written', or the library's settings)."""
    made = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1", "-P",
                           str(ROOT / "tests" / "blender" / "override_scene34.py"), "--", str(ROOT), str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert made.returncode == 0 and "OVERRIDE34-OK" in made.stdout, made.stdout[-3000:] + made.stderr[-3000:]
    done = subprocess.run(["blender", "-b", "--factory-startup", str(tmp_path / "shot.blend"), "-P", str(SCRIPT), "--",
                           "--frames", "10-12", "--output", str(tmp_path / "bake")],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    from foldsmooth_addon.core import pointcache
    _, frames = pointcache.read(tmp_path / "bake" / "Cloth FoldSmooth.pc2")
    np.testing.assert_allclose(frames[-1], np.load(tmp_path / "live.npy"), atol=1e-6)


def test_a_linked_live_stack_says_once_that_it_does_not_run_here(addon, linked, capfd):
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(linked["lib"]), link=True) as (_, dst):  # as File > Link does
        dst.collections = ["Rig"]
    empty = bpy.data.objects.new("Rig", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", dst.collections[0]
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.update()
    assert capfd.readouterr().out.count("'Cloth' is linked from") == 1

    bpy.ops.wm.open_mainfile(filepath=str(linked["shot"]))  # 'Rig' instanced: its cloth's stack is live
    for frame in (1, 2, 3):
        bpy.context.scene.frame_set(frame)
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Added", None))  # looked for again
    bpy.context.view_layer.update()
    bpy.context.scene.frame_set(4)
    printed = capfd.readouterr().out
    assert printed.count("'Cloth' is linked from") == 1 and "bake the stack in its library" in printed, printed
    rig = bpy.data.collections["Rig"]
    rig.override_hierarchy_create(bpy.context.scene, bpy.context.view_layer, reference=bpy.data.objects["Rig"],
                                  do_fully_editable=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(linked["tmp"] / "shot_overridden.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(linked["tmp"] / "shot_overridden.blend"))
    bpy.context.scene.frame_set(2)
    assert "is linked from" not in capfd.readouterr().out  # overridden: it runs, nothing to say


def _override(shot):
    bpy.ops.wm.open_mainfile(filepath=str(shot))
    rig = bpy.data.collections["Rig"]
    rig.override_hierarchy_create(bpy.context.scene, bpy.context.view_layer, reference=bpy.data.objects["Rig"],
                                  do_fully_editable=True)
    source = bpy.data.objects[("Cloth", None)]
    bpy.context.view_layer.objects.active = source
    return source


def test_an_override_adds_layers_of_its_own_and_keeps_the_librarys(addon, linked):
    source = _override(linked["shot"])  # no frame computed yet: the output has the library's mesh
    assert bpy.ops.foldsmooth.freeze(target="SHAPE_KEY") == {"FINISHED"}
    library_mesh = next(m for m in bpy.data.meshes if m.library is not None and m.name.endswith("FoldSmooth"))
    assert library_mesh.shape_keys is None  # was written there
    assert len(source.foldsmooth.output.data.shape_keys.key_blocks) == 2

    source = _override(linked["shot"])
    stack = source.foldsmooth
    out = stack.output
    assert out.data.library is not None
    stack.active_layer_index = 0
    assert bpy.ops.foldsmooth.paint_mask() == {"FINISHED"}  # raised: the library's mesh is not editable
    assert out.data.library is None and stack.layers[0].mask_group in out.vertex_groups
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.objects.active = source
    assert bpy.ops.foldsmooth.freeze(target="OBJECT") == {"FINISHED"}  # raised: 'Rig' is overridden
    assert bpy.data.objects[("Cloth FoldSmooth Frame 1", None)].name in bpy.context.scene.collection.objects
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}  # raised: no insertion
    stack.layers[1].factor = 0.5
    stack.active_layer_index = 0  # the library's layer: switched off here, not removed, moved
    assert not bpy.ops.foldsmooth.layer_remove.poll() and not bpy.ops.foldsmooth.layer_move.poll()
    assert not bpy.ops.foldsmooth.stack_remove.poll()
    stack.active_layer_index = 1  # its own
    assert bpy.ops.foldsmooth.layer_move.poll() and bpy.ops.foldsmooth.layer_remove.poll()
    stack.layers[0].name = "Skirt"  # the library's keeps its name (renamed, it came back beside itself)
    stack.layers[1].name = "Mine"
    assert [layer.name for layer in stack.layers] == ["Smooth Small Folds", "Mine"]
    path = linked["tmp"] / "shot_layers.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    stack = bpy.data.objects[("Cloth", None)].foldsmooth
    assert [(layer.name, layer.factor) for layer in stack.layers] == [("Smooth Small Folds", 1.0), ("Mine", 0.5)]
    assert stack.layers[0].mask_group in stack.output.vertex_groups
    bpy.context.scene.frame_set(2)
    assert stack.last_error == "" and len(json.loads(stack.last_stats)["layers"]) == 2


def test_a_stack_added_on_an_override_of_a_cloth_without_one(addon, tmp_path):
    scene, cloth, body = build_cloth_scene(res=16, frames=(1, 4))
    rig = bpy.data.collections.new("Rig")
    scene.collection.children.link(rig)
    for obj in (cloth, body):
        scene.collection.objects.unlink(obj)
        rig.objects.link(obj)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "lib.blend"))
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(tmp_path / "lib.blend"), link=True) as (_, dst):
        dst.collections = ["Rig"]
    empty = bpy.data.objects.new("Rig", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", dst.collections[0]
    bpy.context.scene.collection.objects.link(empty)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    source = _override(tmp_path / "shot.blend")
    assert bpy.ops.foldsmooth.stack_add(preset="smooth-small-folds") == {"FINISHED"}  # raised, half made
    stack = source.foldsmooth
    assert stack.output.name in bpy.context.scene.collection.objects  # 'Rig' takes no object
    for frame in (1, 2):
        bpy.context.scene.frame_set(frame)
    assert stack.last_error == "", stack.last_error
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "shot.blend"))
    stack = bpy.data.objects[("Cloth", None)].foldsmooth
    assert stack.uid and len(stack.layers) == 1 and stack.output is not None
    assert bpy.ops.foldsmooth.stack_remove.poll()  # its own stack
