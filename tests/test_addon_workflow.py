"""An artist's everyday edits around a live stack, through the installed extension: the cloth
duplicated with its stack, a motion-blurred render's sub-frames, a body deleted and the file
opened again, mask weights edited in Edit Mode, layers renamed, a script that leaves no layer
active, the same error on every frame."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from addon_fixtures import FRAMES, evaluated_positions, local_positions

bpy = pytest.importorskip("bpy")


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene, bpy.data.objects["Cloth"]


def _stack(cloth, preset="smooth-small-folds"):
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    assert cloth.foldsmooth.body is not None  # the scene's one collision object
    return cloth.foldsmooth


def _world(obj):
    m = np.array(obj.matrix_world)
    return local_positions(obj.data) @ m[:3, :3].T + m[:3, 3]


def _play(scene, stack, frames):
    out = {}
    for f in frames:
        scene.frame_set(f)
        assert stack.last_error == "", stack.last_error
        out[f] = _world(stack.output)
    return out


@pytest.fixture
def played(addon, cloth_blend):
    """Frames 1-14 of a one-layer stack played from frame 1 in a freshly opened file."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    return _play(scene, stack, range(1, 15))


def test_a_duplicated_cloth_gets_a_stack_and_output_of_its_own(addon, cloth_blend, played):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    _play(scene, stack, range(1, 8))
    stack.output.vertex_groups.new(name="Painted")  # a mask painted on the output
    uids = (stack.uid, stack.layers[0].uid)
    for obj in bpy.context.view_layer.objects.selected:
        obj.select_set(False)
    cloth.select_set(True)
    bpy.context.view_layer.objects.active = cloth
    bpy.ops.object.duplicate()  # Shift+D on the cloth alone: the copy points at the same output
    copy = bpy.context.object
    assert copy != cloth and copy.name == "Cloth.001"
    own = copy.foldsmooth
    assert own.uid not in uids and own.layers[0].uid not in uids and len(own.layers) == 1
    assert own.output is not None and own.output != stack.output and own.output.name == "Cloth.001 FoldSmooth"
    assert own.output.vertex_groups.get("Painted") is not None  # the shared output's masks, copied
    assert (stack.uid, stack.layers[0].uid) == uids
    got = _play(scene, stack, range(8, 15))
    for f in range(8, 15):  # the original's output is its own (the copy's are written after it), with its history
        np.testing.assert_allclose(got[f], played[f], atol=1e-6)
    assert stack.history and own.history and own.last_error == "" and own.last_frame == 14
    bpy.context.view_layer.objects.active = copy
    assert bpy.ops.foldsmooth.stack_remove(delete_output=True) == {"FINISHED"}
    assert "Cloth.001 FoldSmooth" not in bpy.data.objects and stack.output.name == "Cloth FoldSmooth"


def test_a_copy_still_sharing_its_stack_stops_and_leaves_the_original_alone(addon, cloth_blend, played, capfd,
                                                                           tmp_path):
    """A copy holding its original's stack ID that no scene update has mended yet (a script's
    copy, played at once): its frames stop with a message (printed once), the original's play on
    with their own history, a bake of the copy is refused; saved so and opened again, the copy
    has a stack of its own."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    copy = cloth.copy()
    scene.collection.objects.link(copy)
    copy.foldsmooth.uid = stack.uid  # what a copy carries: the ID and the output
    addon.copies.forget()  # as a file load does
    capfd.readouterr()
    got = _play(scene, stack, range(1, 15))
    for f in range(1, 15):
        np.testing.assert_allclose(got[f], played[f], atol=1e-6)
    printed = capfd.readouterr().out
    assert printed.count(f"'{copy.name}' is a copy of 'Cloth' and shares its FoldSmooth stack") == 1, printed
    with pytest.raises(addon.bake.BakeError, match="is a copy of 'Cloth'"):
        addon.bake.Bake(scene, [copy], 1, 3, [str(bpy.path.abspath("//copy.pc2"))])
    assert copy.foldsmooth.uid == stack.uid
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "copied.blend"))
    scene, cloth = _open(tmp_path / "copied.blend")
    copy, stack = bpy.data.objects["Cloth.001"], cloth.foldsmooth
    assert copy.foldsmooth.uid != stack.uid and copy.foldsmooth.output not in (None, stack.output)
    assert f"'Cloth.001' (a copy of 'Cloth') now has a stack of its own" in capfd.readouterr().out
    scene.frame_set(15)
    assert copy.foldsmooth.last_error == "" and stack.last_error == ""


def test_motion_blur_sub_frames_leave_each_frame_as_playback_gives_it(addon, cloth_blend, played):
    """A motion-blurred render evaluates frame 10, then 9.75 and 10.25, then 10 again: the
    sub-frames are computed from the neighbouring whole frames' history and not kept, so frame 10
    and the frames after it are playback's (as ``frame_set`` would have them)."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    _play(scene, stack, range(1, 10))
    scene.frame_set(10)
    first = _world(stack.output)
    notes = []
    for frame, sub in ((9, 0.75), (10, 0.25)):
        scene.frame_set(frame, subframe=sub)
        assert stack.last_error == ""
        notes.append(json.loads(stack.last_stats)["note"])
        assert not np.array_equal(_world(stack.output), first) and np.isfinite(_world(stack.output)).all()
    assert notes == ["sub-frame 9.75 (motion blur): from frame 9's history, not kept",
                     "sub-frame 10.25 (motion blur): from frame 10's history, not kept"]
    scene.frame_set(10)
    np.testing.assert_array_equal(_world(stack.output), first)
    got = _play(scene, stack, range(11, 15))
    for f in range(11, 15):
        np.testing.assert_allclose(got[f], played[f], atol=1e-6)
    assert stack.history


