"""One frame of one stack: read the evaluated source, run the core's stack, write the output.

The frame handler, the operators (recompute, recompute from start, freeze) and the bake all call
:func:`evaluate_frame`, so what the artist sees live is what a bake writes. Problems with the
stack as a whole (no output, a topology change, NaN in the cloth, an unusable body) raise
:class:`StackError` before anything is written; a layer whose settings the core rejects, or
whose mask group is missing, is skipped like a modifier in error and shows its message.
"""

from __future__ import annotations

import os
import re
import time

import bpy
import numpy as np

from . import body_query, copies, runtime, settings
from .core.geometry import affine_inverse
from .core.pipeline import check_layer, run_stack, stack_edge_length
from .core.topology import topology_for
from .mesh_io import loose_edge_vertices, read_polygons, read_positions, read_vertex_group, seam_vertices, \
    write_point_attribute, write_positions, write_vertex_group
from .props import COLLISION_GROUP, NAME_BYTES, attribute_name, group_names, written_groups


class StackError(Exception):
    """A stack cannot run on this frame; the message says why, in the artist's terms."""


def source_of(obj):
    """The source object whose stack ``obj`` belongs to (itself, or the source of an output)."""
    if obj is None:
        return None
    if obj.foldsmooth.uid:
        return obj
    for other in bpy.data.objects:
        if other.foldsmooth.uid and other.foldsmooth.output == obj:
            return other
    return None


def check_source(obj) -> str:
    """Why ``obj`` cannot carry a stack ('' when it can)."""
    if obj is None:
        return "select the simulated cloth object"
    if obj.type != "MESH":
        return f"'{obj.name}' is a {obj.type.lower()}, not a mesh: FoldSmooth works on mesh cloth"
    if obj.library is not None:
        return f"'{obj.name}' is linked from {obj.library.filepath}: make it local or a library override first"
    if len(obj.data.polygons) == 0:
        return f"'{obj.name}' has no faces: FoldSmooth needs a surface (cloth with faces)"
    return ""


def cloth_modifier(source):
    """The source's (first) Cloth modifier, or None: its pin group, cache and collision collection."""
    return next((m for m in source.modifiers if m.type == "CLOTH"), None)


def cache_range(source) -> tuple[int, int] | None:
    """The frames of the source's (shown) cloth cache, or None without one: Blender shows the cloth
    frozen after it and unsimulated before it, and FoldSmooth smooths what it shows."""
    cloth = cloth_modifier(source)
    if cloth is None or not cloth.show_viewport:
        return None
    return int(cloth.point_cache.frame_start), int(cloth.point_cache.frame_end)


def _past_cache(source, frame: int) -> str:
    """The frame's note where it lies outside the source's cloth cache ('' inside it; the panel
    said only that playback jumped there)."""
    known = cache_range(source)
    if known is None:
        return ""
    first, last = known
    if frame > last:
        return f"frame {frame} is after the cloth cache ({first}-{last}): the cloth as on frame {last}"
    if frame < first:
        return f"frame {frame} is before the cloth cache ({first}-{last}): the cloth unsimulated"
    return ""


def modifiers_after_cloth(source) -> list:
    """The enabled modifiers after the source's Cloth modifier: FoldSmooth reads the cloth after
    every modifier, so these shape what it smooths (and may change the vertex count)."""
    cloth = cloth_modifier(source)
    if cloth is None:
        return []
    mods = list(source.modifiers)
    return [m for m in mods[mods.index(cloth) + 1:] if m.show_viewport or m.show_render]


def unbaked_cache(source) -> str:
    """Why editing the stack re-simulates the cloth ('' when it does not). Blender resets an
    unbaked cloth cache on every edit of its object, of any property (its own modifiers' too),
    and the stack's settings live on the cloth object: with the cache baked, nothing is lost."""
    cloth = cloth_modifier(source)
    if cloth is None or cloth.point_cache.is_baked:
        return ""
    return (f"Cloth cache not baked: every edit of '{source.name}' (these settings too) "
            "re-simulates it, so bake the cloth first")


