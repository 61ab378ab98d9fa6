"""Where the core packages come from.

The built extension (addon/build.py) carries ``fitter/`` and ``shaders/`` inside
itself, so it runs on a stock Blender; they are imported as sub-packages of the
add-on and never touch ``sys.path``. When the add-on is enabled from the
repository (``addon/`` linked into an extension repository for development),
the packages are the repository's own ``fitter/`` and ``shaders/`` beside it.

Every other module of the add-on reaches the core through this one:
``from .core import fitter, shaders``.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

_HERE = Path(__file__).parent
BUNDLED = (_HERE / "fitter").is_dir()

if BUNDLED:
    fitter = importlib.import_module(f"{__package__}.fitter")
    shaders = importlib.import_module(f"{__package__}.shaders")
    CORE_ROOT = _HERE
else:
    CORE_ROOT = _HERE.resolve().parent
    if not (CORE_ROOT / "fitter").is_dir():
        raise ImportError(f"woodscan: fitter/ is neither bundled in {_HERE} nor in the repository {CORE_ROOT}")
    if str(CORE_ROOT) not in sys.path:
        sys.path.append(str(CORE_ROOT))
    fitter = importlib.import_module("fitter")
    shaders = importlib.import_module("shaders")

# The core modules the add-on uses, imported once here.
formats = importlib.import_module(f"{fitter.__name__}.formats")
synth = importlib.import_module(f"{fitter.__name__}.sim.synth")
rig = importlib.import_module(f"{fitter.__name__}.sim.rig")
simulate = importlib.import_module(f"{fitter.__name__}.sim.simulate")
relief = importlib.import_module(f"{fitter.__name__}.sim.relief")        # the sample's height map
geometry = importlib.import_module(f"{fitter.__name__}.geometry")
fitting = importlib.import_module(f"{fitter.__name__}.fitting")      # the method's options
pipeline = importlib.import_module(f"{fitter.__name__}.pipeline")    # fit_capture
progress = importlib.import_module(f"{fitter.__name__}.progress")
preview = importlib.import_module(f"{fitter.__name__}.preview")
# The rig's Blender pieces (plane, LED, camera, frame render settings); bpy, as the add-on.
rig_scene = importlib.import_module(f"{shaders.__name__}.capture_rig")


def materials():
    """shaders.materials (imported on use: it needs bpy, which the core never imports)."""
    return importlib.import_module(f"{shaders.__name__}.materials")


def mitsuba():
    """fitter.mitsuba (writing a scene needs no Mitsuba install; rendering does)."""
    return importlib.import_module(f"{fitter.__name__}.mitsuba")
