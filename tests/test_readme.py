"""The README's Python example runs as written, on a small scene."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENE = r'''
import sys
sys.path.insert(0, sys.argv[1])
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0, 0, 0))
bpy.context.object.name = "Body"
bpy.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=40, size=2, location=(0, 0, 0.3))
bpy.context.object.name = "Cloth"
code = open(sys.argv[1] + "/README.md").read().split("```python\n")[1].split("```")[0]
exec(code)
assert result.positions.shape == (1681, 3)
assert result.stats["collision"]["pushed"] > 0 and result.stats["collision"]["max_depth_after"] == 0.0
print("README-OK")
'''


def test_readme_python_example_runs():
    out = subprocess.run([sys.executable, "-c", SCENE, str(ROOT)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "README-OK" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
