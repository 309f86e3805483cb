"""Playback and farm paths (sweep 13b): a headless render of frames that do not start where
playback does (a farm chunk ``-s 11 -e 20``, a frame range set by a script) renders every frame as
playback gives it; Ctrl-C and SIGTERM stop a headless bake cleanly; a cloth cache baked to disk
but missing (the .blend moved without it) stops the stack instead of smoothing the flat cloth."""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import blender34, legacy_addon_env, make_shot34, enabled, local_positions
from foldsmooth_addon.core import pointcache

ROOT = Path(__file__).resolve().parents[1]
DUMP34 = ROOT / "tests" / "blender" / "render_dump34.py"

bpy = pytest.importorskip("bpy")


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene, cloth = bpy.context.scene, bpy.data.objects["Cloth"]
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    assert cloth.foldsmooth.body is not None
    return scene, cloth.foldsmooth


def _camera(scene, tmp_path):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 16, 12
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.filepath = str(tmp_path / "f_")


def _render_chunk(path, frames, tmp_path):
    """Open ``path``, add a stack, render ``frames`` (set as `-s A -e B` or a script sets them);
    -> the output's rendered positions per frame."""
    scene, stack = _open(path)
    _camera(scene, tmp_path)
    rendered = {}

    def record(scn, depsgraph):
        if depsgraph.mode == "RENDER" and scn.frame_subframe == 0.0:
            rendered[scn.frame_current] = local_positions(stack.output.evaluated_get(depsgraph).data)

    scene.frame_start, scene.frame_end = frames[0], frames[-1]
    bpy.app.handlers.frame_change_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.frame_change_post.remove(record)
    assert stack.last_error == "" and sorted(rendered) == list(frames)
    return rendered


def _as_played(path, rendered):
    scene, stack = _open(path)
    for frame in range(1, max(rendered) + 1):
        scene.frame_set(frame)
        if frame in rendered:
            np.testing.assert_allclose(rendered[frame], local_positions(stack.output.data), atol=1e-6,
                                       err_msg=f"frame {frame}")


def test_a_render_chunk_renders_its_frames_as_playback_gives_them(addon, cloth_blend, tmp_path):
    """Frames 11-13 rendered alone (the file starts at 1): the frames before 11 are played first,
    so frame 11 has playback's history and every rendered frame is playback's."""
    _as_played(cloth_blend, _render_chunk(cloth_blend, range(11, 14), tmp_path))


def test_a_render_of_an_unbaked_cloth_renders_playback(installed_addon, tmp_path):
    """An unbaked cloth exists only as played in order: a render from its first frame (frames 3-4
    were 2 and 5 cm off) or of a chunk (7-8) gets the frames playback simulates."""
    from cloth_scene import build_cloth_scene
    enabled(installed_addon)
    build_cloth_scene(res=24, frames=(1, 8))
    path = tmp_path / "unbaked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    for frames in (range(1, 5), range(7, 9)):
        _as_played(path, _render_chunk(path, frames, tmp_path))


@pytest.fixture(scope="module")
def shot34(tmp_path_factory):
    """A 576-vertex cloth with a stack, saved by Debian's Blender 3.4 (frames 1-13, the cloth
    baked), its playback's output positions in ref.npy, and a user scripts folder holding the
    legacy add-on; -> (folder, environment)."""
    tmp = tmp_path_factory.mktemp("shot34")
    env = legacy_addon_env(tmp)
    make_shot34(tmp, env)
    return tmp, env


def _render34(shot34, blend, first, last, enable_after=False):
    """`blender -b BLEND -s FIRST -e LAST -a` with the add-on enabled at start-up (as a farm node
    has it: it registers before any file is open), or ``enable_after`` by a ``-P`` script once
    the file is open (a farm's job script); -> the output's rendered positions per frame."""
    tmp, env = shot34
    enable = ["-P", str(ROOT / "tests" / "blender" / "enable_addon.py")] if enable_after else []
    start = [] if enable_after else ["--addons", "foldsmooth_addon"]
    run = subprocess.run([blender34(), "-b", "--factory-startup", *start, str(tmp / blend), *enable,
                          "--python-exit-code", "1", "-s", str(first), "-e", str(last), "-P", str(DUMP34),
                          "-a", "--", str(tmp)], capture_output=True, text=True, timeout=300, env=env)
    log = run.stdout[-3000:] + run.stderr[-3000:]
    assert run.returncode == 0 and "Traceback" not in log, log
    rendered = np.load(tmp / "rendered.npy")
    assert rendered[:, 0].tolist() == list(range(first, last + 1)), log
    return {int(row[0]): row[1:] for row in rendered}


