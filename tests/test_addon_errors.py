"""Bad input on the Blender side: each gets a clear message on the stack or layer (or the
operator's poll), nothing is written to the output, and the source is never touched."""

import json

import numpy as np
import pytest

from addon_fixtures import FRAMES, evaluated_positions, local_positions

bpy = pytest.importorskip("bpy")


@pytest.fixture
def stack(addon, cloth_blend):
    """The cloth scene with a one-layer stack, computed on frame 10."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    cloth = bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    cloth.foldsmooth.body = bpy.data.objects["Body"]
    bpy.context.scene.frame_set(10)
    assert cloth.foldsmooth.last_error == ""
    return cloth


def _unchanged_after(cloth, frame, change=None):
    """Output and source positions before and after stepping to ``frame``."""
    out = cloth.foldsmooth.output
    before_out = local_positions(out.data).copy()
    before_src = local_positions(cloth.data).copy()
    bpy.context.scene.frame_set(frame)
    np.testing.assert_array_equal(local_positions(out.data), before_out)
    np.testing.assert_array_equal(local_positions(cloth.data), before_src)


def _poll_message(op):
    with pytest.raises(RuntimeError) as info:
        op()
    return str(info.value)


def test_source_must_be_a_mesh_with_faces(addon):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.curve.primitive_bezier_curve_add()
    assert "is a curve, not a mesh" in _poll_message(bpy.ops.foldsmooth.stack_add)
    mesh = bpy.data.meshes.new("Edges")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0)], [(0, 1)], [])
    obj = bpy.data.objects.new("Edges", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    assert "has no faces" in _poll_message(bpy.ops.foldsmooth.stack_add)
    assert not obj.foldsmooth.uid and len(bpy.data.objects) == 2  # no output was made


def test_a_stack_on_a_collider_warns_that_it_may_be_the_body(addon, capfd):
    """Add FoldSmooth on the body by mistake (a tester's arm): it said only "No collision object in
    the scene" (the arm was the one); a collision object without a Cloth modifier gets a warning."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_uv_sphere_add()
    arm = bpy.context.object
    arm.modifiers.new("Collision", "COLLISION")
    capfd.readouterr()
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert "'Sphere' is a collision object without a Cloth modifier: is it the body?" in capfd.readouterr().out
    bpy.ops.mesh.primitive_plane_add()
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}  # a plain mesh (an Alembic cloth, say): no warning
    assert "is a collision object" not in capfd.readouterr().out


def test_a_cloth_from_a_cache_file_that_is_not_there_is_named(addon, tmp_path):
    """Cloth simulated elsewhere, played by a Mesh Cache (PC2) or Mesh Sequence Cache (Alembic)
    modifier: with its file moved away Blender shows the mesh unmoved, and FoldSmooth smoothed and
    baked that still cloth without a word (a tester's farm case). Now the stack's message names the
    file; with the file there it runs."""
    from foldsmooth_addon.core import pointcache
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=1.0)
    cloth = bpy.context.object
    rest = local_positions(cloth.data)
    frames = np.stack([rest + [0.0, 0.0, 0.01 * f] for f in range(5)]).astype(np.float32)
    pc2 = tmp_path / "cloth.pc2"
    pointcache.write(pc2, frames, start=1)
    mod = cloth.modifiers.new("Mesh Cache", "MESH_CACHE")
    mod.cache_format, mod.filepath = "PC2", str(pc2)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    bpy.context.scene.frame_set(3)
    assert stack.last_error == "", stack.last_error
    mod.filepath = str(tmp_path / "moved.pc2")
    bpy.context.scene.frame_set(4)
    assert stack.last_error.startswith(f"the Mesh Cache modifier of '{cloth.name}' reads {tmp_path / 'moved.pc2'}, "
                                       "which is not there, so Blender shows the mesh unmoved"), stack.last_error
    seq = cloth.modifiers.new("Alembic", "MESH_SEQUENCE_CACHE")  # (no cache file: Blender makes them by importing)
    mod.filepath = str(pc2)
    bpy.context.scene.frame_set(2)
    assert stack.last_error == f"the Alembic modifier of '{cloth.name}' has no cache file, so Blender shows the mesh " \
        "unmoved: put the file back (or fix the modifier's path); nothing was written", stack.last_error
    cloth.modifiers.remove(seq)
    bpy.context.scene.frame_set(3)
    assert stack.last_error == ""


