"""The add-on's settings, each declared once with its default: ``SETTINGS``.

The PropertyGroup at ``scene.woodscan`` (what the panel draws) holds every
one of them. An operator takes the ones it uses as its own properties of the
same names (``@with_settings(...)``), so a script can pass them; one it was
not given falls back to the scene's setting (``operators._Settings.setting``).
``addon/batch.py`` takes its defaults and choices from here too.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from .core import synth

DEFAULT_WORK_DIR = "//woodscan/"

# The presets are fitter.sim.synth's; these are only their tooltips.
_PRESET_DESCRIPTIONS = {
    "oak": "Red oak, flat-sawn: cathedrals, open earlywood pores, ray dashes",
    "oak_quartered": "Oak, quarter-sawn: straight ring stripes, ray flake",
    "ash": "White ash, flat-sawn: ring-porous, pale",
    "walnut": "Black walnut, flat-sawn: dark, semi-ring-porous",
    "maple": "Curly hard maple: the fibers wave along the grain (tiger stripes)",
    "birdseye": "Bird's eye maple: small dimples of the rings",
    "mahogany": "Mahogany, quarter-sawn ribbon: interlocked grain",
    "tilted": "Oak cut at 18 degrees to the stem: steep fibers, the hard case of the thesis",
}
PRESET_ITEMS = [(name, name.title(), _PRESET_DESCRIPTIONS.get(name, "")) for name in synth.PRESETS]
CAMERA_ITEMS = [
    ("orthographic", "Orthographic", "Every pixel viewed straight down (docs/spec.md section 3)"),
    ("pinhole", "Pinhole", "A perspective camera overhead at the camera height"),
]
RING_ITEMS = [
    ("incidence", "Incidence", "Give the ring by its incidence angle at the sample centre"),
    ("height", "Height", "Give the ring by its height above the sample"),
]
SIMULATION_ITEMS = [
    ("cycles", "Cycles", "Render one frame per LED with Cycles through the exact probe shader"),
    ("numpy", "NumPy", "Evaluate the model directly (fast path, fitter.sim.simulate)"),
]
VARIANT_ITEMS = [
    ("osl", "OSL", "The artist wood BSDF in OSL, from Cycles closures (Cycles, CPU, Open Shading Language on)"),
    ("node_group", "Node group", "The artist wood BSDF as a node group (Cycles and EEVEE)"),
]
EXPORT_ITEMS = [
    ("selected", "Selected objects", "The selected meshes, the scene camera and lights"),
    ("preview", "Preview plane", "A flat sample under one LED, overhead camera"),
]


def _folder(name, description):
    return StringProperty(name=name, subtype="DIR_PATH", options={"PATH_SUPPORTS_BLEND_RELATIVE"}, default="",
                          description=description)


SETTINGS = {
    "work_dir": StringProperty(
        name="Folder", subtype="DIR_PATH", options={"PATH_SUPPORTS_BLEND_RELATIVE"}, default=DEFAULT_WORK_DIR,
        description="Where sample, capture, maps and export folders go (// is the .blend's folder, "
                    "or the working directory while the file is unsaved)"),

    # Sample
    "preset": EnumProperty(name="Preset", items=PRESET_ITEMS, default="oak"),
    "seed": IntProperty(name="Seed", default=0, min=0),
    "size": IntProperty(name="Size", description="Width and height in pixels", default=64, min=8, soft_max=1024),
    "pixel_pitch_mm": FloatProperty(name="Pixel pitch", description="Sample size of one pixel, millimetres",
                                    default=0.1, min=1e-4, soft_max=1.0, precision=4),
    "sample_dir": _folder("Sample maps", "Maps folder of the sample: where Create sample writes the synthetic maps"),

    # Rig
    "led_count": IntProperty(name="LEDs", default=100, min=6, soft_max=400),
    "ring_mode": EnumProperty(name="Ring", items=RING_ITEMS, default="incidence"),
    "incidence_deg": FloatProperty(name="Incidence", description="Degrees from the normal", default=60.0,
                                   min=1.0, max=89.0),
    "ring_height_m": FloatProperty(name="Ring height", default=0.144, min=0.001, unit="LENGTH"),
    "radius_m": FloatProperty(name="Radius", default=0.25, min=0.001, unit="LENGTH"),
    "camera_type": EnumProperty(name="Camera", items=CAMERA_ITEMS, default="orthographic"),
    "camera_height_m": FloatProperty(name="Camera height", default=0.5, min=0.01, unit="LENGTH"),
    "led_intensity": FloatProperty(name="LED intensity", description="Radiant intensity, W/sr", default=1.0,
                                   min=1e-6),
    "noise_relative": FloatProperty(name="Noise", description="Shot-like noise, fraction of each value",
                                    default=0.0, min=0.0, max=1.0),
    "noise_bits": IntProperty(name="Bits", description="Quantise to this many bits (0: off)", default=0,
                              min=0, max=32),

    # Simulate
    "simulation": EnumProperty(name="Renderer", items=SIMULATION_ITEMS, default="cycles"),
    "samples": IntProperty(name="Samples", description="Cycles samples per pixel", default=1, min=1,
                           soft_max=64),
    "capture_dir": _folder("Capture", "Capture folder: Simulate capture writes it, Fit reads it"),

    # Fit
    "maps_dir": _folder("Maps", "Maps folder: Fit writes it, Apply material and Export read it"),
    "fast": BoolProperty(name="Fast", description="The thesis method alone, no refinement", default=False),
    "refine_iterations": IntProperty(name="Refinement", description="Levenberg-Marquardt iterations",
                                     default=8, min=0, max=100),

    # Material
    "variant": EnumProperty(name="Shader", items=VARIANT_ITEMS, default="node_group"),
    "ior": FloatProperty(name="Index", description="Finish index of refraction (0: the maps' own)",
                         default=0.0, min=0.0, soft_max=2.0),
    "coat_roughness": FloatProperty(name="Coat roughness", default=0.2236, min=0.0, max=1.0,
                                    description="Clear coat roughness, Principled's convention (GGX alpha = "
                                                "roughness squared; 0.2236 is the model's alpha 0.05)"),
    "coat_weight": FloatProperty(name="Coat weight", default=1.0, min=0.0, soft_max=2.0),
    "fiber_gain": FloatProperty(name="Fiber gain", default=1.0, min=0.0, soft_max=4.0),
    "diffuse_gain": FloatProperty(name="Diffuse gain", default=1.0, min=0.0, soft_max=4.0),
    "relative_paths": BoolProperty(name="Relative paths", default=True),
    "pack": BoolProperty(name="Pack images", default=False),

    # Export
    "export_what": EnumProperty(name="Export", items=EXPORT_ITEMS, default="selected"),
    "export_dir": _folder("Scene", "Mitsuba scene folder to write"),
    "export_spp": IntProperty(name="Samples", default=64, min=1),
}


def default(name):
    """The default of a setting."""
    return SETTINGS[name].keywords["default"]


def choices(name):
    """The identifiers of an enum setting's items."""
    return [item[0] for item in SETTINGS[name].keywords["items"]]


def with_settings(*names):
    """Class decorator: the settings ``names`` become properties of the class (before its own)."""
    unknown = [name for name in names if name not in SETTINGS]
    if unknown:
        raise KeyError(f"not a Woodscan setting: {', '.join(unknown)}")

    def decorate(cls):
        own = cls.__dict__.get("__annotations__", {})
        cls.__annotations__ = {**{name: SETTINGS[name] for name in names}, **own}
        return cls
    return decorate


@with_settings(*SETTINGS)
class WoodscanSettings(bpy.types.PropertyGroup):
    # The state of a running or finished job, not settings: the panel shows them.
    progress: FloatProperty(name="Progress", subtype="PERCENTAGE", min=0.0, max=100.0, default=0.0)
    progress_label: StringProperty(default="")
    running: StringProperty(default="", description="Operator running in the background, if any")
    report: StringProperty(default="", description="The last fit report, JSON")


classes = (WoodscanSettings,)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.woodscan = bpy.props.PointerProperty(type=WoodscanSettings)


def unregister():
    del bpy.types.Scene.woodscan
    _unregister()
