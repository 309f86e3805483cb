"""Benchmark: FoldSmooth's numpy smoothing against Blender's Corrective Smooth modifier.

Run with the venv (Blender as a Python module)::

    .venv/bin/python scripts/bench_smoothing.py                 # 10k, 100k, 400k vertices
    .venv/bin/python scripts/bench_smoothing.py --quick         # small sizes, a few seconds
    .venv/bin/python scripts/bench_smoothing.py --sizes 100k --repeats 9 --json out/bench.json

For each size a quad grid with waves and noise in z is built in bpy. A time-dependent Wave
modifier stands in for the cloth simulation: every timed run evaluates a new frame, so every
modifier really recomputes. Both sides are timed in the same process:

* **FoldSmooth**: read the evaluated positions (``attributes['position'].data.foreach_get``),
  ``Smoother.smooth``, write the result into the output mesh (``foreach_set``), ``mesh.update()``
  and a depsgraph update that re-evaluates the output object; as the add-on's frame handler
  does. Topology and the ``Smoother`` are built once per size and reported separately (the
  add-on caches them).
* **Corrective Smooth**: the same object with the modifier after the Wave modifier, timed as
  ``scene.frame_set(f)`` plus reading the evaluated positions, minus the same measured with the
  modifier disabled. Measured with "Only Smooth" on (plain smoothing, like-for-like with
  Laplacian/Fujiwara/Taubin) and off (Blender's default, the delta mush: like-for-like with
  FoldSmooth's Delta Mush).

All cases of a size are timed in ``--repeats`` rounds, each round in a shuffled order, and every
timed run follows one untimed run of the same case on another frame; the tables give medians.
Checks (printed last; exit status 1 if one fails): every timed run produced a different output
from the run before it, the modifier changes the mesh, and the output object's evaluated
positions are FoldSmooth's result; that the modifier's cost grows with iterations is printed too,
as a warning only (it is a timing). Nothing here is a test: the numbers
are reported, not judged.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
import zlib
from pathlib import Path

import numpy as np

import bench_common as bc

#: FoldSmooth method -> Corrective Smooth smooth_type it is compared with.
CS_PARTNER = {
    "LAPLACIAN": "SIMPLE",
    "LAPLACIAN_CHEBYSHEV": "SIMPLE",  # Laplacian with chebyshev=True: N iterations' effect in fewer steps
    "FUJIWARA": "LENGTH_WEIGHTED",
    "TAUBIN": "SIMPLE",
    "DELTA_MUSH": "SIMPLE",
}
#: Which Corrective Smooth mode is like-for-like: plain smoothing, or its delta mush.
LIKE_FOR_LIKE = {"LAPLACIAN": "only", "LAPLACIAN_CHEBYSHEV": "only", "FUJIWARA": "only", "TAUBIN": "only", "DELTA_MUSH": "full"}
N_FRAMES = 20


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10k,100k,400k",
                    help="comma-separated vertex counts (k/m suffixes allowed); default 10k,100k,400k")
    ap.add_argument("--iterations", default="1,10,50", help="iteration counts; default 1,10,50")
    ap.add_argument("--repeats", type=int, default=7, help="rounds: timed runs per case, interleaved (median); default 7")
    ap.add_argument("--quick", action="store_true", help="small run: sizes 2.5k,10k and 3 repeats")
    ap.add_argument("--methods", default="LAPLACIAN,LAPLACIAN_CHEBYSHEV,FUJIWARA,TAUBIN,DELTA_MUSH",
                    help="comma-separated FoldSmooth methods (LAPLACIAN_CHEBYSHEV: Laplacian with chebyshev=True); "
                         "default all five")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes, args.repeats = "2.5k,10k", 3
    args.sizes = bc.parse_sizes(args.sizes)
    args.iterations = sorted({int(s) for s in args.iterations.split(",") if s.strip()})
    args.methods = [m.strip().upper() for m in args.methods.split(",") if m.strip()]
    for m in args.methods:
        if m not in CS_PARTNER:
            ap.error(f"unknown method {m!r}; choose from {', '.join(CS_PARTNER)}")
    if args.repeats < 1 or not args.iterations or min(args.iterations) < 1:
        ap.error("repeats and iterations must be positive")
    return args


def log(*parts):
    print(*parts, file=sys.stderr, flush=True)


class Bench:
    """One size: the scene, the source object (Wave + Corrective Smooth) and the output object."""

    def __init__(self, n_target: int, repeats: int):
        import bpy

        self.bpy = bpy
        self.repeats = repeats
        self.scene = bc.empty_scene()
        self.scene.frame_start, self.scene.frame_end = 1, N_FRAMES
        self.src_mesh = bc.grid_mesh("FS_bench_src", n_target)
        self.n = len(self.src_mesh.vertices)
        self.src = bpy.data.objects.new("FS_bench_src", self.src_mesh)
        self.scene.collection.objects.link(self.src)
        # The stand-in for the cloth simulation: moves every vertex, differently on every frame.
        wave = self.src.modifiers.new("Wave", "WAVE")
        wave.height, wave.width, wave.narrowness, wave.speed = 0.1, 3.0, 1.0, 0.1
        self.cs = self.src.modifiers.new("CorrectiveSmooth", "CORRECTIVE_SMOOTH")
        self.cs.factor = 0.5
        self.cs.rest_source = "ORCO"
        self.cs.show_viewport = False
        self.out_mesh = self.src_mesh.copy()
        self.out_mesh.name = "FS_bench_out"
        self.out = bpy.data.objects.new("FS_bench_out", self.out_mesh)
        self.scene.collection.objects.link(self.out)
        self.dg = bpy.context.evaluated_depsgraph_get()
        self.buf = np.empty((self.n, 3), dtype=np.float32)
        self.rest = bc.read_positions(self.src_mesh)
        self._frame = 1
        self.scene.frame_set(1)

    # -- helpers --------------------------------------------------------------------------------

    def next_frame(self):
        """Step to another frame (cycling), so the Wave modifier's output changes."""
        self._frame = self._frame % N_FRAMES + 1
        self.scene.frame_set(self._frame)

    def evaluated_positions(self, obj, out=None):
        return bc.read_positions(obj.evaluated_get(self.dg).data, out)

    # -- topology -------------------------------------------------------------------------------

    def topology(self):
        from foldsmooth_addon.core.smoothing import Smoother
        from foldsmooth_addon.core.topology import Topology

        result = {}

        def build(_):
            t = time.perf_counter
            t0 = t()
            n, start, total, corners = bc.read_polygons(self.src_mesh)
            t1 = t()
            topo = Topology.from_polygons(n, start, total, corners)
            t2 = t()
            smoother = Smoother(topo)
            t3 = t()
            result.setdefault("read", []).append(t1 - t0)
            result.setdefault("topology", []).append(t2 - t1)
            result.setdefault("smoother", []).append(t3 - t2)
            self.smoother = smoother

        bc.time_calls(build, repeats=max(1, min(3, self.repeats)), warmup=1)
        return {k: bc.median_ms(v) for k, v in result.items()}

    # -- measured cases ---------------------------------------------------------------------------
    #
    # A case is (apply, setup, run, fingerprint): ``apply()`` puts the scene in the case's state,
    # ``setup()`` runs untimed before each timed ``run()``, ``fingerprint()`` identifies the
    # output of the last run (to prove that it was recomputed).

    def _eval_run(self, _=None):
        self.next_frame()
        self.evaluated_positions(self.src, self.buf)

    def _buf_crc(self):
        return zlib.crc32(self.buf.tobytes())

    def baseline_case(self):
        """Frame change + reading the evaluated mesh, without Corrective Smooth."""
        def apply():
            self.cs.show_viewport = False
        return Case(("baseline",), apply, None, self._eval_run, self._buf_crc)

    def cs_case(self, smooth_type, iterations, only_smooth):
        """Frame change + reading the evaluated mesh, with Corrective Smooth on."""
        def apply():
            cs = self.cs
            cs.smooth_type, cs.iterations, cs.use_only_smooth = smooth_type, iterations, only_smooth
            cs.factor, cs.rest_source = 0.5, "ORCO"
            cs.show_viewport = True
        return Case(("cs", smooth_type, bool(only_smooth), iterations), apply, None, self._eval_run, self._buf_crc)

    def fs_case(self, method, iterations):
        """Read the evaluated mesh, smooth, write the output mesh, update it, re-evaluate."""
        from foldsmooth_addon.core.smoothing import SmoothSettings

        accelerated = method == "LAPLACIAN_CHEBYSHEV"
        settings = SmoothSettings(method="LAPLACIAN" if accelerated else method, iterations=iterations,
                                  chebyshev=accelerated)
        rest = self.rest if method == "DELTA_MUSH" else None
        attr = self.out_mesh.attributes["position"].data
        last = {}

        def apply():
            self.cs.show_viewport = False

        def run(_=None):
            self.evaluated_positions(self.src, self.buf)
            result = self.smoother.smooth(self.buf, settings, rest=rest)
            attr.foreach_set("vector", result.ravel())
            self.out_mesh.update()
            self.dg.update()
            last["result"] = result

        def fingerprint():
            return zlib.crc32(last["result"].tobytes())

        case = Case(("fs", method, iterations), apply, lambda _=None: self.next_frame(), run, fingerprint)
        case.last = last
        return case

    def io_case(self):
        """The FoldSmooth run without the smoothing: read, write, update, re-evaluate."""
        attr = self.out_mesh.attributes["position"].data

        def apply():
            self.cs.show_viewport = False

        def run(_=None):
            self.evaluated_positions(self.src, self.buf)
            attr.foreach_set("vector", self.buf.ravel())
            self.out_mesh.update()
            self.dg.update()

        return Case(("io",), apply, lambda _=None: self.next_frame(), run, self._buf_crc)

    def interleaved(self, cases, rounds, seed=0):
        """Time every case once per round, in a shuffled order, so drifts in machine load hit all
        cases alike. Before each timed run the case runs once untimed on another frame (refilling
        any cache a settings change dropped); the timed run must give a different output."""
        rng = np.random.default_rng(seed)
        samples = {c.key: [] for c in cases}
        changed = {c.key: True for c in cases}
        gc.collect()
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            for _ in range(rounds):
                for k in rng.permutation(len(cases)):
                    c = cases[k]
                    c.apply()
                    if c.setup is not None:
                        c.setup()
                    c.run()
                    before = c.fingerprint()
                    if c.setup is not None:
                        c.setup()
                    t0 = time.perf_counter()
                    c.run()
                    samples[c.key].append(time.perf_counter() - t0)
                    changed[c.key] &= c.fingerprint() != before
        finally:
            if was_enabled:
                gc.enable()
        return {k: bc.median_ms(v) for k, v in samples.items()}, changed

    # -- one case at a time (used by scripts/bench_pipeline.py) -------------------------------------

    def _time_case(self, case, warmup=2):
        case.apply()
        return bc.time_calls(case.run, self.repeats, warmup=warmup,
                             setup=None if case.setup is None else (lambda i: case.setup()))

    def baseline(self):
        """Seconds of frame changes + reading the evaluated mesh, without Corrective Smooth."""
        return self._time_case(self.baseline_case())

    def reference_frame(self, frame):
        self.scene.frame_set(frame)
        self._frame = frame
        return self.evaluated_positions(self.src).copy()

    def cs_applied(self, base_ref) -> float:
        """Largest difference the enabled modifier makes at the reference frame (0: no effect)."""
        return float(np.abs(self.reference_frame(base_ref[0]) - base_ref[1]).max())

    def corrective_smooth(self, smooth_type, iterations, only_smooth, base_ref):
        """(seconds of frame evaluations with the modifier on, recomputed and applied, max move)."""
        case = self.cs_case(smooth_type, iterations, only_smooth)
        sums = []
        case.apply()
        samples = bc.time_calls(case.run, self.repeats, warmup=2,
                                after=lambda i: i >= 0 and sums.append(case.fingerprint()))
        changed = all(a != b for a, b in zip(sums, sums[1:]))
        applied = self.cs_applied(base_ref)
        self.cs.show_viewport = False
        return samples, changed and applied > 0.0, applied

    def foldsmooth(self, method, iterations):
        """(median ms of read evaluated -> smooth -> write output -> update, output verified)."""
        case = self.fs_case(method, iterations)
        samples = self._time_case(case, warmup=1)
        return bc.median_ms(samples), self.fs_output_ok(case)

    def fs_output_ok(self, case) -> bool:
        """The output object's evaluated positions are the last result, which differs from the input."""
        result = case.last["result"]
        return (np.array_equal(self.evaluated_positions(self.out), result)
                and not np.array_equal(result, self.evaluated_positions(self.src)))

    def io_overhead(self):
        return bc.median_ms(self._time_case(self.io_case(), warmup=1))

    def close(self):
        bpy = self.bpy
        for obj in (self.src, self.out):
            bpy.data.objects.remove(obj)
        for mesh in (self.src_mesh, self.out_mesh):
            bpy.data.meshes.remove(mesh)


