"""Baking stacks to PC2 point caches: the frames in order, the cache, then Mesh Cache playback.

The Bake operator (modal, with progress and Esc) and the headless script both drive a
:class:`Bake`: one ``step()`` per frame, evaluated through ``evaluate.evaluate_frame`` exactly as
live playback does (so the bake holds what the artist saw, temporal state carried), the output's
local positions streamed to a ``pointcache.Writer`` (a temporary file until the end: a cancelled
or failed bake leaves the previous cache as it was). ``finish()`` moves the caches into place,
gives each output a Mesh Cache modifier on its file and switches live off for those stacks.
"""

from __future__ import annotations

import math
import os
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import body_query, copies, evaluate, props, runtime, settings
from .core import pointcache
from .core.penetration import measure
from .mesh_io import read_positions

MODIFIER = "FoldSmooth Bake"
#: What a difference in the stabiliser's history may still be worth when a pre-roll ends (the
#: score filter's memory a^k falls below it); see ``default_preroll``.
FORGET = 0.01
#: Frames a move step (``LayerSettings.move_step``) needs to follow: a displacement 4 edges off at
#: half an edge a frame.
MOVE_PREROLL = 8


class BakeError(Exception):
    """A bake cannot go on; the message says why (source, frame) in the artist's terms."""


def file_name(output) -> str:
    """``<output object>.pc2``, with the characters no file system takes in a name replaced."""
    if output is None:
        raise BakeError(evaluate.MISSING_OUTPUT)
    return _safe(output.name) + ".pc2"


def _safe(name: str) -> str:
    return re.sub(r'[/\\:*?"<>|\x00-\x1f]', "_", name)


def default_path(stack) -> str:
    """The stack's cache file as the user set it, else ``//foldsmooth/<.blend's name>/<output>.pc2``
    (``//`` is the .blend's folder; the file's own folder, as Blender's ``blendcache_<name>``: two
    shots in one folder with a cloth of the same name wrote one file, the second bake silently
    replacing the first's cache)."""
    if stack.bake.filepath:
        return stack.bake.filepath
    shot = os.path.splitext(os.path.basename(bpy.data.filepath))[0]
    return "//foldsmooth/" + (_safe(shot) + "/" if shot else "") + file_name(stack.output)


def weights_path(path: str) -> str:
    """The weights cache beside a positions cache: ``X.pc2`` -> ``X.weights.pc2``."""
    root, ext = os.path.splitext(path)
    return f"{root}.weights{ext or '.pc2'}"


def absolute(path: str) -> str:
    if path.startswith("//") and not bpy.data.filepath:
        raise BakeError(f"the bake path {path} is relative to the .blend, which is not saved yet: "
                        "save the file or set an absolute bake path")
    return os.path.abspath(bpy.path.abspath(path))


def frame_range(scene, stack) -> tuple[int, int]:
    b = stack.bake
    return (scene.frame_start, scene.frame_end) if b.use_scene_range else (b.frame_start, b.frame_end)


def animated(layer, prop: str) -> bool:
    """Whether a keyframe, a driver or an NLA strip may set ``prop`` of ``layer`` (its value then
    depends on the frame: the original holds the frame last evaluated)."""
    anim = layer.id_data.animation_data
    if anim is None:
        return False
    path = f"{layer.path_from_id()}.{prop}"
    if anim.drivers.find(path) is not None or len(anim.nla_tracks):
        return True
    action = anim.action
    if action is None:
        return False
    curves = getattr(action, "fcurves", None)  # Blender before 5.0; from 4.4 on, the slot's channel bag
    if curves is None:
        from bpy_extras import anim_utils
        bag = anim_utils.action_get_channelbag_for_slot(action, anim.action_slot)
        curves = bag.fcurves if bag is not None else None
    return curves is not None and curves.find(path) is not None


def may_run(layer) -> bool:
    """Whether the layer is enabled on some frame: now, or by its animation."""
    return layer.enabled or animated(layer, "enabled")


