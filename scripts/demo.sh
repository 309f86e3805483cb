#!/usr/bin/env bash
# Set up (idempotent) and run the built-in demo: a skirt simulated on a character by Blender's
# cloth solver, cleaned up through the FoldSmooth add-on (its operators and frame handler), with
# the picture sheet, a timeline strip and video, demo.blend and figures in out/demo/.
# Options go to scripts/demo.py (--help); --docs also refreshes docs/demo_sheet.png.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
# stdout straight through (the progress bars redraw in place); the GPU-less EGL warnings dropped
"$ROOT/.venv/bin/python" "$ROOT/scripts/demo.py" "$@" 2> >(grep -v "^EGL Error" >&2)
