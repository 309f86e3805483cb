"""The README's first command: the demo simulates a skirt on a body, works through the add-on's
operators and frame handler, and writes its pictures, video, .blend and figures.

Run once at a reduced size (fewer frames, small pictures) per session: the demo's own skirt,
as coarser ones (48 around) smoothed without collision may leave no vertex inside the body for
the sheet to mark. The
saved demo.blend is then reopened in a fresh Blender (bpy) process and played again, and the
output's vertices are tested against the body with the tests' own winding numbers."""

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
FRAMES, SEGMENTS, PANEL, STRIP, STRIP_FRAMES = 24, 64, (240, 280), (160, 192), 4


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "demo.py"), "--out", str(out),
                          "--frames", str(FRAMES), "--segments", str(SEGMENTS), "--panel", "%dx%d" % PANEL,
                          "--strip-size", "%dx%d" % STRIP, "--strip-frames", str(STRIP_FRAMES)],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out, run.stdout, json.loads((out / "figures.json").read_text())


def png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", head[16:24])


def load_pixels(path):
    """(H, W, 4) pixels, top row first, read by Blender."""
    import bpy
    img = bpy.data.images.load(str(path), check_existing=False)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1]


def red_pixels(block):
    """Pixels of the marks' red (85 %, 5 %, 5 %), not the heat map's or the labels' shades."""
    r, g, b = block[..., 0], block[..., 1], block[..., 2]
    return int(((np.abs(r - 0.85) < 0.02) & (g < 0.08) & (b < 0.08)).sum())


def test_every_file_is_written(demo):
    out, stdout, fig = demo
    names = {p.name for p in out.iterdir()}
    assert names == {"sheet.png", "strip.png", "before_after.mp4", "demo.blend", "figures.json", "foldsmooth"}, names
    assert [p.name for p in (out / "foldsmooth" / "demo").iterdir()] == ["Skirt FoldSmooth.pc2"]  # the bake
    gap, label = 6, 34
    assert png_size(out / "sheet.png") == (3 * (PANEL[0] + gap) + gap, 2 * (PANEL[1] + label + gap) + gap)
    assert png_size(out / "strip.png") == (STRIP_FRAMES * (STRIP[0] + gap) + gap, 2 * (STRIP[1] + 26 + gap) + gap)
    video = (out / "before_after.mp4").read_bytes()
    assert video[4:8] == b"ftyp" and b"avc1" in video and len(video) > 5_000
    for key in ("cloth simulation (Blender)", "small folds, collision", "pictures: sheet"):
        assert f"  {key}" in stdout, stdout[-2000:]
    assert fig["cloth_vertices"] == SEGMENTS * round(SEGMENTS * 0.8) and fig["frames"] == FRAMES
    for key in ("no_collision", "collision", "big_folds"):
        ms = fig["ms_per_frame"][key]
        assert ms["total_ms"] > 0 and ms["smoothing_ms"] > 0 and ms["detection_ms"] > 0, ms
    assert fig["ms_per_frame"]["collision"]["collision_ms"] > 0 == fig["ms_per_frame"]["no_collision"]["collision_ms"]


def test_sheet_marks_the_vertices_inside(demo):
    """Red marks in the no-collision panel (the scene gives collision work), none where the
    collision resolved every vertex."""
    out, _, fig = demo
    assert fig["inside_body"]["no_collision"]["max_per_frame"] > 0  # the sheet shows that frame
    assert fig["inside_body"]["collision"]["max_per_frame"] == 0
    px = load_pixels(out / "sheet.png")
    gap, label = 6, 34

    def panel(k):
        r, c = divmod(k, 3)
        x, y = gap + c * (PANEL[0] + gap), gap + r * (PANEL[1] + label + gap) + label + 40  # below the sub-label
        return px[y:y + PANEL[1] - 90, x:x + PANEL[0]]  # above the heat map's colour bar

    assert red_pixels(panel(2)) > 20
    assert red_pixels(panel(3)) == 0
    heat = panel(1)
    r, g, b = heat[..., 0], heat[..., 1], heat[..., 2]
    assert ((b > 0.45) & (r < 0.2)).sum() > 200 and ((r > 0.5) & (b < 0.3)).sum() > 200  # w_f 0 and high (yellow to red)


def test_foldsmooth_smooths_and_resolves(demo):
    """Figures that fail if FoldSmooth did nothing: the skirt is smoother (mean |Laplacian|)
    and moved, its jitter over frames is not raised, and nothing is left inside the body in
    any frame (the demo's own winding-number test) while the simulation and the smoothing
    without collision left vertices inside."""
    _, _, fig = demo
    rough, jitter, inside = fig["roughness_m"], fig["jitter_m"], fig["inside_body"]
    assert rough["collision"] < 0.8 * rough["simulation"], rough
    assert fig["mean_move_m"]["collision"] > 1e-3, fig["mean_move_m"]
    assert jitter["collision"] < jitter["simulation"], jitter
    assert inside["no_collision"]["max_per_frame"] > 0, inside
    assert inside["collision"]["max_per_frame"] == 0 and inside["big_folds"]["max_per_frame"] == 0, inside
    assert fig["fold_seeds_mean"] > 0