def default_preroll(sources) -> int:
    """Frames to evaluate before a chunk's first so the temporal stabiliser forgets where it began:
    the score filter's memory a^k falls below ``FORGET`` (k = ln FORGET / ln a), the previous
    weights' (temporal blend b) likewise, then the weight step s needs ceil(1 / s) frames to follow,
    and a move step ``MOVE_PREROLL`` more. The presets (a = 0.85, s = 0.25, no move step): 29 + 4 =
    33 frames. 0 when nothing is carried."""
    frames = 0
    for source in sources:
        for layer in source.foldsmooth.layers:
            if not may_run(layer):
                continue
            k = 0
            if layer.target != "ALL":
                for a in (layer.score_blend, layer.score_rise, layer.temporal_blend):
                    if a > 0:
                        k = max(k, math.ceil(math.log(FORGET) / math.log(a)))
                if 0 < layer.weight_step < 1:  # (0 is the layer's error: it does not run)
                    k += math.ceil(1 / layer.weight_step - 1e-9)
            if layer.use_move_step:
                k += MOVE_PREROLL
            frames = max(frames, k)
    return frames


def simulation_start(source) -> int | None:
    """The first frame of the source's unbaked cloth cache (None: baked, or no cloth). An unbaked
    simulation exists only once played in order from there (a saved file keeps no memory cache),
    so a bake, or a farm chunk, that starts later plays those frames first."""
    cloth = evaluate.cloth_modifier(source)
    if cloth is None or not cloth.show_viewport or cloth.point_cache.is_baked:  # (the bake reads the viewport's)
        return None
    return int(cloth.point_cache.frame_start)


def outside_cache(source, start: int, end: int) -> str:
    """What to know when frames ``start..end`` reach past the source's cloth cache ('' when they do
    not, or it has no cloth): Blender shows the cloth of the cache's last frame after it (frozen)
    and the unsimulated mesh before its first, and FoldSmooth smooths what it shows."""
    known = evaluate.cache_range(source)
    if known is None:
        return ""
    first, last = known
    parts = []
    if start < first:
        parts.append(f"frames {start}-{min(end, first - 1)} come before it (the cloth unsimulated there)")
    if end > last:
        parts.append(f"frames {max(start, last + 1)}-{end} after it (the cloth as on frame {last} there)")
    if not parts:
        return ""
    return f"'{source.name}': its cloth cache covers frames {first}-{last}: " + ", ".join(parts)


def _coverage(w_f) -> float:
    return float(np.mean(w_f)) if w_f is not None and len(w_f) else 0.0


def layer_figures(stats: dict, result) -> dict:
    """One layer's figures for the report (ms per stage, counts, penetration, fold coverage)."""
    col = stats.get("collision")
    return {
        "layer": stats["layer"],
        "ms": {k[:-3]: round(stats[k], 3) for k in ("detection_ms", "weights_ms", "smoothing_ms", "collision_ms")},
        "seeds": stats["seeds"], "smoothed": stats["smoothed"],
        "pushed": col["pushed"] if col else 0,
        "max_penetration_before": col["max_depth_before"] if col else None,
        "max_penetration_after": col["max_depth_after"] if col else None,
        "inside_after": col.get("inside_after", 0) if col else None,
        "edges_cutting": col.get("edges_cutting", 0) if col else None,
        "bodies_turned": list(col.get("bodies_turned", [])) if col else [],
        "kept_behind": col.get("kept_behind", 0) if col else 0,
        "eased": col.get("eased", 0) if col else 0,
        "holes_closed": dict(col.get("holes_closed", {})) if col else {},
        "faces_turned": dict(col.get("faces_turned", {})) if col else {},
        "fold_coverage": round(_coverage(result.w_f), 6),
    }


@dataclass
class _Job:
    source_name: str
    output_name: str
    path: str
    writer: pointcache.Writer
    weights: pointcache.Writer | None = None
    frames: list = field(default_factory=list)  # per written frame: the report's record
    surface: bool = False  # the output's own modifiers shape the cloth after a collision (after_collision)


