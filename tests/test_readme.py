"""The README's Python example runs as written, on a small scene."""

import subprocess
import sys
from pathlib import Path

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
code = open(sys.argv[1] + "/README.md").read().split("```python\n")[1].split("```")[0]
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
