"""Woodscan for Blender: fit finished-wood BRDF maps from LED-orbit captures
(Savva 2017) and render them.

The add-on is glue: the fitter, simulator and file formats are the
bpy-free ``fitter`` package, the materials come from ``shaders``; see
``core.py`` for where those are found. Panel: View3D > Sidebar > Woodscan.
"""
from __future__ import annotations

# Blender reloads the package on "Reload Scripts"; re-import the sub-modules then.
if "operators" in locals():
    import importlib
    for _name in ("core", "properties", "scene_data", "jobs", "capture", "operators", "scan",
                  "scan_ops", "gui", "preferences"):
        if _name in locals():
            importlib.reload(locals()[_name])

from . import capture, core, gui, jobs, operators, preferences, properties, scan, scan_ops, scene_data  # noqa: E402,F401

_modules = (preferences, properties, operators, scan_ops, gui)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
