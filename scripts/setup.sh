#!/usr/bin/env bash
# One-command set-up: Debian's blender/xvfb for real-binary tests, and .venv with the bpy wheel.
# Idempotent: on a ready machine it checks and returns in seconds without downloading.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
REQS="$ROOT/scripts/requirements-dev.txt"

need_apt=()
command -v blender >/dev/null 2>&1 || need_apt+=(blender)
command -v Xvfb >/dev/null 2>&1 || need_apt+=(xvfb)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs)
dpkg -s python3-numpy >/dev/null 2>&1 || need_apt+=(python3-numpy)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${need_apt[*]}"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

find_python311() {
    for cand in python3.11 "$HOME/.pyenv/versions/3.11."*/bin/python3.11 /usr/bin/python3.11; do
        if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; then
            command -v "$cand"; return 0
        fi
    done
    return 1
}

if [ ! -x "$VENV/bin/python" ]; then
    PY="$(find_python311 || true)"
    if [ -z "$PY" ]; then
        echo "setup: installing Debian's python3.11"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3.11 python3.11-venv >/dev/null
        PY=/usr/bin/python3.11
    fi
    echo "setup: creating $VENV with $PY"
    "$PY" -m venv "$VENV"
fi

STAMP="$VENV/.requirements.sha"
WANT="$(sha256sum "$REQS" | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
    echo "setup: installing pinned Python packages into .venv"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r "$REQS"
    echo "$WANT" > "$STAMP"
fi
"$VENV/bin/python" -c 'import bpy, numpy; print("setup: ready: bpy", bpy.app.version_string, "numpy", numpy.__version__)'