def _disk_cache(source):
    """(point cache, the frames its folder holds files for, the folder) of a cloth cache baked to
    disk, else None (not baked, in memory, or an unsaved file's, in Blender's temporary folder)."""
    cloth = cloth_modifier(source)
    cache = cloth.point_cache if cloth is not None else None
    if cache is None or not (cache.is_baked and cache.use_disk_cache):
        return None
    if cache.use_external:
        folder, prefix = bpy.path.abspath(cache.filepath), cache.name
    elif bpy.data.filepath:  # //blendcache_<file name without .blend>/, files named by the object
        name = bpy.path.basename(bpy.data.filepath)
        folder = os.path.join(os.path.dirname(bpy.data.filepath), "blendcache_" + (name[:-6] if len(name) > 6 else name))
        prefix = cache.name or "".join(f"{b:02X}" for b in source.name.encode())  # (UTF-8 bytes: "Tüch" 54C3BC6368)
    else:
        return None
    tail = "" if cache.use_external and cache.index < 0 else f"_{max(cache.index, 0):02d}"
    return cache, _cache_frames(folder, prefix, tail), folder


def missing_disk_cache(source) -> str:
    """The folder where the cloth's cache is baked to disk but holds none of its files ('' when
    they are there, or the cache is not on disk): Blender then evaluates the unsimulated mesh
    without a word (a .blend moved or copied without its ``blendcache_`` folder, say)."""
    disk = _disk_cache(source)
    return "" if disk is None or disk[1] else os.path.normpath(disk[2])


def missing_cache_file(source, render: bool = False) -> str:
    """Why the source's own cache file does not play ('' when it does): an enabled Mesh Sequence
    Cache (an Alembic or USD from Houdini or Marvelous Designer) or Mesh Cache (PC2, MDD) modifier
    whose file is not there. Blender then shows the mesh unmoved with only a console warning, and
    a bake wrote a still cloth for a shot (a tester's farm case)."""
    for mod in source.modifiers:
        if not (mod.show_render if render else mod.show_viewport):
            continue
        if mod.type == "MESH_SEQUENCE_CACHE":
            cache = mod.cache_file
            if cache is None:
                return f"the {mod.name} modifier of '{source.name}' has no cache file"
            path = bpy.path.abspath(cache.filepath, library=cache.library)
            if not cache.is_sequence and not os.path.isfile(path):  # (a sequence's frames are files of their own)
                return f"the {mod.name} modifier of '{source.name}' reads {os.path.normpath(path)}, which is not there"
        elif mod.type == "MESH_CACHE":
            if not mod.filepath:
                return f"the {mod.name} modifier of '{source.name}' reads no file"
            path = bpy.path.abspath(mod.filepath, library=source.library)
            if not os.path.isfile(path):
                return f"the {mod.name} modifier of '{source.name}' reads {os.path.normpath(path)}, which is not there"
    return ""


def missing_disk_frames(source, start: int, end: int) -> list:
    """The frames from ``start`` to ``end`` the cloth's cache baked to disk has no file for (some
    deleted, a copy cut short): Blender shows its last frame before them there, the cloth frozen,
    without a word. Only frames from its first file on (none at all: ``missing_disk_cache``), and
    not frame 0: Blender writes no file for frame 0 (a cache from frame -5 has -5 to -1, then 1 on)."""
    disk = _disk_cache(source)
    if disk is None or not disk[1]:
        return []
    cache, present, _ = disk
    step = max(int(getattr(cache, "frame_step", 1)), 1)
    first = min(present)
    return [f for f in range(max(start, first), min(end, cache.frame_end) + 1)
            if (f - first) % step == 0 and f != 0 and f not in present]


_listed: dict = {}  # (folder, prefix, tail) -> (the folder's mtime, the frames it has files for)


