"""Bake FoldSmooth stacks to PC2 point caches without the interface; plan and merge farm chunks.

    blender -b shot.blend -P scripts/foldsmooth_bake.py -- [OPTIONS]
    python scripts/foldsmooth_bake.py --blend shot.blend [OPTIONS]          (the bpy module)

    python scripts/foldsmooth_bake.py --plan 1-240 --chunk 40 --blend shot.blend --output DIR [--bake-python EXE] [OPTIONS]
    python scripts/foldsmooth_bake.py --merge a.pc2 b.pc2 ... --output full.pc2
    python scripts/foldsmooth_bake.py --merge DIR/chunks/1-40 DIR/chunks/41-80 ... --output DIR

A bake writes ``<output object>.pc2`` per stack into ``--output``. ``--plan`` prints one shell
command per chunk (a bake of those frames into ``DIR/chunks/<a>-<b>``) and then the merge
command, for any farm manager that runs shell commands. ``--merge`` and ``--plan`` need only
numpy: they never import ``bpy`` (a farm's plain Python runs them). Every error is one line on
stderr, ``foldsmooth_bake: error: ...``, and exit status 2; nothing is half-written under a
final name.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import re
import shlex
import signal
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROG = "foldsmooth_bake"
#: Inside ``blender -b ... -P`` Blender has imported bpy before running this file, and it knows
#: its executable; a Python that imported the bpy module first has an empty ``binary_path``.
INSIDE_BLENDER = bool(getattr(getattr(sys.modules.get("bpy"), "app", None), "binary_path", ""))
_RANGE = re.compile(r"^\s*(-?\d+)\s*-\s*(-?\d+)\s*$")
#: --set [LAYER:]NAME=VALUE (a layer name may hold anything but the colon before NAME)
_SETTING = re.compile(r"^(?:(.+):)?([A-Za-z_][A-Za-z0-9_]*)=(.*)$", re.S)
#: Options that only a bake uses (so --merge refuses them rather than ignoring them).
_BAKE_ONLY = ("blend", "scene", "objects", "frames", "report", "save", "setup", "preset", "body", "keep_holes", "settings",
              "preroll", "weights", "move_modifiers")


class UsageError(ValueError):
    """Bad options: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        if re.match(r"argument --(frames|plan): expected one argument", message):
            message += " (a range starting below 0 is written with '=': --frames=-10-50)"
        raise UsageError(f"{message} (see --help)")


def frame_range(text: str) -> tuple[int, int]:
    match = _RANGE.match(text)
    if not match:
        raise argparse.ArgumentTypeError(f"{text!r} is not a frame range START-END (e.g. 1-240)")
    start, end = int(match[1]), int(match[2])
    if start > end:
        raise argparse.ArgumentTypeError(f"inverted frame range {text!r}: START must not be after END")
    return start, end


def name_list(text: str) -> list[str]:
    """Names separated by commas; a comma in a name is written ``\\,`` (``Shirt\\, v2``)."""
    names = [n.strip().replace("\\,", ",") for n in re.split(r"(?<!\\),", text)]
    if not all(names):
        raise argparse.ArgumentTypeError(f"empty name in {text!r} (names are separated by commas)")
    return names


def joined(names) -> str:
    """``name_list``'s text of ``names``."""
    return ",".join(n.replace(",", "\\,") for n in names)


def setting(text: str) -> tuple[str | None, str, str]:
    """(layer name or None for every layer, property name, value)."""
    match = _SETTING.match(text)
    if not match:
        raise argparse.ArgumentTypeError(f"{text!r} is not [LAYER:]NAME=VALUE (e.g. fold_size=0.3 or "
                                         "'Smooth Small Folds:fold_size=0.3')")
    return match[1], match[2], match[3]


