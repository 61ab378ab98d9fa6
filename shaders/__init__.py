"""Woodscan shaders: OSL sources (woodscan_probe.osl, woodscan_wood.osl) and the
Blender materials built from them (``shaders.materials``, needs bpy).

The OSL files are plain data; ``osl_source_path`` works without Blender.
"""
from pathlib import Path

SHADER_DIR = Path(__file__).resolve().parent


def osl_source_path(name):
    """Path of ``woodscan_wood.osl`` ("wood") or ``woodscan_probe.osl`` ("probe")."""
    stem = {"wood": "woodscan_wood", "probe": "woodscan_probe"}.get(name, name)
    stem = stem[:-4] if stem.endswith(".osl") else stem
    if stem not in ("woodscan_wood", "woodscan_probe"):
        raise ValueError(f"unknown OSL shader {name!r}; expected 'wood' or 'probe'")
    return SHADER_DIR / f"{stem}.osl"
