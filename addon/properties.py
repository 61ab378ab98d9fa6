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
PLACEMENT_ITEMS = [
    ("uv_metres", "UV in metres", "The scan at its real size (maps.json's pixel pitch x pixels), repeated over "
                                  "the mesh's UV map, whose units are Metres per UV (1: UVs in metres)"),
    ("uv_fill", "UV fills the scan", "One scan stretched over UV 0..1, whatever the mesh's size (the capture "
                                     "rig's sample plane); edges clamped, not repeated"),
    ("box", "Box projection", "No UV map needed: the scan at its real size, repeated, projected along the "
                              "object's own axes (its local coordinates in metres; scaling the object scales "
                              "the wood)"),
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
    "samples": IntProperty(name="Render samples", description="Cycles samples per pixel of each simulated frame",
                           default=1, min=1, soft_max=64),
    "relief": BoolProperty(name="Relief", description="Shade with the sample's height map (its normals)",
                           default=False),
    "shadows": BoolProperty(name="Shadows", description="The height map's cast shadows (Cycles: a shadow "
                            "ray to each LED through the relief mesh)", default=False),
    "capture_dir": _folder("Capture", "Capture folder: Simulate capture writes it, Fit reads it"),

    # Fit
    "maps_dir": _folder("Fit output", "Maps folder the fit writes. Never the scan you apply, unless you "
                                      "load it as the scan (Load Fitted Scan)"),
    "fast": BoolProperty(name="Quick fit", description="The thesis method alone, without the model refinement "
                         "(faster, a little less accurate)", default=False),
    "refine_iterations": IntProperty(name="Refinement steps", description="Levenberg-Marquardt iterations of the "
                                     "model refinement", default=8, min=0, max=100),

    # Material
    "scan_dir": _folder("Scan", "Maps folder of the scan that Apply Material puts on the objects "
                                "(Load Scan sets it; empty: the fit's output)"),
    "variant": EnumProperty(name="Shader", items=VARIANT_ITEMS, default="node_group"),
    "ior": FloatProperty(name="IOR (0 = from the scan)", description="Index of refraction of the finish; "
                         "0 takes the scan's own (maps.json 'ior')", default=0.0, min=0.0, soft_max=2.0),
    "coat_roughness": FloatProperty(name="Coat roughness", default=0.2236, min=0.0, max=1.0,
                                    description="Clear coat roughness, Principled's convention (GGX alpha = "
                                                "roughness squared; 0.2236 is the model's alpha 0.05)"),
    "coat_weight": FloatProperty(name="Coat weight", default=1.0, min=0.0, soft_max=2.0),
    "fiber_gain": FloatProperty(name="Fiber highlight", description="Strength of the fiber highlight "
                                "(the sheen that moves with the grain); 1 = as scanned", default=1.0, min=0.0,
                                soft_max=4.0),
    "diffuse_gain": FloatProperty(name="Base colour", description="Strength of the diffuse colour; 1 = as scanned",
                                  default=1.0, min=0.0, soft_max=4.0),
    "placement": EnumProperty(name="Placement", items=PLACEMENT_ITEMS, default="uv_metres",
                              description="How the scan is laid on the surface"),
    "metres_per_uv": FloatProperty(name="Metres per UV", default=1.0, min=1e-6, soft_min=0.001, soft_max=100.0,
                                   precision=3, description="How many metres one UV unit spans on your meshes "
                                   "(1: UVs in metres; 2: a 2 m face whose UVs span 0..1). Only for UV in metres"),
    "scale": FloatProperty(name="Scale (1 = real size)", default=1.0, min=1e-4, soft_min=0.1, soft_max=10.0,
                           description="Size of the scan on the surface over its real size: 2 makes the wood's "
                                       "features twice as large"),
    "grain_rotation_deg": FloatProperty(name="Grain rotation (degrees)", default=0.0, min=-360.0, max=360.0,
                                        description="Turn the scan and its grain on the surface, counter-clockwise "
                                                    "from the UV map's U direction (box: from the object's axes); "
                                                    "90 runs the grain along V"),
    "derepeat": BoolProperty(name="De-repetition", default=False,
                             description="Hide the repeat on large surfaces: patches of the scan at random offsets, "
                                         "blended (three texture lookups instead of one, so a little slower)"),
    "relative_paths": BoolProperty(name="Relative paths", description="Store the map images relative to the "
                                   ".blend, so the project folder can move", default=True),
    "pack": BoolProperty(name="Pack images", description="Pack the map images into the .blend", default=False),
    "material_slot": IntProperty(name="Slot", description="Material slot to fill, 1 = the first; 0 = each "
                                 "object's active slot (a new one if it has none)", default=0, min=0),
    "setup_render": BoolProperty(name="Set up Cycles for OSL", description="The OSL shader renders only in "
                                 "Cycles on the CPU with Open Shading Language: switch the scene to that. Off: the "
                                 "scene's render settings stay as they are, and the panel warns", default=False),
    "mark_asset": BoolProperty(name="Add to Asset Browser", description="Mark the material as an asset, with a "
                               "rendered preview", default=False),

    # Export
    "export_what": EnumProperty(name="Export", items=EXPORT_ITEMS, default="selected"),
    "export_dir": _folder("Scene", "Mitsuba scene folder to write"),
    "export_spp": IntProperty(name="Mitsuba samples", description="Mitsuba samples per pixel", default=64, min=1),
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
    report: StringProperty(default="", description="The last fit report, JSON")
    scan_report: StringProperty(default="", description="The loaded scan's fit report, JSON")


class WoodscanRunState(bpy.types.PropertyGroup):
    """The state of a running job, on the window manager (``context.window_manager.woodscan_run``):
    Blender does not save the window manager's Python properties, so a file saved mid-run, or a
    run that died, never reopens as "Running"."""
    progress: FloatProperty(name="Progress", subtype="PERCENTAGE", min=0.0, max=100.0, default=0.0)
    progress_label: StringProperty(default="")
    running: StringProperty(default="", description="Operator running in the background, if any")


def run_state(context):
    return context.window_manager.woodscan_run


classes = (WoodscanSettings, WoodscanRunState)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.woodscan = bpy.props.PointerProperty(type=WoodscanSettings)
    bpy.types.WindowManager.woodscan_run = bpy.props.PointerProperty(type=WoodscanRunState)


def unregister():
    del bpy.types.WindowManager.woodscan_run
    del bpy.types.Scene.woodscan
    _unregister()
