"""PC2 point caches: the bytes match the format as packed independently with ``struct``, writes
are atomic, merges equal a single write, and Blender's own Mesh Cache modifier (bpy 5.0 and
Debian's Blender 3.4) reads every frame back exactly."""

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from foldsmooth_addon.core import pointcache as pc

ROOT = Path(__file__).resolve().parents[1]


def _frames(samples, points, seed=0):
    return np.random.default_rng(seed).normal(scale=3.0, size=(samples, points, 3)).astype(np.float32)


def _reference_bytes(frames, start, rate):
    """The PC2 layout packed field by field with ``struct`` (little-endian), independent of the module."""
    samples, points, _ = frames.shape
    head = struct.pack("<12siiffi", b"POINTCACHE2\0", 1, points, start, rate, samples)
    return head + struct.pack(f"<{frames.size}f", *frames.ravel().tolist())


def test_bytes_equal_an_independent_struct_packing(tmp_path):
    frames = _frames(4, 7)
    path = tmp_path / "a.pc2"
    pc.write(path, frames, start=-3.0, rate=0.5)
    raw = path.read_bytes()
    assert raw[:12] == b"POINTCACHE2\0" and len(raw) == 32 + 4 * 7 * 3 * 4
    assert raw == _reference_bytes(frames, -3.0, 0.5)


def test_streamed_frames_round_trip_whole_and_one_at_a_time(tmp_path):
    frames = _frames(9, 50, seed=1)
    path = tmp_path / "s.pc2"
    with pc.Writer(path, 50, start=101.0) as writer:
        for f in frames:
            writer.add(f.astype(np.float64))  # stored as float32: exact for float32 values
    header, data = pc.read(path)
    assert header == pc.Header(points=50, start=101.0, rate=1.0, samples=9)
    assert header.end == 109.0
    assert isinstance(data, np.memmap) and data.dtype == np.float32
    np.testing.assert_array_equal(data, frames)
    for frame in (101, 105, 109):
        np.testing.assert_array_equal(pc.read_frame(path, frame), frames[frame - 101])
    with pytest.raises(ValueError, match="no sample at frame 110"):
        pc.read_frame(path, 110)
    with pytest.raises(ValueError, match="no sample at frame 100.5"):
        pc.read_frame(path, 100.5)


def test_writer_stores_float64_rounded_to_float32(tmp_path):
    frames = np.random.default_rng(2).normal(size=(2, 5, 3))
    pc.write(tmp_path / "d.pc2", frames)
    np.testing.assert_array_equal(pc.read(tmp_path / "d.pc2")[1], frames.astype(np.float32))


def test_an_aborted_or_failed_write_leaves_the_previous_cache_untouched(tmp_path):
    path = tmp_path / "cloth.pc2"
    pc.write(path, _frames(3, 10, seed=3))
    before = path.read_bytes()

    writer = pc.Writer(path, 10)
    writer.add(_frames(1, 10, seed=4)[0])
    assert Path(writer.temp_path).parent == tmp_path and Path(writer.temp_path).exists()
    assert path.read_bytes() == before  # streaming goes to the temporary file only
    writer.abort()
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["cloth.pc2"]

    with pytest.raises(KeyboardInterrupt):  # what Esc or Ctrl-C looks like in a headless bake
        with pc.Writer(path, 10) as w:
            w.add(_frames(1, 10, seed=5)[0])
            raise KeyboardInterrupt
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["cloth.pc2"]

    with pytest.raises(ValueError, match="NaN or infinite"):
        with pc.Writer(path, 10) as w:
            w.add(np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="no frame was written"):
        pc.Writer(path, 10).close()
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["cloth.pc2"]

    new = _frames(2, 10, seed=6)
    with pc.Writer(path, 10) as w:
        w.add(new)
    np.testing.assert_array_equal(pc.read(path)[1], new)
    assert os.listdir(tmp_path) == ["cloth.pc2"]


def test_the_written_cache_has_the_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        pc.write(tmp_path / "p.pc2", _frames(1, 3))
    finally:
        os.umask(old)
    assert (tmp_path / "p.pc2").stat().st_mode & 0o777 == 0o644  # readable by the render farm's user


@pytest.mark.parametrize("points, start, rate, message", [
    (0, 1.0, 1.0, "number of points"), (2.5, 1.0, 1.0, "number of points"), (True, 1.0, 1.0, "number of points"),
    (4, float("nan"), 1.0, "start frame"), (4, 1.0, 0.0, "sample rate"),
])
def test_writer_rejects_bad_settings(tmp_path, points, start, rate, message):
    with pytest.raises(ValueError, match=message):
        pc.Writer(tmp_path / "x.pc2", points, start, rate)
    assert os.listdir(tmp_path) == []


def test_writer_rejects_a_frame_of_the_wrong_shape(tmp_path):
    with pc.Writer(tmp_path / "x.pc2", 4) as w:
        with pytest.raises(ValueError, match=r"shape \(4, 3\), not \(5, 3\)"):
            w.add(np.zeros((5, 3)))
        w.add(np.zeros((4, 3)))
    assert pc.read_header(tmp_path / "x.pc2").samples == 1


