"""Print the reference table of every layer setting, from the add-on's own properties.

    .venv/bin/python scripts/settings_reference.py

One row per setting: the name in the panel, the ``--set`` / Python name, what it does, its unit
and its default (the core's; presets then fill most of them). README.md holds this table;
``tests/test_readme.py`` checks that it is the one this script prints.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _unit(prop) -> str:
    if prop.type == "ENUM":
        return " / ".join(f"`{item.identifier}`" for item in prop.enum_items)
    if prop.type == "BOOLEAN":
        return "on/off"
    if prop.type == "STRING":
        return "vertex group name" if prop.identifier == "mask_group" else "text"
    if getattr(prop, "unit", "NONE") == "LENGTH":
        return "scene units"
    if prop.subtype == "ANGLE":
        return "degrees"
    kind = "whole number" if prop.type == "INT" else "number"
    return f"{kind}, {prop.hard_min:g} to {prop.hard_max:g}"


def _default(prop) -> str:
    if prop.type == "BOOLEAN":
        return "on" if prop.default else "off"
    if prop.type == "ENUM":
        return f"`{prop.default}`"
    if prop.type == "STRING":
        return "(none)" if not prop.default else prop.default
    if prop.subtype == "ANGLE":
        return f"{math.degrees(prop.default):g}°"
    return f"{prop.default:g}"


def table(settings, layer_type) -> str:
    rna = layer_type.bl_rna.properties
    rows = ["| panel | `--set` name | what it does | unit | default |", "|---|---|---|---|---|"]
    for name in settings.NAMES:
        prop = rna[name]
        desc = "The layer's name: its vertex groups are named after it" if name == "name" else prop.description
        rows.append(f"| {prop.name} | `{name}` | {desc} | {_unit(prop)} | {_default(prop)} |")
    return "\n".join(rows)


def main() -> int:
    sys.path.insert(0, str(ROOT))
    import bpy  # noqa: F401  (first: addon_utils comes with it)
    import addon_utils

    addon_utils.enable("foldsmooth_addon", default_set=True)
    from foldsmooth_addon import props, settings

    print(table(settings, props.FOLDSMOOTH_PG_layer))
    return 0


if __name__ == "__main__":
    sys.exit(main())
