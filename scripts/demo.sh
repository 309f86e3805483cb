#!/usr/bin/env bash
# Set up (idempotent) and run the built-in demo: a cloth simulation on two bodies, processed by
# FoldSmooth, with before/after renders and figures in out/demo/.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
"$ROOT/.venv/bin/python" "$ROOT/scripts/demo.py" "$@" 2> >(grep -v "^EGL Error" >&2) | grep -v "^Fra:\|^ *Time:\|^Saved:"