def _cache_frames(folder: str, prefix: str, tail: str) -> set:
    """The frames a disk cache's folder holds files for (``prefix`` empty: any object's), listed
    again only when the folder changed (playback asks on every frame; a folder holds every
    object's files)."""
    try:
        stamp = os.stat(folder).st_mtime_ns
    except OSError:
        return set()
    key = (folder, prefix, tail)
    kept = _listed.get(key)
    if kept is None or kept[0] != stamp:
        files = re.compile((re.escape(prefix) if prefix else ".*?") + r"_(-?\d+)" + re.escape(tail) + r"\.bphys$")
        try:
            frames = {int(m[1]) for m in map(files.match, os.listdir(folder)) if m}
        except OSError:
            frames = set()
        if len(_listed) > 64:
            _listed.clear()
        kept = _listed[key] = (stamp, frames)
    return kept[1]


def frames_text(frames) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"``."""
    runs, out = [], []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    for a, b in runs:
        out.append(str(a) if a == b else f"{a}-{b}")
    return ", ".join(out)


def _world(p: np.ndarray, matrix) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float32)
    if np.array_equal(m, np.eye(4, dtype=np.float32)):  # an object at the origin: the positions as read
        return p
    return p @ m[:3, :3].T + m[:3, 3]


def _local(p: np.ndarray, matrix) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if np.array_equal(m, np.eye(4)):  # no float64 round trip of every position for the identity
        return np.ascontiguousarray(p, dtype=np.float32)
    m = affine_inverse(m)
    return (p.astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)


MISSING_OUTPUT = ("the output object is missing: New Output (beside the panel's Output field) makes one, the "
                  "layers kept, or pick one there (a mesh with the cloth's vertices)")


def own_mesh(output) -> None:
    """An output whose mesh is linked from a library takes no writes (Blender drops them without a
    word): a library override of the output gets a local copy of it, saved in this file (the
    library's stays as it is); a linked output itself cannot be written."""
    if output.library is not None:
        raise StackError(f"the output '{output.name}' is linked from {output.library.filepath}, so it cannot be "
                         "written: make a library override of it (with the cloth); nothing was written")
    if output.data.library is not None:
        output.data = output.data.copy()


def _enabled_in(obj, layer_collection) -> bool:
    """Whether a viewport's depsgraph places ``obj``: not disabled in viewports (the monitor icon),
    in a collection of the view layer neither disabled nor excluded (hidden with the eye, it is)."""
    if obj.hide_viewport or layer_collection.exclude or layer_collection.collection.hide_viewport:
        return False
    return layer_collection.collection.objects.get(obj.name) == obj or any(
        _enabled_in(obj, child) for child in layer_collection.children)


def _placement(output, depsgraph):
    """The output's world matrix on the frame ``depsgraph`` shows: a render's own evaluation (the
    original's is the window's, of another frame: an output parented to an animated empty
    rendered 2.4 m off), else the original's (which the viewport's evaluation updates)."""
    if depsgraph.mode == "RENDER":
        evaluated = output.evaluated_get(depsgraph)
        if evaluated.is_evaluated:
            return evaluated.matrix_world.copy()
    return output.matrix_world


def _reading_depsgraph(depsgraph, objects):
    """The depsgraph to read the cloth and bodies from. A render depsgraph evaluates only what
    renders: a source or body hidden from renders (as artists do, to render the output instead, or
    a collision proxy) is not evaluated there (a body it holds without its modifiers), so the view
    layer's depsgraph, evaluated for this frame, stands in."""
    if depsgraph.mode != "RENDER":
        return depsgraph
    missing = [obj for obj in objects if obj is not None and body_query.unevaluated(obj, depsgraph)]
    if not missing:
        return depsgraph
    view = bpy.context.evaluated_depsgraph_get()
    if view.scene != depsgraph.scene:  # the window shows another scene: its objects, another frame
        raise StackError(f"'{missing[0].name}' is disabled in renders and this render of scene '{depsgraph.scene.name}' "
                         f"is not the window's scene ('{view.scene.name}'), so Blender evaluates it nowhere: bake the "
                         "stack (a baked output renders without it), or render from a window showing that scene")
    return view


def _topology(rt, mesh):
    key = (len(mesh.vertices), len(mesh.polygons), len(mesh.loops))
    if rt.topo is None or rt.topo_key != key:
        rt.topo = topology_for(*read_polygons(mesh))
        rt.topo_key = key
        rt.rest = None
    return rt.topo