def test_reader_rejects_damaged_files(tmp_path):
    good = _reference_bytes(_frames(2, 4), 1.0, 1.0)
    cases = {"short.pc2": (good[:-4], "truncated"), "magic.pc2": (b"POINTCACHE3\0" + good[12:], "not a PC2"),
             "version.pc2": (good[:12] + struct.pack("<i", 2) + good[16:], "version 2"),
             "empty.pc2": (good[:28] + struct.pack("<i", 0), "0 samples")}
    for name, (raw, message) in cases.items():
        (tmp_path / name).write_bytes(raw)
        with pytest.raises(ValueError, match=message):
            pc.read(tmp_path / name)


# --- merge ---------------------------------------------------------------------------------------

def _chunks(tmp_path, frames, bounds, start=1):
    paths = []
    for a, b in bounds:
        p = tmp_path / f"chunk_{a}-{b}.pc2"
        pc.write(p, frames[a - start:b - start + 1], start=a)
        paths.append(p)
    return paths


def test_merged_chunks_are_byte_identical_to_one_write(tmp_path):
    frames = _frames(20, 33, seed=7)
    pc.write(tmp_path / "single.pc2", frames, start=1)
    chunks = _chunks(tmp_path, frames, [(1, 7), (8, 15), (16, 20)])
    header = pc.merge([chunks[2], chunks[0], chunks[1]], tmp_path / "merged.pc2")  # any order in
    assert header == pc.Header(points=33, start=1.0, rate=1.0, samples=20)
    assert (tmp_path / "merged.pc2").read_bytes() == (tmp_path / "single.pc2").read_bytes()


def test_merge_copies_in_blocks(tmp_path, monkeypatch):
    monkeypatch.setattr(pc, "_COPY_BYTES", 2 * 33 * 12)  # two samples per copy
    frames = _frames(11, 33, seed=8)
    pc.write(tmp_path / "single.pc2", frames, start=5)
    pc.merge(_chunks(tmp_path, frames, [(5, 9), (10, 15)], start=5), tmp_path / "merged.pc2")
    assert (tmp_path / "merged.pc2").read_bytes() == (tmp_path / "single.pc2").read_bytes()


def test_merge_refuses_gaps_overlaps_and_mismatches(tmp_path):
    frames = _frames(20, 6, seed=9)
    out = tmp_path / "out.pc2"
    out.write_bytes(b"previous bake")
    gap = _chunks(tmp_path, frames, [(1, 5), (8, 20)])
    with pytest.raises(ValueError, match=r"gap: .*chunk_1-5.pc2 ends at frame 5 .*chunk_8-20.pc2, starts at 8 "
                                         r"\(no chunk has frames 6-7\)"):
        pc.merge(gap, out)
    overlap = _chunks(tmp_path, frames, [(1, 10), (9, 20)])
    with pytest.raises(ValueError, match=r"overlap: .*chunk_9-20.pc2 starts at frame 9 but .*chunk_1-10.pc2 "
                                         r"already covers frames 1-10"):
        pc.merge(overlap, out)
    with pytest.raises(ValueError, match="overlap"):
        pc.merge([gap[0], gap[0]], out)
    other = tmp_path / "other.pc2"
    pc.write(other, _frames(5, 7), start=11)
    with pytest.raises(ValueError, match=r"other.pc2 has 7 points but .*chunk_1-10.pc2 has 6"):
        pc.merge([overlap[0], other], out)
    half = tmp_path / "half.pc2"
    pc.write(half, _frames(5, 6), start=11, rate=0.5)
    with pytest.raises(ValueError, match="half.pc2 has sample rate 0.5 but .*chunk_1-10.pc2 has 1"):
        pc.merge([overlap[0], half], out)
    with pytest.raises(ValueError, match="no chunk"):
        pc.merge([], out)
    assert out.read_bytes() == b"previous bake"
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_a_killed_writers_temporary_file_goes_with_the_next_write_a_live_ones_stays(tmp_path):
    """A farm task killed mid-bake (SIGKILL: no clean-up) left its hidden temporary file, up to a
    whole cache, for good; the next write of that cache deletes those of this machine whose
    process is gone. A writer still running keeps its own."""
    import signal
    import subprocess
    import sys
    path = tmp_path / "cloth.pc2"
    code = ("import sys, time; sys.path.insert(0, sys.argv[1]); from foldsmooth_addon.core import pointcache as pc; "
            "import numpy as np; w = pc.Writer(sys.argv[2], 10); w.add(np.zeros((10, 3))); w._file.flush(); "
            "print('ready', flush=True); time.sleep(60)")
    root = str(Path(__file__).resolve().parents[1])
    writers = [subprocess.Popen([sys.executable, "-c", code, root, str(path)], stdout=subprocess.PIPE, text=True)
               for _ in range(2)]
    for w in writers:
        assert w.stdout.readline().strip() == "ready"
    killed, running = writers
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    temps = sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp"))
    assert len(temps) == 2
    pc.write(path, _frames(2, 10, seed=6))
    left = sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp"))
    running.kill()
    running.wait()
    assert left == [t for t in temps if f".{running.pid}." in t]
    np.testing.assert_array_equal(pc.read(path)[1], _frames(2, 10, seed=6).astype(np.float32))


