"""scripts/foldsmooth_bake.py as people run it: --merge and --plan without bpy (a farm's plain
Python), both invocation styles (``blender -b -P script -- OPTIONS`` and ``python script``),
and one clear error line with exit status 2 for every bad option."""

import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foldsmooth_addon.core import pointcache as pc

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
#: Runs the script with ``import bpy`` made impossible, so any use of bpy fails the run.
NO_BPY = r"""
import runpy, sys
class NoBpy:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("bpy", "mathutils", "bmesh"):
            raise ImportError(f"{name} is blocked in this test")
sys.meta_path.insert(0, NoBpy())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def run(*args, python=sys.executable):
    return subprocess.run([python, "-c", NO_BPY, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def run_in_blender(*args):
    return subprocess.run(["blender", "-b", "--factory-startup", "-P", str(SCRIPT), "--", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def one_error_line(out, *fragments):
    """Exit status 2 and exactly one line on stderr, ``foldsmooth_bake: error: ...``."""
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, (out.returncode, out.stdout[-2000:], out.stderr[-2000:])
    assert lines[0].startswith("foldsmooth_bake: error: "), lines
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def _frames(samples, points, seed=0):
    return np.random.default_rng(seed).normal(size=(samples, points, 3)).astype(np.float32)


def _write_chunks(folder_of, frames, bounds, name=None):
    """Chunk files for frames 1.. cut at ``bounds``; into ``folder_of(a, b)/name`` when ``name``."""
    paths = []
    for a, b in bounds:
        path = folder_of(a, b) if name is None else folder_of(a, b) / name
        path.parent.mkdir(parents=True, exist_ok=True)
        pc.write(path, frames[a - 1:b], start=a)
        paths.append(path)
    return paths


# --- merge ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("python", [sys.executable, "/usr/bin/python3"], ids=["venv", "debian-python"])
def test_merge_of_chunk_files_equals_a_single_write(tmp_path, python):
    frames = _frames(30, 40)
    pc.write(tmp_path / "single.pc2", frames, start=1)
    chunks = _write_chunks(lambda a, b: tmp_path / f"{a}-{b}.pc2", frames, [(1, 10), (11, 25), (26, 30)])
    out = run("--merge", chunks[1], chunks[0], chunks[2], "--output", tmp_path / "full.pc2", python=python)
    assert out.returncode == 0, out.stderr
    assert "frames 1-30, 40 points" in out.stdout
    assert (tmp_path / "full.pc2").read_bytes() == (tmp_path / "single.pc2").read_bytes()


def test_merge_of_chunk_folders_merges_every_stack(tmp_path):
    cloth, skirt = _frames(12, 20, seed=1), _frames(12, 9, seed=2)
    bounds = [(1, 5), (6, 12)]
    folder = lambda a, b: tmp_path / "chunks" / f"{a}-{b}"  # noqa: E731
    _write_chunks(folder, cloth, bounds, "Cloth_out.pc2")
    _write_chunks(folder, skirt, bounds, "Skirt_out.pc2")
    out = run("--merge", folder(1, 5), folder(6, 12), "--output", tmp_path / "baked")
    assert out.returncode == 0, out.stderr
    np.testing.assert_array_equal(pc.read(tmp_path / "baked" / "Cloth_out.pc2")[1], cloth)
    np.testing.assert_array_equal(pc.read(tmp_path / "baked" / "Skirt_out.pc2")[1], skirt)


def test_merge_errors_are_one_line_and_overwrite_nothing(tmp_path):
    frames = _frames(20, 8, seed=3)
    target = tmp_path / "full.pc2"
    target.write_bytes(b"the previous bake")
    gap = _write_chunks(lambda a, b: tmp_path / f"{a}-{b}.pc2", frames, [(1, 5), (7, 20)])
    one_error_line(run("--merge", *gap, "--output", target), "chunks leave a gap", "no chunk has frames 6-6")
    overlap = _write_chunks(lambda a, b: tmp_path / f"o{a}-{b}.pc2", frames, [(1, 6), (6, 20)])
    one_error_line(run("--merge", *overlap, "--output", target), "chunks overlap")
    pc.write(tmp_path / "other.pc2", _frames(14, 9), start=7)
    one_error_line(run("--merge", gap[0], tmp_path / "other.pc2", "--output", target), "has 9 points but")
    one_error_line(run("--merge", gap[0], tmp_path / "missing.pc2", "--output", target), "no such chunk")
    (tmp_path / "junk.pc2").write_bytes(b"not a cache at all, but long enough for a header")
    one_error_line(run("--merge", gap[0], tmp_path / "junk.pc2", "--output", target), "not a PC2 point cache")
    assert target.read_bytes() == b"the previous bake"

    # chunk folders: a gap in one stack stops the merge before any stack is written
    folder = lambda a, b: tmp_path / "chunks" / f"{a}-{b}"  # noqa: E731
    _write_chunks(folder, frames, [(1, 5), (6, 20)], "A.pc2")
    _write_chunks(folder, frames, [(1, 5), (6, 20)], "B.pc2")
    (folder(6, 20) / "B.pc2").unlink()
    pc.write(folder(6, 20) / "B.pc2", frames[6:], start=7)
    one_error_line(run("--merge", folder(1, 5), folder(6, 20), "--output", tmp_path / "baked"), "gap")
    assert not (tmp_path / "baked").exists()
    (folder(6, 20) / "B.pc2").unlink()
    one_error_line(run("--merge", folder(1, 5), folder(6, 20), "--output", tmp_path / "baked"),
                   "has A.pc2 but", "has A.pc2, B.pc2")
    one_error_line(run("--merge", folder(1, 5), gap[0], "--output", tmp_path / "baked"), "not both")


def test_merge_into_a_missing_folder_is_one_line_naming_the_target(tmp_path):
    chunks = _write_chunks(lambda a, b: tmp_path / f"{a}-{b}.pc2", _frames(4, 3), [(1, 2), (3, 4)])
    target = tmp_path / "no" / "full.pc2"
    assert one_error_line(run("--merge", *chunks, "--output", target)).endswith(
        f"error: No such file or directory: {target}")
    (tmp_path / "file").write_text("")
    one_error_line(run("--merge", *chunks, "--output", tmp_path / "file" / "full.pc2"), "Not a directory")


def test_merge_into_an_unwritable_folder_is_one_line(tmp_path):
    """/proc takes no new files, even from root (chmod does not stop root)."""
    chunks = _write_chunks(lambda a, b: tmp_path / f"{a}-{b}.pc2", _frames(4, 3), [(1, 2), (3, 4)])
    assert one_error_line(run("--merge", *chunks, "--output", "/proc/full.pc2")).endswith(
        "error: No such file or directory: /proc/full.pc2")


# --- plan ----------------------------------------------------------------------------------------

def _plan(run_script, *extra):
    out = run_script("--plan", "1-100", "--chunk", "40", "--blend", "shots/sq010 sh020.blend",
                     "--output", "/farm/out", "--blender", "/opt/blender/blender", *extra)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return [shlex.split(line) for line in out.stdout.splitlines() if line.startswith(("/opt/blender", "python3"))]


def _options(command):
    """The bake options of a planned command, as the script's own parser reads them."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("foldsmooth_bake_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.parser().parse_args(command[command.index("--") + 1:])


