"""Baking a stack on a real cloth simulation: the operator and the headless script (bpy module)
write PC2 caches whose frames equal the live results, Mesh Cache plays them back exactly, a
cancelled bake leaves the previous cache alone, and farm chunks merge into the single bake."""

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import FRAMES, attribute_values, enabled, local_positions

bpy = pytest.importorskip("bpy")

from foldsmooth_addon.core import pointcache as pc  # noqa: E402
from foldsmooth_addon import settings  # noqa: E402  (the table only; values go through the add-on)

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
OUTPUT = "Cloth FoldSmooth"
WEIGHT_ATTRIBUTES = ("fs_smooth_small_folds_fold", "fs_smooth_small_folds_smooth", "fs_collision")


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene, bpy.data.objects["Cloth"], bpy.data.objects["Body"]


@pytest.fixture(scope="module")
def live(installed_addon, cloth_blend, tmp_path_factory):
    """A stack (smooth-small-folds, the sphere as body) played live over the whole range: the
    output's local positions and fold weights of every frame, and the .blend saved with it."""
    enabled(installed_addon)
    scene, cloth, body = _open(cloth_blend)
    scene.frame_set(FRAMES[0])
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    cloth.foldsmooth.body = body
    body.scale = (1.05, 1.05, 1.05)  # the cached cloth now dips into it: collision pushes
    out = cloth.foldsmooth.output
    positions, weights = [], []
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        scene.frame_set(frame)
        assert cloth.foldsmooth.last_error == ""
        positions.append(local_positions(out.data).copy())
        weights.append([attribute_values(out.data, name) for name in WEIGHT_ATTRIBUTES])
    path = tmp_path_factory.mktemp("bake") / "stack.blend"
    scene.frame_set(FRAMES[0])
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    weights = np.array(weights).transpose(0, 2, 1)  # (frames, vertices, fold / smooth / collision)
    return {"blend": path, "positions": np.array(positions), "weights": weights, "folds": weights[:, :, 0]}


def _evaluated_local(obj, frame):
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return local_positions(ev.data)


def run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def one_error_line(out, *fragments):
    lines = out.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("foldsmooth_bake: error: ")]
    assert out.returncode == 2 and len(errors) == 1 and "Traceback" not in out.stderr, (
        out.returncode, out.stdout[-2000:], out.stderr[-2000:])
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


def test_operator_bake_equals_live_and_mesh_cache_plays_it(live, tmp_path):
    scene, cloth, _ = _open(live["blend"])
    stack = cloth.foldsmooth
    assert stack.live and not stack.bake.is_baked
    stack.bake.filepath = str(tmp_path / "cloth.pc2")
    stack.bake.weights = True
    bpy.context.view_layer.objects.active = cloth
    scene.frame_set(7)
    assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    assert scene.frame_current == 7
    header, data = pc.read(tmp_path / "cloth.pc2")
    assert (header.start, header.samples, header.points) == (FRAMES[0], FRAMES[1] - FRAMES[0] + 1, 2304)
    np.testing.assert_array_equal(data, live["positions"])  # frame by frame, bit for bit
    _, weights = pc.read(tmp_path / "cloth.weights.pc2")
    np.testing.assert_array_equal(weights, live["weights"])  # x, y, z: the fold, smoothing, collision weights
    assert weights[:, :, 0].max() == 1.0 and weights[:, :, 1].min() == 0.0 and weights[:, :, 2].max() == 1.0
    assert not stack.live and stack.bake.is_baked
    out = stack.output
    mod = out.modifiers["FoldSmooth Bake"]
    assert (mod.type, mod.cache_format, mod.play_mode, mod.time_mode, mod.frame_start, mod.frame_scale) == (
        "MESH_CACHE", "PC2", "SCENE", "FRAME", FRAMES[0], 1.0)
    for k, frame in enumerate(range(FRAMES[0], FRAMES[1] + 1)):
        np.testing.assert_array_equal(_evaluated_local(out, frame), live["positions"][k])
    before = local_positions(out.data).copy()
    scene.frame_set(3)  # live is off: the handler no longer writes the output
    np.testing.assert_array_equal(local_positions(out.data), before)

    assert bpy.ops.foldsmooth.bake_free() == {"FINISHED"}
    assert stack.live and not stack.bake.is_baked and "FoldSmooth Bake" not in out.modifiers
    scene.frame_set(4)
    assert stack.last_frame == 4 and stack.last_error == ""
    assert (tmp_path / "cloth.pc2").exists()  # freeing keeps the file


def test_default_path_is_next_to_the_blend_and_a_rebake_updates_the_modifier(live, tmp_path):
    """The default cache is ``//foldsmooth/<.blend's name>/<output>.pc2``: two shots in one folder
    with a cloth of the same name keep a cache each (one file, the second bake replaced the
    first's: its replay 0.67 m off its own result). New Output then makes a live output: the
    bake is the old output's (it took the bake's Mesh Cache along, of the old output's vertices)."""
    for shot, end in (("other", 3), ("shot", 6)):
        _open(live["blend"])
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / f"{shot}.blend"))
        scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
        bpy.context.view_layer.objects.active = cloth
        scene.frame_end = end
        assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    assert pc.read_header(tmp_path / "foldsmooth" / "other" / f"{OUTPUT}.pc2").samples == 3
    path = tmp_path / "foldsmooth" / "shot" / f"{OUTPUT}.pc2"
    assert pc.read_header(path).samples == 6
    out = cloth.foldsmooth.output
    assert out.modifiers["FoldSmooth Bake"].filepath == f"//foldsmooth/shot/{OUTPUT}.pc2"
    stack = cloth.foldsmooth
    stack.bake.use_scene_range = False
    stack.bake.frame_start, stack.bake.frame_end = 4, 9
    assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    header = pc.read_header(path)
    assert (header.start, header.samples) == (4, 6)
    assert [m.name for m in out.modifiers] == ["FoldSmooth Bake"] and out.modifiers[0].frame_start == 4
    np.testing.assert_array_equal(_evaluated_local(out, 9), pc.read_frame(path, 9))
    assert bpy.ops.foldsmooth.output_new() == {"FINISHED"}  # live again: the bake was the old output's
    assert stack.output != out and not stack.output.modifiers and not stack.bake.is_baked and stack.live
    scene.frame_set(5)
    assert stack.last_error == "" and json.loads(stack.last_stats)["layers"]


