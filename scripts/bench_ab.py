"""Two checkouts of FoldSmooth against each other on the sleeve of ``tests/scenes.py``, in one process.

    .venv/bin/python scripts/bench_ab.py ROOT_A ROOT_B [--presets smooth-small-folds,smooth-big-folds] [--repeats 5] [--first 4] [--two-bodies]

The shared 2-core machine's speed drifts by several per cent over minutes, more than most changes
of the core make, so two runs of ``bench_collision.py --overlap`` cannot tell them apart. Here
each checkout's ``foldsmooth_addon`` is imported under a name of its own (its imports are
relative), and the two take turns frame by frame: per preset (collision at half an edge), each
plays the sleeve's frames in order once to record every frame's state, then each frame from
``--first`` on is run again ``--repeats`` times from the state of the frame before (playback),
with its bodies built anew each time (no answer kept from an earlier run), A and B alternately;
each frame counts the least of its runs. Printed per preset: the sums and medians over the
frames of those least ``run_layer`` times in ms (the bodies' build not counted), B / A, and
whether the two gave the same positions on every frame. ``--two-bodies``: the sheet on a ball
and a bar through it (``scenes.two_bodies_sheet``) instead of the sleeve. Two runs of the same checkout give
B / A within about 1 % of 1 here.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_common as bc  # noqa: E402

sys.path.insert(0, str(bc.ROOT / "tests"))
import scenes  # noqa: E402


def load(root: Path, name: str, links: Path) -> dict:
    """The modules the benchmark uses from checkout ``root``'s add-on, imported as package ``name``."""
    package = (root / "foldsmooth_addon").resolve()
    if not (package / "core" / "pipeline.py").is_file():
        raise SystemExit(f"{root} is not a FoldSmooth checkout (no foldsmooth_addon/core/pipeline.py)")
    (links / name).symlink_to(package, target_is_directory=True)
    return {key: importlib.import_module(f"{name}.{key}")
            for key in ("body_query", "core.collision", "core.pipeline", "core.presets")}


class Side:
    """One checkout playing one preset on the scene: its recorded states, and a frame run again."""

    def __init__(self, mods, scene, preset):
        self.mods, self.scene = mods, scene
        collision = mods["core.collision"].CollisionSettings(thickness=0.5 * scene.edge)
        self.layer = replace(mods["core.presets"].preset_layer(preset, scene.edge), collision=collision)
        mods["body_query"].clear_cache()
        self.states, self.outputs, state = [None], [], None
        for f, p in enumerate(scene.frames, start=1):
            res = self._run(f, state)
            state = res.state
            self.states.append(state)
            self.outputs.append(res.positions)

    def bodies(self, f):
        bq = self.mods["body_query"]
        return [b for n, v, t in self.scene.body_arrays[f - 1] for b in bq.bodies_from_arrays(n, v, t)]

    def _run(self, f, state, bodies=None):
        return self.mods["core.pipeline"].run_layer(self.scene.topo, self.scene.frames[f - 1], self.layer,
                                                    state=state, frame=f, bodies=bodies or self.bodies(f))

    def time_frame(self, f) -> float:
        """ms of ``run_layer`` on frame ``f`` from the recorded state of the frame before, with bodies
        built anew as in playback (the frame before's, then this frame's, which moved from them)."""
        self.mods["body_query"].clear_cache()
        self.bodies(f - 1)
        bodies = self.bodies(f)
        t0 = time.perf_counter()
        self._run(f, self.states[f - 1], bodies)
        return (time.perf_counter() - t0) * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root_a", type=Path)
    ap.add_argument("root_b", type=Path)
    ap.add_argument("--presets", default="smooth-small-folds,smooth-big-folds")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--first", type=int, default=4, help="first timed frame (it runs from the state of the one before)")
    ap.add_argument("--two-bodies", action="store_true", help="the sheet on a ball and a bar instead of the sleeve")
    args = ap.parse_args(argv)
    print(bc.command_line())
    scene, label = (scenes.two_bodies_sheet(), "two bodies, sheet") if args.two_bodies else (scenes.sleeve(), "sleeve")
    first = min(max(2, args.first), len(scene.frames))
    with tempfile.TemporaryDirectory() as links:
        sys.path.insert(0, links)
        mods = [load(args.root_a, "foldsmooth_a", Path(links)), load(args.root_b, "foldsmooth_b", Path(links))]
        print(f"\n{label} {scene.topo.n_verts} vertices, frames {first}-{len(scene.frames)} in playback, the least of "
              f"{args.repeats} runs a frame, A and B in turn; load average {bc.load_average()} at the start")
        print("| preset | A sum ms | A median ms | B sum ms | B median ms | B / A | same positions |")
        print("|---|---|---|---|---|---|---|")
        for preset in args.presets.split(","):
            sides = [Side(m, scene, preset) for m in mods]
            best = [dict(), dict()]
            for r in range(args.repeats):
                for f in range(first, len(scene.frames) + 1):
                    for i in ((0, 1) if r % 2 == 0 else (1, 0)):  # each goes first on every other round
                        ms = sides[i].time_frame(f)
                        best[i][f] = min(best[i].get(f, np.inf), ms)
            same = all(np.array_equal(a, b) for a, b in zip(sides[0].outputs, sides[1].outputs))
            sa, sb = sum(best[0].values()), sum(best[1].values())
            print(f"| {preset} | {sa:.1f} | {statistics.median(best[0].values()):.2f} | {sb:.1f} | "
                  f"{statistics.median(best[1].values()):.2f} | {sb / sa:.3f} | {same} |")
    print(f"load average {bc.load_average()} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