def test_linked_source_is_refused(addon, cloth_blend, tmp_path):
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(cloth_blend), link=True) as (src, dst):
        dst.objects = ["Cloth"]
    cloth = dst.objects[0]
    bpy.context.scene.collection.objects.link(cloth)
    bpy.context.view_layer.objects.active = cloth
    assert "is linked from" in _poll_message(bpy.ops.foldsmooth.stack_add)


def test_body_problems(stack):
    body = bpy.data.objects["Body"]
    stack.foldsmooth.body = stack
    _unchanged_after(stack, 11)
    assert "is the cloth itself" in stack.foldsmooth.last_error

    stack.foldsmooth.body = stack.foldsmooth.output
    _unchanged_after(stack, 12)
    assert "is the stack's output" in stack.foldsmooth.last_error

    stack.foldsmooth.body = body
    bpy.context.scene.frame_set(13)
    assert stack.foldsmooth.last_error == ""
    bpy.data.objects.remove(body)
    _unchanged_after(stack, 14)
    assert "was deleted" in stack.foldsmooth.last_error

    mesh = bpy.data.meshes.new("Flat")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1), (1, 2)], [])
    flat = bpy.data.objects.new("Flat", mesh)
    bpy.context.scene.collection.objects.link(flat)
    stack.foldsmooth.body = flat
    _unchanged_after(stack, 15)
    assert "has no faces" in stack.foldsmooth.last_error

    stack.foldsmooth.body = None  # an empty collection: said so (it was "has no faces")
    stack.foldsmooth.body_collection = bpy.data.collections.new("EmptyBodies")
    _unchanged_after(stack, 16)
    assert stack.foldsmooth.last_error.startswith("the body collection 'EmptyBodies' is empty"), stack.foldsmooth.last_error


def test_missing_mask_group_is_the_layer_message(stack):
    layer = stack.foldsmooth.layers[0]
    layer.mask_group = "Nowhere"
    bpy.context.scene.frame_set(11)
    assert "mask group 'Nowhere' is not on" in layer.error
    assert stack.foldsmooth.last_error == ""  # the stack runs on, without that layer (like a modifier in error)
    layer.mask_group = ""
    bpy.context.scene.frame_set(12)
    assert layer.error == ""


def _mask(output, name, weights):
    group = output.vertex_groups.new(name=name)
    for value in np.unique(weights):
        group.add(np.flatnonzero(weights == value).tolist(), float(value), "REPLACE")
    return group


def test_a_mask_group_renamed_or_deleted_is_the_layer_message_on_the_next_frame(stack):
    """The mask's weights are cached between strokes: renamed or deleted, the group's cached weights
    went on smoothing with no message until the file was opened again (then the layer stopped)."""
    layer = stack.foldsmooth.layers[0]
    output = stack.foldsmooth.output
    group = _mask(output, "Mask", np.ones(len(output.data.vertices), np.float32))
    layer.mask_group = "Mask"
    bpy.context.scene.frame_set(11)
    assert layer.error == ""
    group.name = "Renamed"
    bpy.context.scene.frame_set(12)
    assert "mask group 'Mask' is not on" in layer.error
    group.name = "Mask"
    bpy.context.scene.frame_set(13)
    assert layer.error == ""
    output.vertex_groups.remove(group)
    bpy.context.scene.frame_set(14)
    assert "mask group 'Mask' is not on" in layer.error
    np.testing.assert_allclose(evaluated_positions(output, 14), evaluated_positions(stack, 14), atol=1e-5)  # left out


