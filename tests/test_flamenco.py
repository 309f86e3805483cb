"""The Flamenco job type (scripts/flamenco/foldsmooth_bake.js) compiled with Node against a stand-in
for Flamenco's authoring API (tests/flamenco/stub_author.js): chunks cover the range exactly,
commands are what a Worker can run, and the merge waits for every chunk. The merge command, as
a Worker expands it, then runs for real in Debian's Blender."""

import importlib.util
import json
import re
import shlex
import subprocess
from pathlib import Path

import numpy as np
import pytest

from foldsmooth_addon.core import pointcache as pc

ROOT = Path(__file__).resolve().parents[1]
JOB_TYPE = ROOT / "scripts" / "flamenco" / "foldsmooth_bake.js"
STUB = ROOT / "tests" / "flamenco" / "stub_author.js"
BAKE_SCRIPT = ROOT / "scripts" / "foldsmooth_bake.py"
SETTINGS = {"blendfile": "/shared/jobs/sh020/sh020.flamenco.blend", "frames": "1-100", "chunk_size": 40,
            "bake_output": "/shared/caches/sh020", "bake_script": "{foldsmooth}/scripts/foldsmooth_bake.py"}


def node(*args):
    out = subprocess.run(["node", str(STUB), *map(str, args)], capture_output=True, text=True, timeout=120)
    return out.returncode, json.loads(out.stdout)


def compile_job(**changes):
    code, result = node(JOB_TYPE, json.dumps({**SETTINGS, **changes}))
    assert code == 0, result
    return result


def compile_error(**changes):
    code, result = node(JOB_TYPE, json.dumps({**SETTINGS, **changes}))
    assert code == 1, result
    return result["error"]


def bake_options(args):
    """The options after ``--`` as the bake script's own parser reads them."""
    spec = importlib.util.spec_from_file_location("foldsmooth_bake_script", BAKE_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.parser().parse_args(args[args.index("--") + 1:])


def worker_command_line(command, variables):
    """What a Worker runs for a blender-render command: ``{exe} {exeArgs} {argsBefore} {blendfile}
    {args}``, the Manager's variables replaced, exeArgs split like a shell, an empty blendfile left out."""
    def expand(text):
        return re.sub(r"\{(\w+)\}", lambda m: variables[m[1]], text)
    p = command["parameters"]
    line = [expand(p["exe"]), *shlex.split(expand(p["exeArgs"])), *map(expand, p["argsBefore"])]
    if p["blendfile"]:
        line.append(expand(p["blendfile"]))
    return line + [expand(a) for a in p["args"]]


# --- the stand-in's frameChunker is Flamenco's --------------------------------------------------

@pytest.mark.parametrize("frames, size, chunks", [  # the cases of Flamenco's own js_globals_test.go
    ("1..10,20..25,40,3..8", 4, ["1-4", "5-8", "9,10,20,21", "22-25", "40"]),
    ("1-10,20-25,40", 4, ["1-4", "5-8", "9,10,20,21", "22-25", "40"]),
    (" 1  .. 10,\t20..25\n,40   ", 4, ["1-4", "5-8", "9,10,20,21", "22-25", "40"]),
    ("47", 4, ["47"]),
    ("1-3", 3, ["1-3"]),
    ("20-22,1-3,2", 2, ["1,2", "3,20", "21,22"]),  # sorted, without duplicates (Go: a map, then sort.Ints)
])
def test_stub_frame_chunker_follows_flamenco(frames, size, chunks):
    assert node("--chunk", frames, size) == (0, chunks)


@pytest.mark.parametrize("frames, size, message", [
    ("   ", 4, 'invalid range "": empty range'), (" 1 10", 4, "1 10"), ("1-10", 0, "invalid chunk size"),
    ("-5-3", 2, "-5-3"),
])
def test_stub_frame_chunker_errors_follow_flamenco(frames, size, message):
    code, result = node("--chunk", frames, size)
    assert code == 1 and message in result["error"]


# --- the job type --------------------------------------------------------------------------------

def test_job_type_settings_are_well_formed():
    job_type = compile_job()["jobType"]
    assert job_type["label"] == "FoldSmooth Bake"
    settings = {s["key"]: s for s in job_type["settings"]}
    assert set(settings) == {"frames", "chunk_size", "objects", "preroll", "bake_output", "bake_script", "blendfile"}
    for s in settings.values():
        assert s["type"] in ("string", "int32", "float", "bool") and s["description"]
        assert s.get("visible", "visible") in ("visible", "submission", "web", "hidden")
        assert s.get("subtype") in (None, "file_path", "dir_path", "file_name", "hashed_file_path")
    assert settings["frames"]["required"] and settings["blendfile"]["required"]
    assert settings["chunk_size"]["default"] >= 1 and settings["preroll"]["default"] == -1
    assert settings["bake_output"]["subtype"] == "dir_path"


def test_the_default_bake_output_is_the_shots_own_folder(tmp_path):
    """The Flamenco add-on evaluates ``bake_output``'s ``eval`` in Blender on submission: it gave
    every shot of a folder one ``//foldsmooth`` (shots with cloth of the same name merged into
    each other's caches); now ``foldsmooth/<blend file's name>`` beside it, where the panel's bake
    and ``--plan`` write."""
    bpy = pytest.importorskip("bpy")
    settings = {s["key"]: s for s in compile_job()["jobType"]["settings"]}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "sh010.blend"))
    assert eval(settings["bake_output"]["eval"], {"bpy": bpy, "C": bpy.context}) == str(tmp_path / "foldsmooth" / "sh010")