def test_plan_prints_a_bake_per_chunk_then_the_merge(tmp_path):
    commands = _plan(run, "--objects", "Cloth,Skirt", "--preroll", "8", "--set", "fold_size=0.3",
                     "--set", "Clean Up: Crumpling:smooth_iterations=20", "--setup", "Cloth", "--preset", "smooth-small-folds",
                     "--body", "Body,Props")
    assert len(commands) == 4
    bakes, merge = commands[:-1], commands[-1]
    covered = []
    for command in bakes:
        # a relative path made absolute: the farm runs the commands from its own working folder
        assert command[:6] == ["/opt/blender/blender", "-b", os.path.abspath("shots/sq010 sh020.blend"), "-P",
                               str(SCRIPT), "--"]
        opts = _options(command)
        a, b = opts.frames
        covered += range(a, b + 1)
        assert opts.output == f"/farm/out/chunks/{a}-{b}"
        assert opts.objects == ["Cloth", "Skirt"] and opts.preroll == 8
        assert opts.settings == [(None, "fold_size", "0.3"), ("Clean Up: Crumpling", "smooth_iterations", "20")]
        assert (opts.setup, opts.preset, opts.body) == ("Cloth", "smooth-small-folds", ["Body", "Props"])
        assert not opts.save and opts.plan is None
    assert covered == list(range(1, 101))  # every frame once, in order
    assert [_options(c).frames for c in bakes] == [(1, 40), (41, 80), (81, 100)]
    assert merge == ["python3", str(SCRIPT), "--merge", "/farm/out/chunks/1-40", "/farm/out/chunks/41-80",
                     "/farm/out/chunks/81-100", "--output", "/farm/out"]