def test_a_group_the_stack_writes_is_no_mask(stack):
    """A layer's Fold group as another layer's mask was read once and held its first frame's weights
    (the search field offers it: it is a group on the output)."""
    bpy.ops.foldsmooth.layer_add(preset="smooth-all")
    layer = stack.foldsmooth.layers[1]
    for name in ("Smooth Small Folds Fold", "FoldSmooth Collision"):
        layer.mask_group = name
        bpy.context.scene.frame_set(11 if name.endswith("Fold") else 12)
        assert layer.error.startswith(f"mask group '{name}' is written by FoldSmooth"), layer.error
        assert stack.foldsmooth.layers[0].error == ""


def test_a_failed_frame_shows_no_statistics_of_an_earlier_one(stack):
    assert json.loads(stack.foldsmooth.last_stats)["frame"] == 10
    bpy.data.objects.remove(bpy.data.objects["Body"])
    bpy.context.scene.frame_set(11)
    assert stack.foldsmooth.last_error and stack.foldsmooth.last_frame == 11
    assert stack.foldsmooth.last_stats == ""  # (frame 10's stats were shown under frame 11)


def test_write_vertex_groups_off_removes_the_groups_written(stack):
    """Off, the groups stayed with their last frame's weights (a modifier masked by one used them
    while the attributes moved on)."""
    output = stack.foldsmooth.output
    groups = {"Smooth Small Folds Fold", "Smooth Small Folds Smooth", "FoldSmooth Collision"}
    mine = output.vertex_groups.new(name="Mine")
    assert groups <= set(output.vertex_groups.keys())
    stack.foldsmooth.write_vertex_groups = False
    assert not groups & set(output.vertex_groups.keys()) and output.vertex_groups.get("Mine") == mine
    bpy.context.scene.frame_set(11)
    assert not groups & set(output.vertex_groups.keys())
    assert "fs_smooth_small_folds_fold" in output.data.attributes  # the attributes are written either way
    stack.foldsmooth.write_vertex_groups = True
    bpy.context.scene.frame_set(12)
    assert groups <= set(output.vertex_groups.keys())


def _into_excluded_collection(obj):
    """``obj`` moved into a new collection the view layer excludes."""
    shots = bpy.data.collections.new("Shots")
    bpy.context.scene.collection.children.link(shots)
    for collection in obj.users_collection:
        collection.objects.unlink(obj)
    shots.objects.link(obj)
    bpy.context.view_layer.layer_collection.children["Shots"].exclude = True


def test_an_output_disabled_in_viewports_is_the_stacks_message(stack):
    """Out of the depsgraph, the output's world matrix is not Blender's (the identity once the file
    is read, in Blender 5.0): the stack wrote the cloth in its space, and a baked shot rendered the
    cloth off by the output's transform."""
    output = stack.foldsmooth.output
    output.location.z += 0.6
    output.hide_viewport = True
    _unchanged_after(stack, 11)
    assert stack.foldsmooth.last_error.startswith(f"the output '{output.name}' is disabled in viewports")
    output.hide_viewport = False
    output.hide_set(True)  # hidden with the eye: still placed
    bpy.context.scene.frame_set(12)
    assert stack.foldsmooth.last_error == ""
    output.hide_set(False)
    world = np.asarray(output.matrix_world)
    placed = local_positions(output.data) @ world[:3, :3].T + world[:3, 3]
    assert np.abs(placed - evaluated_positions(stack, 12)).max() < 0.05  # where the cloth is (smoothed)
    _into_excluded_collection(output)
    bpy.context.scene.frame_set(13)
    assert stack.foldsmooth.last_error.startswith(f"the output '{output.name}' is in no collection view layer "
                                                  "'ViewLayer' evaluates"), stack.foldsmooth.last_error
    assert "include its collection in this view layer" in stack.foldsmooth.last_error