def _rest(rt, stack, source, n: int):
    """The rest shape in world space (the source's mesh data, or the shape key its cloth takes its
    rest from, Cloth > Shape > Rest Shape Key; or the rest object's). None when the source's mesh
    is not what its cloth simulates (modifiers before the cloth change the vertex count): layers
    that need a rest shape then say so, the others run without one."""
    obj = source if stack.rest_source == "MESH" else stack.rest_object
    if obj is None:
        raise StackError("Rest is 'Object' but no rest object is chosen")
    if obj == source and len(obj.data.vertices) != n:
        return None
    cloth = cloth_modifier(source) if obj == source else None
    shape = cloth.settings.rest_shape_key if cloth is not None else None  # the cloth's rest (Cloth > Shape)
    key = (obj.name, len(obj.data.vertices), tuple(map(tuple, obj.matrix_world)), shape.name if shape else "")
    if rt.rest is None or rt.rest_key != key:
        if len(obj.data.vertices) != n:
            raise StackError(f"the rest object '{obj.name}' has {len(obj.data.vertices)} vertices, the cloth has {n}")
        if shape is not None:
            p = np.empty((n, 3), np.float32)
            shape.data.foreach_get("co", p.ravel())
        else:
            p = read_positions(obj.data)
        rt.rest = _world(p, obj.matrix_world)
        rt.rest_key = key
    return rt.rest


def layer_mask(rt, layer, source, output, n: int, written=()):
    """A layer's painted mask (None: none chosen), cached until the group's weights change
    (see ``handlers``: a finished paint stroke forgets the cache) or it goes: a group renamed or
    deleted is the layer's error on the next frame (its cached weights went on smoothing, until
    the file was opened again). ``written``: the groups the stack writes every frame, which no
    mask reads (read once, a layer's Fold group as another's mask held its first frame's)."""
    if not layer.mask_group:
        return None
    obj = source if layer.mask_on_source else output
    key = (obj.name, layer.mask_group)
    if layer.mask_group in written and obj == output:
        rt.masks.pop(key, None)
        raise ValueError(f"mask group '{layer.mask_group}' is written by FoldSmooth on every frame: mask with a "
                         "group of your own (Paint Mask makes one)")
    if obj.vertex_groups.get(layer.mask_group) is None:
        rt.masks.pop(key, None)
        raise ValueError(f"mask group '{layer.mask_group}' is not on '{obj.name}'")
    cached = rt.masks.get(key)
    if cached is None:
        weights = read_vertex_group(obj, layer.mask_group)
        if weights is None:
            raise ValueError(f"mask group '{layer.mask_group}' is not on '{obj.name}'")
        if weights.shape[0] != n:
            raise ValueError(f"mask group '{layer.mask_group}' is on '{obj.name}', which has another vertex count")
        cached = rt.masks[key] = weights
    return cached


def pin_weights(rt, stack, source, mesh, topo):
    """Weights of the vertices that keep the simulation's positions, None for none: the cloth's pin
    group (its Cloth modifier's; the stack's Pin Group for cloth played from a file, an Alembic
    from Houdini say, which has no Cloth modifier: its pinned rows drifted 0.65 edges; on the
    source, or on the mesh it simulates, ``mesh``, where modifiers before the cloth make another
    one) with Keep Pins on, the ends of its sewing
    edges (edges without faces, which sewing springs pull together: smoothing the two panels
    apart would open the seam), and the two sides of an unwelded seam (``seam_vertices``)."""
    cloth = cloth_modifier(source)
    n = len(mesh.vertices)
    group = "" if not stack.keep_pins else stack.pin_group if cloth is None else cloth.settings.vertex_group_mass
    sewing = cloth is not None and cloth.settings.use_sewing_springs
    key = (source.name, group, n, sewing)
    if key not in rt.pins:
        w = read_vertex_group(source, group, None if len(source.data.vertices) == n else mesh) if group else None
        if w is None and group and cloth is None:
            raise StackError(f"the Pin Group '{group}' is not on '{source.name}': pick one of its vertex groups (or none)")
        rest = source.data if len(source.data.vertices) == n else mesh
        held = [seam_vertices(read_positions(rest), topo)]
        if sewing:
            held.append(loose_edge_vertices(mesh, topo))
        for idx in held:
            if idx.size:
                w = np.zeros(n, np.float32) if w is None else w.copy()
                w[idx] = 1.0
        rt.pins[key] = w
    return rt.pins[key]