def test_a_full_disk_names_the_cache(tmp_path):
    """No space left: the error named no file (a farm log of many caches)."""
    import errno
    writer = pc.Writer(tmp_path / "cloth.pc2", 10)

    class Full:
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def close(self):
            pass

    real, writer._file = writer._file, Full()
    with pytest.raises(OSError, match="No space left on device: .*cloth.pc2"):
        writer.add(_frames(1, 10)[0])
    writer._file = real
    writer.abort()


# --- Blender's Mesh Cache modifier reads it back -------------------------------------------------

START = 11


def _cloth_like_object(bpy):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=5, size=2, location=(1.0, -2.0, 0.5),
                                    rotation=(0.3, 0.0, 1.1))
    return bpy.context.object


def _mesh_cache(obj, path):
    """Mesh Cache set so that scene frame F reads sample F - START: in its "Frame" time mode the
    modifier ignores the file's start frame and reads sample ``frame_scale * F - frame_start``."""
    mod = obj.modifiers.new("FoldSmooth bake", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = str(path)
    mod.play_mode = "SCENE"
    mod.time_mode = "FRAME"
    mod.frame_start = START
    mod.frame_scale = 1.0
    return mod


def _evaluated_local(bpy, obj, frame):
    bpy.context.scene.frame_set(frame)
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3)


def test_mesh_cache_modifier_reads_every_frame_exactly(tmp_path):
    import bpy

    obj = _cloth_like_object(bpy)
    n = len(obj.data.vertices)
    frames = _frames(8, n, seed=10)
    path = tmp_path / "cloth.pc2"
    with pc.Writer(path, n, start=START) as writer:
        for f in frames:
            writer.add(f)
    _mesh_cache(obj, path)
    for frame in range(START, START + 8):  # positions are the object's local coordinates
        np.testing.assert_array_equal(_evaluated_local(bpy, obj, frame), frames[frame - START])
    np.testing.assert_array_equal(_evaluated_local(bpy, obj, START - 4), frames[0])  # holds the ends
    np.testing.assert_array_equal(_evaluated_local(bpy, obj, START + 20), frames[-1])
    obj.modifiers[0].time_mode = "TIME"  # docs/farm.md: the seconds mode does not play a PC2 back
    for frame in (START + 3, START + 7):
        np.testing.assert_array_equal(_evaluated_local(bpy, obj, frame), frames[0])


def test_mesh_cache_reads_a_merged_cache_exactly(tmp_path):
    import bpy

    obj = _cloth_like_object(bpy)
    n = len(obj.data.vertices)
    frames = _frames(9, n, seed=11)
    merged = tmp_path / "merged.pc2"
    pc.merge(_chunks(tmp_path, frames, [(START, START + 3), (START + 4, START + 8)], start=START), merged)
    _mesh_cache(obj, merged)
    for frame in (START, START + 3, START + 4, START + 8):
        np.testing.assert_array_equal(_evaluated_local(bpy, obj, frame), frames[frame - START])


DEBIAN_BLENDER_CHECK = r"""
import json, sys, bpy, numpy as np
path, n, start, samples = sys.argv[sys.argv.index("--") + 1:]
start, samples = int(start), int(samples)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=5, size=2)
obj = bpy.context.object
mod = obj.modifiers.new("bake", "MESH_CACHE")
mod.cache_format, mod.filepath, mod.play_mode, mod.time_mode, mod.frame_start = "PC2", path, "SCENE", "FRAME", start
out = {}
for frame in range(start, start + samples):
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    out[frame] = co.tolist()
    ev.to_mesh_clear()
print("MESHCACHE" + json.dumps({"version": bpy.app.version_string, "frames": out}))
"""


def test_debian_blender_binary_reads_it_the_same(tmp_path):
    n = 7 * 6
    frames = _frames(5, n, seed=12)
    path = tmp_path / "cloth.pc2"
    pc.write(path, frames, start=START)
    script = tmp_path / "check.py"
    script.write_text(DEBIAN_BLENDER_CHECK)
    out = subprocess.run(["blender", "-b", "--factory-startup", "-P", str(script), "--", str(path), str(n),
                          str(START), "5"], capture_output=True, text=True, timeout=300)
    line = next((s for s in out.stdout.splitlines() if s.startswith("MESHCACHE")), None)
    assert out.returncode == 0 and line, out.stdout[-2000:] + out.stderr[-2000:]
    result = json.loads(line[len("MESHCACHE"):])
    assert result["version"].startswith("3.4")
    for frame, co in result["frames"].items():
        np.testing.assert_array_equal(np.asarray(co, np.float32).reshape(n, 3), frames[int(frame) - START])
