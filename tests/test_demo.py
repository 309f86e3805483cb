"""The README's first command: the demo simulates cloth, processes it and writes its pictures."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_demo_runs_end_to_end(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "demo.py"), "--out", str(tmp_path),
                          "--frames", "14", "--res", "28",
                          "--collide-every", "3"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    fig = json.loads((tmp_path / "figures.json").read_text())
    assert fig["cloth_vertices"] == 29 * 29 and fig["frames"] == 14
    assert fig["roughness_after"] < fig["roughness_before"]
    # measured on the output of every frame; collision on every third iteration leaves the final
    # pass work (the iterations after the last evaluation sink the cloth again)
    assert fig["collision_inside_after_max"] == 0 and fig["max_penetration_after_m"] == 0.0
    assert fig["collision_final_pushed_all_frames"] > 0
    for name in ("before.png", "after.png", "fold_weight.png", "before_after.png"):
        assert (tmp_path / name).stat().st_size > 10_000