class Bake:
    """A bake of ``sources`` over frames ``start..end`` into ``paths`` (absolute, one per source),
    stepped one frame at a time. ``preroll`` frames before ``start`` (not before the scene's first
    frame) are evaluated, not written."""

    def __init__(self, scene, sources, start: int, end: int, paths, preroll: int | None = None,
                 bake_weights: bool = False):
        if start > end:
            raise BakeError(f"inverted frame range {start}-{end}: the start must not be after the end")
        if not sources:
            raise BakeError("no stack to bake")
        if scene.render.frame_map_old != scene.render.frame_map_new:  # (Mesh Cache reads the remapped time)
            raise BakeError(f"Time Stretching is on ({scene.render.frame_map_old} to {scene.render.frame_map_new}): "
                            "a baked cache would replay at the stretched speed, off the live result; turn it "
                            "off (Output > Frame Range) to bake, or render live")
        self.scene = scene
        self.start, self.end = int(start), int(end)
        self.preroll = default_preroll(sources) if preroll is None else int(preroll)
        first = max(self.start - self.preroll, min(scene.frame_start, self.start))
        #: Sources whose cloth must be simulated from its cache's first frame: (name, that frame).
        self.simulated = [(s.name, f) for s, f in ((s, simulation_start(s)) for s in sources)
                          if f is not None and f < first]
        first = min([first] + [f for _, f in self.simulated])
        self.frames = list(range(first, self.end + 1))
        self.prerolled = self.start - first  # frames evaluated before the first written one
        self.index = 0
        self.jobs: list[_Job] = []
        self._live = {}
        for source in sources:
            self._check(source)
            self._check_cache(source)
        try:
            for source, path in zip(sources, paths):
                stack = source.foldsmooth
                n = len(stack.output.data.vertices)
                folder = os.path.dirname(path)
                try:
                    os.makedirs(folder, exist_ok=True)
                except OSError as exc:
                    raise BakeError(f"cannot create the bake folder {folder}: {exc.strerror or exc}") from None
                try:
                    writer = pointcache.Writer(path, n, start=self.start)
                    job = _Job(source.name, stack.output.name, path, writer, surface=bool(after_collision(source)))
                    self.jobs.append(job)
                    if bake_weights:
                        job.weights = pointcache.Writer(weights_path(path), n, start=self.start)
                except OSError as exc:
                    raise BakeError(f"cannot write {path}: {exc.strerror or exc}") from None
        except BaseException:
            self.abort()
            raise
        for source in sources:  # the bake evaluates them itself: the handler must not as well
            stack = source.foldsmooth
            self._live[source.name] = stack.live
            stack.live = False  # (its update forgets the runtime state: the bake starts afresh)
            runtime.forget(stack.uid)
        # nor does it take over the bodies (and their trees) the frames before it left: a body's
        # query switches to a tree of its triangles after enough queries, whose float32 answers
        # can differ in the last bit, so a bake depends on nothing evaluated before it
        body_query.clear_cache()

    @staticmethod
    def _check(source):
        stack = source.foldsmooth
        if not stack.uid:
            raise BakeError(f"'{source.name}' has no FoldSmooth stack")
        if evaluate.check_source(source):  # linked, or no longer a mesh with faces
            raise BakeError(evaluate.check_source(source))
        first = copies.original_of(source)
        if first is not None:
            raise BakeError(copies.message(source, first))
        if stack.output is None:
            raise BakeError(f"'{source.name}': the stack has no output object")
        if not any(map(may_run, stack.layers)):
            raise BakeError(f"'{source.name}': the stack has no enabled layer")

    def _check_cache(self, source):
        """The cloth's disk cache holds every frame to bake (a partly deleted one baked a frozen
        cloth with no word)."""
        gone = evaluate.missing_disk_frames(source, self.frames[0], self.end)
        if gone:
            raise BakeError(f"the cloth cache of '{source.name}' is baked to disk but has no file for "
                            f"frame{'s' if len(gone) > 1 else ''} {evaluate.frames_text(gone)}, so Blender shows an "
                            "earlier frame of the cloth there "
                            "(frozen): bake the cloth again")

    @property
    def total(self) -> int:
        return len(self.frames)

    @property
    def done(self) -> bool:
        return self.index >= len(self.frames)

    @property
    def frame(self) -> int:
        return self.frames[min(self.index, len(self.frames) - 1)]

    def step(self) -> dict:
        """Evaluate the next frame of every stack; written frames go to the caches. Returns the
        frame's record: frame, written, ms, and per stack its layers' figures."""
        frame = self.frames[self.index]
        t0 = time.perf_counter()
        self.scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        written = frame >= self.start
        record = {"frame": frame, "written": written, "stacks": []}
        for job in self.jobs:
            source = bpy.data.objects.get((job.source_name, None))
            if source is None:
                raise BakeError(f"'{job.source_name}' was deleted during the bake")
            t = time.perf_counter()
            try:
                result = evaluate.evaluate_frame(self.scene, depsgraph, source, frame)
            except evaluate.StackError as exc:
                raise BakeError(f"'{source.name}' frame {frame}: {exc}") from None
            if result is None:
                raise BakeError(f"'{source.name}' frame {frame}: no layer could run "
                                f"({'; '.join(l.error for l in source.foldsmooth.layers if l.error)})")
            skipped = [f"'{l.name}': {l.error}" for l in source.foldsmooth.layers if l.enabled and l.error]
            if skipped:  # the panel skips such a layer and shows why; a bake would hold a stack never asked for
                raise BakeError(f"'{source.name}' frame {frame}: layer {'; layer '.join(skipped)} (the layer was "
                                "skipped: fix it or switch it off); nothing was written")
            output = source.foldsmooth.output
            positions = read_positions(output.data)  # what evaluate_frame wrote: the live result
            figures = [layer_figures(res.stats, res) for res in result.layers if res is not None]
            stack_record = {"source": source.name, "ms": round((time.perf_counter() - t) * 1e3, 3),
                            "io_ms": {k: round(v, 3) for k, v in runtime.status(source.foldsmooth.uid).io_ms.items()},
                            "layers": figures}
            if job.surface:
                stack_record["after_modifiers"] = surface_inside(depsgraph, source)
            if written:
                job.writer.add(positions)
                if job.weights is not None:
                    job.weights.add(_weights(result, len(positions)))
                job.frames.append(stack_record)
            record["stacks"].append(stack_record)
        record["ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        self.index += 1
        return record

    def finish(self) -> None:
        """Move the caches into place, play them back with Mesh Cache, leave live off."""
        try:
            for job in self.jobs:
                job.writer.close()
                if job.weights is not None:
                    job.weights.close()
        except BaseException:
            self.abort()
            raise
        for job in self.jobs:
            use_cache(bpy.data.objects[(job.source_name, None)].foldsmooth.output, job.path, self.start)
        self._live.clear()  # live stays off: the outputs play their caches

    def abort(self) -> None:
        """Drop every temporary cache (previous caches stay) and give the stacks live back."""
        for job in self.jobs:
            job.writer.abort()
            if job.weights is not None:
                job.weights.abort()
        for name, live in self._live.items():
            source = bpy.data.objects.get((name, None))
            if source is not None:
                source.foldsmooth.live = live
        self._live.clear()


def _weights(result, n: int) -> np.ndarray:
    """x = fold weight w_f, y = smoothing weight w_s, z = collision weight (over the layers: the
    largest of each, as the collision group)."""
    out = np.zeros((n, 3), np.float32)
    for res in result.layers:
        if res is None:
            continue
        np.maximum(out[:, 0], res.w_f, out=out[:, 0])
        np.maximum(out[:, 1], res.w_s, out=out[:, 1])
        if res.w_c is not None:
            np.maximum(out[:, 2], res.w_c, out=out[:, 2])
    return out


def use_cache(output, path: str, start: int) -> None:
    """Give ``output`` (or update) the Mesh Cache modifier that plays ``path`` from ``start``:
    scene frame F reads sample F - start; relative to the .blend when it is saved."""
    mod = output.modifiers.get(MODIFIER)
    if mod is None or mod.type != "MESH_CACHE":
        mod = output.modifiers.new(MODIFIER, "MESH_CACHE")
    if output.modifiers[0] != mod:
        move_first(output, mod)
    mod.cache_format = "PC2"
    mod.filepath = bpy.path.relpath(path) if bpy.data.filepath else path
    mod.play_mode = "SCENE"
    mod.time_mode = "FRAME"
    mod.frame_start = start
    mod.frame_scale = 1.0


def move_first(output, mod) -> None:
    """``mod`` first in ``output``'s stack, under the modifiers moved there from the source (a
    Subdivision Surface): after them the bake's Mesh Cache gets more vertices than its cache
    holds, and Blender then plays nothing (it says "Vertex count mismatch" in its console only)."""
    if hasattr(output.modifiers, "move"):  # Blender 4.0 and newer
        output.modifiers.move(list(output.modifiers).index(mod), 0)
    else:
        with bpy.context.temp_override(object=output, active_object=output):
            bpy.ops.object.modifier_move_to_index(modifier=mod.name, index=0)
    if output.modifiers[0] != mod:
        raise BakeError(f"could not put '{mod.name}' first on {output.name!r}, under its other modifiers: "
                        f"move it to the top of its stack")


def free(source) -> bool:
    """Remove the bake's Mesh Cache modifier and turn live back on (the file stays on disk)."""
    stack = source.foldsmooth
    output = stack.output
    mod = output.modifiers.get(MODIFIER) if output is not None else None
    if mod is not None:
        output.modifiers.remove(mod)
    stack.live = True
    return mod is not None


def is_baked(stack) -> bool:
    return stack.output is not None and stack.output.modifiers.get(MODIFIER) is not None


def after_collision(source) -> str:
    """What to know when the output's own modifiers (Move Modifiers to Output's) shape the cloth
    after the collision ('' when none does, or no layer collides): the guarantee is for the cloth
    before them, and a Subdivision Surface rounds cloth over a body's edge into it (a tablecloth
    on a round table dipped into it at the rim, none of the cloth before it inside)."""
    stack = source.foldsmooth
    output = stack.output
    if output is None or not (stack.body or stack.body_collection) or not any(
            layer.enabled and layer.use_collision for layer in stack.layers):
        return ""
    after = [m.name for m in output.modifiers if m.name != MODIFIER and (m.show_viewport or m.show_render)]
    if not after:
        return ""
    one = len(after) == 1
    return (f"'{output.name}' applies {', '.join(after)} after FoldSmooth: the collision holds for the cloth "
            f"before {'it' if one else 'them'}, and the surface {'it makes' if one else 'they make'} can dip into "
            "the body where the cloth wraps an edge (raise the thickness there)")


#: Modifier properties that name a vertex group (Displace's, Smooth's, Solidify's shell and rim...).
GROUP_PROPERTIES = ("vertex_group", "vertex_group_a", "vertex_group_b", "shell_vertex_group", "rim_vertex_group")


def groups_read_after(source) -> str:
    """What to know when the output's own modifiers read the vertex groups FoldSmooth writes (''
    when none does): a bake keeps positions per frame, not those groups, so played back they read
    the last baked frame's weights on every frame (a Displace masked by a Fold group played 12 mm
    off the live result)."""
    output = source.foldsmooth.output
    if output is None:
        return ""
    written = props.written_groups(source.foldsmooth)
    reading = [m.name for m in output.modifiers if m.name != MODIFIER and (m.show_viewport or m.show_render)
               and any(getattr(m, a, "") in written for a in GROUP_PROPERTIES)]
    if not reading:
        return ""
    return (f"{', '.join(reading)} on '{output.name}' {'reads' if len(reading) == 1 else 'read'} FoldSmooth's vertex "
            "groups, which a bake does not keep per frame: played back from the bake, they read the last baked "
            "frame's weights (mask with a group of your own, or render live)")


def surface_inside(depsgraph, source) -> dict:
    """The surface the output's own modifiers make of this frame's cloth (``after_collision``),
    classified against the stack's closed bodies: its vertices, how many are inside one, the
    deepest, as a render evaluates them (``_as_rendered``). The collision holds for the cloth before
    those modifiers; this says what the render gets (cloth met from behind an open body cannot be
    told apart there: open bodies are left out)."""
    stack = source.foldsmooth
    output = stack.output
    with _as_rendered(output):
        depsgraph.update()  # the output evaluated again, on the positions just written
        evaluated = output.evaluated_get(depsgraph)
        p = read_positions(evaluated.data).astype(np.float64)
        m = np.asarray(evaluated.matrix_world, dtype=np.float64)
    p = p @ m[:3, :3].T + m[:3, 3]
    bodies = [b for b in evaluate.stack_bodies(stack, source, output, depsgraph) if b.closed]
    found = measure(p, bodies)
    return {"vertices": len(p), "inside": found.inside, "max_depth": found.max_depth}


@contextmanager
def _as_rendered(output):
    """The output's own modifiers as a render evaluates them, for the time of the block: those
    on in renders on in the viewport and off otherwise, a Subdivision Surface's or Multires'
    viewport levels its render levels (a bake evaluates the viewport's, one level fewer by
    default), and an earlier bake's Mesh Cache off (it would replace the cloth just written);
    restored after."""
    kept = []
    for mod in output.modifiers:
        if mod.name == MODIFIER:
            kept.append((mod, mod.show_viewport, None))
            mod.show_viewport = False
            continue
        levels = mod.levels if mod.type in ("SUBSURF", "MULTIRES") else None
        kept.append((mod, mod.show_viewport, levels))
        mod.show_viewport = mod.show_render
        if levels is not None:
            mod.levels = mod.render_levels
    try:
        yield
    finally:
        for mod, shown, levels in kept:
            mod.show_viewport = shown
            if levels is not None:
                mod.levels = levels


def missing_cache_message(source) -> str:
    """What to tell about a baked stack whose cache file is missing, cut short or of other vertices
    ('' when it plays, or the stack is not baked): the output then shows its mesh as last written
    on the frames the file lacks, and Blender says so only in its console (a .blend moved or copied
    without its cache; a copy cut short played frames 13-23 wrong, up to 0.6 m)."""
    stack = source.foldsmooth
    output = stack.output
    mod = output.modifiers.get(MODIFIER) if output is not None else None
    if mod is None or mod.type != "MESH_CACHE":
        return ""
    path = os.path.normpath(bpy.path.abspath(mod.filepath, library=output.library))
    plays = f"the bake of '{source.name}' plays {path}, which"
    if not os.path.isfile(path):
        return f"{plays} is missing, so its output '{output.name}' shows no bake: put the file back or bake again"
    try:
        header = pointcache.read_header(path)
    except (OSError, ValueError):
        return (f"{plays} is cut short or damaged, so its output '{output.name}' shows no bake on the frames it "
                "lacks: bake again")
    if header.points != len(output.data.vertices):
        return (f"{plays} holds {header.points} vertices, its output '{output.name}' {len(output.data.vertices)}, "
                "so it shows no bake: bake again")
    return ""


def bake_stacks(scene, sources, start: int, end: int, paths, progress=None, preroll: int | None = None,
                bake_weights: bool = False) -> Bake:
    """Bake every frame at once (no interface: scripts, the operator's EXEC). ``progress(bake,
    record)`` after each frame. Restores the scene's frame; aborts cleanly on any exception."""
    current = scene.frame_current
    bake = Bake(scene, sources, start, end, paths, preroll, bake_weights)
    try:
        while not bake.done:
            record = bake.step()
            if progress is not None:
                progress(bake, record)
        bake.finish()
    except BaseException:
        bake.abort()
        raise
    finally:
        scene.frame_set(current)
    return bake


#: Metres per unit of the scene's Length unit (Scene > Units > Length; Adaptive: metres).
LENGTH_UNITS = {"KILOMETERS": 1e3, "METERS": 1.0, "CENTIMETERS": 1e-2, "MILLIMETERS": 1e-3, "MICROMETERS": 1e-6,
                "MILES": 1609.344, "FEET": 0.3048, "INCHES": 0.0254, "THOU": 2.54e-5}


_LENGTH_WITH_UNIT = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*[A-Za-zµ]+$")


def _with_unit(scene, text: str) -> float | None:
    """A length typed as a number and its unit (``12cm``, ``0.5 m``, ``3 ft``), in Blender units, as
    the panel reads it (None: not that form, or a unit Blender does not know). Only that form is
    handed to Blender's parser, which evaluates whatever it is given as a Python expression."""
    form = _LENGTH_WITH_UNIT.match(text)
    if form is None or not math.isfinite(float(form.group(1))):
        return None
    try:
        metres = bpy.utils.units.to_value(scene.unit_settings.system, "LENGTH", text)
    except ValueError:
        return None
    return metres / scene.unit_settings.scale_length


def set_layer_value(scene, layer, name: str, text: str) -> None:
    """Set one layer property from text as ``--set`` takes it: lengths in scene units (the
    scene's Length unit and Unit Scale, as the panel reads a number) or with their unit (12cm),
    angles in degrees (the scene's rotation unit), enums by identifier, booleans true/false/1/0.
    A value outside the property's hard limits raises (Blender would clamp it silently)."""
    if name not in settings.NAMES:
        raise ValueError(f"unknown setting {name!r}; valid names: {', '.join(settings.NAMES)}")
    prop = layer.bl_rna.properties[name]
    text = text.strip()
    if prop.type == "BOOLEAN":
        value = {"true": True, "1": True, "yes": True, "on": True,
                 "false": False, "0": False, "no": False, "off": False}.get(text.lower())
        if value is None:
            raise ValueError(f"{name}: {text!r} is not a boolean (true/false/1/0)")
    elif prop.type == "ENUM":
        items = [item.identifier for item in prop.enum_items]
        if text not in items:
            raise ValueError(f"{name}: {text!r} is not one of {', '.join(items)}")
        value = text
    elif prop.type == "STRING":
        if name == "name" and len(text.encode()) > props.NAME_BYTES:
            raise ValueError(f"name: {text!r} is longer than {props.NAME_BYTES} bytes (a layer's vertex groups are named "
                             "after it)")
        value = text
    else:
        length = prop.type == "FLOAT" and prop.unit == "LENGTH" and scene.unit_settings.system != "NONE"
        try:
            number = int(text) if prop.type == "INT" else float(text)
        except ValueError:
            number = _with_unit(scene, text) if length else None
            if number is None:
                raise ValueError(f"{name}: {text!r} is not {'a whole number' if prop.type == 'INT' else 'a number'}"
                                 + (" or a length with a unit (12cm, 0.5 m)" if length else "")) from None
            length = False  # in Blender units already
        if not math.isfinite(number):
            raise ValueError(f"{name}: {text!r} is not a finite number")
        scale = 1.0  # shown value per stored value
        if prop.type == "FLOAT" and prop.subtype == "ANGLE" and scene.unit_settings.system_rotation == "DEGREES":
            scale = math.degrees(1.0)
        elif length:  # as the panel reads a number typed without a unit: in the scene's Length unit
            units = scene.unit_settings
            scale = units.scale_length / LENGTH_UNITS.get(units.length_unit, 1.0)
        if scale != 1.0:
            number = number / scale
        low, high = prop.hard_min, prop.hard_max
        if not low <= number <= high:
            raise ValueError(f"{name}: {text} is out of range ({low * scale:g} to {high * scale:g})")
        value = number
    setattr(layer, name, value)
