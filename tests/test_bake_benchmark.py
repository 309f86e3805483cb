"""scripts/bench_bake.py runs (a small size) and its rows hold what they claim: no timing judged."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bake_benchmark_rows():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_bake.py"), "--sizes", "2k", "--frames", "2",
                          "--repeats", "1", "--markdown"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in out.stdout.splitlines()
            if line.startswith("|") and not line.startswith("|-")]
    bakes = {r[1]: r for r in rows if r[0] == "2,025"}
    assert int(bakes["on"][5]) > 0 and int(bakes["off"][5]) == 0  # collision pushed only when on
    assert all(float(r[2]) > 0 and float(r[3]) > 0 for r in bakes.values())
    programs = [r[0] for r in rows if r[0].startswith(("blender -b", "bpy module"))]
    assert programs[0].startswith("blender -b (Debian) 3.4") and programs[1].startswith("bpy module 5.0")
