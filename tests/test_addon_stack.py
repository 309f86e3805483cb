"""The Blender side through the installed extension: a stack on a simulated cloth, played frame
by frame through the handler, against the core run directly on the same frames."""

import json
import numpy as np
import pytest

from addon_fixtures import (FRAMES, attribute_values, evaluated_positions, local_positions,
                            vertex_group_weights)
from winding import winding_numbers

bpy = pytest.importorskip("bpy")

from foldsmooth_addon.core.pipeline import run_stack  # noqa: E402  (the core, not through the add-on)
from foldsmooth_addon.core.topology import Topology  # noqa: E402

LEVEL = 1.0 / 255


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene, bpy.data.objects["Cloth"], bpy.data.objects["Body"]


def _activate(obj):
    bpy.context.view_layer.objects.active = obj


def _cache(obj):
    return [evaluated_positions(obj, f) for f in range(FRAMES[0], FRAMES[1] + 1)]


def _topology(mesh):
    n = len(mesh.polygons)
    start, size = np.empty(n, np.int64), np.empty(n, np.int64)
    mesh.polygons.foreach_get("loop_start", start)
    mesh.polygons.foreach_get("loop_total", size)
    corners = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", corners)
    return Topology.from_polygons(len(mesh.vertices), start, size, corners)


def _body_arrays(body):
    mesh = body.data
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    m = np.array(body.matrix_world)
    return local_positions(mesh) @ m[:3, :3].T + m[:3, 3], tris.reshape(-1, 3)


def _reference(addon, source, frames, layers):
    """The core's run_stack on the evaluated source, frame by frame with the states carried."""
    from foldsmooth_addon.body_query import bodies_from  # the repository's copy, not the add-on's

    topo = _topology(source.data)
    rest = local_positions(source.data) @ np.array(source.matrix_world)[:3, :3].T + np.array(source.matrix_world)[:3, 3]
    states, result = None, None
    for f in frames:
        p = evaluated_positions(source, f)
        dg = bpy.context.evaluated_depsgraph_get()
        bodies = bodies_from(source.foldsmooth.body, dg) if source.foldsmooth.body else None
        result = run_stack(topo, p, layers, rest.astype(np.float32), None, states, f, bodies)
        states = result.states
    return result


def test_stack_follows_the_simulation_and_writes_weights(addon, cloth_blend):
    scene, cloth, body = _open(cloth_blend)
    before = _cache(cloth)
    mesh_before = local_positions(cloth.data).copy()
    scene.frame_set(FRAMES[0])
    _activate(cloth)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    out = stack.output
    assert out is not None and out.name == "Cloth FoldSmooth" and out.users_collection == cloth.users_collection
    assert len(out.data.vertices) == len(cloth.data.vertices) and not out.hide_get() and not cloth.hide_get()
    stack.body = body
    frames = range(FRAMES[0], FRAMES[1] + 1)
    for f in frames:
        scene.frame_set(f)
    assert stack.last_error == "" and stack.last_frame == FRAMES[1] and stack.history
    stats = json.loads(stack.last_stats)["layers"][0]
    assert stats["seeds"] > 0 and stats["smoothed"] > 0

    layer = stack.layers[0]
    core_layer = addon.settings.layer_settings(layer)
    ref = _reference(addon, cloth, frames, [core_layer])
    m = np.array(out.matrix_world)
    got = local_positions(out.data) @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose(got, ref.positions, atol=2e-5)
    src = evaluated_positions(cloth, FRAMES[1])
    moved = np.linalg.norm(got - src, axis=1)
    res = ref.layers[0]
    assert moved.max() > 1e-3  # the output is not the simulation
    assert moved[res.w_s == 0].max(initial=0) < moved.max() * 0.05  # nothing moves where w_s = 0 (up to pushes)

    fold, smooth = addon.evaluate.group_names(layer.name)
    for name, w in ((fold, res.w_f), (smooth, res.w_s)):
        np.testing.assert_allclose(vertex_group_weights(out, name), w, atol=LEVEL / 2 + 1e-6)
        np.testing.assert_allclose(attribute_values(out.data, addon.evaluate.attribute_name(name)), w, atol=1e-6)
    assert vertex_group_weights(out, fold).max() == pytest.approx(1.0)

    verts, tris = _body_arrays(body)
    assert (winding_numbers(got, verts, tris) < 0.5).all()  # no output vertex inside the body
    assert stats["inside_after"] == 0

    np.testing.assert_array_equal(local_positions(cloth.data), mesh_before)
    after = _cache(cloth)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


