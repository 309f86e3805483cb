"""The package installs and enables as a Blender 4.2+ extension (bpy wheel) and as a legacy
add-on in Debian's Blender 3.4, and its core runs on that Blender's Python and numpy."""

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_extension_builds_installs_and_enables(addon, installed_addon):
    """The session's add-on (tests/addon_fixtures.py) is the built zip, installed in a local
    repository and enabled; a second copy in the same Blender would unregister the first's classes."""
    import addon_utils
    import bpy

    assert addon.__name__ == "bl_ext.fs_session.foldsmooth" and addon.__name__ in bpy.context.preferences.addons
    assert (installed_addon / "foldsmooth" / "core" / "smoothing.py").exists()
    assert (installed_addon / "foldsmooth" / "blender_manifest.toml").exists()
    assert hasattr(bpy.types.Object, "foldsmooth") and hasattr(bpy.ops.foldsmooth, "stack_add")
    addon_utils.disable(addon.__name__, default_set=True)
    assert addon.__name__ not in bpy.context.preferences.addons and not hasattr(bpy.types.Object, "foldsmooth")
    addon_utils.enable(addon.__name__, default_set=True)
    assert hasattr(bpy.types.Object, "foldsmooth")


LEGACY_SCRIPT = r"""
import sys, addon_utils, bpy, numpy as np
from dataclasses import replace
sys.path.insert(0, sys.argv[sys.argv.index("--") + 1])
mod = addon_utils.enable("foldsmooth_addon", default_set=True)
assert mod is not None and "foldsmooth_addon" in bpy.context.preferences.addons, "not enabled"
from foldsmooth_addon.core.topology import Topology
from foldsmooth_addon.core.presets import preset_layer
from foldsmooth_addon.core.pipeline import run_layer
n = 40
x, y = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
u = (x - 14) / 12
z = 0.15 * np.sin(x * 1.6) + np.where((u >= 0) & (u <= 1), 2 * (1 - np.cos(2 * np.pi * u)), 0)
pos = np.stack([x.ravel(), y.ravel(), z.ravel()], 1).astype(np.float32)
i = np.arange(n * n).reshape(n, n)
q = np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 4)
topo = Topology.from_polygons(n * n, np.arange(len(q)) * 4, np.full(len(q), 4), q.ravel())
from foldsmooth_addon.core.presets import PRESETS
for name in PRESETS:  # every detector, weight and smoothing path on this numpy
    res = run_layer(topo, pos, preset_layer(name, 1.0), rest=pos)
    assert np.isfinite(res.positions).all(), name
    assert res.stats["seeds"] > 0 or name in ("cleanup-crumpling", "smooth-all"), name  # this cloth has no crumpling
# collision against a body read through the Blender side (BVH, evaluated mesh, world space)
from foldsmooth_addon.body_query import bodies_from
from foldsmooth_addon.core.collision import CollisionSettings, resolve
from foldsmooth_addon.mesh_io import read_polygons
from foldsmooth_addon.core.topology import topology_for
bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, location=(0.5, 0.2, 0.0), segments=32, ring_count=16)
sphere = bpy.context.object
bpy.ops.mesh.primitive_grid_add(x_subdivisions=30, y_subdivisions=30, size=3.0, location=(0.0, 0.0, 0.5))
sheet = bpy.context.object
dg = bpy.context.evaluated_depsgraph_get()
bodies = bodies_from(sphere, dg)
assert bodies[0].query.object_tree  # Blender 3.4 builds the tree from the object too
t2 = topology_for(*read_polygons(sheet.data))
co = np.empty(len(sheet.data.vertices) * 3, np.float32)
sheet.data.vertices.foreach_get("co", co)
co = co.reshape(-1, 3) + np.array(sheet.location, np.float32)  # the sheet cuts a cap off the sphere
sphere.data.calc_loop_triangles()
tris = np.array([t.vertices[:] for t in sphere.data.loop_triangles])
verts = np.array([sphere.matrix_world @ v.co for v in sphere.data.vertices])
sys.path.insert(0, sys.argv[sys.argv.index("--") + 1] + "/tests")
from winding import inside_mask  # independent of the add-on
assert inside_mask(co, verts, tris).sum() > 50
out, st = resolve(t2, co, bodies, CollisionSettings(thickness=0.02))
assert st.pushed > 50 and st.in_box_after > st.pushed, st
assert st.inside_after == 0 and st.max_depth_after == 0.0, st
assert not inside_mask(out, verts, tris).any()
# a smoothing layer evaluated every other iteration: its last iteration sinks the cap again and
# the final pass pushes it out
# (5 plain steps: an odd count; the preset's Keep Shape then sinks it too)
layer = preset_layer("smooth-all", t2.mean_edge_length(co))
layer = replace(layer, smooth_width=None, smoothing=replace(layer.smoothing, iterations=5),
                collision=CollisionSettings(thickness=0.02, every=2))
assert layer.keep_shape and layer.smoothing.steps == 5
res = run_layer(t2, co, layer, bodies=bodies)
col = res.stats["collision"]
assert col["inside_after"] == 0 and col["max_depth_after"] == 0.0, col
assert not inside_mask(res.positions, verts, tris).any()
assert col["final_pushed"] > 0 and res.stats["steps"] == 5, col
print("LEGACY-OK", bpy.app.version_string, np.__version__, sys.version.split()[0])
"""


@pytest.mark.skipif(shutil.which("blender") is None, reason="Debian's blender is installed by scripts/setup.sh")
def test_legacy_addon_and_core_in_debian_blender(tmp_path):
    script = tmp_path / "legacy.py"
    script.write_text(LEGACY_SCRIPT)
    out = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1", "-P", str(script), "--", str(ROOT)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "LEGACY-OK" in out.stdout, out.stdout[-3000:] + out.stderr[-3000:]