def test_a_sub_frame_without_history_is_computed_and_said(addon, cloth_blend):
    """A sub-frame with no whole frame before it (a motion-blurred render's first frame, a script
    sampling 10.5 in a fresh file) is computed without history and said so (it raised a
    TypeError and wrote nothing)."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    addon.runtime.forget_history(stack.uid)
    before = _world(stack.output)
    scene.frame_set(10, subframe=0.5)
    assert stack.last_error == ""
    assert json.loads(stack.last_stats)["note"] == "sub-frame 10.5 (motion blur): without history, not kept"
    assert np.abs(_world(stack.output) - before).max() > 1e-3


def test_rendering_another_scene_with_the_source_hidden_says_why_it_cannot(addon, cloth_blend):
    """The source hidden from renders is read from the window's depsgraph, which evaluates the
    window's scene: rendering another scene cannot read it there, and says so."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    scene.frame_set(5)
    cloth.hide_render = True
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    other = bpy.data.scenes.new("Other")
    bpy.context.window.scene = other
    before = _world(stack.output)
    scene.render.filepath = bpy.path.abspath("//other_")
    bpy.ops.render.render(write_still=False, scene=scene.name)
    assert "is disabled in renders and this render of scene 'Scene' is not the window's scene ('Other')" \
        in stack.last_error
    np.testing.assert_array_equal(_world(stack.output), before)  # nothing written
    bpy.context.window.scene = scene
    bpy.ops.render.render(write_still=False)
    assert stack.last_error == ""


def test_a_deleted_body_is_named_after_the_file_is_opened_again(addon, cloth_blend, tmp_path):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    scene.frame_set(3)
    bpy.data.objects.remove(bpy.data.objects["Body"])
    scene.frame_set(4)
    assert stack.last_error.startswith("the body 'Body' was deleted")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "deleted.blend"))
    scene, cloth = _open(tmp_path / "deleted.blend")
    scene.frame_set(5)
    assert cloth.foldsmooth.body is None
    assert cloth.foldsmooth.last_error.startswith("the body 'Body' was deleted")  # not collision silently off
    cloth.foldsmooth.layers[0].use_collision = False
    scene.frame_set(6)
    assert cloth.foldsmooth.last_error == ""


def test_a_body_renamed_then_deleted_is_named_as_it_was_last(addon, cloth_blend):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    scene.frame_set(3)
    stack.body.name = "Torso"
    scene.frame_set(4)
    bpy.data.objects.remove(bpy.data.objects["Torso"])
    scene.frame_set(5)
    assert stack.last_error.startswith("the body 'Torso' was deleted"), stack.last_error


def test_a_body_cleared_on_purpose_is_no_error(addon, cloth_blend):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    scene.frame_set(3)
    stack.body = None
    scene.frame_set(4)
    assert stack.last_error == "" and stack.body_picked == ""