def stack_bodies(stack, source, output, depsgraph):
    """The stack's collision bodies on this frame (``body_query.bodies_from``; [] when none is picked)."""
    picked = [o for o in (stack.body, stack.body_collection) if o is not None]
    for o in picked:
        if o == source:
            raise StackError(f"the body '{o.name}' is the cloth itself: pick the character or collider")
        if o == output:
            raise StackError(f"the body '{o.name}' is the stack's output: pick the character or collider")
    if depsgraph.mode != "RENDER":  # a body renamed since it was picked: deleted, it is named as it was last
        for now, key in ((stack.body, "body_picked"), (stack.body_collection, "body_collection_picked")):
            if now is not None and getattr(stack, key) != now.name:
                setattr(stack, key, now.name)
    for now, name, data, what in ((stack.body, stack.body_picked, bpy.data.objects, "body"),
                                  (stack.body_collection, stack.body_collection_picked, bpy.data.collections,
                                   "body collection")):
        if now is None and name and name not in data:
            raise StackError(f"the {what} '{name}' was deleted: pick another or turn the layers' collision off")
    if not picked:
        return []
    scene = depsgraph.scene
    for o in picked:  # (appending the cloth alone brings its body into the file, not the scene)
        if isinstance(o, bpy.types.Object) and o.name not in scene.objects:
            raise StackError(f"the body '{o.name}' is not in scene '{scene.name}': link it into the scene (Blender "
                             "evaluates only what the scene holds), or pick another body")
    try:
        bodies = body_query.bodies_from(picked, depsgraph, exclude=(source, output), close_holes=stack.close_holes)
    except body_query.NotEvaluated as exc:
        raise StackError(f"the body '{exc}' is disabled in viewports (the monitor icon) or its collection is "
                         "excluded, so Blender does not evaluate its modifiers, armature or animation: hide it with "
                         "the eye instead") from None
    if not bodies:
        empty = [c for c in picked if isinstance(c, bpy.types.Collection)
                 and not any(o not in (source, output) for o in c.all_objects)]
        if empty:
            raise StackError(f"the body collection '{empty[0].name}' is empty (or holds only the cloth): put the "
                             "character or collider in it, or pick another")
        names = " / ".join(f"'{o.name}'" for o in picked)
        raise StackError(f"the body {names} has no faces: collision needs a surface (Geometry Nodes instances "
                         "count once realized: a Realize Instances node)")
    return bodies


def _layer_inputs(rt, layers, source, output, n, edge_length, size):
    """(layer properties, core settings, masks, states) of the layers that can run this frame
    (``edge_length`` and ``size``: the cloth's, as ``check_layer`` takes them: a fold size the
    cloth cannot hold is the layer's error)."""
    rows = []
    written = written_groups(source.foldsmooth)
    for layer in layers:
        if not layer.uid:
            raise StackError(f"layer '{layer.name}' has no ID (add layers with the operators)")
        if len(layer.name.encode()) > NAME_BYTES:  # a file from before the limit
            raise StackError(f"layer '{layer.name}' has a name longer than {NAME_BYTES} bytes, too long for its "
                             "vertex groups: rename it")
        try:
            s = settings.layer_settings(layer)
            if layer.enabled:
                check_layer(s, edge_length, size)
            mask = layer_mask(rt, layer, source, output, n, written) if layer.enabled else None
        except ValueError as exc:
            runtime.set_layer_error(layer.uid, str(exc))
            continue
        runtime.set_layer_error(layer.uid, "")
        rows.append((layer, s, mask))
    return rows