def test_two_layers_equal_run_stack_and_reorder(addon, cloth_blend):
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    bpy.ops.foldsmooth.layer_add(preset="cleanup-crumpling")
    stack = cloth.foldsmooth
    assert [layer.name for layer in stack.layers] == ["Smooth Small Folds", "Clean Up Crumpling"]
    frame = 20
    out = stack.output

    def result():
        scene.frame_set(frame)
        m = np.array(out.matrix_world)
        return local_positions(out.data) @ m[:3, :3].T + m[:3, 3]

    both = result()
    layers = [addon.settings.layer_settings(layer) for layer in stack.layers]
    ref = _reference(addon, cloth, [frame], layers)
    np.testing.assert_allclose(both, ref.positions, atol=2e-5)

    stack.active_layer_index = 1
    assert bpy.ops.foldsmooth.layer_move(direction="UP") == {"FINISHED"}
    assert [layer.name for layer in stack.layers] == ["Clean Up Crumpling", "Smooth Small Folds"]
    scene.frame_set(frame + 5)  # then a jump back: the frame is computed without history, as the reference
    swapped = result()
    ref_swapped = _reference(addon, cloth, [frame], layers[::-1])
    np.testing.assert_allclose(swapped, ref_swapped.positions, atol=2e-5)
    assert np.abs(swapped - both).max() > 1e-6  # the order matters

    stack.layers[0].enabled = False
    scene.frame_set(frame + 5)
    single = result()
    np.testing.assert_allclose(single, _reference(addon, cloth, [frame], layers[:1]).positions, atol=2e-5)
    assert "Clean Up Crumpling Fold" in out.vertex_groups  # groups of a disabled layer stay (last written)


def test_keyframes_and_drivers_stay_with_their_layer(addon, cloth_blend):
    """A Factor keyed on a layer and a driver on another's Keep stay with their layers when a
    layer moves, is duplicated (the copy gets the keys, not the driver) or is removed (its curves
    go with it), as a modifier's do; Blender addresses them by the layer's place
    (``foldsmooth.layers[1].factor``): moved as they were, a fade drove another preset."""
    scene, cloth, _ = _open(cloth_blend)
    _activate(cloth)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    stack = cloth.foldsmooth
    for preset in ("smooth-small-folds", "smooth-big-folds", "cleanup-crumpling"):
        assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    small, big, crumple = stack.layers
    big.factor = 0.0
    big.keyframe_insert("factor", frame=1)
    big.factor = 1.0
    big.keyframe_insert("factor", frame=21)
    driver = crumple.driver_add("smooth_keep").driver
    driver.type, driver.expression = "SCRIPTED", "0.25"

    def seen():
        out = {}
        for f in (1, 11):
            scene.frame_set(f)
            out[f] = [(layer.name, round(layer.factor, 3), round(layer.smooth_keep, 3)) for layer in stack.layers]
        return out

    keep = {layer.name: round(layer.smooth_keep, 3) for layer in stack.layers}
    before = seen()
    assert before[1][1] == ("Smooth Big Folds", 0.0, keep["Smooth Big Folds"]) and before[11][1][1] == 0.5
    assert before[1][2][2] == 0.25  # the driver
    stack.active_layer_index = 1
    assert bpy.ops.foldsmooth.layer_move(direction="UP") == {"FINISHED"}
    moved = seen()
    assert moved[1] == [before[1][1], before[1][0], before[1][2]] and moved[11] == [before[11][1], before[11][0], before[11][2]]
    stack.active_layer_index = 0
    assert bpy.ops.foldsmooth.layer_duplicate() == {"FINISHED"}
    copied = seen()
    assert [row[1:] for row in copied[11]] == [(0.5, keep["Smooth Big Folds"]), (0.5, keep["Smooth Big Folds"]),
                                               (1.0, keep["Smooth Small Folds"]), (1.0, 0.25)], copied
    assert copied[1][1][1] == 0.0  # keyed, not the value it had when copied (0.5, on frame 11)
    stack.active_layer_index = 0
    assert bpy.ops.foldsmooth.layer_remove() == {"FINISHED"}
    stack.active_layer_index = 1
    assert bpy.ops.foldsmooth.layer_remove() == {"FINISHED"}  # Smooth Small Folds: nothing keyed
    left = seen()
    assert [row[:2] for row in left[11]] == [("Smooth Big Folds.001", 0.5), ("Clean Up Crumpling", 1.0)]
    assert left[1][1][2] == 0.25
    stack.active_layer_index = 0
    assert bpy.ops.foldsmooth.layer_remove() == {"FINISHED"}
    assert cloth.animation_data.drivers[0].data_path == "foldsmooth.layers[0].smooth_keep"
    assert bpy.ops.foldsmooth.stack_remove() == {"FINISHED"}
    assert len(cloth.animation_data.drivers) == 0  # a new stack's layers are not driven by the old one's