def test_a_bake_whose_file_is_missing_is_named_in_the_panel_and_the_render_log(live, tmp_path, capsys):
    """A .blend copied without the folder its bake plays from: Blender only warns in its console
    while the output shows no bake; the stack names the missing file (the panel shows it) and a
    render says so in its log; with the folder copied along, neither does; the file cut short, the
    stack says so too."""
    import shutil

    from foldsmooth_addon import bake

    shot = tmp_path / "shot"
    shot.mkdir()
    _open(live["blend"])
    bpy.ops.wm.save_as_mainfile(filepath=str(shot / "shot.blend"))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    scene.frame_end = 4
    assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    bpy.ops.wm.save_mainfile()
    for name, with_cache in (("moved", False), ("copied", True)):
        folder = tmp_path / name
        folder.mkdir()
        shutil.copy(shot / "shot.blend", folder)
        if with_cache:
            shutil.copytree(shot / "foldsmooth", folder / "foldsmooth")
        bpy.ops.wm.open_mainfile(filepath=str(folder / "shot.blend"))
        scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
        message = bake.missing_cache_message(cloth)
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.render.resolution_x = scene.render.resolution_y = 32
        scene.camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(scene.camera)
        capsys.readouterr()
        bpy.ops.render.render()
        log = capsys.readouterr().out
        if with_cache:
            assert message == "" and "FoldSmooth" not in log
        else:
            missing = str(folder / "foldsmooth" / "shot" / f"{OUTPUT}.pc2")
            assert missing in message and "is missing" in message, message
            assert f"FoldSmooth: {message}" in log
    cache = folder / "foldsmooth" / "shot" / f"{OUTPUT}.pc2"  # (the copy with its cache) cut short: frames
    with open(cache, "r+b") as f:  # played wrong with only Blender's console warning
        f.truncate(cache.stat().st_size * 2 // 3)
    assert bake.missing_cache_message(cloth).endswith("is cut short or damaged, so its output 'Cloth FoldSmooth' "
                                                      "shows no bake on the frames it lacks: bake again")


def test_unsaved_file_asks_for_a_path(live):
    _open(live["blend"])
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=5, y_subdivisions=5)
    assert bpy.ops.foldsmooth.stack_add(preset="smooth-all") == {"FINISHED"}
    with pytest.raises(RuntimeError, match="not saved yet: save the file or set an absolute bake path"):
        bpy.ops.foldsmooth.bake()


def test_cancelled_bake_leaves_the_previous_cache_and_live(live, tmp_path):
    """What Esc does in the modal bake: ``Bake.abort()`` after some frames."""
    scene, cloth, _ = _open(live["blend"])
    fsbake = sys.modules[type(cloth.foldsmooth).__module__.rsplit(".", 1)[0] + ".bake"]
    target = tmp_path / "cloth.pc2"
    target.write_bytes(b"the previous bake")
    body_query = sys.modules[fsbake.__name__.rsplit(".", 1)[0] + ".body_query"]
    scene.frame_set(2)  # a live frame: its bodies are kept
    assert body_query._cache
    job = fsbake.Bake(scene, [cloth], 1, 30, [str(target)])
    assert not cloth.foldsmooth.live  # the bake evaluates the stack itself meanwhile
    assert not body_query._cache  # nor takes over the live frames' bodies and trees
    for _ in range(5):
        job.step()
    assert len(os.listdir(tmp_path)) == 2  # the cache and its hidden temporary file
    job.abort()
    assert target.read_bytes() == b"the previous bake" and os.listdir(tmp_path) == ["cloth.pc2"]
    assert cloth.foldsmooth.live and "FoldSmooth Bake" not in cloth.foldsmooth.output.modifiers


def test_script_with_the_bpy_module_equals_live(live, tmp_path):
    out = run("--blend", live["blend"], "--output", tmp_path / "caches", "--report", tmp_path / "report.json")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    _, data = pc.read(tmp_path / "caches" / f"{OUTPUT}.pc2")
    np.testing.assert_array_equal(data, live["positions"])
    progress = [line for line in out.stdout.splitlines() if line.startswith("frame ")]
    assert len(progress) == 30 and progress[-1].startswith("frame 30 Cloth: ") and ", pushed " in progress[-1]

    report = json.loads((tmp_path / "report.json").read_text())
    assert report["foldsmooth"] == "0.1.0" and report["blender"] == bpy.app.version_string
    assert report["numpy"] == np.__version__ and report["frames"] == [1, 30]
    (stack,) = report["stacks"]
    assert stack["source"] == "Cloth" and stack["output"] == OUTPUT and len(stack["frames"]) == 30
    frames = stack["frames"]
    assert [f["frame"] for f in frames] == list(range(1, 31))
    layer = frames[-1]["layers"][0]
    assert set(layer["ms"]) == {"detection", "weights", "smoothing", "collision"}
    assert layer["max_penetration_after"] == 0.0 and layer["inside_after"] == 0
    assert max(f["layers"][0]["max_penetration_before"] for f in frames) > 0
    assert sum(f["layers"][0]["pushed"] for f in frames) == stack["totals"]["pushed"] > 0
    for k, f in enumerate(frames):  # fold coverage is the mean fold weight of the frame
        assert f["layers"][0]["fold_coverage"] == pytest.approx(live["folds"][k].mean(), abs=1e-6)
        assert f["layers"][0]["seeds"] >= 0 and f["layers"][0]["smoothed"] > 0
    assert report["totals"]["frames"] == 30 and report["totals"]["inside_after"] == 0 == stack["totals"]["edges_cutting"]


