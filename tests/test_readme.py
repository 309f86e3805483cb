"""The README's Python examples run as written: the add-on's scripting example on a simulated
cloth, and the core's example on a small scene."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCENE = r'''
import sys
sys.path[:0] = [sys.argv[1], sys.argv[1] + "/tests"]
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0, 0, 0))
bpy.context.object.name = "Body"
bpy.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=40, size=2, location=(0, 0, 0.3))
bpy.context.object.name = "Cloth"
code = open(sys.argv[1] + "/README.md").read().split("```python\n")[2].split("```")[0]
exec(code)
assert result.positions.shape == (1681, 3)
col = result.stats["collision"]
# measured on the output: the sheet crosses the sphere, so its box holds cloth vertices
assert col["pushed"] > 0 and col["in_box_after"] > col["pushed"], col
assert col["inside_after"] == 0 and col["max_depth_after"] == 0.0, col
import numpy as np
from winding import inside_mask
sphere = bpy.data.objects["Body"].data
sphere.calc_loop_triangles()
tris = np.array([t.vertices[:] for t in sphere.loop_triangles])
verts = np.array([v.co[:] for v in sphere.vertices])
assert not inside_mask(result.positions, verts, tris).any()  # independent: winding numbers
print("README-OK")
'''


def test_readme_python_example_runs():
    out = subprocess.run([sys.executable, "-c", SCENE, str(ROOT)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "README-OK" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]


def test_readme_scripting_example_runs(addon, cloth_blend):
    import json

    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(cloth_blend))
    code = (ROOT / "README.md").read_text().split("```python\n")[1].split("```")[0]
    scope = {}
    exec(code, scope)
    stack = scope["stack"]
    assert stack.last_error == "" and isinstance(scope["status"], dict)
    assert [layer.name for layer in stack.layers] == ["Smooth Small Folds", "Clean Up Crumpling"]
    assert stack.layers[1].preset == "smooth-big-folds" and stack.layers[0].fold_size == pytest.approx(0.3)
    assert scope["w_f"].max() > 0  # the first layer found folds on the simulated cloth
    assert json.loads(stack.last_stats)["frame"] == bpy.context.scene.frame_end


def test_readme_settings_reference_is_the_generated_one():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "settings_reference.py")], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    table = out.stdout.strip()
    assert table.count("\n") > 40 and "`fold_height`" in table
    assert table in (ROOT / "README.md").read_text()
