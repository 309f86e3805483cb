#!/usr/bin/env bash
# Runs the whole test suite in .venv (Blender as a module, plus the real blender binary where needed).
# pytest exits 5 when it collected no test: that is a failure here too. A skipped test is one too
# (tests/conftest.py): bpy and the blender binary are part of the set-up.
# Two workers (pytest-xdist), a test file each at a time: the files' scene fixtures are built once.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
export FOLDSMOOTH_REQUIRE_ALL=1
export BLENDER_USER_RESOURCES="${BLENDER_USER_RESOURCES:-$(mktemp -d)}"
"$ROOT/.venv/bin/python" -m pytest -q -p no:cacheprovider -n 2 --dist loadfile tests "$@"
rc=$?
if [ "$rc" -eq 5 ]; then echo "test.sh: no tests were collected" >&2; exit 1; fi
exit "$rc"