def test_the_report_says_nothing_was_checked_without_collision(live, tmp_path):
    """A total of 0 would read as checked: without collision the counts of the output's
    collisions are null in the totals as in each frame."""
    out = run("--blend", live["blend"], "--set", "use_collision=false", "--frames", "1-3",
              "--output", tmp_path / "caches", "--report", tmp_path / "report.json")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    report = json.loads((tmp_path / "report.json").read_text())
    (stack,) = report["stacks"]
    assert all(f["layers"][0]["inside_after"] is None for f in stack["frames"])
    for totals in (stack["totals"], report["totals"]):
        assert totals["inside_after"] is None and totals["edges_cutting"] is None and totals["frames"] == 3


def test_setup_set_and_save_through_the_script(addon, cloth_blend, tmp_path):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(cloth_blend.read_bytes())
    out = run("--blend", blend, "--setup", "Cloth", "--preset", "smooth-big-folds", "--body", "Body",
              "--set", "fold_size=0.3", "--set", "smooth_iterations=20", "--set", "ang_max=30",
              "--set", "boundary=PINNED", "--set", "hysteresis=false", "--frames", "3-6",
              "--output", tmp_path / "out", "--save")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert pc.read_header(tmp_path / "out" / f"{OUTPUT}.pc2").samples == 4
    _, cloth, body = _open(blend)
    layer = cloth.foldsmooth.layers[0]
    assert layer.preset == "smooth-big-folds" and cloth.foldsmooth.body == body
    assert layer.fold_size == pytest.approx(0.3) and layer.smooth_iterations == 20
    assert layer.ang_max == pytest.approx(np.radians(30)) and layer.boundary == "PINNED" and not layer.hysteresis
    assert layer.smooth_width == pytest.approx(2.5 * 0.3)  # re-derived from the fold size, as the panel does
    assert not cloth.foldsmooth.live and cloth.foldsmooth.output.modifiers["FoldSmooth Bake"].frame_start == 3


def test_set_targets_one_layer_by_name(live, tmp_path):
    scene, cloth, _ = _open(live["blend"])
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.layer_add(preset="cleanup-crumpling") == {"FINISHED"}
    first, second = (layer.fold_size for layer in cloth.foldsmooth.layers)
    blend = tmp_path / "two.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = run("--blend", blend, "--set", "Clean Up Crumpling:fold_size=0.2", "--set", "thickness=0.003",
              "--frames", "1-2", "--output", tmp_path / "out", "--save")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    _, cloth, _ = _open(blend)
    small, crumpling = cloth.foldsmooth.layers
    assert small.fold_size == pytest.approx(first) and crumpling.fold_size == pytest.approx(0.2) != second
    assert small.thickness == pytest.approx(0.003) and crumpling.thickness == pytest.approx(0.003)
    one_error_line(run("--blend", blend, "--set", "Crumpling:fold_size=0.2", "--output", tmp_path / "bad"),
                   "--set Crumpling:fold_size=0.2: no layer named 'Crumpling'",
                   "(the layers: Clean Up Crumpling, Smooth Small Folds)")


def test_several_bodies_go_into_one_collection(addon, cloth_blend, tmp_path):
    blend = tmp_path / "shot.blend"
    _open(cloth_blend)
    bpy.ops.mesh.primitive_cube_add(size=0.2, location=(0, 0, -2))
    bpy.context.object.name = "Prop"
    bpy.context.object.modifiers.new("Collision", "COLLISION")  # the scene's second collider
    props = bpy.data.collections.new("Props")
    bpy.context.scene.collection.children.link(props)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = run("--blend", blend, "--setup", "Cloth", "--preset", "smooth-all", "--body", "Body,Props,Prop",
              "--frames", "1-2", "--output", tmp_path / "out", "--save")
    assert out.returncode == 0, out.stderr[-3000:]
    # the log names the bodies given, not the scene's colliders the stack would otherwise pick from
    assert "'Cloth': collision bodies 'FoldSmooth Bodies'" in out.stdout
    assert "collision objects in the scene" not in out.stdout + out.stderr
    _, cloth, _ = _open(blend)
    group = cloth.foldsmooth.body_collection
    assert group.name == "FoldSmooth Bodies" and cloth.foldsmooth.body is None
    assert {o.name for o in group.objects} == {"Body", "Prop"} and [c.name for c in group.children] == ["Props"]


