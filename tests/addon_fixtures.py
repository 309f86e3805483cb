"""Session fixtures for the Blender-side tests: the add-on installed from its extension zip, and
a small cloth simulation (Blender's solver, baked into a .blend once per session)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cloth_scene import FRAMES, bake_cache, build_cloth_scene

ROOT = Path(__file__).resolve().parents[1]
REPO = "fs_session"
MODULE = f"bl_ext.{REPO}.foldsmooth"


@pytest.fixture(scope="session")
def installed_addon(tmp_path_factory):
    """The extension repository folder, with the add-on installed from the built zip."""
    import bpy

    tmp = tmp_path_factory.mktemp("extension")
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--output-dir", str(tmp)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    (zip_path,) = tmp.glob("foldsmooth-*.zip")
    repo_dir = tmp / "repo"
    repo_dir.mkdir()
    _repo(repo_dir)
    assert bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo=REPO,
                                                    enable_on_install=True) == {"FINISHED"}
    assert MODULE in bpy.context.preferences.addons
    yield repo_dir
    import addon_utils
    addon_utils.disable(MODULE, default_set=True)
    repo = bpy.context.preferences.extensions.repos.get(REPO)
    if repo is not None:
        bpy.context.preferences.extensions.repos.remove(repo)


def _repo(repo_dir):
    import bpy

    repos = bpy.context.preferences.extensions.repos
    return repos.get(REPO) or repos.new(name=REPO, module=REPO, custom_directory=str(repo_dir), source="USER")


def enabled(repo_dir):
    """The installed add-on's module, enabled again if another test's factory reset unloaded it."""
    import addon_utils
    import bpy

    if MODULE not in bpy.context.preferences.addons:
        _repo(repo_dir)
        addon_utils.enable(MODULE, default_set=True)
    assert MODULE in bpy.context.preferences.addons
    return sys.modules[MODULE]


@pytest.fixture
def addon(installed_addon):
    """The installed add-on's module, enabled (other tests' factory resets unload extensions)."""
    return enabled(installed_addon)


@pytest.fixture(scope="session")
def cloth_blend(tmp_path_factory):
    """Path of a .blend with a 2304-vertex cloth draped over a sphere, its cache baked (30 frames)."""
    import bpy

    path = tmp_path_factory.mktemp("scenes") / "cloth.blend"
    scene, cloth, _ = build_cloth_scene()
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bake_cache(scene, cloth, *FRAMES)
    assert cloth.modifiers["Cloth"].point_cache.is_baked
    bpy.ops.wm.save_mainfile()
    return path


def evaluated_positions(obj, frame):
    """World-space evaluated positions (V, 3) float32 of ``obj`` at ``frame``."""
    import bpy

    bpy.context.scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    co = np.empty(len(ev.data.vertices) * 3, np.float32)
    ev.data.vertices.foreach_get("co", co)
    m = np.array(ev.matrix_world, np.float32)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def stack_on(cloth, body, preset="smooth-small-folds"):
    """A stack on ``cloth`` as the panel makes one, with a ``preset`` layer and ``body`` given
    (none looked for): the stack."""
    import bpy
    bpy.context.view_layer.objects.active = cloth
    assert bpy.ops.foldsmooth.stack_add(find_body=False) == {"FINISHED"}
    assert bpy.ops.foldsmooth.layer_add(preset=preset) == {"FINISHED"}
    cloth.foldsmooth.body = body
    return cloth.foldsmooth


def local_positions(mesh):
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def vertex_group_weights(obj, name):
    group = obj.vertex_groups[name]
    out = np.zeros(len(obj.data.vertices), np.float32)
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == group.index:
                out[v.index] = g.weight
    return out


def attribute_values(mesh, name):
    attr = mesh.attributes[name]
    out = np.empty(len(attr.data), np.float32)
    attr.data.foreach_get("value", out)
    return out


def blender34() -> str:
    """Debian's real ``blender`` executable (3.4), for the tests whose behaviour depends on it."""
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("Debian's blender is installed by scripts/setup.sh")
    return exe


def legacy_addon_env(folder) -> dict:
    """An environment whose user scripts folder (under ``folder``) holds this checkout's add-on as
    a legacy add-on, for ``blender --addons foldsmooth_addon`` (no real user configuration touched)."""
    addons = Path(folder) / "scripts" / "addons"
    addons.mkdir(parents=True)
    (addons / "foldsmooth_addon").symlink_to(ROOT / "foldsmooth_addon")
    return {**os.environ, "BLENDER_USER_SCRIPTS": str(Path(folder) / "scripts")}


def make_shot34(folder, env, keyed: bool = False) -> None:
    """``tests/blender/render_shot34.py`` run by Blender 3.4 into ``folder`` (see there)."""
    made = subprocess.run([blender34(), "-b", "--factory-startup", "--python-exit-code", "1", "-P",
                           str(ROOT / "tests" / "blender" / "render_shot34.py"), "--", str(ROOT), str(folder),
                           *(["keyed"] if keyed else [])], capture_output=True, text=True, timeout=300, env=env)
    assert made.returncode == 0, made.stdout[-3000:] + made.stderr[-3000:]


def xvfb_run(screen: str) -> list:
    """``xvfb-run`` with a window of ``screen`` ("WxHxD") on a display number of its own per
    pytest-xdist worker: two ``-a`` started at once can both take the first free number."""
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        pytest.skip("xvfb is installed by scripts/setup.sh")
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return [xvfb, "-a", "-n", str(99 + 20 * int(worker.removeprefix("gw") or 0)), "-s", f"-screen 0 {screen}"]
