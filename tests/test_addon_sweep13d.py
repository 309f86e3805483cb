"""Artist workflows (sweep 13d): animated layer settings (keyframes and drivers) render as they
play, in the bpy module and in `blender -b -a`; the operators and frames with the cloth or its
output in Edit Mode."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import blender34, legacy_addon_env, make_shot34, local_positions
from foldsmooth_addon.core import pointcache

ROOT = Path(__file__).resolve().parents[1]
DUMP34 = ROOT / "tests" / "blender" / "render_dump34.py"

bpy = pytest.importorskip("bpy")

FRAMES = range(1, 13)


def _keyed(path):
    """``path`` opened with a stack whose factor, iterations and enabled are keyframed and whose
    thickness is driven by the frame."""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    layer = cloth.foldsmooth.layers[0]
    for prop, first, last in (("factor", 1.0, 0.2), ("smooth_iterations", 40, 2), ("enabled", True, False)):
        setattr(layer, prop, first)
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=1)
        setattr(layer, prop, last)  # left on the last key's values: what a render must not use
        cloth.keyframe_insert(f"foldsmooth.layers[0].{prop}", frame=11 if prop == "enabled" else 12)
    cloth.driver_add("foldsmooth.layers[0].thickness").driver.expression = "0.002 * frame"
    return scene, cloth.foldsmooth


def test_keyframed_and_driven_settings_render_as_they_play(addon, cloth_blend, tmp_path):
    """A render's depsgraph is not the active one: Blender animates its copies only, the original
    layers kept the values last set (factor 0.2, 2 iterations, disabled), so from frame 8 on (the
    cloth reaching the sphere) the render was up to 3 mm off playback."""
    scene, stack = _keyed(cloth_blend)
    played = {}
    for frame in FRAMES:
        scene.frame_set(frame)
        played[frame] = local_positions(stack.output.data)
    assert stack.layers[0].factor == pytest.approx(0.2) and stack.layers[0].thickness == pytest.approx(0.024)
    scene, stack = _keyed(cloth_blend)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 16, 12
    scene.camera = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(scene.camera)
    scene.render.filepath = str(tmp_path / "f_")
    rendered = {}

    def record(scn, depsgraph):
        if depsgraph.mode == "RENDER":
            rendered[scn.frame_current] = local_positions(stack.output.evaluated_get(depsgraph).data)

    bpy.app.handlers.frame_change_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.frame_change_post.remove(record)
    assert sorted(rendered) == list(FRAMES) and stack.last_error == ""
    moved = [f for f in FRAMES if np.abs(played[f] - played[f - 1 if f > 1 else f]).max() > 0]
    assert moved, "the cloth must move for the test to mean anything"
    for frame in FRAMES:
        np.testing.assert_allclose(rendered[frame], played[frame], atol=1e-6, err_msg=f"frame {frame}")


def _stack_in_edit_mode(path, obj_name):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    for f in range(1, 6):
        scene.frame_set(f)
    stack = cloth.foldsmooth
    played = local_positions(stack.output.data)
    obj = bpy.data.objects[obj_name] if obj_name == "Cloth" else stack.output
    for o in scene.objects:
        o.select_set(o == obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.object.mode_set(mode="EDIT") == {"FINISHED"}
    return scene, stack, played


def test_the_cloth_in_edit_mode_takes_layers_and_says_why_it_stops(addon, cloth_blend):
    """In Edit Mode Blender's evaluated cloth has no vertices: Add Layer and Apply Preset raised a
    ValueError (an edge length of 0), and every frame said 'topology changed: 0 vertices ... remove
    and re-add the stack', which would lose it."""
    scene, stack, played = _stack_in_edit_mode(cloth_blend, "Cloth")
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-big-folds") == {"FINISHED"}
    assert bpy.ops.foldsmooth.preset_apply(preset="smooth-all") == {"FINISHED"}
    assert len(stack.layers) == 2 and stack.layers[1].thickness > 0
    scene.frame_set(6)
    assert "'Cloth' is in Edit Mode" in stack.last_error and "topology" not in stack.last_error
    np.testing.assert_array_equal(local_positions(stack.output.data), played)  # nothing written
    bpy.ops.object.mode_set(mode="OBJECT")
    scene.frame_set(7)
    assert stack.last_error == "" and stack.last_frame == 7


def test_paint_mask_and_frames_with_the_output_in_edit_mode(addon, cloth_blend):
    """Paint Mask raised 'VertexGroup.add(): cannot be called while object is in edit mode' (it left
    Edit Mode only after writing the new mask group); a frame wrote into a mesh Edit Mode
    overwrites on leaving, and failed writing the weights: it now says why."""
    scene, stack, _ = _stack_in_edit_mode(cloth_blend, "Output")
    scene.frame_set(6)
    assert "is in Edit Mode" in stack.last_error and "internal error" not in stack.last_error
    bpy.context.view_layer.objects.active = stack.output
    assert bpy.ops.foldsmooth.paint_mask() == {"FINISHED"}
    assert stack.output.mode == "WEIGHT_PAINT" and stack.layers[0].mask_group in stack.output.vertex_groups
    assert stack.last_error == ""


