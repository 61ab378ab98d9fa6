"""Mitsuba 3: the finished-wood BSDF as a Mitsuba plugin, scene writers, a renderer.

``register()`` adds the plugin type ``woodscan`` (docs/spec.md section 2) to the current Mitsuba
variant; :func:`export_scene` writes a maps folder as a flat sample under a point light,
:func:`export_meshes` writes arbitrary meshes and :func:`render_scene` renders a scene folder.
Modules: ``variants`` (which Mitsuba, LLVM), ``lobes`` (the BSDF's pieces), ``bsdf`` (the class,
loaded per variant by ``plugin.register``), ``scene`` (export and render). Mitsuba itself is
imported lazily, inside functions, so ``import fitter`` works without it. The command is
``python -m fitter mitsuba`` (fitter/cli.py).
"""
from __future__ import annotations

from .plugin import PLUGIN_NAME, register
from .scene import (
    MAPS_SUBDIR, PLACEMENT_KEYS, SCENE_FILE, default_light, export_meshes, export_scene, load_scene, place_mesh,
    render_array, render_scene, write_ply,
)
from .variants import LLVM_CANDIDATES, configure_llvm, find_libllvm, llvm_usable, use_variant
