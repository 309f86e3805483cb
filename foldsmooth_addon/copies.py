"""Stacks copied with their object (Shift+D, Alt+D, appending the cloth twice).

A copy carries its original's stack ID and output pointer, so both would write one output object
and share one frame-to-frame history (each frame of one computed from the other's state). The
copy is told apart by its ID, which two objects then hold, and made a stack of its own: new IDs,
and its own output (a copy of the shared one, painted masks and all, without the bake) unless it
was duplicated together with its output. The handlers do it when the file is opened and at the first scene update after a
copy appears (in the interface at once; in a script, at its next operator), never while a render
runs; until then the copy's frames stop with a message and the original runs as before.
"""

from __future__ import annotations

import bpy

from . import props, runtime

_shared: dict = {}  # uid -> the objects holding it, when more than one
_counted = -1  # len(bpy.data.objects) when _shared was found: a copy adds an object


def shared() -> dict:
    """Stack IDs held by more than one object: uid -> objects (found again when objects were added)."""
    global _shared, _counted
    n = len(bpy.data.objects)
    if n != _counted:
        by_uid: dict = {}
        for obj in bpy.data.objects:
            uid = obj.foldsmooth.uid if obj.type == "MESH" else ""
            if uid:
                by_uid.setdefault(uid, []).append(obj)
        _shared = {uid: objs for uid, objs in by_uid.items() if len(objs) > 1}
        _counted = n
    return _shared


def forget() -> None:
    """Find the shared IDs again on the next call (file load, an ID changed by us)."""
    global _counted
    _counted = -1


def original(objects):
    """Which of the objects holding one stack ID is the original: the one whose runtime state it
    is (the object last computed with it), else the one its output is named after, else the first
    by name (``Cloth`` before ``Cloth.001``)."""
    owner = runtime.owner(objects[0].foldsmooth.uid)
    for obj in objects:
        if obj.name == owner:
            return obj
    named = [o for o in objects if o.foldsmooth.output is not None and o.foldsmooth.output.name == f"{o.name} FoldSmooth"]
    return min(named or objects, key=lambda o: o.name)


def original_of(source):
    """The object ``source`` is a copy of (they share one stack ID), or None."""
    objs = shared().get(source.foldsmooth.uid) if source.foldsmooth.uid else None
    if not objs or source not in objs:
        return None
    first = original(objs)
    return None if first == source else first


def message(copy, first) -> str:
    return (f"'{copy.name}' is a copy of '{first.name}' and shares its FoldSmooth stack (its output and history): "
            "it gets a stack of its own at the next scene update outside a render, or when the file is opened")


def make_unique(copy, first) -> None:
    """Give ``copy`` (holding the stack ID of ``first``) IDs of its own, and its own output where it
    shares the original's (an explicit bake file path is cleared: it would overwrite the original's)."""
    stack = copy.foldsmooth
    stack.uid = props.new_uid()
    for layer in stack.layers:
        layer.uid = props.new_uid()
    out = stack.output
    if out is not None and out == first.foldsmooth.output:
        from .bake import MODIFIER
        new = out.copy()
        new.data = out.data.copy()
        new.name = new.data.name = f"{copy.name} FoldSmooth"
        mod = new.modifiers.get(MODIFIER)
        if mod is not None:  # it plays the original's bake
            new.modifiers.remove(mod)
        for collection in copy.users_collection or out.users_collection:
            collection.objects.link(new)
        stack.output = new
        if stack.bake.filepath and stack.bake.filepath == first.foldsmooth.bake.filepath:
            stack.bake.filepath = ""
    forget()


def fix_all() -> list:
    """Make every copy a stack of its own; returns the (copy, original) pairs fixed."""
    fixed = []
    for objs in list(shared().values()):
        first = original(objs)
        for obj in objs:
            if obj != first and obj.library is None:
                make_unique(obj, first)
                fixed.append((obj, first))
    return fixed