def test_a_driver_reading_a_layer_reads_it_after_the_layers_move(addon, cloth_blend):
    """A driver on the second layer's Factor reads the first layer's (1 - f): moved down, the
    first layer is still what it reads (the variable kept its place and read the driven layer
    itself: a dependency cycle and the wrong Factor)."""
    scene, cloth, _ = _open(cloth_blend)
    _activate(cloth)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    stack = cloth.foldsmooth
    for preset in ("smooth-small-folds", "smooth-big-folds"):
        assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    stack.layers[0].factor = 0.3
    driver = stack.layers[1].driver_add("factor").driver
    driver.type, driver.expression = "SCRIPTED", "1 - f"
    var = driver.variables.new()
    var.name, var.type = "f", "SINGLE_PROP"
    var.targets[0].id, var.targets[0].data_path = cloth, "foldsmooth.layers[0].factor"
    scene.frame_set(2)
    assert stack.layers[1].factor == pytest.approx(0.7)
    stack.active_layer_index = 0
    assert bpy.ops.foldsmooth.layer_move(direction="DOWN") == {"FINISHED"}
    scene.frame_set(3)
    assert [(layer.name, round(layer.factor, 3)) for layer in stack.layers] == [
        ("Smooth Big Folds", 0.7), ("Smooth Small Folds", 0.3)]
    assert var.targets[0].data_path == "foldsmooth.layers[1].factor"
    stack.active_layer_index = 1
    assert bpy.ops.foldsmooth.layer_remove() == {"FINISHED"}  # what it read is gone: it reads nothing
    assert cloth.animation_data.drivers[0].driver.variables[0].targets[0].data_path == ""


def test_a_layer_removed_on_one_object_leaves_a_shared_actions_other_user(addon, cloth_blend):
    """Two cloths playing one action (its slot too): removing a layer on one makes that one's
    action its own first, and the other plays its keys as before (renumbered in place, the
    other's second layer lost its keys and its first played the removed layer's fade)."""
    scene, cloth, _ = _open(cloth_blend)
    twin = cloth.copy()
    twin.data = cloth.data.copy()
    scene.collection.objects.link(twin)
    for obj in (cloth, twin):
        _activate(obj)
        if not obj.foldsmooth.uid:
            assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
        obj.foldsmooth.layers.clear()
        for preset in ("smooth-small-folds", "smooth-big-folds"):
            assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    for index, values in ((0, (0.1, 0.2)), (1, (0.7, 0.8))):
        for frame, value in zip((1, 10), values):
            cloth.foldsmooth.layers[index].factor = value
            cloth.keyframe_insert(f"foldsmooth.layers[{index}].factor", frame=frame)
    twin.animation_data_create()
    twin.animation_data.action = cloth.animation_data.action
    if hasattr(twin.animation_data, "action_slot"):
        twin.animation_data.action_slot = cloth.animation_data.action_slot

    def factors(obj):
        out = []
        for frame in (1, 10):
            scene.frame_set(frame)
            out.append([round(layer.factor, 3) for layer in obj.foldsmooth.layers])
        return out

    assert factors(twin) == [[0.1, 0.7], [0.2, 0.8]]
    _activate(cloth)
    cloth.foldsmooth.active_layer_index = 0
    assert bpy.ops.foldsmooth.layer_remove() == {"FINISHED"}
    assert factors(cloth) == [[0.7], [0.8]] and factors(twin) == [[0.1, 0.7], [0.2, 0.8]]


def _count_ours(name):
    return sum(1 for fn in getattr(bpy.app.handlers, name) if "foldsmooth" in getattr(fn, "__module__", ""))