@pytest.mark.parametrize("limit_moves", [False, True])
def test_mask_weights_edited_in_edit_mode_are_read_again(addon, cloth_blend, limit_moves):
    """A mask painted to 0 lets the cloth go on the next frame, Limit Moves on or off (on, it
    took 4 frames: 0.067, 0.046, 0.025, 0.004 m off)."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth, "smooth-big-folds")
    stack.layers[0].use_move_step = limit_moves
    bpy.ops.foldsmooth.paint_mask()  # the mask group on the output, all 1, in Weight Paint
    bpy.ops.object.mode_set(mode="OBJECT")
    _play(scene, stack, range(1, 21))
    raw = evaluated_positions(cloth, 20)
    scene.frame_set(20)
    assert np.abs(_world(stack.output) - raw).max() > 1e-3  # the layer smooths
    out = stack.output
    out.vertex_groups.active_index = out.vertex_groups[stack.layers[0].mask_group].index
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.object.vertex_group_remove_from()  # mask 0 everywhere: the layer leaves the cloth as it is
    bpy.ops.object.mode_set(mode="OBJECT")
    # cloth the collision pushed on frame 20 goes back over a few frames (collision.RELEASE_STEP)
    off, eased = [], []
    for f in range(21, 30):
        raw = evaluated_positions(cloth, f)
        assert stack.last_error == "", stack.last_error
        off.append(float(np.abs(_world(stack.output) - raw).max()))
        eased.append(json.loads(stack.last_stats)["layers"][0]["eased"])  # the panel's figure
    assert 0 < off[0] < 0.05 and off[-1] < 1e-6, off
    assert eased[0] > 0 and eased[-1] == 0, eased


def test_limit_moves_steps_each_move_and_a_keyed_factor_shows_at_once(addon, cloth_blend):
    """Limit Moves through the panel: in playback each vertex's move (output - input) changes at
    most the Move Step a frame, where without it the move jumps further; a Factor keyed on a
    frame shows on that frame, not eased in over frames (it took 4). The move is compared with
    last frame's turned with the cloth (``core.turning``; collision off: a pushed vertex's move
    is not turned)."""
    from foldsmooth_addon.core.topology import Topology
    from foldsmooth_addon.core.turning import turned, turns
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth, "smooth-big-folds")
    layer = stack.layers[0]
    layer.use_collision = False
    frames = range(FRAMES[0], FRAMES[1] + 1)
    mesh = cloth.data
    starts, sizes = np.empty(len(mesh.polygons), np.int64), np.empty(len(mesh.polygons), np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    mesh.polygons.foreach_get("loop_total", sizes)
    corners = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", corners)
    topo = Topology.from_polygons(len(mesh.vertices), starts, sizes, corners)
    inputs = {f: evaluated_positions(cloth, f) for f in frames}

    def moves(frames):
        return {f: o - inputs[f] for f, o in _play(scene, stack, frames).items()}

    def largest_change(m, f):
        last = turned(turns(topo, inputs[f - 1], inputs[f]), m[f - 1])
        return float(np.linalg.norm(m[f] - last, axis=1).max())

    free = moves(frames)
    layer.use_move_step = True
    layer.move_step = step = 0.5 * max(largest_change(free, f) for f in frames[1:])
    held = moves(frames)
    assert max(largest_change(held, f) for f in frames[1:]) <= step * (1 + 1e-4) + 1e-6
    key = FRAMES[1] - 2
    layer.keyframe_insert("factor", frame=key)
    layer.factor = 0.2
    layer.keyframe_insert("factor", frame=key + 1)
    keyed = moves(range(FRAMES[0], key + 2))
    assert largest_change(keyed, key + 1) > 1.5 * step  # held back, at most the step


def test_long_and_look_alike_layer_names_keep_their_groups_apart(addon, cloth_blend):
    """A layer's name holds at most ``props.NAME_BYTES`` bytes (UTF-8, never cut inside a
    character), so its vertex groups and attributes fit Blender's 63: a 58-character name failed
    every frame (no attribute made) and a 57-character one added a group a frame. Names are unique
    as its attributes are named ("A b" and "a_b", "Skirt" and "FoldSmooth Skirt" would share them); an empty
    name is "Layer". A name too long from an older file is the stack's message."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds")
    first, second = stack.layers
    first.name = "Skirt layer for the hero shot, take " + "x" * 40 + " one"
    second.name = "Skirt layer for the hero shot, take " + "x" * 40 + " two"
    assert len(first.name.encode()) == addon.props.NAME_BYTES and first.name.startswith("Skirt layer")
    assert second.name == first.name[:-4] + ".001"
    _play(scene, stack, range(1, 6))
    out = stack.output
    groups = sorted(g.name for g in out.vertex_groups)
    assert len(groups) == 5, groups  # two layers' Fold and Smooth, and the collision's
    for layer in stack.layers:
        for group in addon.evaluate.group_names(layer.name):
            assert out.vertex_groups.get(group) is not None
            assert out.data.attributes.get(addon.evaluate.attribute_name(group)) is not None
    assert len([a for a in out.data.attributes if a.name.startswith("fs_")]) == 5
    first.name = "A b"
    second.name = "a_b"
    assert second.name == "a_b.001"
    first.name = "Skirt"
    second.name = "FoldSmooth Skirt"
    assert second.name == "FoldSmooth Skirt.001"
    first.name = ""
    assert first.name == "Layer"
    second.name = "é" * 30  # 60 bytes
    assert second.name == "é" * 24
    second.name = "a" * 47 + "é"  # 49 bytes: cut before the é, not inside it
    assert second.name == "a" * 47
    second.name = "é" * 24
    first.name = "ü" * 3  # attributes named as "é" * 24's: fs_fold, fs_smooth
    assert first.name == "üüü.001"
    _play(scene, stack, range(6, 8))
    first["name"] = "y" * 60  # as an older file may hold it
    scene.frame_set(8)
    assert "longer than 48 bytes" in stack.last_error and "rename it" in stack.last_error, stack.last_error


