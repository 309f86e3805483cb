"""Per-stack state that is not saved in the .blend: topology, the layers' frame-to-frame state,
cached masks and the last frame's status, keyed by the stack's and layers' uid strings.

Keyed by uid, not by object or name: no Python reference to Blender data outlives an undo or a
file load, and a renamed object keeps its state. ``reset()`` on file load and add-on disable.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field


@dataclass
class Status:
    """What the panel and the bake report show about a stack's last frame."""

    frame: int = 0
    error: str = ""
    history: bool = False
    note: str = ""  # e.g. why a frame was computed without history
    layers: list = field(default_factory=list)  # per enabled layer: the core's stats dict
    io_ms: dict = field(default_factory=dict)  # read / bodies / write / vertex groups

    def stats_json(self) -> str:
        return json.dumps({"frame": self.frame, "history": self.history, "note": self.note,
                           "io_ms": self.io_ms, "layers": self.layers}, default=float) if self.layers else ""


@dataclass
class StackRuntime:
    topo_key: tuple | None = None
    topo: object = None
    rest: object = None
    rest_key: tuple | None = None
    states: dict = field(default_factory=dict)  # layer uid -> core LayerState after last_frame
    prev_states: dict = field(default_factory=dict)  # the states last_frame was computed from
    masks: dict = field(default_factory=dict)  # (object name, group name) -> weights
    pins: dict = field(default_factory=dict)  # (source, pin group, vertices, sewing) -> weights or None
    last_frame: int | None = None
    status: Status = field(default_factory=Status)
    reported: str = ""  # the last error printed to the console (printed once, not every frame)
    buffers: dict = field(default_factory=dict)
    #: vertex group name -> the weight levels last written to it (see mesh_io.write_vertex_group);
    #: forgotten on undo, which can bring back other weights
    group_levels: dict = field(default_factory=dict)
    owner: str = ""  # the name of the object last computed with this state (see ``copies``)

    def forget_weights(self) -> None:
        """Read the masks and pin weights again on the next frame."""
        self.masks.clear()
        self.pins.clear()


_stacks: dict[str, StackRuntime] = {}
_layer_errors: dict[str, str] = {}
_EMPTY = Status()


def get(uid: str) -> StackRuntime:
    rt = _stacks.get(uid)
    if rt is None:
        rt = _stacks[uid] = StackRuntime()
    return rt


def status(uid: str) -> Status:
    rt = _stacks.get(uid)
    return rt.status if rt is not None else _EMPTY


def owner(uid: str) -> str:
    rt = _stacks.get(uid)
    return rt.owner if rt is not None else ""


def layer_error(uid: str) -> str:
    return _layer_errors.get(uid, "")


def set_layer_error(uid: str, message: str) -> None:
    if message:
        _layer_errors[uid] = message
    else:
        _layer_errors.pop(uid, None)


def forget_history(uid: str) -> None:
    """Drop a stack's temporal state (its next frame is computed without history)."""
    rt = _stacks.get(uid)
    if rt is not None:
        rt.states, rt.prev_states, rt.last_frame = {}, {}, None


def forget(uid: str) -> None:
    """Drop everything cached for a stack (topology, rest, masks, history)."""
    _stacks.pop(uid, None)


def forget_masks() -> None:
    """Read every mask (and pin group) again on the next frame: their weights may have changed."""
    for rt in _stacks.values():
        rt.forget_weights()


def forget_written_groups() -> None:
    """After an undo or redo the output's groups may hold other weights: write them whole."""
    for rt in _stacks.values():
        rt.group_levels.clear()


def reset() -> None:
    """Forget every stack (file load, add-on disable)."""
    _stacks.clear()
    _layer_errors.clear()