REOPEN = r'''
import json, sys
root = sys.argv[1]
sys.path[:0] = [root, root + "/tests"]
import bpy, addon_utils, numpy as np
from winding import inside_mask
from foldsmooth_addon.core import pointcache  # numpy only: reads the bake, registers nothing
bpy.ops.wm.open_mainfile(filepath=sys.argv[2])  # the add-on is not enabled: the bake plays alone
assert "foldsmooth" not in dir(bpy.ops) or "stack_add" not in dir(bpy.ops.foldsmooth)
skirt = bpy.data.objects["Skirt"]
assert skirt.modifiers["Cloth"].point_cache.is_baked
saved = (skirt.bl_system_properties_get() if hasattr(skirt, "bl_system_properties_get") else skirt).get("foldsmooth")
output = bpy.data.objects["Skirt FoldSmooth"]
cache = next(m for m in output.modifiers if m.type == "MESH_CACHE")
_, baked = pointcache.read(bpy.path.abspath(cache.filepath))
scene = bpy.context.scene
report = {"saved_layers": len(saved.get("layers", [])) if saved else 0, "modifiers": [m.type for m in output.modifiers]}
inside, moved, off_cache = [], [], []
for k, f in enumerate(range(scene.frame_start, scene.frame_end + 1)):
    scene.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get()
    out = output.evaluated_get(dg)
    local = np.array([v.co[:] for v in out.data.vertices])
    off_cache.append(float(np.abs(local - baked[k]).max()))
    m = np.array(out.matrix_world)
    p = local @ m[:3, :3].T + m[:3, 3]
    src = skirt.evaluated_get(dg)
    ms = np.array(src.matrix_world)
    q = np.array([v.co[:] for v in src.data.vertices]) @ ms[:3, :3].T + ms[:3, 3]
    moved.append(float(np.linalg.norm(p - q, axis=1).mean()))
    count = 0
    for obj in bpy.data.collections["Body"].all_objects:
        ev = obj.evaluated_get(dg)
        ev.data.calc_loop_triangles()
        mb = np.array(ev.matrix_world)
        verts = np.array([v.co[:] for v in ev.data.vertices]) @ mb[:3, :3].T + mb[:3, 3]
        tris = np.array([t.vertices[:] for t in ev.data.loop_triangles])
        box = ((p >= verts.min(0)) & (p <= verts.max(0))).all(axis=1)
        count += int(inside_mask(p[box], verts, tris).sum())
    inside.append(count)
report.update(inside=inside, moved=moved, off_cache=max(off_cache), cache_frames=len(baked))
addon_utils.enable("foldsmooth_addon", default_set=True)
bpy.ops.wm.open_mainfile(filepath=sys.argv[2])  # again, now with the add-on's properties
stack = bpy.data.objects["Skirt"].foldsmooth
report.update(uid=bool(stack.uid), output=stack.output.name, body=stack.body_collection.name, live=stack.live,
              is_baked=stack.bake.is_baked,
              layers=[(l.name, l.preset, l.enabled, l.use_collision) for l in stack.layers])
print("REPORT" + json.dumps(report))
'''


def test_demo_blend_reopens_with_the_stack(demo):
    """demo.blend holds the baked simulation, the stack and its bake: with the add-on disabled the
    output plays the PC2 through Mesh Cache, frame for frame, with no vertex inside the body (the
    tests' winding numbers, not the demo's); with the add-on the stack is there, baked, live off."""
    out, stdout, fig = demo
    run = subprocess.run([sys.executable, "-c", REOPEN, str(ROOT), str(out / "demo.blend")],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads(run.stdout.split("REPORT", 1)[1].splitlines()[0])
    assert report["saved_layers"] == 2 and report["uid"] and report["body"] == "Body"
    assert report["output"] == "Skirt FoldSmooth"
    assert report["layers"] == [["Smooth Small Folds", "smooth-small-folds", True, True],
                                ["Smooth Big Folds", "smooth-big-folds", False, True]]
    assert len(report["inside"]) == FRAMES and max(report["inside"]) == 0, report["inside"]
    assert min(report["moved"]) > 0, report["moved"]
    assert fig["baked"] and report["is_baked"] and not report["live"] and "MESH_CACHE" in report["modifiers"], report
    assert report["cache_frames"] == FRAMES and report["off_cache"] < 1e-6, report