def test_new_output_keeps_the_layers_and_their_masks(stack):
    """The output deleted (in the outliner it only leaves the scene: the stack still points at it)
    or its vertices no longer the cloth's: the message said to remove the stack and add it again,
    losing the layers; New Output makes another, the layers, settings and masks kept."""
    old = stack.foldsmooth.output
    layer = stack.foldsmooth.layers[0]
    layer.fold_size = 0.25
    mask = np.zeros(len(old.data.vertices), np.float32)
    mask[: mask.size // 2] = 1.0
    _mask(old, "Mask", mask)
    layer.mask_group = "Mask"
    for collection in old.users_collection:
        collection.objects.unlink(old)
    bpy.context.scene.frame_set(11)
    assert "is not in scene 'Scene' (deleted?): New Output makes another" in stack.foldsmooth.last_error
    bpy.ops.foldsmooth.output_new()
    new = stack.foldsmooth.output
    assert new != old and new.name in bpy.context.scene.objects and old.name in bpy.data.objects
    assert stack.foldsmooth.last_error == "" and layer.error == "" and layer.fold_size == 0.25
    from foldsmooth_addon.mesh_io import read_vertex_group
    np.testing.assert_array_equal(read_vertex_group(new, "Mask"), mask)
    moved = np.linalg.norm(evaluated_positions(new, 12) - evaluated_positions(stack, 12), axis=1)
    assert moved[mask == 0].max() < 1e-6 and moved[mask == 1].max() > 1e-4  # the mask holds on the new output
    bpy.data.objects.remove(new)
    bpy.context.scene.frame_set(13)
    assert stack.foldsmooth.last_error.startswith("the output object is missing: New Output")
    bpy.ops.foldsmooth.output_new()
    assert stack.foldsmooth.last_error == "" and len(stack.foldsmooth.layers) == 1
    shown = stack.foldsmooth.output
    bpy.ops.foldsmooth.output_new()  # while it is in the scene: hidden (a render showed both cloths)
    assert shown.hide_get() and shown.hide_render and stack.foldsmooth.output != shown


def test_an_undo_recomputes_the_frame_once_it_pauses(stack):
    """After an undo the panel showed the undone state's layer error and Last Frame until the next
    frame change (a tester's real 3.4 window): the frame is recomputed as after an edit."""
    import time
    from foldsmooth_addon import handlers, runtime
    layer = stack.foldsmooth.layers[0]
    runtime.set_layer_error(layer.uid, "the undone state's error")
    handlers.on_undo()
    assert stack.name in handlers._edited
    time.sleep(handlers.EDIT_PAUSE + 0.05)
    assert handlers._edits_paused(stack.name) is None  # (the timer's call: no window runs it here)
    assert layer.error == "" and stack.foldsmooth.last_frame == 10 and stack.foldsmooth.last_error == ""


def test_a_fold_size_too_wide_for_the_cloth_is_the_layer_message(stack):
    """Detection that would take more smoothing iterations than the limit is the layer's message
    (it said 'internal error' with a traceback and stopped the stack)."""
    layer = stack.foldsmooth.layers[0]
    layer.fold_size = 12.0
    bpy.context.scene.frame_set(11)
    assert layer.error.startswith("fold size 12 is ") and "lower the fold size" in layer.error, layer.error
    assert stack.foldsmooth.last_error == ""  # the stack runs on, without that layer
    layer.fold_size = 0.3
    bpy.context.scene.frame_set(12)
    assert layer.error == ""


def test_a_fold_size_under_an_edge_or_a_thickness_off_by_a_unit_is_the_layer_message(stack):
    """A fold size under the cloth's edge length found nothing and did nothing, silently (Blender
    clamps 0 or a negative size to the property's minimum, 1e-6); a thickness of 50 m for 50 mm
    threw the cloth 25 m off the body, silently; so did a smoothing width under an edge and a fold
    height of 100 m. Each is now the layer's message, the stack runs on without the layer (its
    output the cloth's), and the layer comes back once fixed."""
    layer = stack.foldsmooth.layers[0]
    good = layer.fold_size
    layer.fold_size = 0.0  # clamped by the property
    bpy.context.scene.frame_set(11)
    assert layer.error.startswith("fold size 1e-06 is under this cloth's edge length"), layer.error
    assert "raise the fold size" in layer.error and stack.foldsmooth.last_error == ""
    np.testing.assert_allclose(evaluated_positions(stack.foldsmooth.output, 11), evaluated_positions(stack, 11), atol=1e-5)
    layer.fold_size = good
    layer.thickness = 50.0
    bpy.context.scene.frame_set(12)
    assert layer.error.startswith("collision thickness 50 is over a quarter of the cloth's size"), layer.error
    assert "lower the thickness" in layer.error
    layer.thickness = 0.005
    bpy.context.scene.frame_set(13)
    assert layer.error == ""
    layer.use_smooth_width, layer.smooth_width = True, 1e-9
    bpy.context.scene.frame_set(14)
    assert layer.error.startswith("smoothing width 1e-06 is under this cloth's edge length"), layer.error
    layer.use_smooth_width = False
    layer.use_fold_height, layer.fold_height = True, 100.0
    bpy.context.scene.frame_set(15)
    assert layer.error.startswith("fold height 100 is over a quarter of the cloth's size"), layer.error
    layer.use_fold_height = False
    bpy.context.scene.frame_set(16)
    assert layer.error == ""


def test_a_fold_size_or_smoothing_width_wider_than_the_cloth_is_the_layer_message(stack):
    """A fold size (or the smoothing width that follows it) over the cloth's size flattened the whole
    drape, silently: a tester's 2 m sheet on a torus went 1.4 m off the simulation with fold size 5
    on Smooth Small Folds (Smooth Big Folds refused it only because its detection would take too many
    iterations). Each is the layer's message; the layer comes back once fixed."""
    layer = stack.foldsmooth.layers[0]
    good = layer.fold_size
    size = float(np.linalg.norm(np.ptp(local_positions(stack.data), axis=0)))
    layer.fold_size = 1.2 * size  # the smoothing width follows it
    bpy.context.scene.frame_set(11)
    assert layer.error.startswith(f"fold size {1.2 * size:.4g} is over the cloth's size"), layer.error
    assert "lower the fold size" in layer.error and stack.foldsmooth.last_error == ""
    np.testing.assert_allclose(evaluated_positions(stack.foldsmooth.output, 11), evaluated_positions(stack, 11), atol=1e-5)
    layer.fold_size = good
    layer.use_smooth_width, layer.smooth_width = True, 1.5 * size
    bpy.context.scene.frame_set(12)
    assert layer.error.startswith(f"smoothing width {1.5 * size:.4g} is over the cloth's size"), layer.error
    layer.use_smooth_width = False
    bpy.context.scene.frame_set(13)
    assert layer.error == ""


def test_rest_object_with_another_vertex_count(stack):
    bpy.ops.mesh.primitive_plane_add()
    stack.foldsmooth.rest_source = "OBJECT"
    stack.foldsmooth.rest_object = bpy.context.object
    _unchanged_after(stack, 11)
    assert "has 4 vertices, the cloth has 2304" in stack.foldsmooth.last_error


def test_topology_change_mid_animation(stack):
    stack.modifiers.new("Subdivision", "SUBSURF")
    _unchanged_after(stack, 11)
    assert "the modifiers after the cloth of 'Cloth' (Subdivision) give it" in stack.foldsmooth.last_error


def test_nan_in_the_evaluated_cloth(stack):
    wave = stack.modifiers.new("Wave", "DISPLACE")
    wave.strength = float("nan")
    _unchanged_after(stack, 11)
    assert "NaN or infinite positions" in stack.foldsmooth.last_error


def test_out_of_range_settings_from_python(stack, addon):
    layer = stack.foldsmooth.layers[0]
    layer.hysteresis = True
    layer.leave_ratio = 1.0  # the property's bound is the closure of the core's (0, 1)
    bpy.context.scene.frame_set(11)
    assert layer.error.startswith("leave_ratio: must be over 0 and under 1, not 1.0")
    layer.leave_ratio = 0.7
    layer.weight_step = 0.0  # the property allows it: the layer's error, and the render's pre-roll runs
    bpy.context.scene.frame_set(11)
    assert layer.error.startswith("weight_step: must be over 0 and at most 1, not 0.0")
    assert addon.bake.default_preroll([stack]) >= 0  # (it divided by the step)
    layer.weight_step = 0.25
    layer.smooth_method = "TAUBIN"
    layer.smooth_lambda, layer.smooth_mu = 0.8, -0.5
    bpy.context.scene.frame_set(12)
    assert "mu (μ) must satisfy" in layer.error
    layer.factor = 7.0
    assert layer.factor == 1.0  # Blender clamps to the core's closed range


def test_source_and_cache_untouched_by_errors(stack):
    before = [evaluated_positions(stack, f) for f in (5, 20)]
    stack.foldsmooth.body = stack
    for f in range(1, 25):
        bpy.context.scene.frame_set(f)
    after = [evaluated_positions(stack, f) for f in (5, 20)]
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("how", ["itself", "its mesh"])
def test_an_output_that_is_the_cloth_writes_nothing(stack, how):
    """An output set to the cloth itself, or to an object sharing its mesh (an Alt+D copy), is the
    stack's message and nothing is written: the cloth's mesh moved 0.35 m in 10 frames."""
    mesh = stack.data
    rest = local_positions(mesh)
    before = [evaluated_positions(stack, f) for f in (5, 20)]
    if how == "itself":
        stack.foldsmooth.output = stack
    else:
        twin = bpy.data.objects.new("Twin", mesh)
        bpy.context.scene.collection.objects.link(twin)
        stack.foldsmooth.output = twin
    for f in range(1, 25):
        bpy.context.scene.frame_set(f)
        assert "is the cloth itself or shares its mesh" in stack.foldsmooth.last_error
    np.testing.assert_array_equal(local_positions(mesh), rest)
    for a, b in zip(before, [evaluated_positions(stack, f) for f in (5, 20)]):
        np.testing.assert_array_equal(a, b)


def test_a_body_not_in_the_scene_says_so(stack):
    """A body in the file but not in the scene (appending the cloth alone brings its body into the
    file only): the message says to link it (it said the body was disabled in viewports)."""
    body = stack.foldsmooth.body
    for collection in list(body.users_collection):
        collection.objects.unlink(body)
    bpy.context.scene.frame_set(12)
    assert stack.foldsmooth.last_error.startswith(f"the body '{body.name}' is not in scene 'Scene': link it")


def test_an_error_is_printed_once_and_other_stacks_go_on(stack, capfd):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=10, y_subdivisions=10, location=(3, 0, 0))
    other = bpy.context.object
    bpy.ops.foldsmooth.stack_add(preset="smooth-all")
    stack.foldsmooth.body = stack  # an error on the cloth's stack
    capfd.readouterr()
    for f in range(11, 16):
        bpy.context.scene.frame_set(f)
    printed = capfd.readouterr().out
    assert printed.count("FoldSmooth: Cloth: the body 'Cloth' is the cloth itself") == 1, printed
    assert other.foldsmooth.last_error == "" and other.foldsmooth.last_frame == 15