@pytest.mark.parametrize("frames, chunk", [("1-9", 4), ("-5-7", 3), ("10-10", 5), ("1-3", 10), ("0-4", 1)])
def test_plan_chunks_cover_the_range_exactly(frames, chunk):
    out = run(f"--plan={frames}", "--chunk", chunk, "--blend", "shot.blend")
    assert out.returncode == 0, out.stderr
    bakes = [shlex.split(line) for line in out.stdout.splitlines()][:-1]
    first, last = (int(x) for x in frames.rsplit("-", 1))
    ranges = [_options(c).frames for c in bakes]
    assert [f for a, b in ranges for f in range(a, b + 1)] == list(range(first, last + 1))
    assert all(b - a + 1 == chunk for a, b in ranges[:-1]) and 1 <= ranges[-1][1] - ranges[-1][0] + 1 <= chunk


def test_plan_gives_each_chunk_its_own_report():
    commands = _plan(run, "--report", "/farm/reports/sh020.json")
    assert [_options(c).report for c in commands[:-1]] == [
        "/farm/reports/sh020.1-40.json", "/farm/reports/sh020.41-80.json", "/farm/reports/sh020.81-100.json"]


def test_plan_takes_double_slash_paths_beside_the_blend():
    """``//`` is Blender's "beside the .blend" (the add-on's own bake paths are written so): it was
    taken from the root, and the planned chunks went to /caches."""
    commands = [shlex.split(line) for line in run(
        "--plan", "1-10", "--chunk", "5", "--blend", "/shots/sh020.blend", "--output", "//caches",
        "--report", "//reports/sh020.json").stdout.splitlines()]
    assert [_options(c).output for c in commands[:-1]] == ["/shots/caches/chunks/1-5", "/shots/caches/chunks/6-10"]
    assert _options(commands[0]).report == "/shots/reports/sh020.1-5.json"
    assert commands[-1][-2:] == ["--output", "/shots/caches"]


def test_plan_bakes_each_shot_into_its_own_folder_by_default(tmp_path):
    """Without --output, two shots of one folder planned into one folder of chunks and of merged
    caches (shots with cloth of the same name overwrote each other's); now each into
    ``foldsmooth/<shot>/`` as a bake from the panel. A .blend that is not there is planned with a
    note (the farm's machines may see a path this one does not); --scene goes to every chunk."""
    outputs = []
    for shot in ("sh010", "sh020"):
        (tmp_path / f"{shot}.blend").write_bytes(b"")
        out = run("--plan", "1-10", "--chunk", "5", "--blend", tmp_path / f"{shot}.blend", "--scene", "Shot")
        assert out.returncode == 0 and out.stderr == "", out.stderr
        commands = [shlex.split(line) for line in out.stdout.splitlines()]
        assert [_options(c).output for c in commands[:-1]] == [
            str(tmp_path / "foldsmooth" / shot / "chunks" / r) for r in ("1-5", "6-10")]
        assert all(_options(c).scene == "Shot" for c in commands[:-1])
        outputs.append(commands[-1][-1])
    assert outputs == [str(tmp_path / "foldsmooth" / "sh010"), str(tmp_path / "foldsmooth" / "sh020")]
    out = run("--plan", "1-10", "--chunk", "5", "--blend", tmp_path / "nothere.blend")
    assert out.returncode == 0 and out.stderr.strip() == (
        f"foldsmooth_bake: note: {tmp_path / 'nothere.blend'} is no file on this machine: the farm's machines "
        "must see it"), out.stderr


def test_a_comma_in_a_name_is_written_with_a_backslash():
    commands = _plan(run, "--objects", "Shirt\\, v2,Cloth", "--setup", "Shirt\\, v2", "--preset", "smooth-all",
                     "--body", "Body\\,1")
    opts = _options(commands[0])
    assert opts.objects == ["Shirt, v2", "Cloth"] and opts.body == ["Body,1"]