def count(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= {low}")
        return value
    return parse


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    bake = p.add_argument_group("bake")
    bake.add_argument("--blend", metavar="FILE", help="the .blend to open (needed with the bpy module; "
                      "inside `blender -b FILE -P` the open file is used)")
    bake.add_argument("--scene", metavar="NAME", help="the scene to bake in (default: the file's active scene; "
                      "blender's own -S NAME does the same)")
    bake.add_argument("--objects", metavar="A,B", type=name_list,
                      help="stacks to bake, by source object name (default: every stack in the file)")
    bake.add_argument("--frames", metavar="START-END", type=frame_range, help="frames to bake (default: the scene's)")
    bake.add_argument("--output", metavar="PATH", help="bake/plan: folder for one <output object>.pc2 per "
                      "stack (//: beside the .blend); merge: the merged file (chunk files) or folder (chunk folders)")
    bake.add_argument("--report", metavar="FILE.json", help="write per-frame, per-layer figures to this file (//: beside the .blend)")
    bake.add_argument("--save", action="store_true", help="save the .blend after baking (Mesh Cache set up)")
    bake.add_argument("--setup", metavar="SOURCE", help="create a stack on this object first (file without one)")
    bake.add_argument("--preset", metavar="NAME", help="with --setup: the preset of the new stack's layer")
    bake.add_argument("--body", metavar="OBJECT|COLLECTION[,...]", type=name_list,
                      help="with --setup: collision bodies")
    bake.add_argument("--keep-holes", action="store_true",
                      help="with --setup: leave the bodies' small holes open (the panel's Close Small Holes off: "
                      "every open body a one-sided shell)")
    bake.add_argument("--set", dest="settings", metavar="[LAYER:]NAME=VALUE", type=setting, action="append", default=[],
                      help="set a layer property by its documented name, in scene units (or with a unit: 12cm) "
                      "/ degrees (repeatable)")
    bake.add_argument("--preroll", metavar="N", type=count(0),
                      help="evaluate N frames before the first (not written) so temporal state settles "
                      "(default: enough for the layers' temporal settings to forget, 33 for the presets)")
    bake.add_argument("--weights", action="store_true",
                      help="also write <output object>.weights.pc2 (x = fold, y = smoothing, z = collision weight)")
    bake.add_argument("--move-modifiers", action="store_true",
                      help="first move the modifiers after each stack's cloth to its output, as the panel's Move "
                      "Modifiers to Output (they then apply to the smoothed cloth; on the cloth they are switched off)")
    farm = p.add_argument_group("farm")
    farm.add_argument("--plan", metavar="START-END", type=frame_range,
                      help="print the shell commands of a chunked bake of these frames, then the merge")
    farm.add_argument("--chunk", metavar="N", type=count(1), help="with --plan: frames per chunk")
    farm.add_argument("--blender", metavar="EXE", default="blender", help="with --plan: Blender command (blender)")
    farm.add_argument("--bake-python", metavar="EXE",
                      help="with --plan: bake the chunks with this Python's bpy module (EXE foldsmooth_bake.py "
                      "--blend FILE ...) instead of with Blender (a farm set up as the README's .venv)")
    farm.add_argument("--python", metavar="EXE",
                      help="with --plan: Python with numpy for the merge (python3; with --bake-python, that one)")
    farm.add_argument("--merge", metavar="CHUNK", nargs="+",
                      help="merge chunk caches (files, or folders of <name>.pc2) in frame order into --output")
    p.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    return p


def cli_arguments(argv: list[str]) -> list[str]:
    """The script's own options: after ``--`` inside Blender, everything after the script name otherwise."""
    if INSIDE_BLENDER:
        return argv[argv.index("--") + 1:] if "--" in argv else []
    return argv[1:]


def parse(arguments: list[str]) -> argparse.Namespace:
    args = parser().parse_args(arguments)
    given = [name for name in _BAKE_ONLY if getattr(args, name) not in (None, False, [])]
    if args.merge is not None:
        if args.plan is not None or given:
            extra = ["--plan"] if args.plan is not None else []
            extra += ["--set" if n == "settings" else f"--{n}" for n in given]
            raise UsageError(f"--merge takes only chunks and --output, not {' '.join(extra)}")
        if not args.output:
            raise UsageError("--merge needs --output (the merged .pc2, or a folder for chunk folders)")
    if (args.plan is None) != (args.chunk is None):
        raise UsageError("--plan START-END and --chunk N go together")
    if args.bake_python and args.plan is None:
        raise UsageError("--bake-python only goes with --plan")
    if args.plan is not None:
        if args.frames is not None:
            raise UsageError("--plan gives the frame range; leave out --frames")
        if args.save:
            raise UsageError("--save cannot be used with --plan (every chunk would save the same .blend)")
        if not args.blend and not INSIDE_BLENDER:
            raise UsageError("--plan needs --blend FILE (the shot the chunks bake)")
    if args.setup is None and (args.preset is not None or args.body is not None or args.keep_holes):
        raise UsageError("--preset, --body and --keep-holes only go with --setup SOURCE")
    if args.setup is not None and args.preset is None:
        raise UsageError("--setup SOURCE needs --preset NAME")
    if args.merge is None and args.plan is None:
        if not args.blend and not INSIDE_BLENDER:
            raise UsageError("--blend FILE is needed to bake with the bpy module "
                             "(or run: blender -b FILE -P foldsmooth_bake.py -- OPTIONS)")
        if args.blend and not os.path.isfile(args.blend):
            raise UsageError(f"--blend: no such file: {args.blend}")
    return args


def _pointcache():
    """core/pointcache.py on its own (numpy only), without the add-on package or bpy."""
    path = ROOT / "foldsmooth_addon" / "core" / "pointcache.py"
    if not path.is_file():
        raise UsageError(f"{path} not found: run this script from its FoldSmooth checkout")
    spec = importlib.util.spec_from_file_location("foldsmooth_pointcache", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def merge(args):
    """Chunk files into one file, or chunk folders (one <name>.pc2 per stack) into a folder."""
    pc = _pointcache()
    chunks = [Path(c) for c in args.merge]
    folders = [c.is_dir() for c in chunks]
    if any(folders) and not all(folders):
        raise UsageError("--merge takes chunk files or chunk folders, not both")
    for c in chunks:
        if not c.exists():
            raise UsageError(f"--merge: no such chunk: {c}")
    if not all(folders):
        header = pc.merge(chunks, args.output)
        print(f"merged {len(chunks)} chunks into {args.output}: frames {header.start:g}-{header.end:g}, "
              f"{header.points} points")
        return
    names = [sorted(p.name for p in c.glob("*.pc2")) for c in chunks]
    if not names[0]:
        raise UsageError(f"--merge: no .pc2 in {chunks[0]}")
    for c, n in zip(chunks[1:], names[1:]):
        if n != names[0]:
            raise UsageError(f"--merge: {c} has {', '.join(n) or 'no .pc2'} but {chunks[0]} has {', '.join(names[0])}")
    for name in names[0]:  # every stack is checked before any file is written
        pc.check_chunks([c / name for c in chunks])
    os.makedirs(args.output, exist_ok=True)
    for name in names[0]:
        header = pc.merge([c / name for c in chunks], Path(args.output) / name)
        print(f"merged {len(chunks)} chunks into {Path(args.output) / name}: frames {header.start:g}-"
              f"{header.end:g}, {header.points} points")


def _passed_on(args) -> list[str]:
    """The bake options every chunk repeats."""
    out = ["--scene", args.scene] if args.scene else []
    if args.objects:
        out += ["--objects", joined(args.objects)]
    if args.setup is not None:
        out += ["--setup", args.setup, "--preset", args.preset]
        if args.body:
            out += ["--body", joined(args.body)]
        if args.keep_holes:
            out += ["--keep-holes"]
    for layer, name, value in args.settings:
        out += ["--set", f"{layer}:{name}={value}" if layer is not None else f"{name}={value}"]
    if args.preroll is not None:
        out += ["--preroll", str(args.preroll)]
    if args.weights:
        out.append("--weights")
    if args.move_modifiers:
        out.append("--move-modifiers")
    return out


def _resolved(path: str, blend: str) -> str:
    """``path`` made absolute: one starting with ``//`` (Blender's "beside the .blend", as the
    add-on's own bake paths are) from the .blend's folder, else from the working folder (``//x``
    was taken as a path from the root: a bake run from ``/`` wrote there, its saved Mesh Cache
    looked beside the .blend and the shot played still)."""
    if not path.startswith("//"):
        return os.path.abspath(path)
    if not blend:
        raise UsageError(f"{path} is relative to the .blend, which is not saved yet: give an absolute path")
    return os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(blend)), path[2:]))