def test_blender34_farm_chunks_render_playback(shot34):
    """Debian's Blender 3.4 as a farm node: a chunk of the baked cloth (11-13: frame 11 had no
    history) and of the unbaked one, from its start (1-4: its render simulated frames 3-4 apart
    from playback, 1.5 and 4 cm) and mid-shot (8-9): every frame as playback."""
    ref = np.load(shot34[0] / "ref.npy")
    for blend, first, last in (("shot.blend", 11, 13), ("unbaked.blend", 1, 4), ("unbaked.blend", 8, 9)):
        for frame, positions in _render34(shot34, blend, first, last).items():
            np.testing.assert_allclose(positions, ref[frame - 1], atol=1e-6, err_msg=f"{blend} frame {frame}")


def test_blender34_chunk_with_the_addon_enabled_by_a_job_script_renders_playback(shot34):
    """The add-on enabled by a ``-P`` script after the file is open, before ``-s 11``: the file's
    start frame is not known then (the command line has set the chunk's), so the pre-roll starts
    at the cloth cache's first frame; it was skipped (frame 11 computed without history, 1.6-6.7
    mm off playback)."""
    ref = np.load(shot34[0] / "ref.npy")
    for frame, positions in _render34(shot34, "shot.blend", 11, 13, enable_after=True).items():
        np.testing.assert_allclose(positions, ref[frame - 1], atol=1e-6, err_msg=f"frame {frame}")


def _interrupted(command, folder, sig=signal.SIGINT):
    """Run a bake of many frames into ``folder`` (which holds a previous cache), send ``sig`` once
    its first frames are written; -> (exit status, stderr). The previous cache and no temporary
    file are left."""
    folder.mkdir()
    previous = folder / "Cloth FoldSmooth.pc2"
    previous.write_bytes(b"the previous bake")
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if line.startswith("frame 3 "):
                if sig is not None:  # (None: the bake signals itself)
                    proc.send_signal(sig)
                break
        else:
            pytest.fail(f"the bake ended before its third frame: {proc.stderr.read()[-2000:]}")
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert previous.read_bytes() == b"the previous bake"
    assert sorted(p.name for p in folder.iterdir()) == [previous.name], err
    assert "baked " not in out
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_a_bake_with_the_bpy_module(cloth_blend, tmp_path, sig):
    """Ctrl-C or a farm's cancel (SIGTERM ended the process at once, its temporary cache left
    behind) stops the bake, with the one error line, exit status 2, the previous cache kept and no
    temporary file; the .blend is not saved."""
    before = cloth_blend.read_bytes()
    code, err = _interrupted([sys.executable, str(ROOT / "scripts" / "foldsmooth_bake.py"), "--blend", str(cloth_blend),
                              "--setup", "Cloth", "--preset", "smooth-small-folds", "--frames", "1-5000",
                              "--output", str(tmp_path / "out"), "--save"], tmp_path / "out", sig)
    assert code == 2 and err.strip().splitlines()[-1] == \
        "foldsmooth_bake: error: interrupted; no cache was written under its final name", err
    assert cloth_blend.read_bytes() == before


def test_ctrl_c_stops_a_bake_in_blender34(shot34, tmp_path):
    """In `blender -b -P` Blender's SIGINT handler only flagged a break: the first Ctrl-C was
    ignored, the second killed Blender and left the temporary cache behind."""
    tmp, _ = shot34
    code, err = _interrupted([blender34(), "-b", "--factory-startup", str(tmp / "shot.blend"), "-P",
                              str(ROOT / "scripts" / "foldsmooth_bake.py"), "--", "--frames", "1-3000",
                              "--output", str(tmp_path / "out")], tmp_path / "out")
    assert code == 2 and "foldsmooth_bake: error: interrupted; no cache was written under its final name" in err, err