def test_save_reload_plays_again_and_handlers_are_counted(addon, cloth_blend, tmp_path):
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds")
    stack = cloth.foldsmooth
    stack.body = body
    stack.layers[0].factor = 0.8
    for f in range(1, 11):
        scene.frame_set(f)
    expected = local_positions(stack.output.data).copy()
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert _count_ours("frame_change_post") == 1

    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert _count_ours("frame_change_post") == 1 and _count_ours("load_post") == 1
    cloth = bpy.data.objects["Cloth"]
    stack = cloth.foldsmooth
    assert stack.layers[0].factor == pytest.approx(0.8) and stack.body.name == "Body"
    assert stack.layers[0].preset == "smooth-big-folds"
    assert stack.last_frame == 0  # runtime state is not saved
    for f in range(1, 11):
        bpy.context.scene.frame_set(f)
    np.testing.assert_allclose(local_positions(stack.output.data), expected, atol=1e-6)

    import addon_utils
    addon_utils.disable(addon.__name__, default_set=True)
    assert _count_ours("frame_change_post") == 0 and _count_ours("load_post") == 0
    addon_utils.enable(addon.__name__, default_set=True)
    addon_utils.enable(addon.__name__, default_set=True)  # twice: still one handler
    assert _count_ours("frame_change_post") == 1
    addon.handlers.register()  # registering again (a reload of the module) replaces, never doubles
    assert _count_ours("frame_change_post") == 1 and _count_ours("depsgraph_update_post") == 1


def test_factory_settings_leave_no_handler(addon):
    names = [name for name, _ in addon.handlers._HANDLERS]
    assert {"render_complete", "render_cancel"} <= set(names) and all(_count_ours(name) == 1 for name in names)
    bpy.ops.wm.read_factory_settings(use_empty=True)  # unloads extensions (the fixture enables it again)
    assert [name for name in names if _count_ours(name)] == []


def _camera(scene, width, height):
    """A camera looking down at the cloth, the render ``width`` x ``height`` pixels."""
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    cam.location = (0.0, -3.2, 2.4)
    cam.rotation_euler = (np.radians(58), 0.0, 0.0)
    scene.camera = cam


def test_render_animation_shows_the_smoothed_cloth(addon, cloth_blend, tmp_path):
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-all")
    stack = cloth.foldsmooth
    stack.layers[0].use_smooth_width = False
    stack.layers[0].smooth_iterations = 60
    out = stack.output
    scene.render.engine = "BLENDER_WORKBENCH"
    _camera(scene, 96, 96)
    body.hide_render = True

    def still(path):
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        return _pixels(path)

    scene.frame_set(30)
    out.hide_render = True
    source_img = still(tmp_path / "source.png")
    out.hide_render, cloth.hide_render = False, True
    scene.frame_set(1)  # the output now holds frame 1: the animation render must update it
    stale = still(tmp_path / "stale.png")
    scene.frame_start, scene.frame_end = 29, 30
    scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    anim = _pixels(tmp_path / "anim_0030.png")
    assert scene.render.use_lock_interface
    assert np.abs(anim - source_img).mean() > 1e-3  # the smoothed cloth, not the simulation
    assert np.abs(anim - source_img).mean() < 0.5 * np.abs(stale - source_img).mean()  # frame 30, not stale 1


def test_an_output_parented_to_an_animated_rig_renders_where_it_plays(addon, cloth_blend, tmp_path):
    """The output parented to an animated empty (a layout rig): each frame an animation render
    writes is, in the output's space on that frame, what playback shows (the render wrote it in
    the space of the window's frame: 2.4 m off)."""
    scene, cloth, _ = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    out = cloth.foldsmooth.output
    rig = bpy.data.objects.new("Rig", None)
    scene.collection.objects.link(rig)
    out.parent = rig
    for f, x in ((1, 0.0), (30, 3.0)):
        rig.location.x = x
        rig.keyframe_insert("location", index=0, frame=f)
    played = {}
    for f in range(1, 31):
        scene.frame_set(f)
        m = np.array(out.matrix_world)
        played[f] = local_positions(out.data) @ m[:3, :3].T + m[:3, 3]
    scene.frame_set(1)
    rendered = {}

    def post(scene_, *_):
        rendered[scene_.frame_current] = local_positions(out.data).copy()

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 16
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.frame_start, scene.frame_end = 20, 22
    scene.render.filepath = str(tmp_path / "rig_")
    bpy.app.handlers.render_post.append(post)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(post)
    assert sorted(rendered) == [20, 21, 22]
    for f, local in rendered.items():
        scene.frame_set(f)
        m = np.array(out.matrix_world)
        assert np.abs(local @ m[:3, :3].T + m[:3, 3] - played[f]).max() < 1e-5, f