def plan(args) -> list[list[str]]:
    """One bake command per chunk of ``--chunk`` frames, then the merge of their folders; the
    paths absolute, since a farm runs the commands from its own working folder."""
    blend = args.blend or sys.modules["bpy"].data.filepath
    if not blend:
        raise UsageError("--plan needs --blend FILE (no .blend is open)")
    blend = os.path.abspath(blend)
    if not os.path.isfile(blend):  # (planned elsewhere, perhaps: a farm's shared folder seen from its machines)
        print(f"{PROG}: note: {blend} is no file on this machine: the farm's machines must see it", file=sys.stderr)
    # by default beside the .blend, in the folder of its shot, as a bake from the panel (two shots
    # planned in one folder shared one folder of chunks and of merged caches)
    output = _resolved(args.output, blend) if args.output else os.path.join(
        os.path.dirname(blend), "foldsmooth", _safe_name(os.path.splitext(os.path.basename(blend))[0]))
    script = str(Path(__file__).resolve())
    start, end = args.plan
    commands, folders = [], []
    for a in range(start, end + 1, args.chunk):
        b = min(a + args.chunk - 1, end)
        folder = os.path.join(output, "chunks", f"{a}-{b}")
        folders.append(folder)
        frames = ["--frames", f"{a}-{b}"] if a >= 0 else [f"--frames={a}-{b}"]  # "-5-1" alone reads as an option
        if args.bake_python:
            command = [args.bake_python, script, "--blend", blend, *frames, "--output", folder]
        else:
            command = [args.blender, "-b", blend, "-P", script, "--", *frames, "--output", folder]
        command += _passed_on(args)
        if args.report:
            stem, ext = os.path.splitext(_resolved(args.report, blend))
            command += ["--report", f"{stem}.{a}-{b}{ext or '.json'}"]
        commands.append(command)
    merge_python = args.python or args.bake_python or "python3"  # a farm's bpy Python has numpy
    commands.append([merge_python, script, "--merge", *folders, "--output", output])
    return commands