def test_ctrl_c_inside_a_frame_handler_stops_a_bake_in_blender34(shot34, tmp_path):
    """Ctrl-C while a frame handler runs (a studio's own, or the bake's frame change): the
    KeyboardInterrupt goes off inside it, where Blender prints and drops it; the bake still stops
    after that frame."""
    tmp, _ = shot34
    ctrl_c = ("import bpy, os, signal\n"
              "def handler(scene, *_):\n"
              "    if scene.frame_current == 5:\n"
              "        os.kill(os.getpid(), signal.SIGINT)\n"
              "bpy.app.handlers.frame_change_pre.append(handler)")
    code, err = _interrupted([blender34(), "-b", "--factory-startup", str(tmp / "shot.blend"), "--python-expr", ctrl_c,
                              "-P", str(ROOT / "scripts" / "foldsmooth_bake.py"), "--", "--frames", "1-40",
                              "--output", str(tmp_path / "out")], tmp_path / "out", None)
    assert "KeyboardInterrupt" in err  # where it went off: in the handler, dropped there
    assert code == 2 and "foldsmooth_bake: error: interrupted; no cache was written under its final name" in err, err


def test_a_disk_cache_left_behind_stops_the_stack_and_the_bake(installed_addon, tmp_path):
    """A cloth baked to disk whose .blend is copied elsewhere without its blendcache_ folder: Blender
    evaluates the flat, unsimulated cloth without a word. Live and in a bake the stack stops with a
    message naming the folder, writes nothing; beside its folder (or with it copied) it bakes."""
    from cloth_scene import build_cloth_scene
    enabled(installed_addon)
    scene, cloth, body = build_cloth_scene(res=16, frames=(1, 6))
    (tmp_path / "a").mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a" / "shot.blend"))
    cache = cloth.modifiers["Cloth"].point_cache
    cache.use_disk_cache = True
    with bpy.context.temp_override(scene=scene, point_cache=cache):
        bpy.ops.ptcache.bake(bake=True)
    assert cache.is_baked and any((tmp_path / "a" / "blendcache_shot").iterdir())
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    bpy.ops.wm.save_mainfile()
    (tmp_path / "b").mkdir()
    shutil.copy(tmp_path / "a" / "shot.blend", tmp_path / "b" / "shot.blend")
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "b" / "shot.blend"))
    scene, stack = bpy.context.scene, bpy.data.objects["Cloth"].foldsmooth
    before = local_positions(stack.output.data)
    scene.frame_set(4)
    folder = tmp_path / "b" / "blendcache_shot"
    assert f"the cloth cache of 'Cloth' is baked to disk but its files are not in {folder}" in stack.last_error
    np.testing.assert_array_equal(local_positions(stack.output.data), before)  # nothing written
    bake = [sys.executable, str(ROOT / "scripts" / "foldsmooth_bake.py"), "--frames", "1-6", "--preroll", "0"]
    stopped = subprocess.run([*bake, "--blend", str(tmp_path / "b" / "shot.blend"), "--output", str(tmp_path / "none")],
                             capture_output=True, text=True, timeout=300)
    assert stopped.returncode == 2 and f"its files are not in {folder}" in stopped.stderr, stopped.stderr[-2000:]
    assert not (tmp_path / "none").exists()  # nothing written: the folder it made is gone too
    shutil.copytree(tmp_path / "a" / "blendcache_shot", folder)  # the folder moved with it: as in a
    for name in ("a", "b"):
        done = subprocess.run([*bake, "--blend", str(tmp_path / name / "shot.blend"), "--output", str(tmp_path / name)],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (_, a), (_, b) = (pointcache.read(tmp_path / name / "Cloth FoldSmooth.pc2") for name in ("a", "b"))
    np.testing.assert_array_equal(a, b)
    assert a[-1][:, 2].max() < -0.05  # the simulated sheet fell (the unsimulated one stays at 0)


def test_a_disk_cache_with_frames_missing_stops_the_stack_and_the_bake(installed_addon, tmp_path):
    """Some of a disk cache's files deleted: Blender shows its last frame before them, the cloth
    frozen, and the bake wrote that with no word. Live, those frames are the stack's message; the
    bake names them and writes nothing. Blender writes no file for frame 0 (a cache from -2 has -2,
    -1, then 1 on: its bake was refused for frame 0), and names a cloth's files by its name's
    UTF-8 bytes (a cloth named 'Tüch' was not checked)."""
    from cloth_scene import build_cloth_scene
    enabled(installed_addon)
    scene, cloth, body = build_cloth_scene(res=16, frames=(1, 8))
    cloth.name = "Tüch"
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    cache = cloth.modifiers["Cloth"].point_cache
    scene.frame_start = cache.frame_start = -2
    cache.use_disk_cache = True
    with bpy.context.temp_override(scene=scene, point_cache=cache):
        bpy.ops.ptcache.bake(bake=True)
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-small-folds") == {"FINISHED"}
    bpy.ops.wm.save_mainfile()
    folder = tmp_path / "blendcache_shot"
    names = {f.name for f in folder.iterdir()}
    assert "54C3BC6368_-00001_00.bphys" in names and not any("_000000_" in n for n in names)
    gone = [folder / f"54C3BC6368_00000{k}_00.bphys" for k in (5, 6, 8)]
    for f in gone:
        f.unlink()
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "shot.blend"))
    scene, stack = bpy.context.scene, bpy.data.objects["Tüch"].foldsmooth
    for frame in (-2, -1, 0, 1, 2, 3, 4):
        scene.frame_set(frame)
        assert stack.last_error == "", (frame, stack.last_error)
    before = local_positions(stack.output.data)
    scene.frame_set(5)
    assert stack.last_error.startswith("the cloth cache of 'Tüch' is baked to disk but has no file for frame 5")
    np.testing.assert_array_equal(local_positions(stack.output.data), before)  # nothing written
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "foldsmooth_bake.py"), "--blend",
                          str(tmp_path / "shot.blend"), "--frames=-2-8", "--output", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "has no file for frames 5-6, 8, so Blender shows" in out.stderr, out.stderr[-2000:]
    assert not (tmp_path / "out").exists()