def evaluate_frame(scene, depsgraph, source, frame: int | None = None, motion_step: bool = False):
    """Compute ``source``'s stack for the depsgraph's frame and write it to the output
    (``motion_step``: a whole frame a motion-blurred render evaluates beside the one it renders,
    a shutter of 2: shown, not kept, as a sub-frame).

    Returns the core's StackResult (its layers None where disabled). Raises StackError for a
    stack-level problem; nothing is written then."""
    stack = source.foldsmooth
    first = copies.original_of(source)
    if first is not None:  # before the runtime state: it is the original's
        raise StackError(copies.message(source, first))
    rt = runtime.get(stack.uid)
    sub = 0.0 if frame is not None else float(scene.frame_subframe)  # a motion-blur step between frames
    step = bool(sub) or motion_step
    frame = scene.frame_current if frame is None else frame
    status = rt.status
    t0 = time.perf_counter()
    problem = check_source(source)
    if problem:
        raise StackError(problem)
    output = stack.output
    if output is None:
        raise StackError(MISSING_OUTPUT)
    if output.name not in scene.objects:  # (appending the cloth alone brings its output into the file only)
        raise StackError(f"the output '{output.name}' is not in scene '{scene.name}' (deleted?): New Output makes "
                         "another (the layers stay), or link it into the scene")
    if output.type != "MESH":
        raise StackError(f"the output '{output.name}' is not a mesh")
    if output == source or output.data == source.data:  # the stack's writes would go to the cloth
        raise StackError(f"the output '{output.name}' is the cloth itself or shares its mesh: pick another "
                         "output, or New Output makes one; nothing was written")
    if output.mode == "EDIT":  # its edit mesh is written back on leaving: our writes would be lost
        raise StackError(f"the output '{output.name}' is in Edit Mode, which keeps its own copy of the mesh: leave "
                         "Edit Mode to see the stack's result; nothing was written")
    if source.mode == "EDIT" and depsgraph.mode != "RENDER":  # (its evaluated mesh then has no vertices)
        raise StackError(f"'{source.name}' is in Edit Mode, where Blender does not simulate its cloth: leave Edit "
                         "Mode and the stack runs again; nothing was written")
    own_mesh(output)
    if depsgraph.mode != "RENDER" and not _enabled_in(output, depsgraph.view_layer.layer_collection):
        where = ("is disabled in viewports (the monitor icon)" if output.hide_viewport else
                 f"is in no collection view layer '{depsgraph.view_layer.name}' evaluates (excluded, or disabled in "
                 "viewports)")
        raise StackError(f"the output '{output.name}' {where}, so Blender does not place it (a baked shot rendered "
                         "the cloth off by the output's transform): "
                         + ("hide it with the eye instead" if output.hide_viewport else
                            "include its collection in this view layer (hide it with the eye instead)")
                         + "; nothing was written")
    placed = _placement(output, depsgraph)
    depsgraph = _reading_depsgraph(depsgraph, (source, stack.body, *(
        stack.body_collection.all_objects if stack.body_collection is not None else ())))
    evaluated = source.evaluated_get(depsgraph)
    cloth = cloth_modifier(source)
    if cloth is not None and not (cloth.show_render if depsgraph.mode == "RENDER" else cloth.show_viewport):
        where = "renders" if depsgraph.mode == "RENDER" else "viewports"
        raise StackError(f"the Cloth modifier of '{source.name}' is off in {where}, so what Blender evaluates is the "
                         f"unsimulated mesh: switch it on in {where}; nothing was written")
    missing = missing_disk_cache(source)
    if missing:
        raise StackError(f"the cloth cache of '{source.name}' is baked to disk but its files are not in {missing} "
                         "(the .blend moved without that folder?), so what Blender evaluates is the unsimulated "
                         "mesh: put the folder back beside the .blend or bake the cloth again; nothing was written")
    unread = missing_cache_file(source, depsgraph.mode == "RENDER")
    if unread:
        raise StackError(f"{unread}, so Blender shows the mesh unmoved: put the file back (or "
                         "fix the modifier's path); nothing was written")
    if frame is not None and missing_disk_frames(source, frame, frame):
        raise StackError(f"the cloth cache of '{source.name}' is baked to disk but has no file for frame {frame}, so "
                         "Blender shows an earlier frame of the cloth (frozen): bake the cloth again; nothing was "
                         "written")
    if not evaluated.is_evaluated:
        if source.hide_viewport:
            raise StackError(f"'{source.name}' is disabled in viewports (the monitor icon), so Blender does not "
                             "evaluate it nor its simulation: hide it with the eye instead; nothing was written")
        raise StackError(f"'{source.name}' is in no collection view layer '{depsgraph.view_layer.name}' evaluates "
                         "(excluded, or disabled in viewports), so Blender does not evaluate it nor its simulation: "
                         "include its collection in this view layer (hide it with the eye instead); nothing was written")
    mesh = evaluated.data
    n = len(mesh.vertices)
    if n != len(output.data.vertices):
        after = [m.name for m in modifiers_after_cloth(source)]
        if after and len(source.data.vertices) != n:  # no change: a Subdivision after the cloth, say
            raise StackError(f"the modifiers after the cloth of '{source.name}' ({', '.join(after)}) give it {n} "
                             f"vertices on frame {frame}, its output {len(output.data.vertices)}; nothing was "
                             "written (FoldSmooth smooths the cloth's own vertices: Move Modifiers to Output, "
                             "and they apply to the smoothed cloth; headless: the bake's --move-modifiers)")
        raise StackError(f"topology changed: '{source.name}' has {n} vertices on frame {frame}, its output "
                         f"{len(output.data.vertices)}; nothing was written (New Output makes an output of the "
                         "cloth as it is now, the layers kept)")
    if not abs(np.linalg.det(np.asarray(placed, dtype=np.float64)[:3, :3])) > 1e-18:
        raise StackError(f"the output '{output.name}' is scaled to 0 on frame {frame}, so its space cannot hold the "
                         "cloth's positions: hide it with the eye or the render toggle instead; nothing was written")
    topo = _topology(rt, mesh)
    p = _world(read_positions(mesh, rt.buffers.get("p")), evaluated.matrix_world)
    rt.buffers["p"] = p
    if not np.isfinite(p).all():
        bad = int((~np.isfinite(p)).any(axis=1).sum())
        raise StackError(f"the cloth has NaN or infinite positions on frame {frame} ({bad} vertices): "
                         "the simulation blew up; nothing was written")
    rest = _rest(rt, stack, source, n)
    # a render depsgraph is not the active one: Blender evaluates keyframes and drivers on its
    # copies only (the original keeps the value of the frame last played), so the layers are read
    # from the copy it evaluated for this frame
    layers = evaluated.foldsmooth.layers if depsgraph.mode == "RENDER" else stack.layers
    if step:  # a sub-frame: from a neighbouring whole frame's history (see _subframe)
        frame, states, history, note = _subframe(rt, frame + sub)
    elif frame == rt.last_frame:  # the same frame again (recompute, a paint stroke): its own inputs
        states, history, note = rt.prev_states, status.history, "recomputed"
    elif rt.last_frame is not None and frame == rt.last_frame + 1:
        states, history, note = rt.states, True, ""
    elif rt.last_frame is None:
        states, history, note = {}, False, "first frame: computed without history"
    else:
        states, history = {}, False
        note = f"jumped from frame {rt.last_frame} to {frame}: computed without history (Recompute from Start replays it)"
    past = _past_cache(source, frame) if frame is not None else ""
    if past:
        note = f"{note}; {past}" if note else past
    size = float(np.linalg.norm(np.ptp(p if rest is None else rest, axis=0)))
    rows = _layer_inputs(rt, layers, source, output, n, stack_edge_length(topo, p, rest, list(states.values())), size)
    t1 = time.perf_counter()
    colliding = any(s.collision is not None and s.enabled for _, s, _ in rows)
    bodies = stack_bodies(stack, source, output, depsgraph) if colliding else []
    t2 = time.perf_counter()

    layers = [s for _, s, _ in rows]
    result = run_stack(topo, p, layers, rest, [m for _, _, m in rows],
                       [states.get(layer.uid) for layer, _, _ in rows], frame, bodies, pin_weights(rt, stack, source, mesh, topo))
    t3 = time.perf_counter()
    io = {"read_ms": (t1 - t0) * 1e3, "bodies_ms": (t2 - t1) * 1e3, "core_ms": (t3 - t2) * 1e3}
    _write(stack, output, placed, rows, result, io, rt.group_levels)
    if step:  # shown (rendered) but not kept: the whole frames' history stays what playback gives
        status.note, status.io_ms = note, io
        return result
    if frame != rt.last_frame:
        rt.prev_states = states
    rt.states = {layer.uid: st for (layer, _, _), st in zip(rows, result.states) if st is not None}
    rt.last_frame, rt.owner = frame, source.name
    status.frame, status.error, status.history, status.note = frame, "", history, note
    status.layers = _layer_stats(rows, result)
    io["total_ms"] = (time.perf_counter() - t0) * 1e3
    status.io_ms = io
    return result