def _safe_name(name: str) -> str:
    """``name`` with the characters no file system takes replaced, as the add-on's bake paths have it
    (``bake._safe``: the plan is made without bpy, so without the add-on)."""
    return re.sub(r'[/\\:*?"<>|\x00-\x1f]', "_", name)


def _addon():
    """The add-on's bake module: the enabled add-on (installed extension or legacy), else the
    checkout this script belongs to, enabled for this run."""
    import bpy
    op = getattr(bpy.types, "FOLDSMOOTH_OT_bake", None)
    if op is None:
        import addon_utils
        import numpy  # noqa: F401  (enabling turns a missing numpy into a traceback and None)
        if str(ROOT) not in sys.path:
            sys.path.insert(0, str(ROOT))
        if addon_utils.enable("foldsmooth_addon", default_set=False) is None:
            raise UsageError(f"the FoldSmooth add-on could not be enabled from {ROOT / 'foldsmooth_addon'}")
        op = bpy.types.FOLDSMOOTH_OT_bake
    package = sys.modules[op.__module__].__name__.rsplit(".", 1)[0]
    return importlib.import_module(package + ".bake"), sys.modules[package]


def _setup(bpy, args, fsbake, given=False):
    """A new stack on --setup SOURCE with the --preset layer and the --body bodies."""
    source = _object(bpy, args.setup) or _object(bpy, args.setup.replace("\\,", ","))  # (as --objects writes it)
    if source is None:
        raise UsageError(f"--setup: no object named {args.setup!r} in {bpy.data.filepath or 'the file'}")
    if source.library is not None:
        raise UsageError(f"--setup: {_linked(source)}")
    _check_in_scene(bpy, bpy.context.scene, source, given)
    if source.foldsmooth.uid:
        raise UsageError(f"--setup: {args.setup!r} already has a FoldSmooth stack (bake it without --setup)")
    presets = importlib.import_module(fsbake.__name__.rsplit(".", 1)[0] + ".core.presets").PRESETS
    if args.preset not in presets:
        raise UsageError(f"--preset: unknown preset {args.preset!r}; choose one of {', '.join(presets)}")
    bodies = []
    for name in args.body or []:
        found = bpy.data.objects.get(name) or bpy.data.collections.get(name)
        if found is None:
            raise UsageError(f"--body: no object or collection named {name!r}")
        if found == source:  # with other bodies it went into their collection, which leaves the cloth out
            raise UsageError(f"--body: {name!r} is the cloth itself: pick the character or collider")
        bodies.append(found)
    bpy.context.view_layer.objects.active = source
    if bpy.ops.foldsmooth.stack_add.poll() is False:
        raise UsageError(f"--setup: {args.setup!r} cannot carry a stack (not a mesh with faces?)")
    # with --move-modifiers, the stack is made as if they had moved (they move next): its first
    # frames would otherwise be evaluated through them and report a change of topology
    evaluate = importlib.import_module(fsbake.__name__.rsplit(".", 1)[0] + ".evaluate")
    after = [(m, m.show_viewport, m.show_render) for m in evaluate.modifiers_after_cloth(source)] if args.move_modifiers else []
    for mod, _, _ in after:
        mod.show_viewport = mod.show_render = False
    try:
        bpy.ops.foldsmooth.stack_add(find_body=not bodies)  # given bodies replace the scene's colliders
        bpy.ops.foldsmooth.layer_add(preset=args.preset)
    except RuntimeError as exc:  # the operator's report: a cloth without edge length
        raise UsageError(f"--setup: {str(exc).removeprefix('Error: ').strip()}") from None
    finally:
        for mod, viewport, render in after:
            mod.show_viewport, mod.show_render = viewport, render
    stack = source.foldsmooth
    stack.close_holes = not args.keep_holes
    if len(bodies) == 1 and isinstance(bodies[0], bpy.types.Object):
        stack.body = bodies[0]
    elif len(bodies) == 1:
        stack.body_collection = bodies[0]
    elif bodies:
        group = bpy.data.collections.new("FoldSmooth Bodies")
        for b in bodies:
            (group.objects if isinstance(b, bpy.types.Object) else group.children).link(b)
        stack.body_collection = group
    return source


