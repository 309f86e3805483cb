"""Shared helpers for the benchmark scripts: test meshes in bpy, timing, machine description.

Imported by ``scripts/bench_*.py`` (run with the venv's python, Blender as a module). Nothing
here is part of the add-on.
"""

from __future__ import annotations

import gc
import os
import platform
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from foldsmooth_addon.mesh_io import read_polygons, read_positions  # noqa: E402,F401  (re-exported)


# -- command line --------------------------------------------------------------------------------

def parse_sizes(text: str) -> list[int]:
    """``"10k,100k,400000"`` -> ``[10000, 100000, 400000]``."""
    sizes = []
    for part in text.split(","):
        part = part.strip().lower()
        if not part:
            continue
        m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([km]?)", part)
        if not m:
            raise ValueError(f"not a vertex count: {part!r}")
        scale = {"": 1, "k": 1_000, "m": 1_000_000}[m.group(2)]
        sizes.append(int(round(float(m.group(1)) * scale)))
    if not sizes or min(sizes) < 4:
        raise ValueError("sizes must be vertex counts of at least 4")
    return sizes


def command_line() -> str:
    """The command that is running, as BENCHMARKS.md shows it above each table (indented code)."""
    script = Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(ROOT)
    except ValueError:
        pass
    return "    " + " ".join([".venv/bin/python", str(script), *sys.argv[1:]])


# -- meshes --------------------------------------------------------------------------------------

def grid_side(n_verts: int) -> int:
    """Side of the square grid whose vertex count is nearest to ``n_verts``."""
    return max(2, int(round(np.sqrt(n_verts))))


def grid_arrays(side: int, seed: int = 0):
    """A ``side`` x ``side`` quad grid over [-1, 1]^2 with waves and noise in z.

    Returns (positions (V, 3) float32, loop_start (F,) int32, corner_verts (4F,) int32).
    """
    j, i = np.meshgrid(np.arange(side), np.arange(side), indexing="xy")
    x = j / (side - 1) * 2.0 - 1.0
    y = i / (side - 1) * 2.0 - 1.0
    rng = np.random.default_rng(seed)
    spacing = 2.0 / (side - 1)
    z = 0.05 * np.sin(7.0 * x) * np.cos(5.0 * y) + 0.02 * np.sin(23.0 * (x + y))
    z = z + 0.25 * spacing * rng.standard_normal(z.shape)  # wrinkles at the scale of an edge
    positions = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float32)
    q = (np.arange(side - 1)[:, None] * side + np.arange(side - 1)[None, :]).ravel()
    corner_verts = np.stack([q, q + 1, q + side + 1, q + side], axis=1).ravel().astype(np.int32)
    loop_start = (np.arange(q.size) * 4).astype(np.int32)
    return positions, loop_start, corner_verts


def grid_mesh(name: str, n_verts: int, seed: int = 0):
    """A bpy quad grid of about ``n_verts`` vertices, built with ``foreach_set``."""
    import bpy

    positions, loop_start, corner_verts = grid_arrays(grid_side(n_verts), seed)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(positions.shape[0])
    mesh.loops.add(corner_verts.size)
    mesh.polygons.add(loop_start.size)
    mesh.attributes["position"].data.foreach_set("vector", positions.ravel())
    mesh.polygons.foreach_set("loop_start", loop_start)
    mesh.attributes[".corner_vert"].data.foreach_set("value", corner_verts)
    mesh.update(calc_edges=True)
    return mesh


def empty_scene():
    """Blender's factory state without the default objects."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


# -- timing --------------------------------------------------------------------------------------

def median_ms(samples_s) -> float:
    return statistics.median(samples_s) * 1e3


def time_calls(fn, repeats: int, warmup: int = 1, setup=None, after=None) -> list[float]:
    """Seconds of ``repeats`` calls of ``fn(i)``.

    ``setup(i)`` runs before and ``after(i)`` after each call, both untimed (warm-up calls get
    negative ``i``). The garbage collector is off while timing.
    """
    for i in range(warmup):
        if setup is not None:
            setup(-1 - i)
        fn(-1 - i)
        if after is not None:
            after(-1 - i)
    samples = []
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for i in range(repeats):
            if setup is not None:
                setup(i)
            t0 = time.perf_counter()
            fn(i)
            samples.append(time.perf_counter() - t0)
            if after is not None:
                after(i)
    finally:
        if was_enabled:
            gc.enable()
    return samples


# -- machine -------------------------------------------------------------------------------------

def machine_info() -> dict:
    """CPU, cores, Python, numpy and bpy versions, for the benchmark report."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    try:
        import bpy

        info["bpy"] = bpy.app.version_string
    except ImportError:
        info["bpy"] = "not available"
    return info


def load_average() -> str:
    """The machine's 1-minute load average, printed at the start and the end of each benchmark (the
    machine is shared: with 2 cores, a load above 2 means other work competed for them)."""
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "n/a"


def format_table(headers, rows, align=None) -> str:
    """A Markdown table; ``align`` is a string of 'l'/'r' per column (numbers right by default)."""
    rows = [[str(c) for c in r] for r in rows]
    if align is None:
        align = "".join("r" if rows and _is_number(rows[0][k]) else "l" for k in range(len(headers)))
    widths = [max(len(str(h)), *(len(r[k]) for r in rows)) if rows else len(str(h)) for k, h in enumerate(headers)]

    def line(cells):
        out = []
        for k, c in enumerate(cells):
            out.append(c.rjust(widths[k]) if align[k] == "r" else c.ljust(widths[k]))
        return "| " + " | ".join(out) + " |"

    sep = "|" + "|".join(("-" * (w + 1) + ":") if a == "r" else ("-" * (w + 2)) for w, a in zip(widths, align)) + "|"
    return "\n".join([line([str(h) for h in headers]), sep] + [line(r) for r in rows])


def _is_number(text: str) -> bool:
    try:
        float(text.replace("×", "").replace(",", ""))
        return True
    except ValueError:
        return text in ("-", "n/a")
