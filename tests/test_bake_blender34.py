"""The bake in Debian's real Blender 3.4 binary: a stack played live in a 3.4 run
(tests/blender/bake_scene34.py), baked by ``blender -b shot.blend -P foldsmooth_bake.py``, played
back by Mesh Cache, and rendered by ``blender -b baked.blend -a`` with the add-on not enabled."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import xvfb_run

from foldsmooth_addon.core import pointcache as pc

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
OUTPUT = "Cloth FoldSmooth"
#: Checks, in the render run, that nothing of FoldSmooth is registered.
ADDON_OFF = ("import bpy, addon_utils; assert not hasattr(bpy.types, 'FOLDSMOOTH_OT_bake'); "
             "assert not any('foldsmooth' in m.__name__ for m in addon_utils.modules() "
             "if addon_utils.check(m.__name__)[1]); print('ADDON-OFF')")
#: Plays the baked file back in 3.4 and prints the output's evaluated local positions per frame.
PLAYBACK = ("import bpy, numpy as np; o = bpy.data.objects['Cloth FoldSmooth']; frames = []\n"
            "for f in range(1, 13):\n"
            "    bpy.context.scene.frame_set(f); ev = o.evaluated_get(bpy.context.evaluated_depsgraph_get())\n"
            "    co = np.empty(len(ev.data.vertices) * 3, np.float32); ev.data.vertices.foreach_get('co', co)\n"
            "    frames.append(co)\n"
            "np.save({path!r}, np.array(frames).reshape(12, -1, 3))")


def _blender():
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("Debian's blender is installed by scripts/setup.sh")
    return exe


def _run(*args):
    out = subprocess.run([_blender(), *map(str, args)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def _pixels(path):
    import bpy
    image = bpy.data.images.load(str(path))
    try:
        return np.array(image.pixels[:], np.float32).reshape(image.size[1], image.size[0], -1)[:, :, :3]
    finally:
        bpy.data.images.remove(image)


@pytest.fixture(scope="module")
def baked34(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bake34")
    blend, live = tmp / "shot.blend", tmp / "live.npy"
    out = _run("-b", "--factory-startup", "--python-exit-code", "1", "-P", ROOT / "tests" / "blender" / "bake_scene34.py",
               "--", ROOT, blend, live)
    assert "BAKE-SCENE-OK 3.4" in out.stdout
    baked = _run("-b", "--factory-startup", blend, "-P", SCRIPT, "--", "--output", tmp / "caches", "--save")
    return {"tmp": tmp, "blend": blend, "live": np.load(live), "log": baked.stdout}


def test_blender34_bake_equals_live_and_mesh_cache_plays_it(baked34):
    tmp = baked34["tmp"]
    assert "frame 12 Cloth: " in baked34["log"]
    header, data = pc.read(tmp / "caches" / f"{OUTPUT}.pc2")
    assert (header.start, header.samples) == (1, 12)
    np.testing.assert_array_equal(data, baked34["live"])
    _run("-b", "--factory-startup", baked34["blend"], "--python-exit-code", "1", "--python-expr",
         PLAYBACK.format(path=str(tmp / "played.npy")))
    np.testing.assert_array_equal(np.load(tmp / "played.npy"), baked34["live"])


def test_render_of_the_baked_file_needs_no_addon(baked34):
    tmp = baked34["tmp"]
    blend = baked34["blend"]
    out = _run("-b", "--factory-startup", blend, "--python-exit-code", "1", "--python-expr", ADDON_OFF,
               "-o", tmp / "baked_####", "-s", "6", "-e", "12", "-j", "6", "-a")
    assert "ADDON-OFF" in out.stdout
    swap = ("import bpy; bpy.data.objects['Cloth FoldSmooth'].hide_render = True; "
            "bpy.data.objects['Cloth'].hide_render = False")
    _run("-b", "--factory-startup", blend, "--python-expr", swap, "-o", tmp / "source_####", "-s", "12", "-e", "12", "-a")
    still = "import bpy; bpy.data.objects['Cloth FoldSmooth'].modifiers['FoldSmooth Bake'].show_render = False"
    _run("-b", "--factory-startup", blend, "--python-expr", still, "-o", tmp / "nocache_####", "-s", "6", "-e", "6", "-a")
    baked6, baked12 = _pixels(tmp / "baked_0006.png"), _pixels(tmp / "baked_0012.png")
    source12, nocache6 = _pixels(tmp / "source_0012.png"), _pixels(tmp / "nocache_0006.png")

    def changed(a, b):
        return float((np.abs(a - b).sum(axis=2) > 0.05).mean())

    assert changed(baked12, source12) > 0.01  # the smoothed cloth, not the simulated one
    assert changed(baked6, baked12) > 0.05  # the cache plays: the cloth drapes from frame 6 to 12
    assert changed(baked6, nocache6) > 0.05  # and Mesh Cache moves it (the mesh holds the last baked frame)


def test_modal_bake_in_the_real_interface_cancels_with_esc(tmp_path):
    """The Bake button's modal bake under Xvfb: Esc midway keeps the previous cache and live mode,
    a bake left to finish equals the live results (tests/blender/bake_modal.py)."""
    start = tmp_path / "start.blend"  # opening a file skips the splash screen
    _run("-b", "--factory-startup", "--python-expr", f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(start)!r})")
    caches = tmp_path / "caches"
    caches.mkdir()
    out = subprocess.run([*xvfb_run("1280x800x24"), _blender(), "--factory-startup",
                          "--enable-event-simulate", str(start), "--python-exit-code", "1",
                          "-P", str(ROOT / "tests" / "blender" / "bake_modal.py"), "--", str(ROOT), str(caches)],
                         capture_output=True, text=True, timeout=600)
    log = out.stdout[-4000:] + out.stderr[-4000:]
    assert out.returncode == 0 and "BAKE-MODAL-OK 3.4" in out.stdout, log
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout, log
