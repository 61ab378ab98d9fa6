"""Build the Woodscan extension zip: addon/ with fitter/ and shaders/ bundled inside.

    .venv/bin/python addon/build.py [--output-dir out] [--staging build/woodscan] [--drjit-wheel WHEEL]

Copies the add-on, ``fitter/`` and ``shaders/`` into a staging folder, checks
the manifest with Blender's ``blender_ext.py validate`` and runs
``blender_ext.py build``; prints the zip's path. ``blender_ext.py`` is found in
the bpy module (without importing it) or given with ``--blender-ext``; with
neither, a ``blender`` on PATH runs ``blender --command extension build``.

``--drjit-wheel``: bundle Dr.Jit's wheel (``pip download drjit==1.5.0 --no-deps``, cp311 for
Blender's Python 3.11) so that the add-on's fits run on the compiled kernels where a libLLVM 19
loads (docs/kernels.md); the extension is then for that wheel's platform only. Without it the
extension is NumPy-only and platform-independent.
"""
from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ADDON_DIR = REPO_ROOT / "addon"
CORE_PACKAGES = ("fitter", "shaders")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.oso", ".*")
# Files of addon/ that run from the repository only (they find it beside addon/), not in the zip;
# blender_manifest.toml's paths_exclude_pattern lists them too.
REPOSITORY_ONLY = ("build.py", "batch.py")


def find_blender_ext():
    """blender_ext.py inside the installed bpy module, or None."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    return None


WHEEL_PLATFORMS = {"manylinux": ("x86_64", "linux-x64"), "macosx": ("arm64", "macos-arm64"),
                   "win": ("amd64", "windows-x64")}


def wheel_platform(wheel):
    """Blender's platform name of a wheel file (drjit-1.5.0-cp311-cp311-manylinux_..._x86_64.whl: linux-x64)."""
    tag = Path(wheel).name[:-len(".whl")].split("-")[-1]
    for prefix, (machine, platform) in WHEEL_PLATFORMS.items():
        if tag.startswith(prefix) and tag.endswith(machine):
            return platform
    raise SystemExit(f"build: {wheel}: a wheel for no platform Blender names (linux-x64, macos-arm64, windows-x64)")


def bundle_wheels(staging, wheels):
    """Copy ``wheels`` into staging/wheels and name them, and their platforms, in the staged manifest."""
    if not wheels:
        return
    for wheel in wheels:
        if not Path(wheel).is_file() or not str(wheel).endswith(".whl"):
            raise SystemExit(f"build: {wheel}: not a wheel file")
    (staging / "wheels").mkdir()
    for wheel in wheels:
        shutil.copy2(wheel, staging / "wheels" / Path(wheel).name)
    manifest = staging / "blender_manifest.toml"
    lines = manifest.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("license")) + 1
    names = ", ".join(f'"./wheels/{Path(w).name}"' for w in wheels)
    platforms = ", ".join(f'"{p}"' for p in sorted({wheel_platform(w) for w in wheels}))
    lines[at:at] = ["", "# Dr.Jit for the compiled kernels (addon/build.py --drjit-wheel)", f"wheels = [{names}]",
                    f"platforms = [{platforms}]"]
    manifest.write_text("\n".join(lines) + "\n")


def stage(staging, wheels=()):
    """Fill ``staging`` with the add-on and the core packages (and ``wheels``); return it."""
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    from fitter import formats
    staging = Path(staging)
    try:   # the -o rules: only a staging folder this script wrote is replaced
        formats.check_output_folder(staging, [ADDON_DIR, *(REPO_ROOT / p for p in CORE_PACKAGES)])
    except formats.FormatError as exc:
        raise SystemExit(f"build: {exc}") from None
    with formats.atomic_folder(staging) as new:
        shutil.copytree(ADDON_DIR, new, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.oso", ".*", *REPOSITORY_ONLY))
        for package in CORE_PACKAGES:
            if not (REPO_ROOT / package / "__init__.py").is_file():
                raise SystemExit(f"build: {REPO_ROOT / package} is not a Python package")
            shutil.copytree(REPO_ROOT / package, new / package, ignore=IGNORE)
        bundle_wheels(new, wheels)
    return staging


def build(output_dir=REPO_ROOT / "out", staging=REPO_ROOT / "build" / "woodscan", blender_ext=None, python=None,
          wheels=()):
    """Stage, validate and build; return the zip's path."""
    staging = stage(staging, wheels)
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    blender_ext = blender_ext or find_blender_ext()
    python = python or sys.executable
    if blender_ext is not None:
        commands = [[python, str(blender_ext), "validate", str(staging)],
                    [python, str(blender_ext), "build", "--source-dir", str(staging), "--output-dir", str(output_dir)]]
    elif shutil.which("blender"):
        commands = [["blender", "--command", "extension", "validate", str(staging)],
                    ["blender", "--command", "extension", "build", "--source-dir", str(staging),
                     "--output-dir", str(output_dir)]]
    else:
        raise SystemExit("build: no blender_ext.py (install the bpy module or pass --blender-ext) and no blender on PATH")
    for command in commands:
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"build: {' '.join(command[1:3])} failed:\n{result.stdout}{result.stderr}")
    version = next(line.split("=", 1)[1].strip().strip('"') for line in
                   (staging / "blender_manifest.toml").read_text().splitlines() if line.startswith("version"))
    zip_path = output_dir / f"woodscan-{version}.zip"
    if not zip_path.is_file():
        raise SystemExit(f"build: expected {zip_path} was not written")
    return zip_path


def main(argv=None):
    parser = argparse.ArgumentParser(description="Build the Woodscan extension zip.")
    parser.add_argument("--output-dir", default=str(REPO_ROOT / "out"))
    parser.add_argument("--staging", default=str(REPO_ROOT / "build" / "woodscan"))
    parser.add_argument("--blender-ext", help="path of Blender's blender_ext.py")
    parser.add_argument("--drjit-wheel", action="append", default=[], metavar="WHEEL",
                        help="bundle this Dr.Jit wheel (cp311) for the compiled kernels; repeat for more platforms")
    args = parser.parse_args(argv)
    print(build(args.output_dir, args.staging, args.blender_ext, wheels=args.drjit_wheel))
    return 0


if __name__ == "__main__":
    sys.exit(main())