def test_a_renamed_layer_takes_its_vertex_groups_along_and_names_stay_unique(addon, cloth_blend):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds")
    scene.frame_set(2)
    out = stack.output
    weights = addon.mesh_io.read_vertex_group(out, "Smooth Small Folds Fold")
    stack.layers[0].name = "Skirt"
    groups = {g.name for g in out.vertex_groups}
    assert {"Skirt Fold", "Skirt Smooth"} <= groups and not {"Smooth Small Folds Fold", "Smooth Small Folds Smooth"} & groups
    np.testing.assert_array_equal(addon.mesh_io.read_vertex_group(out, "Skirt Fold"), weights)
    assert out.data.attributes.get("fs_skirt_fold") is not None
    assert out.data.attributes.get("fs_smooth_small_folds_fold") is None
    stack.layers[1].name = "Skirt"
    assert [layer.name for layer in stack.layers] == ["Skirt", "Skirt.001"]
    scene.frame_set(3)
    assert {"Skirt.001 Fold", "Skirt.001 Smooth"} <= {g.name for g in out.vertex_groups}
    assert bpy.ops.foldsmooth.layer_duplicate() == {"FINISHED"}
    assert [layer.name for layer in stack.layers] == ["Skirt", "Skirt.001", "Skirt.002"]
    assert {"Skirt Fold", "Skirt.001 Fold"} <= {g.name for g in out.vertex_groups}  # the original's stay


def test_operators_say_so_when_no_layer_is_active(addon, cloth_blend):
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    stack.active_layer_index = 1  # past the last layer, as a script removing layers leaves it
    for op in (bpy.ops.foldsmooth.paint_mask, bpy.ops.foldsmooth.preset_apply, bpy.ops.foldsmooth.layer_duplicate,
               bpy.ops.foldsmooth.layer_move, bpy.ops.foldsmooth.layer_remove):
        with pytest.raises(RuntimeError, match="No layer is active: select one in the list"):
            op()


def test_an_error_naming_its_frame_is_printed_once(addon, cloth_blend, capfd):
    scene, cloth = _open(cloth_blend)
    _stack(cloth)
    scene.frame_set(2)
    cloth.modifiers.new("Subdivision", "SUBSURF")  # after the cloth: the vertex count changes
    capfd.readouterr()
    for f in range(3, 9):
        scene.frame_set(f)
    printed = capfd.readouterr().out
    assert printed.count("the modifiers after the cloth of") == 1, printed
    assert "on frame 8" in cloth.foldsmooth.last_error