def _other_value(layer, name, scene):
    """A valid value for ``name`` other than the layer's, as --set text and as the stored value."""
    prop = layer.bl_rna.properties[name]
    current = getattr(layer, name)
    if prop.type == "BOOLEAN":
        return ("false", False) if current else ("true", True)
    if prop.type == "ENUM":
        other = next(i.identifier for i in prop.enum_items if i.identifier != current)
        return other, other
    if prop.type == "STRING":
        return "Renamed Layer" if name == "name" else "Some Group", "Renamed Layer" if name == "name" else "Some Group"
    if prop.type == "INT":
        value = current + 1 if current + 1 <= prop.hard_max else current - 1
        return str(value), value
    low, high = prop.hard_min, min(prop.hard_max, 10.0)
    value = low + 0.37 * (high - low)
    if prop.subtype == "ANGLE":
        return repr(np.degrees(value)), value
    return repr(value), value


def test_set_round_trips_every_documented_name(live):
    scene, cloth, _ = _open(live["blend"])
    fsbake = sys.modules[type(cloth.foldsmooth).__module__.rsplit(".", 1)[0] + ".bake"]
    layer = cloth.foldsmooth.layers[0]
    layer.preset = ""  # no re-derivation: every name is checked on its own
    for name in settings.NAMES:
        text, value = _other_value(layer, name, scene)
        fsbake.set_layer_value(scene, layer, name, text)
        got = getattr(layer, name)
        assert got == pytest.approx(value, rel=1e-6) if isinstance(value, float) else got == value, name
    scene.unit_settings.scale_length = 0.01  # a scene in centimetres: lengths are given in its units
    fsbake.set_layer_value(scene, layer, "thickness", "0.4")
    assert layer.thickness == pytest.approx(40.0)


@pytest.mark.parametrize("setting, fragments", [
    ("fold_sise=0.3", ["unknown setting 'fold_sise'; valid names: name, enabled, target,", "fold_size"]),
    ("smooth_iterations=0", ["smooth_iterations: 0 is out of range (1 to 10000)"]),
    ("ang_max=200", ["ang_max: 200 is out of range (0 to 180)"]),
    ("factor=1.5", ["factor: 1.5 is out of range (0 to 1)"]),
    ("thickness=-1", ["thickness: -1 is out of range (0 to"]),
    ("smooth_method=GAUSS", ["'GAUSS' is not one of LAPLACIAN, FUJIWARA, TAUBIN, DELTA_MUSH"]),
    ("hysteresis=maybe", ["'maybe' is not a boolean"]),
    ("smooth_iterations=2.5", ["'2.5' is not a whole number"]),
    ("fold_size=nan", ["'nan' is not a finite number"]),
    ("name=" + "é" * 25, ["is longer than 48 bytes"]),
])
def test_bad_settings_are_one_line(live, tmp_path, setting, fragments):
    target = tmp_path / "out" / f"{OUTPUT}.pc2"
    target.parent.mkdir()
    target.write_bytes(b"previous")
    one_error_line(run("--blend", live["blend"], "--set", setting, "--output", target.parent), *fragments)
    assert target.read_bytes() == b"previous"


@pytest.mark.parametrize("settings, fragments", [
    (["mask_group=Missing"], [f"layer 'Smooth Small Folds': mask group 'Missing' is not on '{OUTPUT}'"]),
    (["smooth_method=TAUBIN", "smooth_mu=-0.1"], ["layer 'Smooth Small Folds': ", "mu"]),
    (["fold_size=12"], ["layer 'Smooth Small Folds': fold size 12 is ", "at most", "lower the fold size"]),
])
def test_a_layer_the_stack_would_skip_stops_the_bake(live, tmp_path, settings, fragments):
    """The panel skips a layer it cannot run (its message in red, the stack goes on); a bake of
    the stack without it would exit 0 with the cloth unsmoothed in the cache, so it stops."""
    target = tmp_path / "out" / f"{OUTPUT}.pc2"
    target.parent.mkdir()
    target.write_bytes(b"previous")
    args = [a for setting in settings for a in ("--set", setting)]
    line = one_error_line(run("--blend", live["blend"], *args, "--output", target.parent),
                          "frame 1: ", *fragments, "the layer was skipped", "nothing was written")
    assert "no layer could run" not in line
    assert target.read_bytes() == b"previous"