def _subframe(rt, t: float):
    """(core frame, states, history, note) for the sub-frame ``t`` a motion-blurred render asks
    for (frame 10 blurred: 10, 9.75, 10.25, then 10 again): computed as the whole frame after the
    state it follows, the last whole frame's (``t`` within two frames after it) or the one that
    frame followed (``t`` within one frame before it), else without history; not kept, so each
    whole frame is what playback gives it."""
    last = rt.last_frame
    if last is not None and 0.0 < t - last < 2.0:
        return last + 1, rt.states, True, f"sub-frame {t:g} (motion blur): from frame {last}'s history, not kept"
    if last is not None and -1.0 < t - last < 0.0 and rt.prev_states:
        return last, rt.prev_states, True, f"sub-frame {t:g} (motion blur): from frame {last - 1}'s history, not kept"
    return None, {}, False, f"sub-frame {t:g} (motion blur): without history, not kept"


def _write(stack, output, placed, rows, result, io, levels):
    t = time.perf_counter()
    out = _local(result.positions, placed)
    write_positions(output.data, out)
    keys = output.data.shape_keys
    if keys is not None:  # the evaluated mesh comes from the reference key then
        keys.reference_key.data.foreach_set("co", out.ravel())
    t1 = time.perf_counter()
    weights = []
    collision = None
    for (layer, s, _), res in zip(rows, result.layers):
        if res is None:
            continue
        fold, smooth = group_names(layer.name)
        weights += [(fold, res.w_f), (smooth, res.w_s)]
        if res.w_c is not None:
            collision = res.w_c if collision is None else np.maximum(collision, res.w_c)
    if collision is not None:
        weights.append((COLLISION_GROUP, collision))
    for name, w in weights:
        write_point_attribute(output.data, attribute_name(name), w)
    t2 = time.perf_counter()
    if stack.write_vertex_groups:
        for name, w in weights:
            levels[name] = write_vertex_group(output, name, w, levels.get(name))
    else:
        levels.clear()
    t3 = time.perf_counter()
    io.update(write_ms=(t1 - t) * 1e3, attributes_ms=(t2 - t1) * 1e3, groups_ms=(t3 - t2) * 1e3)


def _layer_stats(rows, result) -> list:
    out = []
    for (layer, _, _), res in zip(rows, result.layers):
        if res is None:
            continue
        st = dict(res.stats)
        st["layer"] = layer.name
        col = st.get("collision")
        if col is not None:
            st["pushed"] = col["pushed"]
            st["inside_after"] = col.get("inside_after", 0)
            st["edges_cutting"] = col.get("edges_cutting", 0)
            st["bodies_turned"] = list(col.get("bodies_turned", []))
            st["kept_behind"] = col.get("kept_behind", 0)
            st["eased"] = col.get("eased", 0)
            st["inside_before"] = col.get("inside_before", 0)
            st["vertices"] = len(res.positions)
            st["holes_closed"] = dict(col.get("holes_closed", {}))
            st["faces_turned"] = dict(col.get("faces_turned", {}))
            st["max_depth_after"] = col["max_depth_after"]
        out.append(st)
    return out