def test_a_setting_changed_on_a_still_frame_recomputes_it_once_the_edits_pause(addon, cloth_blend):
    """As a modifier would: the source's update (the layer's Fold Size dragged) queues one
    recompute of the frame (the interface's timer runs it once the updates pause; here it is
    called as the timer would)."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    _play(scene, stack, range(1, 13))
    before = _world(stack.output)
    handlers = addon.handlers
    for size in (0.25, 0.3, 0.35):  # a drag: three updates, one recompute
        stack.layers[0].fold_size = size
        bpy.context.view_layer.update()
    assert set(handlers._edited) == {"Cloth"}
    scene_name, last = handlers._edited["Cloth"]
    assert handlers._edits_paused("Cloth") == pytest.approx(handlers.EDIT_PAUSE - (__import__("time").monotonic() - last), abs=0.05)
    handlers._edited["Cloth"] = (scene_name, last - handlers.EDIT_PAUSE)  # the pause has passed
    assert handlers._edits_paused("Cloth") is None and not handlers._edited
    after = _world(stack.output)
    assert np.abs(after - before).max() > 1e-4 and stack.last_error == ""
    assert json.loads(stack.last_stats)["note"] == "recomputed" and stack.history
    bpy.ops.foldsmooth.recompute()  # the same frame, the same inputs and history
    np.testing.assert_array_equal(_world(stack.output), after)


def test_a_proxy_body_moved_on_a_still_frame_recomputes_it(addon, cloth_blend):
    """A collision proxy (a body the cloth solver does not know: no Collision modifier) moved on a
    still frame queues the frame's recompute as the cloth's own edits do; once the edits pause,
    no output vertex is inside it where it now is (it left 1135 a tester counted inside)."""
    from winding import inside_mask
    scene, cloth = _open(cloth_blend)
    body = bpy.data.objects["Body"]
    proxy = bpy.data.objects.new("Proxy", body.data.copy())
    proxy.matrix_world = body.matrix_world
    scene.collection.objects.link(proxy)
    body.hide_set(True)
    stack = _stack(cloth)
    stack.body = proxy
    _play(scene, stack, range(1, 21))
    handlers = addon.handlers
    handlers._edited.clear()  # (the stack's own edits above: their timers do not run here)
    proxy.location.z += 0.1
    bpy.context.view_layer.update()
    assert set(handlers._edited) == {"Cloth"}
    scene_name, last = handlers._edited["Cloth"]
    handlers._edited["Cloth"] = (scene_name, last - handlers.EDIT_PAUSE)  # the pause has passed
    assert handlers._edits_paused("Cloth") is None and stack.last_error == ""
    mesh = proxy.data
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    verts = _world(proxy)
    raw = evaluated_positions(cloth, 20)
    assert inside_mask(raw, verts, tris.reshape(-1, 3)).sum() > 100  # the case: the moved proxy holds cloth
    assert not inside_mask(_world(stack.output), verts, tris.reshape(-1, 3)).any()


def test_cloth_the_simulation_left_inside_the_body_is_counted(addon, cloth_blend):
    """The body scaled up after the simulation so that it swallows the cloth's middle (as a body
    whose collision failed): the layer's figures count the vertices inside it as simulated, which
    the panel names past a quarter of the cloth (``ui.SIMULATED_INSIDE``), against an independent
    count (the winding number)."""
    from winding import inside_mask
    scene, cloth = _open(cloth_blend)
    body = bpy.data.objects["Body"]
    body.scale = (1.8, 1.8, 1.8)
    stack = _stack(cloth)
    scene.frame_set(20)
    assert stack.last_error == ""
    st = json.loads(stack.last_stats)["layers"][0]
    mesh = body.data
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    inside = int(inside_mask(evaluated_positions(cloth, 20), _world(body), tris.reshape(-1, 3)).sum())
    assert st["vertices"] == len(cloth.data.vertices) and inside > addon.ui.SIMULATED_INSIDE * st["vertices"]
    assert abs(st["inside_before"] - inside) <= 0.01 * inside, (st["inside_before"], inside)


class _Labels:
    """Stands in for a panel's layout (none exists outside a window's draw): the labels drawn."""

    def __init__(self, lines):
        self.lines = lines

    def label(self, text="", icon="NONE"):
        self.lines.append(text)

    def box(self):
        return self


def test_the_last_frame_panel_wraps_its_lines_to_the_editor(addon, cloth_blend):
    """The Last Frame panel's lines are wrapped to the editor's width like its messages (a label
    is cut at the editor's edge: the warning of cloth inside the body as simulated lost what to
    check); headless the width is the fallback's 40 characters. Every word is drawn."""
    scene, cloth = _open(cloth_blend)
    bpy.data.objects["Body"].scale = (1.8, 1.8, 1.8)
    stack = _stack(cloth)
    scene.frame_set(20)
    lines = []
    with bpy.context.temp_override(object=cloth):
        addon.ui._draw_status(SimpleNamespace(layout=_Labels(lines)), bpy.context)
    width = addon.ui._wrap_width()
    assert width == 40 and max(map(len, lines)) <= width, lines
    text = " ".join(lines)
    assert "inside the body as simulated: check its collision (its normals, its Collision modifier)" in text, text
    assert "Frame 20" in text and "seeds" in text and "cloth edges through the body" in text, text