def test_planned_merge_runs_on_the_planned_chunk_folders(tmp_path):
    out = run("--plan", "3-12", "--chunk", "4", "--blend", tmp_path / "shot.blend", "--output", tmp_path / "out",
              "--python", sys.executable)
    commands = [shlex.split(line) for line in out.stdout.splitlines()]
    frames = _frames(10, 6, seed=4)
    for command in commands[:-1]:  # stand in for the farm's bakes: write what each chunk covers
        opts = _options(command)
        a, b = opts.frames
        Path(opts.output).mkdir(parents=True)
        pc.write(Path(opts.output) / "Cloth_out.pc2", frames[a - 3:b - 3 + 1], start=a)
    merged = subprocess.run(commands[-1], capture_output=True, text=True, timeout=300)
    assert merged.returncode == 0, merged.stderr
    pc.write(tmp_path / "single.pc2", frames, start=3)
    assert (tmp_path / "out" / "Cloth_out.pc2").read_bytes() == (tmp_path / "single.pc2").read_bytes()


def test_plan_reads_its_options_after_the_double_dash_inside_blender():
    assert _plan(run_in_blender, "--objects", "Cloth") == _plan(run, "--objects", "Cloth")


def test_a_python_that_imported_the_bpy_module_first_reads_its_own_arguments(tmp_path):
    """Pipeline wrappers often import bpy before handing over to the script: that is still the
    `python script OPTIONS` style, not options after `--`."""
    wrapper = "import bpy, runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
    out = subprocess.run([sys.executable, "-c", wrapper, str(SCRIPT), "--frames", "1-3"], capture_output=True,
                         text=True, timeout=300)
    one_error_line(out, "--blend FILE is needed to bake with the bpy module")


def test_plan_in_debian_python_without_bpy():
    assert _plan(lambda *a: run(*a, python="/usr/bin/python3")) == _plan(run)


# --- errors --------------------------------------------------------------------------------------

@pytest.mark.parametrize("args, fragment", [
    (["--frames", "10-5", "--blend", "x.blend"], "inverted frame range '10-5'"),
    (["--frames", "1:5"], "'1:5' is not a frame range START-END"),
    (["--frames", "-10-5"], "written with '=': --frames=-10-50"),
    (["--plan", "1-10"], "--plan START-END and --chunk N go together"),
    (["--chunk", "10"], "--plan START-END and --chunk N go together"),
    (["--plan", "1-10", "--chunk", "0"], "'0' is not a whole number >= 1"),
    (["--plan", "1-10", "--chunk", "5"], "--plan needs --blend FILE"),
    (["--plan", "1-10", "--chunk", "5", "--blend", "a.blend", "--frames", "1-5"], "leave out --frames"),
    (["--plan", "1-10", "--chunk", "5", "--blend", "a.blend", "--save"], "--save cannot be used with --plan"),
    (["--bake-python", "python3", "--blend", "a.blend", "--frames", "1-5"], "--bake-python only goes with --plan"),
    (["--preroll", "-1"], "'-1' is not a whole number >= 0"),
    (["--setup", "Cloth"], "--setup SOURCE needs --preset NAME"),
    (["--preset", "smooth-all"], "--preset, --body and --keep-holes only go with --setup"),
    (["--body", "Body"], "--preset, --body and --keep-holes only go with --setup"),
    (["--keep-holes"], "--preset, --body and --keep-holes only go with --setup"),
    (["--set", "fold_size"], "'fold_size' is not [LAYER:]NAME=VALUE"),
    (["--set", "=3"], "'=3' is not [LAYER:]NAME=VALUE"),
    (["--objects", "Cloth,,Skirt"], "empty name in 'Cloth,,Skirt'"),
    (["--frames", "1-5"], "--blend FILE is needed to bake with the bpy module"),
    (["--blend", "/no/such/shot.blend"], "--blend: no such file: /no/such/shot.blend"),
    (["--merge", "a.pc2"], "--merge needs --output"),
    (["--merge", "a.pc2", "--output", "b.pc2", "--frames", "1-3", "--save"], "not --frames --save"),
    (["--merge", "a.pc2", "--output", "b.pc2", "--plan", "1-3", "--chunk", "2"], "not --plan"),
    (["--frame", "1-3"], "unrecognized arguments: --frame 1-3"),
])
def test_bad_options_are_one_error_line_with_status_2(args, fragment):
    one_error_line(run(*args), fragment)


def test_errors_inside_blender_are_one_line_with_status_2():
    out = run_in_blender("--frames", "9-3")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert [s for s in out.stderr.splitlines() if s.startswith("foldsmooth_bake: error: ")] == [
        "foldsmooth_bake: error: argument --frames: inverted frame range '9-3': START must not be after END "
        "(see --help)"]