def _cycles_shot(scene, cloth, body, tmp_path):
    """Cycles on the CPU, tiny and fast, a camera on the cloth, the source and body hidden from
    renders (the output is what renders)."""
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising, scene.cycles.seed = "CPU", 2, False, 1
    _camera(scene, 48, 36)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 4.0
    sun.rotation_euler = (np.radians(40), 0.0, np.radians(30))
    scene.collection.objects.link(sun)
    cloth.hide_render = body.hide_render = True


def _render_frames(scene, folder, first, last):
    scene.frame_start, scene.frame_end = first, last
    scene.render.filepath = str(folder / "f_")
    bpy.ops.render.render(animation=True)
    return {f: _pixels(folder / f"f_{f:04d}.png") for f in range(first, last + 1)}


def test_cycles_persistent_data_and_motion_blur_render_the_live_output(addon, cloth_blend, tmp_path):
    """Cycles with Persistent Data rendered a live output as on its first frame all through, and
    gave it no motion blur (a plain mesh is static to it): each frame now renders as without
    Persistent Data (which is back on once the render ends), and motion blur blurs the output
    (the stack adds an inert Wave modifier for the render, gone after it)."""
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    out = cloth.foldsmooth.output
    _cycles_shot(scene, cloth, body, tmp_path)
    plain = _render_frames(scene, tmp_path / "plain", 20, 22)
    assert np.abs(plain[22] - plain[20]).mean() > 1e-3  # the case: the cloth moves
    scene.render.use_persistent_data = True
    kept = _render_frames(scene, tmp_path / "kept", 20, 22)
    assert scene.render.use_persistent_data
    for f in (21, 22):
        assert np.abs(kept[f] - plain[f]).mean() < 0.1 * np.abs(plain[f] - plain[20]).mean(), f
    scene.render.use_persistent_data = False
    scene.render.use_motion_blur = True
    blurred = _render_frames(scene, tmp_path / "blurred", 21, 21)[21]
    assert np.abs(blurred - plain[21]).mean() > 0.2 * np.abs(plain[22] - plain[21]).mean()
    assert [m.name for m in out.modifiers] == []
    # first in the stack: after a Subdivision Surface (adaptive in Cycles) it turned that off
    out.modifiers.new("Subdivision", "SUBSURF")
    seen = []

    def post(*_):
        seen.append([m.name for m in out.modifiers])

    bpy.app.handlers.render_post.append(post)
    try:
        _render_frames(scene, tmp_path / "subdivided", 21, 21)
    finally:
        bpy.app.handlers.render_post.remove(post)
    assert seen == [[addon.handlers.MOTION_MODIFIER, "Subdivision"]] and [m.name for m in out.modifiers] == ["Subdivision"]


def test_a_shutter_of_two_frames_keeps_each_rendered_frame_as_playback(addon, cloth_blend, tmp_path):
    """Cycles' motion blur with a shutter of 2 evaluates the whole frames beside the one it renders
    (10, then 9 and 11, then 10 again): those are shown, not kept, so every rendered frame has its
    history and is what playback gives it (each was a jump: every frame computed without history)."""
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    bpy.ops.foldsmooth.stack_add()
    bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds")
    stack = cloth.foldsmooth
    played = {}
    for f in range(1, 14):
        scene.frame_set(f)
        played[f] = local_positions(stack.output.data).copy()
    _cycles_shot(scene, cloth, body, tmp_path)
    scene.cycles.samples = 1
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 2.0
    for f in range(1, 10):
        scene.frame_set(f)
    rendered = {}

    def post(scene_, *_):
        rendered[scene_.frame_current] = (local_positions(stack.output.data).copy(), stack.history)

    bpy.app.handlers.render_post.append(post)
    try:
        _render_frames(scene, tmp_path / "shutter", 10, 13)
    finally:
        bpy.app.handlers.render_post.remove(post)
    assert sorted(rendered) == [10, 11, 12, 13]
    for f, (positions, history) in rendered.items():
        assert history, f
        np.testing.assert_allclose(positions, played[f], atol=1e-6, err_msg=f"frame {f}")


def _pixels(path):
    img = bpy.data.images.load(str(path))
    px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(-1, 4)[:, :3]