def test_a_render_reads_a_body_hidden_from_renders_with_its_modifiers(addon, cloth_blend):
    """A collision proxy hidden from renders (the camera icon) is in the render's depsgraph only
    because the stack points at it, without its modifiers: the render reads it from the view
    layer's evaluation instead, so each rendered frame is what playback gives."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.55, location=(0, 0, 0))
    proxy = bpy.context.object
    grow = proxy.modifiers.new("Grow", "DISPLACE")
    grow.mid_level, grow.strength = 0.0, 0.04  # 0.59 > the 0.55 collider: the cloth sinks into it
    proxy.hide_render = True
    stack.body = proxy
    _play(scene, stack, range(1, 11))
    assert json.loads(stack.last_stats)["layers"][0]["pushed"] > 0
    scene.frame_set(9)  # a jump: the render below starts from this frame without history too
    scene.frame_set(10)
    live = _world(stack.output)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.frame_start = scene.frame_end = 10
    scene.frame_set(9)
    scene.render.filepath = bpy.path.abspath("//proxy_")
    rendered = {}
    grab = lambda sc, *_: rendered.setdefault(sc.frame_current, _world(stack.output))  # noqa: E731
    bpy.app.handlers.render_write.append(grab)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_write.remove(grab)
    assert stack.last_error == ""
    np.testing.assert_allclose(rendered[10], live, atol=1e-6)


def _subdivided_cloth(res=12, pin=None):
    """The cloth scene with a Subdivision Surface (level 1) before its Cloth modifier (and a pin
    group of the coarse vertices ``pin``, weight 1), played to frame 8."""
    from cloth_scene import build_cloth_scene
    scene, cloth, _ = build_cloth_scene(res=res)
    if pin is not None:
        group = cloth.vertex_groups.new(name="Pin")
        group.add(list(pin), 1.0, "REPLACE")
        cloth.modifiers["Cloth"].settings.vertex_group_mass = "Pin"
    cloth.modifiers.new("Subdivision", "SUBSURF").levels = 1
    with bpy.context.temp_override(object=cloth):
        bpy.ops.object.modifier_move_to_index(modifier="Subdivision", index=0)
    for f in range(1, 9):
        scene.frame_set(f)
    bpy.context.view_layer.objects.active = cloth
    return scene, cloth


def test_presets_scale_with_the_mesh_the_cloth_simulates(addon):
    """A Subdivision Surface before the cloth: the presets' lengths follow the subdivided mesh's
    edges (half the coarse mesh's), the ones the cloth simulates."""
    scene, cloth = _subdivided_cloth()
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    layer = cloth.foldsmooth.layers[0]
    dg = bpy.context.evaluated_depsgraph_get()
    topo = addon.core.topology.topology_for(*addon.mesh_io.read_polygons(cloth.evaluated_get(dg).data))
    simulated = topo.mean_edge_length(evaluated_positions(cloth, 8))
    coarse = addon.core.topology.topology_for(*addon.mesh_io.read_polygons(cloth.data)).mean_edge_length(
        local_positions(cloth.data))
    assert simulated < 0.6 * coarse
    assert layer.fold_size == pytest.approx(6.0 * simulated, rel=0.02)
    assert layer.thickness == pytest.approx(0.5 * simulated, rel=0.02)


def test_a_subdivision_before_and_after_the_cloth_gets_an_output_of_the_simulated_mesh(addon):
    """Subdivision Surfaces before and after the cloth (a tester's sleeve): the output held the
    coarse mesh's vertices, not the simulated ones, so after Move Modifiers to Output the stack
    still stopped ("topology changed"); and New Output left the moved modifier on the old output.
    Now the output is the simulated mesh, the presets scale to its edges, the cloth's modifiers
    and vertex groups are as they were, and New Output keeps the output's modifiers."""
    scene, cloth = _subdivided_cloth(pin=range(3))
    groups = [g.name for g in cloth.vertex_groups]  # (a stand-in's new groups went to the mesh: a hang)
    after = cloth.modifiers.new("After", "SUBSURF")
    after.levels = 1
    scene.frame_set(8)
    dg = bpy.context.evaluated_depsgraph_get()
    subdivided = len(cloth.data.polygons) + len(cloth.data.edges) + len(cloth.data.vertices)  # (quads)
    simulated = evaluated_positions(cloth, 8)  # (subdivided twice)
    mods = [(m.name, m.show_viewport, m.show_render) for m in cloth.modifiers]
    objects = set(bpy.data.objects)
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    assert len(stack.output.data.vertices) == subdivided and len(simulated) > subdivided
    assert set(bpy.data.objects) == objects | {stack.output}  # no stand-in left behind
    assert [(m.name, m.show_viewport, m.show_render) for m in cloth.modifiers] == mods
    assert [g.name for g in cloth.vertex_groups] == groups == ["Pin"]
    coarse = addon.core.topology.topology_for(*addon.mesh_io.read_polygons(cloth.data)).mean_edge_length(
        local_positions(cloth.data))
    assert stack.layers[0].fold_size < 6.0 * 0.6 * coarse  # the subdivided mesh's edges, about half
    assert bpy.ops.foldsmooth.move_modifiers() == {"FINISHED"}
    scene.frame_set(8)
    assert stack.last_error == "", stack.last_error
    dg = bpy.context.evaluated_depsgraph_get()
    assert len(stack.output.evaluated_get(dg).data.vertices) == len(simulated)
    old = stack.output
    assert bpy.ops.foldsmooth.output_new() == {"FINISHED"}
    assert stack.output != old and [(m.type, m.levels) for m in stack.output.modifiers] == [("SUBSURF", 1)]
    scene.frame_set(8)
    assert stack.last_error == "", stack.last_error
    dg = bpy.context.evaluated_depsgraph_get()
    assert len(stack.output.evaluated_get(dg).data.vertices) == len(simulated)


def test_pins_hold_on_the_mesh_the_cloth_simulates(addon):
    """The pin group of a cloth with a Subdivision Surface before it is read from the subdivided
    mesh (the modifier carries the weights): its fully pinned vertices keep the simulation's."""
    scene, cloth = _subdivided_cloth(res=20, pin=range(105, 115))
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    scene.frame_set(9)
    dg = bpy.context.evaluated_depsgraph_get()
    pinned = addon.mesh_io.read_vertex_group(cloth, "Pin", cloth.evaluated_get(dg).data) >= 1.0
    assert pinned.sum() >= 10
    moved = np.linalg.norm(_world(stack.output) - evaluated_positions(cloth, 9), axis=1)
    assert stack.last_error == "" and moved[pinned].max() < 1e-5 and moved.max() > 1e-3
    stack.keep_pins = False
    scene.frame_set(9)
    moved = np.linalg.norm(_world(stack.output) - evaluated_positions(cloth, 9), axis=1)
    assert moved[pinned].max() > 1e-4


def test_cloth_played_from_a_file_keeps_the_pins_of_its_pin_group(addon, tmp_path):
    """Cloth simulated elsewhere (an Alembic, a PC2: no Cloth modifier, so no pin group of its
    own): the stack's Pin Group holds its pinned vertices where the file has them (a tester's
    Alembic cape's pinned row drifted 0.65 edges); a group that is not there is the stack's message."""
    from foldsmooth_addon.core import pointcache
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=12, y_subdivisions=12, size=1.0)
    cloth = bpy.context.object
    rest = local_positions(cloth.data)
    rng = np.random.default_rng(3)
    frames = np.stack([rest + rng.normal(0.0, 0.01, rest.shape) for _ in range(4)]).astype(np.float32)
    pointcache.write(tmp_path / "cape.pc2", frames, start=1)
    mod = cloth.modifiers.new("Mesh Cache", "MESH_CACHE")
    mod.cache_format, mod.filepath = "PC2", str(tmp_path / "cape.pc2")
    top = [i for i, p in enumerate(rest) if p[1] > 0.45]  # the row it hangs from
    cloth.vertex_groups.new(name="Pin").add(top, 1.0, "REPLACE")
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    moved = lambda: np.linalg.norm(_world(stack.output) - evaluated_positions(cloth, 3), axis=1)[top]  # noqa: E731
    bpy.context.scene.frame_set(3)
    assert stack.last_error == "" and moved().min() > 1e-3  # no pin group: the row is smoothed
    stack.pin_group = "Pin"
    bpy.context.scene.frame_set(3)
    assert stack.last_error == "" and moved().max() < 1e-6
    stack.pin_group = "Pins"
    bpy.context.scene.frame_set(2)
    assert stack.last_error.startswith("the Pin Group 'Pins' is not on 'Grid'"), stack.last_error