@pytest.mark.parametrize("frames, size", [("1-100", 40), ("1-9", 2), ("5-5", 3), ("0-6", 1), ("10..20", 11)])
def test_bake_chunks_cover_the_range_exactly(frames, size):
    tasks = compile_job(frames=frames, chunk_size=size)["tasks"]
    bakes = [t for t in tasks if t["name"] != "merge"]
    first, last = map(int, re.split(r"-|\.\.", frames))
    covered = []
    for task in bakes:
        assert task["type"] == "blender" and len(task["commands"]) == 1
        a, b = bake_options(task["commands"][0]["parameters"]["args"]).frames
        assert task["name"] == f"bake-{a}-{b}" and b - a + 1 <= size
        covered += range(a, b + 1)
    assert covered == list(range(first, last + 1))
    assert len(bakes) == -(-(last - first + 1) // size)


def test_bake_commands_are_well_formed():
    tasks = compile_job(objects=" Cloth , Skirt,", preroll=8)["tasks"]
    for task in tasks[:-1]:
        cmd = task["commands"][0]
        assert cmd["name"] == "blender-render"
        p = cmd["parameters"]
        assert (p["exe"], p["exeArgs"], p["blendfile"]) == ("{blender}", "{blenderArgs}", SETTINGS["blendfile"])
        assert p["argsBefore"] == ["-b"] and p["args"][:3] == ["-P", SETTINGS["bake_script"], "--"]
        opts = bake_options(p["args"])
        a, b = opts.frames
        assert opts.output == f"/shared/caches/sh020/chunks/{a}-{b}"
        assert opts.objects == ["Cloth", "Skirt"] and opts.preroll == 8
        assert all(isinstance(x, str) for x in p["args"])
    defaults = compile_job()["tasks"][0]["commands"][0]["parameters"]["args"]
    assert "--objects" not in defaults and "--preroll" not in defaults  # empty / -1: the script's defaults


def test_a_comma_in_an_object_name_is_kept_escaped():
    """'Shirt, v2' was split into 'Shirt' and 'v2': no object named 'Shirt'."""
    args = compile_job(objects="Shirt\\, v2, Cloth")["tasks"][0]["commands"][0]["parameters"]["args"]
    assert bake_options(args).objects == ["Shirt, v2", "Cloth"]


def test_merge_depends_on_every_chunk_and_merges_their_folders():
    tasks = compile_job(frames="1-9", chunk_size=4)["tasks"]
    bakes, merge = tasks[:-1], tasks[-1]
    assert merge["name"] == "merge" and merge["type"] == "blender"
    assert sorted(merge["dependencies"]) == sorted(t["uuid"] for t in bakes)
    assert all(not t["dependencies"] for t in bakes)
    p = merge["commands"][0]["parameters"]
    assert p["blendfile"] == "" and "--factory-startup" in p["argsBefore"]
    folders = [bake_options(t["commands"][0]["parameters"]["args"]).output for t in bakes]
    assert p["args"] == ["-P", SETTINGS["bake_script"], "--", "--merge", *folders, "--output", "/shared/caches/sh020"]


@pytest.mark.parametrize("changes, message", [
    ({"frames": "1-10,20-25"}, 'one frame range START-END without gaps, not "1-10,20-25"'),
    ({"frames": "1-10,12"}, "without gaps"),
    ({"frames": "1-3,5-9", "chunk_size": 2}, "without gaps"),
    ({"frames": "1-4,6-9", "chunk_size": 4}, "without gaps"),  # the gap falls between two chunks
    ({"chunk_size": 0}, "invalid chunk size"),
    ({"frames": "ten-20"}, 'invalid range "ten-20"'),
])
def test_bad_settings_fail_the_compile_with_a_message(changes, message):
    assert message in compile_error(**changes)


def test_worker_runs_the_merge_task_in_debian_blender(tmp_path):
    out = tmp_path / "caches"
    tasks = compile_job(frames="3-12", chunk_size=4, bake_output=str(out))["tasks"]
    frames = np.random.default_rng(0).normal(size=(10, 25, 3)).astype(np.float32)
    for task in tasks[:-1]:  # stand in for the bakes: each chunk folder gets its frames
        opts = bake_options(task["commands"][0]["parameters"]["args"])
        a, b = opts.frames
        Path(opts.output).mkdir(parents=True)
        pc.write(Path(opts.output) / "Cloth_out.pc2", frames[a - 3:b - 2], start=a)
    line = worker_command_line(tasks[-1]["commands"][0], {"blender": "blender", "blenderArgs": "-b -y",
                                                          "foldsmooth": str(ROOT)})
    run = subprocess.run(line, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    pc.write(tmp_path / "single.pc2", frames, start=3)
    assert (out / "Cloth_out.pc2").read_bytes() == (tmp_path / "single.pc2").read_bytes()


def test_the_api_submission_in_the_docs_compiles():
    text = (ROOT / "docs" / "farm.md").read_text()
    body = json.loads(text.split("api/v3/jobs -H 'Content-Type: application/json' -d '")[1].split("'")[0])
    assert body["type"] == JOB_TYPE.stem.replace("_", "-")  # the Manager names a job type after its file
    code, result = node(JOB_TYPE, json.dumps(body["settings"]))
    assert code == 0, result
    assert [t["name"] for t in result["tasks"]] == [f"bake-{a}-{a + 39}" for a in range(1001, 1241, 40)] + ["merge"]