def test_bodies_are_read_only_for_enabled_colliding_layers(stack, addon):
    """A disabled layer with collision on, beside one with collision off, builds no body."""
    bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds")
    first, second = stack.foldsmooth.layers
    first.use_collision, second.enabled = False, False
    addon.body_query.clear_cache()
    bpy.context.scene.frame_set(11)
    assert stack.foldsmooth.last_error == "" and "Body" not in addon.body_query._cache
    second.enabled = True
    bpy.context.scene.frame_set(12)
    assert "Body" in addon.body_query._cache


def test_modifiers_after_the_cloth_move_to_the_output(addon, cloth_blend):
    """Cloth then Subdivision Surface, the usual set-up: the stack reads a subdivided cloth that
    its output cannot hold, says which modifiers and what to do; moving them to the output makes
    the stack smooth the cloth as simulated, the subdivision then applying to the result."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    scene.frame_set(FRAMES[0])
    subsurf = cloth.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels = 1
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    scene.frame_set(FRAMES[0] + 5)
    assert "the modifiers after the cloth of 'Cloth' (Subdivision) give it" in stack.last_error
    assert "Move Modifiers to Output" in stack.last_error and "topology changed" not in stack.last_error
    assert bpy.ops.foldsmooth.move_modifiers() == {"FINISHED"}
    assert not (subsurf.show_viewport or subsurf.show_render) and "Subdivision" in cloth.modifiers
    out = stack.output
    assert [m.type for m in out.modifiers] == ["SUBSURF"] and out.modifiers[0].levels == 1
    scene.frame_set(FRAMES[0] + 6)
    assert stack.last_error == "" and json.loads(stack.last_stats)["layers"][0]["smoothed"] > 0
    dg = bpy.context.evaluated_depsgraph_get()
    assert len(out.evaluated_get(dg).data.vertices) > len(out.data.vertices)  # subdivided output
    assert not addon.evaluate.modifiers_after_cloth(cloth)
    assert bpy.ops.foldsmooth.move_modifiers.poll() is False  # nothing left to move
    # the panel says the collision holds for the cloth before the moved Subdivision, with a body only
    stack.body, stack.body_collection = None, None
    assert addon.bake.after_collision(cloth) == ""
    stack.body = bpy.data.objects["Body"]
    assert addon.bake.after_collision(cloth).startswith(f"'{out.name}' applies Subdivision after FoldSmooth")
    subsurf_out = out.modifiers[0]
    subsurf_out.show_viewport = subsurf_out.show_render = False
    assert addon.bake.after_collision(cloth) == ""


def test_a_modifier_before_the_cloth_that_adds_vertices(addon):
    """The cloth simulates the subdivided mesh: the output takes that mesh, the stack runs on it
    (without a rest shape: the source's mesh is not what is simulated)."""
    from cloth_scene import build_cloth_scene
    scene, cloth, body = build_cloth_scene(res=12)
    subsurf = cloth.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels = 1
    with bpy.context.temp_override(object=cloth):
        bpy.ops.object.modifier_move_to_index(modifier="Subdivision", index=0)
    for f in range(1, 8):
        scene.frame_set(f)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    scene.frame_set(8)
    dg = bpy.context.evaluated_depsgraph_get()
    simulated = len(cloth.evaluated_get(dg).data.vertices)
    assert simulated > len(cloth.data.vertices) and len(stack.output.data.vertices) == simulated
    assert stack.last_error == "" and json.loads(stack.last_stats)["layers"][0]["smoothed"] > 0
    m = np.array(stack.output.matrix_world, np.float32)
    smoothed = local_positions(stack.output.data) @ m[:3, :3].T + m[:3, 3]
    moved = np.linalg.norm(smoothed - evaluated_positions(cloth, 8), axis=1)
    assert 1e-4 < moved.max() < 0.2  # smoothed, in place


def test_a_source_disabled_in_viewports(stack):
    """Blender does not evaluate an object disabled in viewports (the monitor icon): its cloth
    would not simulate and FoldSmooth would smooth its rest shape. The eye keeps it evaluated;
    bodies are evaluated either way (the stack's body property brings them into the depsgraph)."""
    stack.hide_set(True)
    bpy.context.scene.frame_set(11)
    assert stack.foldsmooth.last_error == "" and stack.foldsmooth.last_frame == 11
    stack.hide_set(False)
    stack.hide_viewport = True
    _unchanged_after(stack, 12)
    assert "'Cloth' is disabled in viewports (the monitor icon)" in stack.foldsmooth.last_error
    assert "hide it with the eye instead" in stack.foldsmooth.last_error
    stack.hide_viewport = False
    body = stack.foldsmooth.body
    body.hide_viewport = True
    bpy.context.scene.frame_set(13)
    assert stack.foldsmooth.last_error == "" and body.evaluated_get(bpy.context.evaluated_depsgraph_get()).is_evaluated
    # in a collection the view layer excludes: said so (it said to use the eye, which was no help)
    _into_excluded_collection(stack)
    bpy.context.scene.frame_set(14)
    assert stack.foldsmooth.last_error.startswith("'Cloth' is in no collection view layer 'ViewLayer' evaluates"), \
        stack.foldsmooth.last_error


def test_operators_on_the_output_say_when_it_is_gone(stack):
    bpy.data.objects.remove(stack.foldsmooth.output)
    bpy.context.view_layer.objects.active = stack
    for op in (bpy.ops.foldsmooth.freeze, bpy.ops.foldsmooth.paint_mask, bpy.ops.foldsmooth.move_modifiers):
        assert "The stack has no output object" in _poll_message(op)
    bpy.context.scene.frame_set(11)
    assert "the output object is missing" in stack.foldsmooth.last_error


def test_a_body_blender_does_not_evaluate(stack, addon, tmp_path):
    """A body disabled in viewports (and no cloth's collider, which Blender evaluates for the
    cloth) is in the depsgraph only because the stack points at it, without its modifiers,
    armature or animation: with a modifier, the stack says so, as the body or in its collection;
    a still mesh is used as it stands."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.4)
    proxy = bpy.context.object
    proxy.modifiers.new("Subdivision", "SUBSURF")
    proxy.hide_viewport = True
    stack.foldsmooth.body = proxy
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "hidden.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "hidden.blend"))
    cloth, proxy = bpy.data.objects["Cloth"], bpy.data.objects["Sphere"]
    _unchanged_after(cloth, 11)
    assert "the body 'Sphere' is disabled in viewports" in cloth.foldsmooth.last_error
    coll = bpy.data.collections.new("Bodies")
    bpy.context.scene.collection.children.link(coll)
    coll.objects.link(proxy)
    cloth.foldsmooth.body, cloth.foldsmooth.body_collection = None, coll
    bpy.context.scene.frame_set(12)
    assert "the body 'Sphere' is disabled in viewports" in cloth.foldsmooth.last_error  # as a collection's too
    proxy.modifiers.remove(proxy.modifiers["Subdivision"])  # a still mesh: its mesh data is what it is
    bpy.context.scene.frame_set(13)
    assert cloth.foldsmooth.last_error == ""
    proxy.hide_viewport = False
    bpy.context.scene.frame_set(14)
    assert cloth.foldsmooth.last_error == ""


def test_a_cloth_modifier_off_in_viewports(stack, addon):
    """Off in viewports (on for renders, its cache baked), the cloth Blender evaluates is the
    unsimulated mesh: said, nothing written; an unbaked cloth on in viewports alone is still
    simulated from its first frame by a bake that starts later (the bake reads the viewport's)."""
    cloth = stack.modifiers["Cloth"]
    cloth.show_viewport = False
    _unchanged_after(stack, 11)
    assert "the Cloth modifier of 'Cloth' is off in viewports" in stack.foldsmooth.last_error
    cloth.show_viewport, cloth.show_render = True, False
    bpy.context.scene.frame_set(12)
    assert stack.foldsmooth.last_error == ""
    assert addon.bake.simulation_start(stack) is None  # baked
    with bpy.context.temp_override(scene=bpy.context.scene, point_cache=cloth.point_cache):
        bpy.ops.ptcache.free_bake()
    assert addon.bake.simulation_start(stack) == cloth.point_cache.frame_start