def _object(bpy, name):
    """The object named ``name``: this file's own (a library override) before a linked one of
    that name, which it overrides."""
    return next((o for o in bpy.data.objects if o.name == name and o.library is None), bpy.data.objects.get(name))


def _linked(obj) -> str:
    return (f"{obj.name!r} is linked from {obj.library.filepath}, so its stack cannot be baked here: make a "
            "library override of it (or bake it in its own file)")


def _stacks(bpy, args):
    """The source objects to bake: --objects, or every stack of the file's own objects (a linked
    cloth's stack is its library's: its library override is baked)."""
    if args.objects:
        sources = []
        for name in args.objects:
            obj = _object(bpy, name)
            if obj is None:
                comma = [joined([o.name]) for o in bpy.data.objects if "," in o.name]
                hint = f" (a comma in a name is written \\, as in {comma[0]})" if comma else ""
                raise UsageError(f"--objects: no object named {name!r} in {bpy.data.filepath or 'the file'}{hint}")
            if not obj.foldsmooth.uid:
                raise UsageError(f"--objects: {name!r} has no FoldSmooth stack (add one, or use --setup)")
            if obj.library is not None:
                raise UsageError(f"--objects: {_linked(obj)}")
            if obj in sources:
                raise UsageError(f"--objects: {name!r} is given twice")
            sources.append(obj)
        return sources
    stacks = [obj for obj in bpy.data.objects if obj.foldsmooth.uid]
    sources = [obj for obj in stacks if obj.library is None]
    if not sources:
        raise UsageError(f"no FoldSmooth stack in {bpy.data.filepath or 'the file'} " + (
            f"of its own: {_linked(stacks[0])}" if stacks else "(use --setup SOURCE --preset NAME)"))
    return sources


def _apply_settings(bpy, args, fsbake, sources):
    """--set [LAYER:]NAME=VALUE on every layer (or every layer named LAYER) of the stacks baked,
    in the order given; a LAYER that no baked stack has is an error."""
    for target, name, value in args.settings:
        given = f"{target}:{name}={value}" if target is not None else f"{name}={value}"
        layers = [layer for source in sources for layer in source.foldsmooth.layers
                  if target is None or layer.name == target]
        if target is not None and not layers:
            names = sorted({layer.name for source in sources for layer in source.foldsmooth.layers})
            raise UsageError(f"--set {given}: no layer named {target!r} (the layers: {', '.join(names) or 'none'})")
        for layer in layers:
            try:
                fsbake.set_layer_value(bpy.context.scene, layer, name, value)
            except ValueError as exc:
                raise UsageError(f"--set {given}: {exc}") from None


def _scene(bpy, name):
    """The scene to bake in: ``name`` made the window's scene (as ``blender -S``; ``--save`` gives the
    file back its own, see ``_bake``), else the active one."""
    if name is None:
        return bpy.context.scene
    scene = bpy.data.scenes.get(name)
    if scene is None:
        raise UsageError(f"--scene: no scene named {name!r}; the file has {', '.join(repr(s.name) for s in bpy.data.scenes)}")
    windows = bpy.context.window_manager.windows
    if not windows:
        raise UsageError("--scene: this Blender has no window to switch the scene of: run blender -b FILE -S "
                         f"{shlex.quote(name)} -P foldsmooth_bake.py -- OPTIONS")
    windows[0].scene = scene
    return bpy.context.scene


def _check_in_scene(bpy, scene, source, given):
    """A stack the bake cannot play here: its cloth or output not in ``scene``, or no output."""
    stack = source.foldsmooth
    if source.name not in scene.objects:
        elsewhere = [s.name for s in bpy.data.scenes if source.name in s.objects]
        where = (f"it is in {', '.join(map(repr, elsewhere))}: --scene {shlex.quote(elsewhere[0])} (or blender -S) bakes there"
                 if elsewhere else "link it into the scene")
        which = "" if given else " (the file's active one)"
        raise UsageError(f"'{source.name}' is not in scene '{scene.name}'{which}: {where}")
    if not stack.uid:  # (--setup: no stack yet)
        return
    if stack.output is None:
        raise UsageError(f"'{source.name}': its output object is missing: open the file and press New Output "
                         "(beside the panel's Output field), or leave this stack out with --objects")
    if stack.output.name not in scene.objects:
        raise UsageError(f"'{source.name}': its output '{stack.output.name}' is not in scene '{scene.name}': link it "
                         "into the scene, or New Output (beside the panel's Output field) makes another, or leave "
                         "this stack out with --objects")