def test_blender34_renders_keyframed_and_driven_settings_as_they_play(tmp_path):
    """`blender -b shot.blend -a` in Debian's Blender 3.4, the file saved on frame 12 (the
    originals hold its keys' values): frames 8-11 rendered 1.3 to 3 mm off playback."""
    exe = blender34()
    env = legacy_addon_env(tmp_path)
    make_shot34(tmp_path, env, keyed=True)
    run = subprocess.run([exe, "-b", "--factory-startup", "--addons", "foldsmooth_addon", str(tmp_path / "shot.blend"),
                          "--python-exit-code", "1", "-s", "1", "-e", "13", "-P", str(DUMP34), "-a", "--",
                          str(tmp_path)], capture_output=True, text=True, timeout=300, env=env)
    log = run.stdout[-3000:] + run.stderr[-3000:]
    assert run.returncode == 0 and "Traceback" not in log, log
    ref, rendered = np.load(tmp_path / "ref.npy"), np.load(tmp_path / "rendered.npy")
    assert rendered[:, 0].tolist() == list(range(1, 14)), log
    assert np.abs(ref[8] - ref[0]).max() > 0.01  # the cloth moved: the frames are not all alike
    for row in rendered:
        np.testing.assert_allclose(row[1:], ref[int(row[0]) - 1], atol=1e-6, err_msg=f"frame {int(row[0])}")
    # the headless bake of the file saved where its layer is keyed off: it refused ("the stack has
    # no enabled layer")
    baked = subprocess.run([exe, "-b", "--factory-startup", "--addons", "foldsmooth_addon", str(tmp_path / "shot.blend"),
                            "-P", str(ROOT / "scripts" / "foldsmooth_bake.py"), "--", "--frames", "1-13", "--output",
                            str(tmp_path / "bake")], capture_output=True, text=True, timeout=300, env=env)
    assert baked.returncode == 0, baked.stdout[-3000:] + baked.stderr[-3000:]
    header, frames = pointcache.read(tmp_path / "bake" / "Cloth FoldSmooth.pc2")
    assert header.start == 1
    np.testing.assert_allclose(frames.reshape(len(frames), -1), ref, atol=1e-6)


def test_a_keyframed_fold_size_rescales_the_presets_lengths_on_its_frames(addon, cloth_blend):
    """Keyframes call no update: a fold size keyed 0.2 on frame 10 (then 0.6) smoothed frame 10
    with the spread, width and height derived for the 0.6 typed last (3 times too wide), unlike
    the fold size 0.2 typed. A length then set by hand is the artist's again."""
    def opened():
        bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
        cloth = bpy.data.objects["Cloth"]
        bpy.context.view_layer.objects.active = cloth
        assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
        assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
        return bpy.context.scene, cloth, cloth.foldsmooth.layers[0]

    scene, cloth, layer = opened()
    layer.fold_size = 0.2
    typed = {p: getattr(layer, p) for p in ("spread_distance", "smooth_width", "fold_height")}
    scene.frame_set(10)
    typed_out = local_positions(cloth.foldsmooth.output.data)
    scene, cloth, layer = opened()
    for frame, size in ((1, 0.2), (10, 0.2), (20, 0.6)):
        layer.fold_size = size
        cloth.keyframe_insert("foldsmooth.layers[0].fold_size", frame=frame)
    assert layer.spread_distance == pytest.approx(3 * typed["spread_distance"])  # derived for 0.6
    scene.frame_set(10)
    s = addon.settings.layer_settings(layer)
    assert (s.weights.spread_distance, s.smooth_width, s.detection.fold_height) == (
        typed["spread_distance"], typed["smooth_width"], typed["fold_height"])
    np.testing.assert_array_equal(local_positions(cloth.foldsmooth.output.data), typed_out)
    # the panel says which lengths this frame applies (its fields show those derived for 0.6)
    shown = addon.ui.keyed_lengths_text(scene, layer)
    assert shown.startswith("This frame's Fold Size applies ") and addon.ui.length_text(
        scene, s.smooth_width) in shown and addon.ui.length_text(scene, layer.smooth_width) not in shown, shown
    layer.spread_distance = 0.15  # by hand: used as set
    assert addon.settings.layer_settings(layer).weights.spread_distance == pytest.approx(0.15)
    assert addon.ui.keyed_lengths_text(scene, layer) == ""  # a length set by hand: the fields' own


def test_a_layer_keyed_off_on_the_current_frame_still_bakes(addon, cloth_blend, tmp_path):
    """Bake's poll and the bake read the layer's Enabled as it is now: a layer keyed off from
    frame 11, the file on frame 12, could not be baked ("the stack has no enabled layer") though it
    runs on frames 1-10."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    scene.frame_start, scene.frame_end = 1, 12
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    stack = cloth.foldsmooth
    for frame, on in ((1, True), (11, False)):
        stack.layers[0].enabled = on
        cloth.keyframe_insert("foldsmooth.layers[0].enabled", frame=frame)
    played = {}
    for frame in range(1, 13):
        scene.frame_set(frame)
        played[frame] = local_positions(stack.output.data)
    assert not stack.layers[0].enabled and addon.bake.default_preroll([cloth]) > 0
    stack.bake.filepath = str(tmp_path / "keyed.pc2")
    assert bpy.ops.foldsmooth.bake.poll() and bpy.ops.foldsmooth.bake() == {"FINISHED"}
    _, frames = pointcache.read(tmp_path / "keyed.pc2")
    np.testing.assert_allclose(frames, np.array([played[f] for f in range(1, 13)]), atol=1e-6)
    scene.frame_set(10)
    cloth10 = local_positions(cloth.evaluated_get(bpy.context.evaluated_depsgraph_get()).data)
    assert np.abs(played[10] - cloth10).max() > 1e-4  # frame 10 was smoothed