def test_the_panel_says_when_an_edit_would_re_simulate_the_cloth(addon, cloth_blend):
    """Blender resets an unbaked cloth cache on any edit of the cloth object: the stack's
    settings live there, so the panel asks for a baked cache; a baked one gives no hint."""
    from cloth_scene import build_cloth_scene
    _, cloth, _ = _open(cloth_blend)
    assert cloth.modifiers["Cloth"].point_cache.is_baked and addon.evaluate.unbaked_cache(cloth) == ""
    _, cloth, _ = build_cloth_scene(res=8)
    hint = addon.evaluate.unbaked_cache(cloth)
    assert "'Cloth'" in hint and "not baked" in hint and "bake the cloth first" in hint
    cloth.modifiers.remove(cloth.modifiers["Cloth"])
    assert addon.evaluate.unbaked_cache(cloth) == ""  # no cloth, no cache to lose


def test_add_picks_what_the_cloth_collides_with(addon, cloth_blend):
    scene, cloth, body = _open(cloth_blend)
    _activate(cloth)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert cloth.foldsmooth.body == body and cloth.foldsmooth.body_collection is None  # the one collider
    bpy.ops.foldsmooth.stack_remove(delete_output=True)
    other = body.copy()  # a second collider: ambiguous, nothing is picked
    scene.collection.objects.link(other)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert cloth.foldsmooth.body is None and cloth.foldsmooth.body_collection is None
    assert "2 collision objects in the scene: pick the body" in addon.ops_layers.default_body(cloth, scene)[2]
    bpy.ops.foldsmooth.stack_remove(delete_output=True)
    colliders = bpy.data.collections.new("Colliders")
    colliders.objects.link(body)
    cloth.modifiers["Cloth"].collision_settings.collection = colliders  # the cloth's own choice wins
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert cloth.foldsmooth.body is None and cloth.foldsmooth.body_collection == colliders


def test_pinned_vertices_keep_the_simulation(addon):
    """The cloth's pin group attaches it to the character: smoothing leaves fully pinned vertices
    where the simulation put them (partly pinned ones move less), unless Keep Pins is off."""
    from cloth_scene import build_cloth_scene
    scene, cloth, _ = build_cloth_scene(res=20)
    pin = cloth.vertex_groups.new(name="Pin")
    pin.add(list(range(105, 115)), 1.0, "REPLACE")  # part of a row inside the cloth
    pin.add(list(range(245, 255)), 0.5, "REPLACE")  # part of another, half pinned
    cloth.modifiers["Cloth"].settings.vertex_group_mass = "Pin"
    for f in range(1, 13):
        scene.frame_set(f)
    _activate(cloth)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    m = np.array(stack.output.matrix_world, np.float32)

    def moved(frame):
        scene.frame_set(frame)
        out = local_positions(stack.output.data) @ m[:3, :3].T + m[:3, 3]
        return np.linalg.norm(out - evaluated_positions(cloth, frame), axis=1)

    kept = moved(12)
    assert stack.last_error == "" and kept[105:115].max() < 1e-5 and kept[:100].max() > 1e-3
    half = kept[245:255].mean()
    assert half > 1e-4  # half pinned: still smoothed, less
    stack.keep_pins = False
    free = moved(12)
    assert free[105:115].max() > 1e-3 and free[245:255].mean() > half


@pytest.mark.parametrize("placed", [False, True])
def test_output_is_the_core_result_in_the_objects_space(addon, placed):
    """Read in world space, written in the output's space: at the origin the positions go through
    unchanged (no conversion), a placed object's through its matrix; both are the core's result."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=24, size=2.0)
    source = bpy.context.object
    wave = source.modifiers.new("Wave", "WAVE")
    wave.height, wave.width, wave.narrowness = 0.05, 0.3, 1.0
    if placed:
        source.location, source.rotation_euler, source.scale = (1.0, -2.0, 0.5), (0.3, 0.2, 1.1), (1.5, 1.5, 1.5)
    _activate(source)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = source.foldsmooth
    bpy.context.scene.frame_set(7)
    assert stack.last_error == ""
    layers = [addon.settings.layer_settings(layer) for layer in stack.layers]
    m = np.array(source.matrix_world)
    rest = (local_positions(source.data) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
    ref = run_stack(_topology(source.data), evaluated_positions(source, 7), layers, rest, [None], [None], 7, None)
    out = stack.output
    got = local_positions(out.data)
    assert np.linalg.norm(ref.positions - evaluated_positions(source, 7), axis=1).max() > 1e-3  # smoothed
    if placed:
        mo = np.array(out.matrix_world)
        np.testing.assert_allclose(got @ mo[:3, :3].T + mo[:3, 3], ref.positions, atol=2e-5)
    else:
        np.testing.assert_array_equal(got, ref.positions)