def _move_modifiers(bpy, sources):
    """--move-modifiers: the panel's Move Modifiers to Output on every stack that has some."""
    for source in sources:
        bpy.context.view_layer.objects.active = source
        if bpy.ops.foldsmooth.move_modifiers.poll():
            bpy.ops.foldsmooth.move_modifiers()
            print(f"'{source.name}': modifiers after the cloth moved to '{source.foldsmooth.output.name}'", flush=True)


#: What the log tells once of a body (not every frame): the report's field per layer, body name ->
#: count, and the note it prints.
_BODY_NOTES = {
    "holes_closed": lambda name, n: f"note: the body '{name}' is open: {n} small hole{'s' if n > 1 else ''} closed by a "
                                    "cap across each rim, a closed body from here on (holes_closed in the report)",
    "faces_turned": lambda name, n: f"note: the body '{name}' has {n} triangle{'s' if n > 1 else ''} wound against the "
                                    "rest, turned to agree with it (faces_turned in the report; Recalculate Normals "
                                    "fixes the mesh)",
}
_told: set = set()  # (field, body, count) told


def _print_frame(bake_job, record):
    if _signalled:  # the KeyboardInterrupt went off in a frame handler, where Blender prints and drops it
        raise KeyboardInterrupt(_signalled)
    if not record["written"]:
        return
    for stack in record["stacks"]:
        layers = stack["layers"]
        turned = sorted({name for l in layers for name in l.get("bodies_turned") or ()})
        note = (f"; warning: the open body {', '.join(repr(n) for n in turned)} faces away from the cloth (its "
                "normals), taken the other way round" if turned else "")
        surface = stack.get("after_modifiers")
        if surface and surface["inside"]:
            note += (f"; warning: {surface['inside']} of the {surface['vertices']} vertices its output's modifiers make "
                     f"are inside a body, {surface['max_depth']:.4g} deep at most (raise the thickness)")
        print(f"frame {record['frame']} {stack['source']}: {stack['ms']:.1f} ms, seeds "
              f"{sum(l['seeds'] for l in layers)}, pushed {sum(l['pushed'] for l in layers)}{note}", flush=True)
        for key, note_of in _BODY_NOTES.items():
            for told in sorted({(key, *h) for l in layers for h in (l.get(key) or {}).items()} - _told):
                _told.add(told)
                print(note_of(*told[1:]), flush=True)



def _make_folder(folder):
    """Create the --output ``folder`` and its missing parents: the topmost one created (None: it
    was there), so that a bake that fails leaves none of them behind."""
    top, path = None, folder
    while not os.path.isdir(path) and os.path.dirname(path) != path:
        top, path = path, os.path.dirname(path)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--output: cannot create the folder {folder}: {exc.strerror or exc}") from None
    return top


def _drop_made(folder, top):
    """Remove the folders ``_make_folder`` created, up to ``top``, where they are empty."""
    path = folder if top is not None else None
    while path is not None:
        try:
            os.rmdir(path)
        except OSError:
            return
        path = None if path == top else os.path.dirname(path)


def _measured_sum(values):
    """The sum of the values measured; None when none was (no layer resolved collisions: 0 would
    read as checked)."""
    values = [v for v in values if v is not None]
    return sum(values) if values else None


def _totals(frames) -> dict:
    ms = [f["ms"] for f in frames]
    layers = [l for f in frames for l in f["layers"]]
    after = [l["max_penetration_after"] for l in layers if l["max_penetration_after"] is not None]
    surface = [f["after_modifiers"] for f in frames if f.get("after_modifiers")]
    return {"frames": len(frames), "ms": round(sum(ms), 3), "ms_per_frame": round(sum(ms) / max(1, len(ms)), 3),
            "seeds": sum(l["seeds"] for l in layers), "smoothed": sum(l["smoothed"] for l in layers),
            "pushed": sum(l["pushed"] for l in layers),
            "inside_after": _measured_sum(l["inside_after"] for l in layers),
            "edges_cutting": _measured_sum(l["edges_cutting"] for l in layers),
            "kept_behind": sum(l.get("kept_behind") or 0 for l in layers),
            "eased": sum(l.get("eased") or 0 for l in layers),
            "max_penetration_after": max(after) if after else None,
            "inside_after_modifiers": sum(f["inside"] for f in surface) if surface else None,
            "max_penetration_after_modifiers": max(f["max_depth"] for f in surface) if surface else None}


