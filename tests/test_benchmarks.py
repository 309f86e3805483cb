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
    assert out.stdout.startswith(f"    .venv/bin/python scripts/{script} {' '.join(args)}\n")  # the command, as pasted
    return out.stdout


PRESETS_DETECTING = ("cleanup-crumpling", "smooth-big-folds", "smooth-small-folds")


def rows(text, first_cell):
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and line.strip("|").split("|")[0].strip() == first_cell]


def test_smoothing_benchmark_checks_pass_and_lead_with_the_like_for_like_table():
    text = run("bench_smoothing.py", "--quick", "--iterations", "1,10", "--repeats", "1")
    assert "checks: FoldSmooth output written and evaluated: True" in text
    assert "differs from the unsmoothed mesh: True" in text
    first = next(line for line in text.splitlines() if line.startswith("|"))
    assert "FoldSmooth Laplacian ms" in first and "Corrective Smooth Simple, Only Smooth ms" in first
    table = rows(text, "2500")[:2] + rows(text, "10000")[:2]  # the first table's rows of each size
    for r in table:  # as the modifier itself reports its settings
        assert r[-1] == f"SIMPLE, Only Smooth on, {r[1]} it", r
    assert text.index("Only Smooth ms") < text.index("Not like for like") < text.index("CS default mode ms")


def test_pipeline_benchmark_times_every_preset_on_both_inputs():
    from foldsmooth_addon.core.presets import PRESETS
    text = run("bench_pipeline.py", "--quick", "--no-collision")
    for label, verts in (("grid", 5041), ("cloth", 41 * 41)):
        assert sorted(r[2] for r in rows(text, label)) == sorted(PRESETS)
        for r in rows(text, label):
            assert int(r[1]) == verts and float(r[7]) > 0 and float(r[8]) > 0  # layer total and Corrective Smooth ms
    # medians without the warm-up run, Corrective Smooth on each row's own input
    assert "checks: every median over 2 timed runs, warm-up excluded;" in text and text.rstrip().endswith(": True")


#: A scene where the final pass has work: the sheet on the body, no thickness, collision on every
#: third iteration (the last iteration sinks pushed cloth again).
FINAL_PASS_WORK = ("--every", "3", "--gap", "0", "--thickness", "0")


@pytest.fixture(scope="module")
def collision_output():
    return {args: run("bench_collision.py", "--quick", *args) for args in ((), FINAL_PASS_WORK)}


@pytest.mark.parametrize("mode", ["from scratch", "in playback"])
def test_collision_benchmark_leaves_nothing_inside(collision_output, mode):
    for args, text in collision_output.items():
        (row,) = rows(text, mode)
        assert int(row[-2]) == 0  # inside after, the resolver's own classification of its output
        assert int(row[-1]) == 0  # inside after, the benchmark's independent test (convex body)
        assert "checks: every median over 2 timed frames, warm-up excluded: True" in text
    (row,) = rows(collision_output[()], mode)
    assert int(row[6]) > 0  # the smoothing sank the cloth: vertices were pushed
    if mode == "in playback":
        assert int(row[5]) > 0  # answers carried from the previous frame
    (row,) = rows(collision_output[FINAL_PASS_WORK], mode)
    assert int(row[7]) > 0  # the final pass pushed vertices out


def test_overlap_benchmark_resolves_the_sleeve_with_deforming_bodies():
    """``--overlap --deforming``: the sleeve with both bodies breathing (nothing carried moved
    with a body), both modes timed, nothing left inside, the push bound kept, the largest pop
    measured (a vertex's second difference beyond the input's: the sleeve's creases give some)."""
    text = run("bench_collision.py", "--overlap", "smooth-small-folds", "--deforming")
    assert "both breathing by 0.3%" in text
    got = {r[1]: r for r in rows(text, "smooth-small-folds")}
    assert sorted(got) == ["from scratch", "in playback"]
    for r in got.values():
        assert float(r[9]) > 0 and int(r[12]) == 0 and float(r[13]) <= 2.0 and float(r[16]) > 0 and int(r[17]) > 0, r


