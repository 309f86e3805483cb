"""Build the FoldSmooth Blender extension zip with Blender's own extension tool.

    .venv/bin/python scripts/build_extension.py [--output-dir build] [--legacy]

The repository keeps ``blender_manifest.toml`` at its root and the add-on package in
``foldsmooth_addon/``; Blender's tool wants ``__init__.py`` beside the manifest. So this stages a
copy of the package plus the manifest in a temporary directory, runs
``blender_ext.py validate`` on it, then ``blender_ext.py build``, then validates the zip. The tool
is the one inside the ``bpy`` wheel (``<bpy>/<version>/scripts/addons_core/bl_pkg/cli/``), run
as a plain script with this Python; tags are checked against the list Blender itself uses.

Prints the path of the zip on the last line of its output. Exits non-zero when the package is
incomplete or validation or the build fails.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "foldsmooth_addon"
MANIFEST = ROOT / "blender_manifest.toml"
STAGING_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", ".*")


def find_extension_tool() -> tuple[Path, Path | None]:
    """(blender_ext.py, tags.py or None) inside the installed ``bpy`` wheel."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("build_extension: the bpy wheel is not installed in this Python (run scripts/setup.sh)")
    bpy_dir = Path(list(spec.submodule_search_locations)[0])
    tools = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not tools:
        raise SystemExit(f"build_extension: no blender_ext.py under {bpy_dir}")
    tool = tools[-1]
    scripts_dir = tool.parents[3]  # <bpy>/<version>/scripts
    tags = scripts_dir / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return tool, tags if tags.is_file() else None


def run_tool(tool: Path, tags: Path | None, *args: str) -> bool:
    cmd = [sys.executable, str(tool), *args]
    if tags is not None:
        cmd += ["--valid-tags", str(tags)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    for stream in (proc.stdout, proc.stderr):
        if stream.strip():
            print(stream.rstrip())
    return proc.returncode == 0


def stage(staging: Path, manifest: dict, manifest_path: Path) -> Path:
    """Copy the package and the manifest into ``staging/<id>``; returns that directory."""
    if not (PACKAGE / "__init__.py").is_file():
        raise SystemExit(f"build_extension: {PACKAGE / '__init__.py'} is missing; nothing to build")
    source = staging / str(manifest.get("id", "extension"))
    shutil.copytree(PACKAGE, source, ignore=STAGING_IGNORE)
    shutil.copy2(manifest_path, source / "blender_manifest.toml")
    return source


def build_legacy(output_dir: Path) -> int:
    """``foldsmooth_addon-<version>-legacy.zip``: the package folder, as Blender's add-on installer
    wants it (the version from ``bl_info`` is the manifest's)."""
    manifest = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))
    output_dir.mkdir(parents=True, exist_ok=True)
    zip_path = output_dir / f"{PACKAGE.name}-{manifest['version']}-legacy.zip"
    with tempfile.TemporaryDirectory(prefix="foldsmooth_legacy_") as tmp:
        shutil.copytree(PACKAGE, Path(tmp) / PACKAGE.name, ignore=STAGING_IGNORE)
        made = shutil.make_archive(str(zip_path.with_suffix("")), "zip", tmp, PACKAGE.name)
    print(made)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--output-dir", type=Path, default=ROOT / "build",
                    help="where the zip is written (default: build/ in the repository)")
    ap.add_argument("--manifest", type=Path, default=MANIFEST,
                    help="manifest to package (default: blender_manifest.toml at the repository root)")
    ap.add_argument("--legacy", action="store_true",
                    help="build the legacy add-on zip for Blender 3.4-4.1 instead (Preferences > Add-ons > Install)")
    args = ap.parse_args(argv)
    if args.legacy:
        return build_legacy(args.output_dir.resolve())

    manifest_path = args.manifest.resolve()
    if not manifest_path.is_file():
        print(f"build_extension: {manifest_path} not found", file=sys.stderr)
        return 2
    try:
        manifest = tomllib.loads(manifest_path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as ex:
        print(f"build_extension: {manifest_path.name} is not valid TOML: {ex}", file=sys.stderr)
        return 2
    tool, tags = find_extension_tool()
    output_dir = args.output_dir.resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    zip_path = output_dir / f"{manifest.get('id')}-{manifest.get('version')}.zip"

    with tempfile.TemporaryDirectory(prefix="foldsmooth_ext_") as tmp:
        source = stage(Path(tmp), manifest, manifest_path)
        print(f"build_extension: validating {source}")
        if not run_tool(tool, tags, "validate", str(source)):
            print("build_extension: validation failed", file=sys.stderr)
            return 1
        if zip_path.exists():
            zip_path.unlink()
        print(f"build_extension: building into {output_dir}")
        if not run_tool(tool, tags, "build", "--source-dir", str(source), "--output-dir", str(output_dir)):
            print("build_extension: build failed", file=sys.stderr)
            return 1
    if not zip_path.is_file():
        print(f"build_extension: the tool reported success but {zip_path} is missing", file=sys.stderr)
        return 1
    print("build_extension: validating the zip")
    if not run_tool(tool, tags, "validate", str(zip_path)):
        print("build_extension: the built zip does not validate", file=sys.stderr)
        return 1
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