def _report(bpy, fsbake, package, job, path):
    import json

    import numpy as np
    stacks = [{"source": j.source_name, "output": j.output_name, "file": j.path,
               "weights_file": j.weights.path if j.weights is not None else None,
               "frames": [dict(f, frame=job.start + k) for k, f in enumerate(j.frames)],
               "totals": _totals(j.frames)} for j in job.jobs]
    report = {"foldsmooth": _version(package), "blender": bpy.app.version_string, "numpy": np.__version__,
              "blend": bpy.data.filepath, "frames": [job.start, job.end], "preroll": job.preroll,
              "prerolled_frames": job.prerolled,
              "stacks": stacks, "totals": _totals([f for s in stacks for f in s["frames"]])}
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        with open(tmp, "w") as f:
            json.dump(report, f, indent=1)
        os.replace(tmp, path)
    except OSError as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise UsageError(f"--report: cannot write {path}: {exc.strerror or exc}") from None


def _version(package) -> str:
    """The manifest's version (an extension), else bl_info's (legacy add-on)."""
    import tomllib
    for manifest in (Path(package.__file__).parent / "blender_manifest.toml", ROOT / "blender_manifest.toml"):
        if manifest.is_file():
            return tomllib.loads(manifest.read_text())["version"]
    return ".".join(map(str, package.bl_info["version"]))


_signalled = ""  # the signal that asked the bake to stop


def _interrupt(signum, _frame):
    global _signalled
    _signalled = signal.Signals(signum).name
    raise KeyboardInterrupt(_signalled)


@contextlib.contextmanager
def _interruptible():
    """Ctrl-C (SIGINT) and a farm's cancel (SIGTERM) stop the bake as a KeyboardInterrupt, which
    deletes its temporary caches: in ``blender -b`` Blender's own SIGINT handler only flags a break
    no script reads, so the bake went on (a second Ctrl-C killed Blender, the temporary cache left
    behind), and SIGTERM ended any Python at once. A signal ignored when the bake starts (a
    background job of a shell script) stays ignored."""
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(sig) != signal.SIG_IGN}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            if handler is not None:  # (None: Blender's handler, set from C, which Python cannot set back)
                signal.signal(sig, handler)


def bake(args):
    """Open the file (unless already open), set up a stack if asked, apply --set, bake each stack's
    frames in order to <output>/<output object>.pc2, report, save."""
    import bpy
    with _interruptible():  # (after importing bpy, which sets its own SIGINT handler)
        _bake(bpy, args)