def test_ab_benchmark_tells_two_checkouts_apart(tmp_path):
    """``bench_ab.py``: each checkout runs as its own package. The same checkout twice gives the
    same positions; a copy with another ``DEFER_BATCH`` (no vertex waits) gives others, and both
    are timed."""
    import shutil
    other = tmp_path / "other"
    shutil.copytree(ROOT / "foldsmooth_addon", other / "foldsmooth_addon")
    collision = other / "foldsmooth_addon" / "core" / "collision.py"
    source = collision.read_text()
    assert "\nDEFER_BATCH = 16\n" in source
    collision.write_text(source.replace("\nDEFER_BATCH = 16\n", "\nDEFER_BATCH = 0\n"))
    for b, same in ((str(ROOT), "True"), (str(other), "False")):
        text = run("bench_ab.py", str(ROOT), b, "--presets", "smooth-small-folds", "--repeats", "1", "--first", "30")
        (row,) = rows(text, "smooth-small-folds")
        assert float(row[1]) > 0 and float(row[3]) > 0 and float(row[5]) > 0 and row[6] == same, row


def test_shape_benchmark_shows_keep_shape_keeping_tubes_round():
    """``--shape``: a row per preset with Keep Shape and radius, the tube thinning less with it;
    the skirt's hem with the presets' border, less of a lip and of a sawtooth than with SLIDE."""
    text = run("bench_pipeline.py", "--shape")
    for preset in ("smooth-small-folds", "smooth-all"):
        got = [r for r in rows(text, preset) if r[1].isdigit()]  # the tubes' table
        assert [int(r[1]) for r in got] == [6, 8, 12, 20], got
        for r in got:
            assert abs(float(r[3])) < float(r[4]) and float(r[5]) > 0 and float(r[6]) > 0, r
    hem = {(r[1], r[2]): r for r in rows(text, "smooth-big-folds") if r[1] in ("ALONG", "SLIDE")}
    assert sorted(hem) == [("ALONG", "on"), ("SLIDE", "off"), ("SLIDE", "on")]
    now, before = hem["ALONG", "on"], hem["SLIDE", "off"]
    assert abs(float(now[4])) < float(before[4]) and float(now[6]) < float(before[6])  # lip, sawtooth
    assert abs(float(now[3])) < abs(float(before[3]))  # the skirt's shrinking
    cones = [r for name in PRESETS_DETECTING for r in rows(text, name) if "×" in r[1]]
    assert len(cones) == 9, cones
    for r in cones:  # fold-free skirts: no seed and their hem in place with the presets' border
        assert r[2] == "0" and abs(float(r[3])) < 2.0, r
    assert min(float(r[5]) for r in cones if r[0] == "smooth-big-folds") < -20.0  # freely: pulled in


def test_slide_benchmark_shows_flat_irregular_cloth_kept_in_place():
    """``--slide``: a row per cloth and preset; with the rest mesh's moves taken off the cloth at
    rest moves less than without, and not at all (the flat sheets slid by half an edge and more
    with the presets that smooth them whole without it)."""
    text = run("bench_pipeline.py", "--slide")
    sheets = rows(text, "flat irregular sheet, 10000") + rows(text, "flat irregular sheet, 100489")
    skirts = rows(text, "flared skirt 40 × 18") + rows(text, "flared skirt 64 × 48")
    for got in (sheets, skirts):
        assert sorted(r[1] for r in got) == sorted(["smooth-small-folds", "smooth-all", "cleanup-crumpling",
                                                    "smooth-big-folds"] * 2), got
    for r in sheets + skirts:
        taken, without = float(r[2]), float(r[3])
        assert taken == 0.0 <= without and float(r[4]) > 0 and float(r[5]) > 0, r
        if r[0].startswith("flat") and r[1] in ("smooth-small-folds", "smooth-all"):
            assert 0.5 <= without, r


def test_rigid_parts_benchmark_keeps_every_part_s_tree():
    """``--rigid-parts``: the demo's character, every part moving as a whole, keeps each body's
    BVH tree from frame to frame (Blender's own, in object space), with Blender's per-part
    FromObject timed beside it."""
    import re
    text = run("bench_collision.py", "--rigid-parts")
    m = re.search(r"6 rigid parts, (\d+) triangles, (\d+) moving frames .*body build ([\d.]+) ms a frame, "
                  r"BVHTree.FromObject of every part ([\d.]+) ms, ratio ([\d.]+); trees kept from the last frame 6 of 6", text)
    assert m and int(m[1]) > 5000 and int(m[2]) > 20 and float(m[3]) > 0 and float(m[4]) > 0, text
