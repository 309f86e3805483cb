"""The add-on in Debian's real Blender 3.4 binary: headless (legacy add-on, a stack on a simulated
cloth) and with its window under Xvfb (the panel drawn, undo, a mask edit, a screenshot, Recompute
from Start cancelled with Esc)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from addon_fixtures import xvfb_run

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "out" / "test-artifacts"


def _blender():
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("Debian's blender is installed by scripts/setup.sh")
    return exe


def test_legacy_zip_installs_and_runs_a_stack_headless(tmp_path):
    built = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--legacy", "--output-dir",
                            str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout + built.stderr
    legacy_zip = built.stdout.strip().splitlines()[-1]
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp_path / "scripts")}  # no real user configuration touched
    out = subprocess.run([_blender(), "-b", "--factory-startup", "--python-exit-code", "1",
                          "-P", str(ROOT / "tests" / "blender" / "legacy_stack.py"), "--", str(ROOT), legacy_zip],
                         capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0 and "LEGACY-STACK-OK" in out.stdout, out.stdout[-3000:] + out.stderr[-3000:]


def test_panel_in_the_real_ui(tmp_path):
    exe = _blender()
    shot = tmp_path / "panel.png"
    empty = tmp_path / "start.blend"  # opening a file skips the splash screen
    made = subprocess.run([exe, "-b", "--factory-startup", "--python-expr",
                           f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(empty)!r})"],
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0 and empty.exists(), made.stdout[-2000:] + made.stderr[-2000:]
    out = subprocess.run([*xvfb_run("1600x1000x24"), exe, "--factory-startup", str(empty),
                          "--python-exit-code", "1", "-P", str(ROOT / "tests" / "blender" / "ui_panel.py"), "--", str(ROOT), str(shot)],
                         capture_output=True, text=True, timeout=600)
    log = out.stdout[-4000:] + out.stderr[-4000:]
    assert out.returncode == 0 and "UI-OK" in out.stdout, log
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout, log  # nothing raised in draw()
    assert shot.stat().st_size > 10_000
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "ui_panel.png")


def test_recompute_from_start_in_the_real_interface_cancels_with_esc(tmp_path):
    """The panel's Recompute from Start under Xvfb: Esc midway stops it on the frame it reached
    (with that frame's history), left to finish it equals the replay a script runs
    (tests/blender/recompute_modal.py)."""
    exe = _blender()
    start = tmp_path / "start.blend"  # opening a file skips the splash screen
    made = subprocess.run([exe, "-b", "--factory-startup", "--python-expr",
                           f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(start)!r})"],
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0 and start.exists(), made.stdout[-2000:] + made.stderr[-2000:]
    out = subprocess.run([*xvfb_run("1280x800x24"), exe, "--factory-startup", "--enable-event-simulate",
                          str(start), "--python-exit-code", "1",
                          "-P", str(ROOT / "tests" / "blender" / "recompute_modal.py"), "--", str(ROOT)],
                         capture_output=True, text=True, timeout=600)
    log = out.stdout[-4000:] + out.stderr[-4000:]
    assert out.returncode == 0 and "RECOMPUTE-MODAL-OK 3.4" in out.stdout, log
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout, log