def _bake(bpy, args):
    enabled = getattr(bpy.types, "FOLDSMOOTH_OT_bake", None) is None
    fsbake, package = _addon()  # before the file is read: see below
    if args.blend:
        try:
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
        except RuntimeError as exc:  # not a .blend, or unreadable: Blender's own reason, on one line
            reason = " ".join(str(exc).replace("Error:", "").split())
            raise UsageError(f"--blend: cannot open {args.blend}: {reason}") from None
    elif enabled and any(o.override_library for o in bpy.data.objects):
        # Blender applies a library override's edits (a stack's settings, its output) when it reads
        # the file, through the add-on's properties: read before they existed, they are the
        # library's, so the file is read again
        bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    if not bpy.data.filepath and not args.setup and not any(o.foldsmooth.uid for o in bpy.data.objects):
        raise UsageError("no .blend is open: blender -b FILE.blend -P foldsmooth_bake.py -- OPTIONS")
    opened = bpy.context.scene
    scene = _scene(bpy, args.scene)
    report = args.report and _resolved(args.report, bpy.data.filepath)
    sources = [_setup(bpy, args, fsbake, given=args.scene is not None)] if args.setup else []
    if args.objects or not sources:
        sources += [s for s in _stacks(bpy, args) if s not in sources]
    for source in sources:  # said here, with what to do headless (the frame's own messages are the panel's)
        _check_in_scene(bpy, scene, source, given=args.scene is not None)
    if args.move_modifiers:  # before --set, whose changes recompute the frame
        _move_modifiers(bpy, sources)
    _apply_settings(bpy, args, fsbake, sources)
    start, end = args.frames or (scene.frame_start, scene.frame_end)
    if start > end:
        raise UsageError(f"the scene's frame range {start}-{end} is inverted: give --frames START-END")
    folder = made = None
    try:
        if args.output:
            folder = _resolved(args.output, bpy.data.filepath)
            paths = [os.path.join(folder, fsbake.file_name(s.foldsmooth.output)) for s in sources]
        else:
            paths = [fsbake.absolute(fsbake.default_path(s.foldsmooth)) for s in sources]
    except fsbake.BakeError as exc:
        raise UsageError(str(exc)) from None
    if len(set(paths)) != len(paths):
        raise UsageError("two stacks would write the same cache file: rename an output object")
    for source in sources:  # a farm job that collides with nothing must not pass for a good bake
        stack = source.foldsmooth
        if any(layer.enabled and layer.use_collision for layer in stack.layers) and not (stack.body or stack.body_collection):
            raise UsageError(f"'{source.name}': its collision layers have no body: set the stack's body or collection "
                             "(--body with --setup), or switch their collision off (--set use_collision=false)")
    # unwritable: say so before baking, not after (Blender saves through a temporary file beside the .blend)
    for option, target in (("--report", report), ("--save", args.save and bpy.data.filepath)):
        if not target:
            continue
        probe = f"{os.path.abspath(target)}.{os.getpid()}.tmp"
        try:
            open(probe, "x").close()
            os.unlink(probe)
        except OSError as exc:
            raise UsageError(f"{option}: cannot write {target}: {exc.strerror or exc}") from None
    if folder is not None:
        made = _make_folder(folder)
    names = ", ".join(repr(s.name) for s in sources)
    print(f"baking {names}: frames {start}-{end} into {', '.join(paths)}", flush=True)
    for source in sources:
        stack = source.foldsmooth
        if any(layer.enabled and layer.use_collision for layer in stack.layers):
            print(f"'{source.name}': collision bodies '{(stack.body or stack.body_collection).name}'", flush=True)
        for note in (fsbake.after_collision(source), fsbake.groups_read_after(source)):
            if note:
                print(f"note: {note}", flush=True)
        outside = fsbake.outside_cache(source, start, end)
        if outside:
            print(f"note: {outside}", flush=True)
        first = fsbake.simulation_start(source)
        if first is not None and first < start:
            print(f"note: '{source.name}': its cloth cache is not baked, so its simulation is played from frame "
                  f"{first} first, FoldSmooth too: frame {start} carries the history of those frames "
                  "(bake the cloth to skip this)", flush=True)
    try:
        job = fsbake.bake_stacks(scene, sources, start, end, paths, progress=_print_frame, preroll=args.preroll,
                                 bake_weights=args.weights)
    except BaseException as exc:
        _drop_made(folder, made)
        if isinstance(exc, fsbake.BakeError):
            raise UsageError(str(exc)) from None
        raise
    print(f"baked {len(job.jobs)} stack(s), frames {start}-{end} (pre-rolled {job.prerolled} of {job.preroll})", flush=True)
    if report:
        _report(bpy, fsbake, package, job, report)
    if args.save:
        if args.scene is not None:  # the file as it was opened, its active scene too
            bpy.context.window_manager.windows[0].scene = opened
        try:
            bpy.ops.wm.save_mainfile()
        except RuntimeError as exc:
            raise UsageError(f"--save: the caches are written, but {bpy.data.filepath} was not saved: "
                             f"{str(exc).strip()}") from None
        print(f"saved {bpy.data.filepath}", flush=True)


def main(argv: list[str]) -> int:
    arguments = cli_arguments(argv)
    debug = "--debug" in arguments
    try:
        args = parse(arguments)
        if args.merge is not None:
            merge(args)
        elif args.plan is not None:
            for command in plan(args):
                print(shlex.join(command))
        else:
            bake(args)
    except (ValueError, OSError) as exc:  # UsageError is a ValueError
        message = str(exc) if isinstance(exc, ValueError) else f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": ")
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted; no cache was written under its final name", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if debug or exc.name != "numpy":
            raise
        if INSIDE_BLENDER:  # (a Blender built on the system's Python takes the first one on PATH)
            where = (f"this Blender's Python ({sys.prefix}) does not have: a Blender built on the system's Python "
                     "(as Debian's) takes the first python3 on PATH: put the system's first (PATH=/usr/bin:$PATH) "
                     "or install numpy into that one")
        else:
            where = (f"{sys.executable} does not have: run it with a Python that has it (Blender's own, or give "
                     "--plan --python EXE for the merge step)")
        print(f"{PROG}: error: this needs numpy, which {where}", file=sys.stderr)
        return 2
    except Exception as exc:
        if debug:
            raise
        print(f"{PROG}: error: unexpected {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    code = main(sys.argv)
    sys.stdout.flush()
    sys.exit(code)