def test_save_into_an_unwritable_folder_stops_before_baking(cloth_blend, tmp_path):
    """--save of a .blend whose folder takes no file (here /proc/self/fd, unwritable even for root)
    is the one error line before any frame is baked: it was a whole bake, then 'unexpected
    RuntimeError' with status 1."""
    fd = os.open(cloth_blend, os.O_RDONLY)
    try:
        out = subprocess.run([sys.executable, str(ROOT / "scripts" / "foldsmooth_bake.py"), "--blend", f"/proc/self/fd/{fd}",
                              "--setup", "Cloth", "--preset", "smooth-small-folds", "--frames", "1-3",
                              "--output", str(tmp_path / "out"), "--save"], pass_fds=[fd], capture_output=True,
                             text=True, timeout=300)
    finally:
        os.close(fd)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stdout[-2000:] + out.stderr[-2000:]
    assert lines[0].startswith(f"foldsmooth_bake: error: --save: cannot write /proc/self/fd/{fd}: "), lines
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    assert "frame 1 " not in out.stdout


def test_a_stack_in_error_does_not_replay_every_rendered_frame(addon, cloth_blend, tmp_path):
    """A second stack that fails on every frame (no rest object) has no history on any frame: the
    render must not play the pre-roll again before each frame for it (34 evaluations a frame, and
    the healthy stack's history restarted each time), only once before the chunk's first frame."""
    scene, stack = _open(cloth_blend)
    body = bpy.data.objects["Body"]
    bpy.context.view_layer.objects.active = body
    assert bpy.ops.foldsmooth.stack_add() == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset="smooth-all") == {"FINISHED"}
    body.foldsmooth.rest_source = "OBJECT"
    _camera(scene, tmp_path)
    viewport, history = [], []

    def record(scn, depsgraph):
        if depsgraph.mode != "RENDER":
            viewport.append(scn.frame_current)
        else:
            history.append(stack.history)

    scene.frame_start, scene.frame_end = 11, 13
    bpy.app.handlers.frame_change_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.frame_change_post.remove(record)
    assert "no rest object is chosen" in body.foldsmooth.last_error and stack.last_error == ""
    # frames 1-11 once, before the first rendered frame (then only Blender's own, back to the file's frame)
    assert viewport[:11] == list(range(1, 12)) and not set(viewport[11:]) & set(range(1, 14)), str(viewport)
    assert history == [True] * 3
