"""Keyframes and drivers of a layer's settings stay with the layer when the stack changes.

Blender addresses a layer's animated settings by its place in the stack
(``foldsmooth.layers[1].factor``): moved, removed or duplicated as they were, a Factor keyed on
the second layer drove whichever layer came second next (a tester's fade went to another
preset). The operators renumber the F-curves as Blender does a modifier's when it moves.
"""

from __future__ import annotations

import re

import bpy

PATH = re.compile(r"^foldsmooth\.layers\[(\d+)\](.*)$")
KEY_FIELDS = ("co", "handle_left", "handle_right")
KEY_KINDS = ("interpolation", "handle_left_type", "handle_right_type", "easing", "back", "amplitude", "period", "type")


def renumber(source, order) -> None:
    """Give the F-curves and drivers of ``source``'s layers their new places: ``order`` maps an
    old index to its new one, or to None (the layer removed: its curves go); so do the driver
    variables anywhere that read its layers (one reading a removed layer reads nothing: its
    driver says so, rather than reading the layer now in that place)."""
    _own_action(source)
    for curves in _curve_sets(source):
        for fc in list(curves):
            path = _renumbered(fc.data_path, order)
            if path is None:
                curves.remove(fc)
            elif path != fc.data_path:
                fc.data_path = path
    for obj in bpy.data.objects:
        ad = obj.animation_data
        for fc in ad.drivers if ad is not None else ():
            for var in fc.driver.variables:
                for target in var.targets:
                    if target.id == source:
                        path = _renumbered(target.data_path, order)
                        if path != target.data_path:
                            target.data_path = path or ""


def _renumbered(path: str, order) -> str | None:
    """``path`` with its layer index as ``order`` moves it (None: the layer removed)."""
    m = PATH.match(path)
    if m is None:
        return path
    new = order.get(int(m.group(1)), int(m.group(1)))
    return None if new is None else f"foldsmooth.layers[{new}]{m.group(2)}"


def copy_keys(source, index: int, to: int) -> None:
    """The keyframes of layer ``index``'s settings copied onto layer ``to`` (drivers are not
    copied: their variables may point at the layer they drive)."""
    _own_action(source)
    for curves in _curve_sets(source, drivers=False):
        for fc in [fc for fc in curves if (m := PATH.match(fc.data_path)) and int(m.group(1)) == index]:
            path = f"foldsmooth.layers[{to}]{PATH.match(fc.data_path).group(2)}"
            copy = curves.new(path, index=fc.array_index)
            points = fc.keyframe_points
            copy.keyframe_points.add(len(points))
            for field in KEY_FIELDS:
                values = [0.0] * (2 * len(points))
                points.foreach_get(field, values)
                copy.keyframe_points.foreach_set(field, values)
            for new, old in zip(copy.keyframe_points, points):
                for kind in KEY_KINDS:
                    setattr(new, kind, getattr(old, kind))
            copy.extrapolation = fc.extrapolation
            copy.update()


def _own_action(source) -> None:
    """The object's action made its own where another object plays it (a shared slot, or a
    shared action before slots): renumbered in place, a stack edit on one object rewrote the
    other's animation."""
    ad = source.animation_data
    action = ad.action if ad is not None else None
    if action is None:
        return
    slot = getattr(ad, "action_slot", None)
    if slot is not None and hasattr(slot, "users"):
        shared = len(slot.users()) > 1
    else:
        shared = action.users - int(action.use_fake_user) > 1
    if shared:
        identifier = getattr(slot, "identifier", None)
        ad.action = action.copy()
        if identifier is not None and ad.action_slot is None:
            ad.action_slot = ad.action.slots[identifier]


def _curve_sets(source, drivers: bool = True) -> list:
    """The F-curve collections that animate ``source``: its action's (the object's own slot in a
    slotted action, Blender 4.4 and later), its NLA strips' and, with ``drivers``, its drivers."""
    ad = source.animation_data
    if ad is None:
        return []
    out = [ad.drivers] if drivers else []
    owned = [(ad.action, getattr(ad, "action_slot", None))]
    owned += [(strip.action, getattr(strip, "action_slot", None)) for track in ad.nla_tracks for strip in track.strips]
    seen = set()
    for action, slot in owned:
        key = (action.name_full if action is not None else None, getattr(slot, "identifier", None))
        if action is None or key in seen:  # an action in the NLA and active: its curves once
            continue
        seen.add(key)
        layers = getattr(action, "layers", None)
        if not layers:
            if hasattr(action, "fcurves"):
                out.append(action.fcurves)
            continue
        for layer in layers:
            for strip in layer.strips:
                bag = strip.channelbag(slot) if slot is not None else None
                if bag is not None:
                    out.append(bag.fcurves)
    return out