def test_a_missing_blend_is_one_line_inside_blender_too():
    out = run_in_blender("--blend", "/no/such/shot.blend")
    assert out.returncode == 2 and "foldsmooth_bake: error: --blend: no such file: /no/such/shot.blend" in out.stderr


def test_a_file_without_stacks_is_one_line_in_either_style(tmp_path):
    """The real bake in both styles: an empty .blend has no stack to bake (tests/test_bake.py bakes)."""
    empty = tmp_path / "empty.blend"
    made = subprocess.run(["blender", "-b", "--factory-startup", "--python-expr",
                           f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(empty)!r})"],
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr[-2000:]
    module = subprocess.run([sys.executable, str(SCRIPT), "--blend", str(empty), "--frames", "1-3"],
                            capture_output=True, text=True, timeout=300)
    one_error_line(module, f"no FoldSmooth stack in {empty}")
    inside = subprocess.run(["blender", "-b", "--factory-startup", str(empty), "-P", str(SCRIPT), "--",
                             "--frames", "1-3"], capture_output=True, text=True, timeout=300)
    assert inside.returncode == 2 and f"foldsmooth_bake: error: no FoldSmooth stack in {empty}" in inside.stderr


def test_the_plan_example_in_the_docs_is_what_the_script_prints():
    text = (ROOT / "docs" / "farm.md").read_text()
    block = text.split("$ python3 scripts/foldsmooth_bake.py ")[1].split("```")[0].strip().splitlines()
    out = run(*shlex.split(block[0]))
    assert out.returncode == 0, out.stderr
    assert out.stdout.replace(str(SCRIPT), "/repo/scripts/foldsmooth_bake.py").splitlines() == block[1:]


def test_a_bake_in_a_blender_without_numpy_says_what_it_needs(tmp_path):
    """A Blender whose Python cannot import numpy (a distribution's Blender run from another
    Python's environment): one line saying so, not the add-on's traceback and a vague error."""
    blend = tmp_path / "empty.blend"
    out = subprocess.run([sys.executable, "-c", "import bpy, sys; bpy.ops.wm.save_as_mainfile(filepath=sys.argv[3]); "
                          "sys.modules['numpy'] = None; sys.argv = sys.argv[1:]; import runpy; "
                          "runpy.run_path(sys.argv[0], run_name='__main__')",
                          str(SCRIPT), "--blend", str(blend), "--output", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    one_error_line(out, "this needs numpy", sys.executable)


def test_the_blender_binary_without_a_file_says_so():
    """``blender -b -P foldsmooth_bake.py`` with no .blend: it said the file had no stack."""
    out = subprocess.run(["blender", "-b", "--factory-startup", "-P", str(SCRIPT), "--", "--frames", "1-3"],
                         capture_output=True, text=True, timeout=300)
    one_error_line(out, "no .blend is open: blender -b FILE.blend -P foldsmooth_bake.py -- OPTIONS")


def test_a_blender_binary_without_numpy_says_where_its_python_comes_from():
    """Inside the ``blender`` binary "run it with Blender's own Python" is no advice: a Blender built
    on the system's Python (Debian's) took a numpy-less pyenv Python first on PATH (a tester's farm
    task); the message says where its Python is and what to put first."""
    out = subprocess.run(["blender", "-b", "--factory-startup", "--python-expr", "import sys; sys.modules['numpy'] = None",
                          "-P", str(SCRIPT), "--", "--frames", "1-3"], capture_output=True, text=True, timeout=300)
    one_error_line(out, "this needs numpy, which this Blender's Python (", "PATH=/usr/bin:$PATH")


def test_a_merge_on_a_python_without_numpy_says_what_it_needs(tmp_path):
    """The planned merge runs on the farm's ``python3`` (``--plan --python``): one without numpy
    gets one line saying so, not an unexpected error."""
    chunks = _write_chunks(lambda a, b: tmp_path / f"{a}-{b}.pc2", _frames(4, 3), [(1, 2), (3, 4)])
    no_numpy = "import sys; sys.modules['numpy'] = None\n" + NO_BPY
    out = subprocess.run([sys.executable, "-c", no_numpy, str(SCRIPT), "--merge", *map(str, chunks), "--output",
                          str(tmp_path / "full.pc2")], capture_output=True, text=True, timeout=300)
    one_error_line(out, "this needs numpy", "--python EXE")
    assert out.returncode == 2 and not (tmp_path / "full.pc2").exists()