class Case:
    """One measured configuration (see :meth:`Bench.interleaved`)."""

    def __init__(self, key, apply, setup, run, fingerprint):
        self.key, self.apply, self.setup, self.run, self.fingerprint = key, apply, setup, run, fingerprint


def per_iteration(times: dict) -> float:
    """Marginal ms per iteration: slope between the two largest iteration counts."""
    its = sorted(times)
    if len(its) >= 2:
        a, b = its[-2], its[-1]
        return (times[b] - times[a]) / (b - a)
    return times[its[-1]] / its[-1]


def run_size(n_target, args):
    log(f"== {n_target} vertices: building scene")
    bench = Bench(n_target, args.repeats)
    res = {"verts": bench.n, "target": n_target}
    res["topology_ms"] = bench.topology()
    log(f"   topology built: {bench.n} vertices")
    ref_frame = 7
    base_ref = (ref_frame, bench.reference_frame(ref_frame))

    cs_types = sorted({CS_PARTNER[m] for m in args.methods})
    cs_cases = [bench.cs_case(t, it, only) for t in cs_types for only in (True, False) for it in args.iterations]
    fs_cases = [bench.fs_case(m, it) for m in args.methods for it in args.iterations]
    cases = [bench.baseline_case(), bench.io_case()] + cs_cases + fs_cases
    log(f"   timing {len(cases)} cases x {args.repeats} rounds, interleaved")
    ms, changed = bench.interleaved(cases, args.repeats)

    applied, state = {}, {}
    for case in cs_cases:
        case.apply()
        applied[case.key] = bench.cs_applied(base_ref)
        m = bench.cs  # what the modifier itself says it ran with, for the tables
        state[case.key] = f"{m.smooth_type}, Only Smooth {'on' if m.use_only_smooth else 'off'}, {m.iterations} it"
    bench.cs.show_viewport = False
    fs_ok = {}
    for case in fs_cases:
        case.apply()
        case.setup()
        case.run()
        fs_ok[case.key] = bench.fs_output_ok(case)
    bench.close()

    res["cs_baseline_ms"] = ms[("baseline",)]
    res["fs_io_ms"] = ms[("io",)]
    cs = {}
    for case in cs_cases:
        _, t, only, it = case.key
        cs[(t, only, it)] = {
            "total_ms": ms[case.key],
            "ms": max(ms[case.key] - res["cs_baseline_ms"], 0.0),
            "recomputed": changed[case.key] and applied[case.key] > 0.0,
            "state": state[case.key],
        }
    fs = {}
    for case in fs_cases:
        _, m, it = case.key
        fs[(m, it)] = {"ms": ms[case.key], "verified": fs_ok[case.key] and changed[case.key]}
    for key in sorted(cs):
        log(f"   CS {key[0]:15s} only_smooth={key[1]!s:5s} it={key[2]:3d}: {cs[key]['ms']:9.2f} ms"
            f"  recomputed={cs[key]['recomputed']}")
    for key in fs:
        log(f"   FS {key[0]:11s} it={key[1]:3d}: {fs[key]['ms']:9.2f} ms  output verified={fs[key]['verified']}")

    rows = []
    for method in args.methods:
        partner = CS_PARTNER[method]
        for it in args.iterations:
            only = cs[(partner, True, it)]
            full = cs[(partner, False, it)]
            rows.append({
                "verts": bench.n, "method": method, "iterations": it, "fs_ms": fs[(method, it)]["ms"],
                "cs_type": partner, "cs_only_ms": only["ms"], "cs_full_ms": full["ms"],
                "cs_only_state": only["state"], "cs_full_state": full["state"],
                "like_for_like": LIKE_FOR_LIKE[method],
                "fs_verified": fs[(method, it)]["verified"],
                "cs_recomputed": only["recomputed"] and full["recomputed"],
            })
    res["rows"] = rows
    res["per_iteration"] = []
    for method in args.methods:
        partner = CS_PARTNER[method]
        res["per_iteration"].append({
            "verts": bench.n, "method": method, "cs_type": partner,
            "fs_ms": per_iteration({it: fs[(method, it)]["ms"] for it in args.iterations}),
            "cs_only_ms": per_iteration({it: cs[(partner, True, it)]["ms"] for it in args.iterations}),
            "cs_full_ms": per_iteration({it: cs[(partner, False, it)]["ms"] for it in args.iterations}),
        })
    # The modifier's cost must grow with iterations, or it was not recomputed.
    its = args.iterations
    res["cs_scales"] = all(
        cs[(t, o, its[-1])]["ms"] > cs[(t, o, its[0])]["ms"] for (t, o, i) in cs if i == its[0]
    ) if len(its) > 1 else True
    return res