def test_errors_are_one_line_and_overwrite_nothing(live, cloth_blend, tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    target = folder / f"{OUTPUT}.pc2"
    target.write_bytes(b"previous")
    blend = live["blend"]
    one_error_line(run("--blend", blend, "--objects", "Shirt", "--output", folder), "no object named 'Shirt'")
    one_error_line(run("--blend", blend, "--objects", "Body", "--output", folder), "'Body' has no FoldSmooth stack")
    one_error_line(run("--blend", blend, "--frames", "9-3", "--output", folder), "inverted frame range '9-3'")
    one_error_line(run("--blend", cloth_blend, "--output", folder), "no FoldSmooth stack in")
    one_error_line(run("--blend", cloth_blend, "--setup", "Nobody", "--preset", "smooth-all"), "no object named 'Nobody'")
    one_error_line(run("--blend", cloth_blend, "--setup", "Cloth", "--preset", "smooth-most"), "unknown preset 'smooth-most'")
    one_error_line(run("--blend", cloth_blend, "--setup", "Cloth", "--preset", "smooth-all", "--body", "Ghost"),
                   "no object or collection named 'Ghost'")
    for bodies in ("Cloth", "Body,Cloth"):  # alone, or beside a body (in their collection it was left out, unsaid)
        one_error_line(run("--blend", cloth_blend, "--setup", "Cloth", "--preset", "smooth-all", "--body", bodies),
                       "--body: 'Cloth' is the cloth itself")
    # unwritable folders, also for root: /proc takes no new files, and nothing goes under a regular file
    one_error_line(run("--blend", blend, "--output", "/proc/foldsmooth-caches"), "--output: cannot create the folder")
    one_error_line(run("--blend", blend, "--output", target / "sub"), "cannot create the folder", "Not a directory")
    one_error_line(run("--blend", blend, "--output", folder, "--report", "/proc/report.json"), "--report: cannot write")
    assert target.read_bytes() == b"previous" and os.listdir(folder) == [target.name]
    # collision layers with no body: the farm job failed to collide with anything yet passed for a good bake
    _open(blend)
    assert any(layer.use_collision for layer in bpy.data.objects["Cloth"].foldsmooth.layers)
    bpy.data.objects["Cloth"].foldsmooth.body = bpy.data.objects["Cloth"].foldsmooth.body_collection = None
    bodiless = tmp_path / "bodiless.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(bodiless), copy=True)
    one_error_line(run("--blend", bodiless, "--output", folder), "'Cloth': its collision layers have no body")
    assert target.read_bytes() == b"previous" and os.listdir(folder) == [target.name]

    # the source gains vertices on frame 11: the bake stops there, nothing under the final name
    _open(blend)
    mod = bpy.data.objects["Cloth"].modifiers.new("Subdivision", "SUBSURF")
    for frame, levels in ((10, 0), (11, 1)):
        mod.levels = levels
        mod.keyframe_insert("levels", frame=frame)
    changing = tmp_path / "changing.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(changing), copy=True)
    out = run("--blend", changing, "--output", folder)
    changed = "'Cloth' frame 11: the modifiers after the cloth of 'Cloth' (Subdivision) give it"
    one_error_line(out, changed, "nothing was written")
    assert "frame 10 Cloth:" in out.stdout
    assert target.read_bytes() == b"previous" and os.listdir(folder) == [target.name]
    # into folders it made: none is left behind (the one that was there stays)
    new = tmp_path / "made" / "caches"
    one_error_line(run("--blend", changing, "--output", new), changed)
    assert not (tmp_path / "made").exists()
    one_error_line(run("--blend", changing, "--output", folder / "sub"), changed)
    assert os.listdir(folder) == [target.name]


def _temporal_off():
    """No state from frame to frame: the stabiliser off, and collision answers not reused (the
    previous frame's answers change which planes a frame reuses, and so its result: see farm.md)."""
    return [a for name, value in (("hysteresis", "false"), ("score_blend", "0"), ("score_rise", "0"),
                                  ("weight_step", "1"), ("weight_rise", "1"), ("temporal_blend", "0"),
                                  ("use_move_step", "false"), ("collision_reuse", "false"))
            for a in ("--set", f"{name}={value}")]


def _bake(blend, folder, *extra):
    out = run("--blend", blend, "--output", folder, *extra)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return folder / f"{OUTPUT}.pc2"


def test_chunks_merge_into_the_single_bake_byte_for_byte_without_temporal_state(live, tmp_path):
    """The chunks of a plan, baked with the bpy module (``--plan --bake-python``) as printed, and
    merged as printed."""
    single = _bake(live["blend"], tmp_path / "single", *_temporal_off())
    planned = run("--plan", "1-30", "--chunk", "12", "--blend", live["blend"], "--output", tmp_path / "merged",
                  "--bake-python", sys.executable, "--preroll", "0", *_temporal_off())
    assert planned.returncode == 0, planned.stderr
    commands = [shlex.split(line) for line in planned.stdout.splitlines()]
    assert [c[:2] for c in commands] == [[sys.executable, str(SCRIPT)]] * 4
    for command in commands:
        done = subprocess.run(command, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert (tmp_path / "merged" / single.name).read_bytes() == single.read_bytes()
    folders = [tmp_path / "merged" / "chunks" / f for f in ("1-12", "13-24", "25-30")]
    gap = run("--merge", folders[0], folders[2], "--output", tmp_path / "gap")  # the middle chunk is missing
    one_error_line(gap, "chunks leave a gap", "no chunk has frames 13-24")
    assert not (tmp_path / "gap").exists()


#: With temporal stabilisation on (the presets'), a chunk pre-rolled by ``PREROLL`` frames
#: matches the single bake within this, in scene units (the cloth is 2 m wide, edges 4 cm).
#: Measured on this drape, chunk 20-30: pre-roll 0: 4.9 cm off, 4: 3.8 cm, 8: 11 mm, 12: 1.5 mm,
#: 14: 0.2 µm, 20: 0 (the soft seeds follow the filtered score itself, whose memory is 0.85^k).
TOLERANCE = 1e-3
PREROLL = 14


def test_chunks_with_temporal_state_match_within_the_tolerance(live, tmp_path):
    single = pc.read(_bake(live["blend"], tmp_path / "single"))[1]
    np.testing.assert_array_equal(single, live["positions"])
    cold = pc.read(_bake(live["blend"], tmp_path / "cold", "--frames", "20-30", "--preroll", "0"))[1]
    warm = pc.read(_bake(live["blend"], tmp_path / "warm", "--frames", "20-30", "--preroll", str(PREROLL)))[1]
    full = pc.read(_bake(live["blend"], tmp_path / "full", "--frames", "20-30"))[1]  # default: back to frame 1
    np.testing.assert_array_equal(full, single[19:])
    cold_error = np.abs(cold - single[19:]).max()
    warm_error = np.abs(warm - single[19:]).max()
    assert warm_error <= TOLERANCE < cold_error, (warm_error, cold_error)


def test_a_chunk_of_an_unbaked_cloth_plays_the_simulation_from_its_start(installed_addon, tmp_path):
    """A saved file keeps no memory cache: a chunk that starts mid-shot must simulate the cloth
    from its cache's first frame, or it would smooth the cloth's rest shape."""
    from cloth_scene import build_cloth_scene
    enabled(installed_addon)
    scene, cloth, body = build_cloth_scene(res=24)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    cloth.foldsmooth.body = body
    blend = tmp_path / "unbaked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    single = _bake(blend, tmp_path / "single", *_temporal_off())
    out = run("--blend", blend, "--frames", "20-22", "--preroll", "0", "--output", tmp_path / "chunk", *_temporal_off())
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "note: 'Cloth': its cloth cache is not baked, so its simulation is played from frame 1" in out.stdout
    assert "pre-rolled 19 of 0" in out.stdout
    (_, whole), (header, chunk) = pc.read(single), pc.read(tmp_path / "chunk" / f"{OUTPUT}.pc2")
    assert header.start == 20 and len(chunk) == 3
    np.testing.assert_array_equal(chunk, whole[19:22])


def test_modifiers_after_the_cloth_move_to_the_output_headless(installed_addon, cloth_blend, tmp_path):
    """A Subdivision Surface after the cloth stops a bake with a message naming --move-modifiers;
    with it the bake moves it to the output (as the panel's Move Modifiers to Output): the cache
    holds the cloth's own vertices, the saved output subdivides them, the cloth's is switched off."""
    enabled(installed_addon)
    blend = tmp_path / "shot.blend"
    _, cloth, _ = _open(cloth_blend)
    cloth.modifiers.new("Subdivision", "SUBSURF")
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    n = len(cloth.data.vertices)
    args = ("--blend", blend, "--setup", "Cloth", "--preset", "smooth-all", "--body", "Body", "--frames", "1-2")
    one_error_line(run(*args, "--output", tmp_path / "stopped"), "the modifiers after the cloth of 'Cloth' (Subdivision)",
                   "--move-modifiers")
    out = run(*args, "--move-modifiers", "--set", "fold_size=0.3", "--output", tmp_path / "out", "--save")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert f"'Cloth': modifiers after the cloth moved to '{OUTPUT}'" in out.stdout
    assert "modifiers after the cloth of" not in out.stdout + out.stderr  # no frame was evaluated before they moved
    # the collision holds for the cloth before the moved Subdivision: the log says so, once
    assert out.stdout.count(f"note: '{OUTPUT}' applies Subdivision after FoldSmooth: the collision holds") == 1
    assert pc.read_header(tmp_path / "out" / f"{OUTPUT}.pc2").points == n
    _, cloth, _ = _open(blend)
    sub = cloth.modifiers["Subdivision"]
    assert not sub.show_viewport and not sub.show_render
    assert [m.type for m in cloth.foldsmooth.output.modifiers] == ["MESH_CACHE", "SUBSURF"]  # the bake, then them


def _surface_inside(blend, frames):
    """Per frame, the output's evaluated vertices (Mesh Cache, then its own modifiers at their
    render levels, as a render makes them) inside the body by the winding number
    (tests/winding.py), with the saved file played."""
    from addon_fixtures import evaluated_positions
    from winding import inside_mask
    _, cloth, body = _open(blend)
    out = cloth.foldsmooth.output
    sub = out.modifiers["Subdivision"]
    assert sub.render_levels > sub.levels  # Blender's default: the render subdivides once more
    sub.levels = sub.render_levels
    counts = []
    for frame in frames:
        p = evaluated_positions(out, frame).astype(np.float64)
        verts = evaluated_positions(body, frame).astype(np.float64)
        mesh = body.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        mesh.calc_loop_triangles()
        tris = np.array([t.vertices[:] for t in mesh.loop_triangles])
        near = ((p > verts.min(axis=0)) & (p < verts.max(axis=0))).all(axis=1)  # outside its box: outside
        counts.append((len(p), int(inside_mask(p[near], verts, tris).sum())))
    return counts


def test_the_report_measures_the_surface_the_outputs_own_modifiers_make(installed_addon, cloth_blend, tmp_path):
    """The collision holds for the cloth before the output's own modifiers (a Subdivision moved
    there), not for the surface they make, which is what renders: the report measures that
    surface per frame (its vertices inside a body), and the log warns where some are. A rebake
    measures its own cloth, not the earlier bake's cache the output plays."""
    enabled(installed_addon)
    blend = tmp_path / "shot.blend"
    _, cloth, body = _open(cloth_blend)
    cloth.modifiers.new("Subdivision", "SUBSURF")
    body.scale = (1.05, 1.05, 1.05)  # the cached cloth dips into it: collision pushes
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    frames = list(range(8, 12))
    reports = []
    for k, extra in enumerate((("--setup", "Cloth", "--preset", "smooth-small-folds", "--body", "Body",
                                "--move-modifiers"), ("--set", "thickness=0"))):
        report = tmp_path / f"r{k}.json"
        out = run("--blend", blend, *extra, "--frames", f"{frames[0]}-{frames[-1]}", "--output", tmp_path / "out",
                  "--report", report, "--save")
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
        stack = json.loads(report.read_text())["stacks"][0]
        got = [(f["after_modifiers"]["vertices"], f["after_modifiers"]["inside"]) for f in stack["frames"]]
        assert got == _surface_inside(blend, frames)
        warned = [f["frame"] for f in stack["frames"] if f["after_modifiers"]["inside"]]
        assert [int(line.split()[1]) for line in out.stdout.splitlines()
                if line.startswith("frame ") and "modifiers make are inside a body" in line] == warned
        assert stack["totals"]["inside_after_modifiers"] == sum(i for _, i in got)
        assert stack["totals"]["inside_after"] == 0  # the cloth before them
        reports.append(stack["totals"])
    # without the thickness the subdivided cloth dips into the sphere (with it: none here)
    assert reports[0]["inside_after_modifiers"] == 0 < reports[1]["inside_after_modifiers"], reports


def test_the_operator_bake_tells_a_range_past_the_cloth_cache(live, tmp_path, capfd):
    """The panel's Bake over frames past the cloth cache's end says so, as the headless bake's log
    does (a warning, the same words), and says nothing for a range inside it."""
    from foldsmooth_addon import bake as fsbake
    scene, cloth, _ = _open(live["blend"])
    stack = cloth.foldsmooth
    stack.bake.filepath = str(tmp_path / "cloth.pc2")
    stack.bake.use_scene_range = False
    bpy.context.view_layer.objects.active = cloth
    first, last = FRAMES
    note = (f"'Cloth': its cloth cache covers frames {first}-{last}: frames {last + 1}-{last + 2} after it "
            f"(the cloth as on frame {last} there)")
    stack.bake.frame_start, stack.bake.frame_end = last - 1, last + 2
    assert fsbake.outside_cache(cloth, last - 1, last + 2) == note  # what the panel's Bake box shows
    capfd.readouterr()
    assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    printed = capfd.readouterr().out
    assert f"Warning: Baked frames {last - 1}-{last + 2} to {tmp_path / 'cloth.pc2'}; {note}" in printed, printed
    stack.bake.frame_start, stack.bake.frame_end = first, first + 1
    assert bpy.ops.foldsmooth.bake() == {"FINISHED"}
    printed = capfd.readouterr().out
    assert "Info: Baked frames" in printed and "cloth cache covers" not in printed, printed

def test_a_range_past_the_cloth_cache_is_told(live, tmp_path):
    """Frames past the cloth cache's end hold the cloth of its last frame (Blender shows it frozen),
    frames before its start the unsimulated mesh: the log says so before baking, and says nothing
    for frames inside it."""
    first, last = FRAMES
    out = run("--blend", live["blend"], "--frames", f"{last - 2}-{last + 3}", "--output", tmp_path / "after")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert (f"note: 'Cloth': its cloth cache covers frames {first}-{last}: frames {last + 1}-{last + 3} after it "
            f"(the cloth as on frame {last} there)") in out.stdout.splitlines(), out.stdout[-3000:]
    out = run("--blend", live["blend"], f"--frames={first - 2}-{first}", "--output", tmp_path / "before")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert any(line.endswith(f"frames {first - 2}-{first - 1} come before it (the cloth unsimulated there)")
               for line in out.stdout.splitlines()), out.stdout[-3000:]
    out = run("--blend", live["blend"], "--frames", f"{first}-{first + 1}", "--output", tmp_path / "inside")
    assert out.returncode == 0 and "its cloth cache covers" not in out.stdout


@pytest.mark.parametrize("output", [False, True], ids=["default-path", "output-folder"])
def test_a_bake_with_its_output_deleted_is_one_line(live, tmp_path, output):
    """The stack's output object deleted: the headless bake's one error line says so, naming the
    stack and what to do headless (it raised an AttributeError, exit 1; then gave the panel's
    message alone, which named no stack of several); the panel's stack message is the panel's."""
    _open(live["blend"])
    bpy.data.objects.remove(bpy.data.objects[OUTPUT])
    blend = tmp_path / "no_output.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    args = ["--output", tmp_path / "out"] if output else []
    one_error_line(run("--blend", blend, "--frames", "1-3", *args),
                   "'Cloth': its output object is missing: open the file and press New Output", "--objects")
    bpy.context.scene.frame_set(2)
    assert bpy.data.objects["Cloth"].foldsmooth.last_error.startswith("the output object is missing: New Output")


def test_a_shot_in_another_scene_than_the_active_one_is_baked_with_scene(live, tmp_path):
    """A file saved with another scene active (a layout scene beside the shot's): the bake says
    which scene holds the stack and how to bake there (it blamed the output, "deleted?"), and
    ``--scene`` bakes there what the active scene bakes."""
    _open(live["blend"])
    bpy.context.window.scene = bpy.data.scenes.new("Layout")
    blend = tmp_path / "two_scenes.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    one_error_line(run("--blend", blend, "--frames", "1-3", "--output", tmp_path / "no"),
                   "'Cloth' is not in scene 'Layout' (the file's active one): it is in 'Scene': --scene Scene")
    assert not (tmp_path / "no").exists()
    out = run("--blend", blend, "--frames", "1-3", "--scene", "Scene", "--output", tmp_path / "there")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    _, data = pc.read(tmp_path / "there" / f"{OUTPUT}.pc2")
    np.testing.assert_array_equal(data, live["positions"][:3])
    one_error_line(run("--blend", blend, "--scene", "Shot", "--output", tmp_path / "no"),
                   "--scene: no scene named 'Shot'; the file has 'Layout', 'Scene'")
    out = run("--blend", blend, "--frames", "1-3", "--scene", "Scene", "--output", tmp_path / "saved", "--save")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    _open(blend)  # saved as it was opened, its active scene too (the stack's Mesh Cache set up)
    assert bpy.context.scene.name == "Layout"
    assert bpy.data.objects[OUTPUT].modifiers[-1].type == "MESH_CACHE"


def test_setup_in_a_file_saved_with_another_scene_active_names_the_scene(cloth_blend, tmp_path):
    """``--setup`` on a cloth of a scene not the active one: the message of a stack there (it
    raised Blender's "ViewLayer does not contain object", exit 1); with ``--scene`` it bakes."""
    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    bpy.context.window.scene = bpy.data.scenes.new("Layout")
    blend = tmp_path / "raw_two_scenes.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    setup = ["--setup", "Cloth", "--preset", "smooth-all", "--frames", "1-2"]
    one_error_line(run("--blend", blend, *setup, "--output", tmp_path / "no"),
                   "'Cloth' is not in scene 'Layout' (the file's active one): it is in 'Scene': --scene Scene")
    out = run("--blend", blend, *setup, "--scene", "Scene", "--output", tmp_path / "there")
    assert out.returncode == 0 and (tmp_path / "there" / "Cloth FoldSmooth.pc2").exists(), out.stderr[-3000:]


def test_double_slash_paths_are_beside_the_blend_from_any_working_folder(live, tmp_path):
    """``--output //DIR`` from another working folder: it went to the root of the file system (a
    bake run from ``/``), and the Mesh Cache ``--save`` set up looked beside the .blend: the shot
    played still."""
    shot = tmp_path / "shot"
    shot.mkdir()
    blend = shot / "sh.blend"
    shutil.copy(live["blend"], blend)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    name = f"fs_rel_{os.getpid()}"
    out = subprocess.run([sys.executable, str(SCRIPT), "--blend", str(blend), "--frames", "1-3", "--output",
                          f"//{name}", "--report", f"//{name}.json", "--save"], capture_output=True, text=True,
                         timeout=600, cwd=elsewhere)
    for stray in (Path("/") / name, Path("/") / f"{name}.json"):  # (where it went)
        shutil.rmtree(stray, ignore_errors=True) if stray.is_dir() else stray.unlink(missing_ok=True)
    assert out.returncode == 0, out.stderr[-2000:]
    cache = shot / name / f"{OUTPUT}.pc2"
    assert cache.is_file() and (shot / f"{name}.json").is_file()
    _open(blend)
    mod = next(m for m in bpy.data.objects[OUTPUT].modifiers if m.type == "MESH_CACHE")
    assert Path(bpy.path.abspath(mod.filepath)).resolve() == cache.resolve()
    assert np.abs(_evaluated_local(bpy.data.objects[OUTPUT], 3) - live["positions"][3 - FRAMES[0]]).max() < 1e-5


def test_a_modifier_reading_the_stacks_groups_is_a_note_of_the_bake(live, tmp_path):
    """A Displace on the output masked by a Fold group played back from the bake read the last
    baked frame's weights on every frame (12 mm off live): the bake says so, as the panel does."""
    from foldsmooth_addon import bake
    _open(live["blend"])
    out = bpy.data.objects[OUTPUT]
    assert bake.groups_read_after(bpy.data.objects["Cloth"]) == ""
    out.modifiers.new("Mine", "DISPLACE").vertex_group = "My Group"  # (not the stack's)
    assert bake.groups_read_after(bpy.data.objects["Cloth"]) == ""
    out.modifiers.new("Puff", "DISPLACE").vertex_group = "Smooth Small Folds Fold"
    note = bake.groups_read_after(bpy.data.objects["Cloth"])
    assert note.startswith(f"Puff on '{OUTPUT}' reads FoldSmooth's vertex groups"), note
    blend = tmp_path / "puff.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    done = run("--blend", blend, "--frames", "1-2", "--output", tmp_path / "out")
    assert done.returncode == 0 and f"note: {note}" in done.stdout, done.stderr[-2000:]


def test_a_file_that_is_no_blend_is_one_line(tmp_path):
    """It was 'unexpected RuntimeError', exit 1, on two lines."""
    fake = tmp_path / "notes.blend"
    fake.write_text("not a .blend")
    one_error_line(run("--blend", fake, "--frames", "1-2"), f"--blend: cannot open {fake}: File format is not supported")


def test_an_object_given_twice_is_one_line(live):
    one_error_line(run("--blend", live["blend"], "--objects", "Cloth,Cloth", "--frames", "1-2"),
                   "--objects: 'Cloth' is given twice")


def test_a_bake_with_time_stretching_is_refused(live, tmp_path):
    """Time Stretching on: the Mesh Cache a bake sets up reads the remapped time, so the baked file
    replayed its cache at the stretched speed (0.66 m off the live result): the bake says so."""
    _open(live["blend"])
    scene = bpy.context.scene
    scene.render.frame_map_old, scene.render.frame_map_new = 100, 200
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "stretched.blend"))
    one_error_line(run("--blend", tmp_path / "stretched.blend", "--frames", "1-2", "--output", tmp_path / "out"),
                   "Time Stretching is on (100 to 200)")
    assert not (tmp_path / "out").exists()


def test_two_outputs_whose_names_make_one_file_name_are_refused_by_the_panels_bake(live, tmp_path):
    """Outputs named "Coat/Sleeve" and "Coat:Sleeve" both make the file name "Coat_Sleeve.pc2": the
    panel's Bake of either says so (each bake wrote the one file, both outputs then played it)."""
    _open(live["blend"])
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "coats.blend"))
    cloth = bpy.data.objects["Cloth"]
    twin = cloth.copy()
    twin.data = cloth.data.copy()
    bpy.context.scene.collection.objects.link(twin)
    bpy.context.view_layer.objects.active = twin
    twin.foldsmooth.uid = ""
    twin.foldsmooth.layers.clear()
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    cloth.foldsmooth.output.name, twin.foldsmooth.output.name = "Coat/Sleeve", "Coat:Sleeve"
    bpy.context.view_layer.objects.active = cloth
    with pytest.raises(RuntimeError, match="bakes to the same file"):
        bpy.ops.foldsmooth.bake()
    assert not (tmp_path / "foldsmooth").exists()
