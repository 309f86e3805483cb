"""The benchmark scripts run (small sizes) and their own checks hold: no timing is judged here."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(script, *args):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return out.stdout


def rows(text, first_cell):
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and line.strip("|").split("|")[0].strip() == first_cell]


def test_smoothing_benchmark_checks_pass():
    text = run("bench_smoothing.py", "--quick", "--iterations", "1,10", "--repeats", "1")
    assert "checks: FoldSmooth output written and evaluated: True" in text
    assert "differs from the unsmoothed mesh: True" in text


def test_pipeline_benchmark_times_every_preset():
    from foldsmooth_addon.core.presets import PRESETS
    text = run("bench_pipeline.py", "--quick", "--no-collision")
    presets = [r[2] for r in rows(text, "grid")]
    assert sorted(presets) == sorted(PRESETS)
    for r in rows(text, "grid"):
        assert float(r[7]) > 0 and float(r[8]) > 0  # layer total and Corrective Smooth ms


@pytest.fixture(scope="module")
def collision_output():
    return run("bench_collision.py", "--quick")


@pytest.mark.parametrize("mode", ["from scratch", "in playback"])
def test_collision_benchmark_leaves_nothing_inside(collision_output, mode):
    (row,) = rows(collision_output, mode)
    assert int(row[-1]) == 0  # vertices inside after, by an exact classification
    assert int(row[6]) > 0  # the smoothing sank the cloth: vertices were pushed
    if mode == "in playback":
        assert int(row[5]) > 0  # answers carried from the previous frame