def ratio(a, b):
    return f"{a / b:.2f}" if b > 0 else "n/a"


#: What each method is compared with, in the second table.
COUNTERPART = {
    "LAPLACIAN_CHEBYSHEV": ("Simple, Only Smooth", "the same attenuation as N plain iterations, in fewer steps"),
    "FUJIWARA": ("Length Weight, Only Smooth", "weights |e| against Fujiwara's 1/|e|: same cost class, another result"),
    "TAUBIN": ("Simple, Only Smooth", "a Taubin iteration is a λ and a μ step: twice the neighbour averages"),
    "DELTA_MUSH": ("Simple, default mode", "its delta mush: the same operation"),
}


def report(results, args):
    info = bc.machine_info()
    rows = [r for res in results for r in res["rows"]]
    plain = [r for r in rows if r["method"] == "LAPLACIAN"]
    other = [r for r in rows if r["method"] != "LAPLACIAN"]
    cs_of = lambda r: r["cs_full_ms"] if r["like_for_like"] == "full" else r["cs_only_ms"]  # noqa: E731
    lines = [
        bc.command_line(),
        "",
        f"{info['cpu']}, {info['cores']} cores; {info['os']}; python {info['python']}, numpy {info['numpy']}, "
        f"bpy {info['bpy']}; medians of {args.repeats} interleaved rounds; load average {args.load_start} at the start, "
        f"{bc.load_average()} at the end",
        "",
        "Like for like, ms per frame: FoldSmooth's uniform Laplacian against Corrective Smooth's Simple smoothing",
        "with Only Smooth on (plain smoothing, no deltas), the same iterations, factor / λ 0.5:",
        "",
        bc.format_table(["verts", "iters", "FoldSmooth Laplacian ms", "Corrective Smooth Simple, Only Smooth ms",
                         "FS / CS", "the modifier's settings"],
                        [[r["verts"], r["iterations"], f"{r['fs_ms']:.2f}", f"{r['cs_only_ms']:.2f}",
                          ratio(r["fs_ms"], r["cs_only_ms"]), r["cs_only_state"]] for r in plain],
                        align="rrrrrl") if plain else "(no LAPLACIAN rows)",
        "",
        "The other methods against their nearest Corrective Smooth counterpart, ms per frame:",
        "",
        bc.format_table(["verts", "method", "iters", "FoldSmooth ms", "Corrective Smooth ms", "FS / CS", "counterpart"],
                        [[r["verts"], r["method"], r["iterations"], f"{r['fs_ms']:.2f}", f"{cs_of(r):.2f}",
                          ratio(r["fs_ms"], cs_of(r)), COUNTERPART[r["method"]][0]] for r in other],
                        align="rlrrrrl") if other else "(no other methods)",
        "",
        *[f"- {m}: {COUNTERPART[m][1]}" for m in args.methods if m in COUNTERPART],
        "",
        "Not like for like: the plain methods against Corrective Smooth as users run it, in its default mode",
        "(its delta mush: it smooths the rest and the deformed mesh and adds the rest's details back, more work",
        "than plain smoothing, so these ratios flatter FoldSmooth), ms per frame:",
        "",
        bc.format_table(["verts", "method", "iters", "FoldSmooth ms", "CS default mode ms", "FS / CS default",
                         "the modifier's settings"],
                        [[r["verts"], r["method"], r["iterations"], f"{r['fs_ms']:.2f}", f"{r['cs_full_ms']:.2f}",
                          ratio(r["fs_ms"], r["cs_full_ms"]), r["cs_full_state"]]
                         for r in rows if r["like_for_like"] == "only"], align="rlrrrrl"),
        "",
        "Per iteration (slope between the two largest iteration counts) against the counterpart above, ms:",
        "",
        bc.format_table(
            ["verts", "method", "FoldSmooth", "Corrective Smooth", "FS / CS"],
            [[p["verts"], p["method"], f"{p['fs_ms']:.3f}",
              f"{p['cs_full_ms'] if LIKE_FOR_LIKE[p['method']] == 'full' else p['cs_only_ms']:.3f}",
              ratio(p["fs_ms"], p["cs_full_ms"] if LIKE_FOR_LIKE[p["method"]] == "full" else p["cs_only_ms"])]
             for res in results for p in res["per_iteration"]],
            align="rlrrr"),
        "",
        "Fixed costs, ms: topology built once per mesh (cached by the add-on), FoldSmooth's read + write + update",
        "per frame (included above), the frame evaluation without Corrective Smooth (subtracted from its times):",
        "",
        bc.format_table(
            ["verts", "read polygons", "Topology.from_polygons", "Smoother()", "FS read+write+update", "frame eval without CS"],
            [[r["verts"], f"{r['topology_ms']['read']:.1f}", f"{r['topology_ms']['topology']:.1f}",
              f"{r['topology_ms']['smoother']:.1f}", f"{r['fs_io_ms']:.2f}", f"{r['cs_baseline_ms']:.2f}"] for r in results]),
        "",
    ]
    fs_ok = all(r["fs_verified"] for r in rows)
    cs_ok = all(r["cs_recomputed"] for r in rows)
    scales = all(res["cs_scales"] for res in results)
    lines.append(f"checks: FoldSmooth output written and evaluated: {fs_ok}; Corrective Smooth output changed "
                 f"on every timed frame and differs from the unsmoothed mesh: {cs_ok}; "
                 f"its cost grows with iterations: {scales}"
                 + ("" if scales else " (a timing, so only a warning: small meshes and few rounds are noisy)"))
    return "\n".join(lines), info, fs_ok and cs_ok


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    args.load_start = bc.load_average()
    results = [run_size(n, args) for n in args.sizes]
    text, info, ok = report(results, args)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"machine": info, "repeats": args.repeats, "iterations": args.iterations, "results": results}
        args.json.write_text(json.dumps(payload, indent=1, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