def test_sewn_seams_stay_closed(addon):
    """Two panels joined by sewing edges (edges without faces; Cloth → Shape → Sewing): the ends
    of the sewing edges keep the simulation's positions, so smoothing each panel does not open the
    seam between them; the panels' other vertices are smoothed."""
    import bmesh
    from mathutils import Matrix
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    bm = bmesh.new()
    for x0 in (-1.05, 0.05):  # two 1 x 2 m panels, 10 cm apart, their facing sides sewn
        bmesh.ops.create_grid(bm, x_segments=10, y_segments=20, size=0.5,
                              matrix=Matrix.Translation((x0 + 0.5, 0, 0.8)) @ Matrix.Diagonal((1.0, 2.0, 1.0, 1.0)))
    bm.verts.ensure_lookup_table()
    for v in bm.verts:  # wrinkles to smooth
        v.co.z += 0.02 * np.sin(9.0 * v.co.x) * np.cos(7.0 * v.co.y)
    left = sorted((v for v in bm.verts if abs(v.co.x + 0.05) < 1e-4), key=lambda v: v.co.y)
    right = sorted((v for v in bm.verts if abs(v.co.x - 0.05) < 1e-4), key=lambda v: v.co.y)
    for a, b in zip(left, right):
        bm.edges.new((a, b))
    left, right = [v.index for v in left], [v.index for v in right]
    mesh = bpy.data.meshes.new("Cloth")
    bm.to_mesh(mesh)
    bm.free()
    cloth = bpy.data.objects.new("Cloth", mesh)
    scene.collection.objects.link(cloth)
    mod = cloth.modifiers.new("Cloth", "CLOTH")
    mod.settings.use_sewing_springs = True
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, 12
    for f in range(1, 13):
        scene.frame_set(f)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    stack = cloth.foldsmooth
    scene.frame_set(12)
    sewn = np.array(left + right)
    src = evaluated_positions(cloth, 12)
    out = _world(stack.output)
    moved = np.linalg.norm(out - src, axis=1)
    assert stack.last_error == "" and moved[sewn].max() < 1e-6 and moved.max() > 1e-3
    np.testing.assert_allclose(np.linalg.norm(out[left] - out[right], axis=1),
                               np.linalg.norm(src[left] - src[right], axis=1), atol=1e-6)  # the seam as simulated
    mod.settings.use_sewing_springs = False  # no sewing: those are plain boundary vertices, smoothed
    scene.frame_set(12)
    assert np.linalg.norm(_world(stack.output) - evaluated_positions(cloth, 12), axis=1)[sewn].max() > 1e-4


def test_a_frame_outside_the_cloth_cache_says_so_in_its_note(addon, cloth_blend):
    """Scrubbed to frame 45 of a 1-30 cloth cache, the panel said only that playback jumped there:
    the frame's note now says that the cloth is frozen there (as on the cache's last frame), or
    unsimulated before its first; inside the cache the note is as before."""
    scene, cloth = _open(cloth_blend)
    stack = _stack(cloth)
    cache = cloth.modifiers["Cloth"].point_cache
    assert (cache.frame_start, cache.frame_end) == FRAMES
    _play(scene, stack, (29, 30, 31))
    assert json.loads(stack.last_stats)["note"] == "frame 31 is after the cloth cache (1-30): the cloth as on frame 30"
    scene.frame_set(45)
    assert json.loads(stack.last_stats)["note"] == ("jumped from frame 31 to 45: computed without history (Recompute "
                                                    "from Start replays it); frame 45 is after the cloth cache (1-30): "
                                                    "the cloth as on frame 30")
    scene.frame_set(0)
    assert json.loads(stack.last_stats)["note"].endswith("frame 0 is before the cloth cache (1-30): the cloth unsimulated")
    _play(scene, stack, (1, 2))
    assert json.loads(stack.last_stats)["note"] == ""
