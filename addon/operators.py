"""Operators under ``woodscan.``: create_sample, build_rig, simulate_capture, fit, export_mitsuba
(the Material panel's are ``scan_ops.py``).

Every operator takes its paths and settings as operator properties so scripts
can call it: the settings of ``properties.SETTINGS`` it uses, declared there
once; a property the caller does not set falls back to the scene's
``scene.woodscan`` setting of the same name (what the panel shows).
``execute()`` does the whole job, blocking (scripts, ``blender -b``);
``invoke()`` + ``modal()`` run the long ones (simulate, fit) step by step
under a timer with progress in the panel and the status bar, ESC cancels
(``jobs.LongOperator``; the Cycles capture is ``capture.cycles_capture``).
Errors are reported with ``self.report({'ERROR'}, ...)`` and CANCELLED.
"""
from __future__ import annotations

import dataclasses
import json
import os
import traceback
from pathlib import Path

import bpy
from bpy.props import IntProperty, StringProperty

from . import jobs, scan, scene_data
from .capture import cycles_capture
from .core import fitting, formats, pipeline, preview, relief, rig, simulate, synth
from .core import materials as shader_materials, mitsuba as core_mitsuba
from .properties import DEFAULT_WORK_DIR, with_settings

# Problems a user can fix: reported as one line, no traceback. These are our own checks of
# the input (formats.InputError: FormatError, bad scene set-ups) and the OSError of a file
# (or of the disk under a folder) the user named. Anything else is a bug in Woodscan.
USER_ERRORS = (formats.InputError, OSError)
# The preview PNGs the fit writes, one per map (maps/preview/<name>.png).
PREVIEW_NAMES = formats.MAP_NAMES


def _error_text(exc):
    if isinstance(exc, formats.InputError):
        return " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and formats.user_os_error(exc) is not None:
        return formats.user_os_error(exc)
    # A bug: the traceback on the console, and one line in the report that says so.
    traceback.print_exception(exc)
    detail = " ".join(str(exc).split())[:200]
    return (f"internal error ({type(exc).__name__}: {detail}): a bug in Woodscan, not in the input; please report it "
            f"to the Woodscan developers with the traceback from the console")


def _work_dir(context):
    """The scene's work folder, else the add-on preference's default."""
    work_dir = context.scene.woodscan.work_dir
    if not work_dir:
        addon = context.preferences.addons.get(__package__)
        work_dir = addon.preferences.default_work_dir if addon is not None else DEFAULT_WORK_DIR
    return work_dir


class _Settings:
    """Operator property when the caller gave it, else the scene setting of the same name."""

    def setting(self, context, name):
        settings = context.scene.woodscan
        if self.properties.is_property_set(name) or not hasattr(settings, name):
            return getattr(self, name)
        return getattr(settings, name)

    def folder(self, context, name, default_leaf):
        """An absolute folder path: the operator's, else the scene's, else work_dir/default_leaf."""
        value = self.setting(context, name)
        if not value:
            value = _work_dir(context).rstrip("/\\") + "/" + default_leaf
        return scene_data.resolve_dir(value)

    def fail(self, context, exc):
        message = _error_text(exc)
        self.report({"ERROR"}, message)
        context.window_manager.woodscan_run.running = ""
        return {"CANCELLED"}


# An operator property (not a scene setting) of apply_material and export_mitsuba.
_OBJECT_NAMES = StringProperty(name="Objects", description="Comma-separated names; empty: the selection")


def _target_objects(context, object_names):
    """Mesh objects named in a comma-separated list, else the selected meshes."""
    if object_names.strip():
        objects = []
        for name in (n.strip() for n in object_names.split(",")):
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise formats.InputError(f"no object named {name!r}")
            objects.append(obj)
    else:
        objects = list(context.selected_objects)
    meshes = [obj for obj in objects if obj.type == "MESH"]
    if not meshes:
        raise formats.InputError("select at least one mesh object (or give object_names)")
    return meshes


# --------------------------------------------------------------------------- sample

@with_settings("preset", "seed", "size", "pixel_pitch_mm", "sample_dir")
class WOODSCAN_OT_create_sample(bpy.types.Operator, _Settings):
    """Make synthetic wood maps (or use a maps folder) and a sample plane showing them"""
    bl_idname = "woodscan.create_sample"
    bl_label = "Create Sample"
    bl_options = {"REGISTER", "UNDO"}

    # Not the scene's maps_dir (the fit's output): a maps folder to show instead of synthesising one.
    maps_dir: StringProperty(name="Existing maps", subtype="DIR_PATH", options={"PATH_SUPPORTS_BLEND_RELATIVE"},
                             description="Use this maps folder instead of synthesising one")

    def execute(self, context):
        settings = context.scene.woodscan
        try:
            existing = scene_data.resolve_dir(self.maps_dir) if self.maps_dir else None
            if existing is not None:
                maps = formats.load_maps(existing)
                folder = existing
            else:
                size = self.setting(context, "size")
                pitch_m = self.setting(context, "pixel_pitch_mm") * 1e-3
                maps = synth.synthesize(self.setting(context, "preset"), self.setting(context, "seed"),
                                        size, size, pixel_pitch_m=pitch_m)
                folder = self.folder(context, "sample_dir", "sample")
                formats.write_maps(maps, folder, previews=preview.write_previews)
            material = shader_materials().make_material(folder, variant="node_group", name="Woodscan Sample",
                                                        relative_paths=True)
            material["woodscan_role"] = "sample"     # the sample plane's own, not a scan's (scan.find_scan_material)
            sample = scene_data.make_sample(context, folder, maps.width, maps.height, maps.pixel_pitch_m, material)
        except Exception as exc:
            return self.fail(context, exc)
        settings.sample_dir = str(folder)
        for obj in context.selected_objects:
            obj.select_set(False)
        sample.select_set(True)
        context.view_layer.objects.active = sample
        self.report({"INFO"}, f"sample {maps.width}x{maps.height} in {folder}")
        return {"FINISHED"}


# --------------------------------------------------------------------------- rig

@with_settings("led_count", "ring_mode", "incidence_deg", "ring_height_m", "radius_m", "camera_type",
               "camera_height_m", "led_intensity")
class WOODSCAN_OT_build_rig(bpy.types.Operator, _Settings):
    """Build the LED hoop around the sample: one point light per LED, and the camera"""
    bl_idname = "woodscan.build_rig"
    bl_label = "Build Rig"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            sample = scene_data.find_sample(context.scene)
            if sample is None:
                raise formats.InputError("no Woodscan sample in the scene (run Create sample first)")
            width, height, pitch = scene_data.sample_grid(sample)
            by_height = self.setting(context, "ring_mode") == "height"
            ring = rig.Ring(count=self.setting(context, "led_count"),
                            incidence_deg=None if by_height else self.setting(context, "incidence_deg"),
                            height_m=self.setting(context, "ring_height_m") if by_height else None,
                            radius_m=self.setting(context, "radius_m"))
            hoop = rig.Rig(rings=[ring], camera=self.setting(context, "camera_type"),
                           camera_height_m=self.setting(context, "camera_height_m"),
                           width=width, height=height, pixel_pitch_m=pitch,
                           intensity=self.setting(context, "led_intensity"), values="radiance")
            leds, camera = scene_data.build_rig(context, hoop, sample)
        except Exception as exc:
            return self.fail(context, exc)
        self.report({"INFO"}, f"rig: {len(leds)} LEDs, {camera.data.type.lower()} camera")
        return {"FINISHED"}


# --------------------------------------------------------------------------- simulate

def _rings_from_settings(settings):
    """The ring as set in the panel, recorded in capture.json's "simulated" block."""
    by_height = settings.ring_mode == "height"
    return [rig.Ring(count=settings.led_count, incidence_deg=None if by_height else settings.incidence_deg,
                     height_m=settings.ring_height_m if by_height else None, radius_m=settings.radius_m)]


@with_settings("capture_dir", "simulation", "samples", "noise_relative", "noise_bits", "relief", "shadows")
class WOODSCAN_OT_simulate_capture(bpy.types.Operator, _Settings, jobs.LongOperator):
    """Render the capture of the sample under every LED of the rig (one frame per LED)"""
    bl_idname = "woodscan.simulate_capture"
    bl_label = "Simulate Capture"
    bl_options = {"REGISTER"}

    noise_seed: IntProperty(name="Noise seed", default=0, min=0)

    def prepare(self, context):
        geometry = scene_data.scene_rig(context.scene)
        maps_dir = Path(geometry["sample"]["woodscan_maps"]) if "woodscan_maps" in geometry["sample"] else None
        if maps_dir is None:
            raise formats.InputError(f"sample {geometry['sample'].name!r} has no maps folder")
        maps = formats.load_maps(maps_dir)
        if (maps.width, maps.height) != (geometry["width"], geometry["height"]):
            raise formats.InputError(f"{maps_dir}: maps are {maps.width}x{maps.height}, the sample plane is "
                             f"{geometry['width']}x{geometry['height']} (run Create sample again)")
        noise = simulate.Noise(relative=self.setting(context, "noise_relative"),
                               bits=self.setting(context, "noise_bits"), seed=self.noise_seed)
        folder = self.folder(context, "capture_dir", "capture")
        formats.check_output_folder(folder, [maps_dir])   # the -o rules (docs/input_checks.md), before any render
        return {"geometry": geometry, "maps": maps, "maps_dir": maps_dir, "noise": noise,
                "folder": folder,
                "method": self.setting(context, "simulation"), "samples": self.setting(context, "samples"),
                "rings": _rings_from_settings(context.scene.woodscan), "surface": self._surface(context, maps)}

    def _surface(self, context, maps):
        """The relief.Relief of the Relief and Shadows settings, checked against the maps; None: flat."""
        normals, shadows = self.setting(context, "relief"), self.setting(context, "shadows")
        if not (normals or shadows):
            return None
        surface = relief.Relief(normals=normals, shadows=shadows)
        surface.check(maps)
        return surface

    def _numpy(self, params, progress):
        geometry = params["geometry"]
        return simulate.simulate_lights(params["maps"], geometry["lights"], geometry["camera_json"], "radiance",
                                        params["noise"], params["folder"], progress=progress,
                                        extra={"renderer": "numpy", "rings": [dataclasses.asdict(r) for r in params["rings"]]},
                                        inputs=[params["maps_dir"]], surface=params["surface"])

    def start(self, context, params):
        if params["method"] == "numpy":
            return jobs.ThreadJob(lambda progress: self._numpy(params, progress))
        return jobs.GeneratorJob(cycles_capture(context, params))

    def run(self, context, params, reporter):
        if params["method"] == "numpy":
            return self._numpy(params, reporter)
        steps = cycles_capture(context, params)
        while True:
            try:
                reporter(*next(steps))
            except StopIteration as stop:
                return stop.value

    def finish(self, context, params, result):
        context.scene.woodscan.capture_dir = str(result)
        count = len(params["geometry"]["lights"])
        return f"capture of {count} LEDs ({params['method']}) in {result}"


# --------------------------------------------------------------------------- fit

def load_previews(maps_dir):
    """The fit's preview PNGs as images "Woodscan <map>" (reloaded when present)."""
    return scan.load_previews(maps_dir, "Woodscan")


@with_settings("capture_dir", "maps_dir", "fast", "refine_iterations")
class WOODSCAN_OT_fit(bpy.types.Operator, _Settings, jobs.LongOperator):
    """Fit wood BRDF maps to a capture (runs in the background, ESC cancels)"""
    bl_idname = "woodscan.fit"
    bl_label = "Fit Maps"
    bl_options = {"REGISTER"}

    def prepare(self, context):
        maps_dir = self.folder(context, "maps_dir", "maps")
        scan_dir = scene_data.resolve_dir(context.scene.woodscan.scan_dir)
        if scan_dir is not None and Path(os.path.realpath(scan_dir)) == Path(os.path.realpath(maps_dir)):
            raise formats.InputError(f"{maps_dir}: is the scan the Material panel applies; give the fit another "
                                     f"output folder (Fit output)")
        capture_dir = self.folder(context, "capture_dir", "capture")
        capture = formats.load_capture(capture_dir)  # bad input fails here, before any thread starts
        iterations = 0 if self.setting(context, "fast") else self.setting(context, "refine_iterations")
        formats.check_output_folder(maps_dir, capture.input_paths())   # the -o rules, before any work
        addon = context.preferences.addons.get(__package__)
        llvm = bpy.path.abspath(addon.preferences.llvm_path) if addon is not None and addon.preferences.llvm_path else ""
        if llvm:                          # read when Dr.Jit is first loaded (fitter.kernels), once a session
            os.environ["DRJIT_LIBLLVM_PATH"] = llvm
        return {"capture": capture, "maps_dir": maps_dir,
                "options": fitting.thesis_options() if iterations == 0 else fitting.FitOptions(refine_iterations=iterations)}

    def _fit(self, params, progress):
        # The maps go to the folder band by band: Blender's memory stays that of a band.
        # Kernels: Dr.Jit LLVM where drjit imports and libLLVM 19 loads, NumPy otherwise (docs/kernels.md).
        return pipeline.fit_capture(params["capture"], params["maps_dir"], params["options"], progress=progress,
                                    keep_maps=False, run=pipeline.RunOptions(backend="auto"))

    def start(self, context, params):
        return jobs.ThreadJob(lambda progress: self._fit(params, progress))

    def run(self, context, params, reporter):
        return self._fit(params, reporter)

    def finish(self, context, params, result):
        _maps, report = result
        settings = context.scene.woodscan
        settings.maps_dir = str(params["maps_dir"])
        settings.report = json.dumps(report)
        load_previews(params["maps_dir"])
        for warning in report.get("warnings", []):
            self.report({"WARNING"}, warning)
        seconds = report.get("timings", {}).get("total_s", 0.0)
        return (f"fitted {report['width']}x{report['height']} from {report['lights']} lights in "
                f"{seconds:.1f}s -> {params['maps_dir']}")


# --------------------------------------------------------------------------- export

@with_settings("maps_dir", "export_dir", "export_what", "export_spp")
class WOODSCAN_OT_export_mitsuba(bpy.types.Operator, _Settings):
    """Write a Mitsuba 3 scene: the selected objects wearing the maps, or a preview plane"""
    bl_idname = "woodscan.export_mitsuba"
    bl_label = "Export Mitsuba"
    bl_options = {"REGISTER"}

    object_names: _OBJECT_NAMES

    def execute(self, context):
        try:
            maps_dir = self.folder(context, "maps_dir", "maps")
            scene_dir = self.folder(context, "export_dir", "mitsuba")
            formats.check_output_folder(scene_dir, [maps_dir])   # the -o rules, before anything is built
            spp = self.setting(context, "export_spp")
            mitsuba = core_mitsuba()
            if self.setting(context, "export_what") == "preview":
                path = mitsuba.export_scene(maps_dir, scene_dir, spp=spp)
            else:
                scene = context.scene
                objects = _target_objects(context, self.object_names)
                depsgraph = context.evaluated_depsgraph_get()
                meshes = [scene_data.mesh_dict(obj, depsgraph) for obj in objects]
                texturing = shader_materials().texturing
                for obj, mesh in zip(objects, meshes):      # the scan placed as each object's material places it
                    material = obj.active_material
                    mesh["placement"] = (texturing.placement_of(material.node_tree)
                                         if material is not None and material.node_tree is not None else None)
                    if mesh["placement"] and mesh["placement"]["derepeat"]:
                        self.report({"WARNING"}, f"{obj.name}: de-repetition is not exported; the Mitsuba "
                                                 "scene repeats the scan")
                lights = scene_data.light_dicts(scene)
                if not lights:
                    raise formats.InputError("the scene has no point or sun light to export (LEDs are left out)")
                settings = context.scene.woodscan
                resolution = (int(scene.render.resolution_x * scene.render.resolution_percentage / 100),
                              int(scene.render.resolution_y * scene.render.resolution_percentage / 100))
                path = mitsuba.export_meshes(scene_dir, meshes, scene_data.camera_dict(scene), lights, maps_dir,
                                             spp=spp, resolution=resolution,
                                             coat_roughness=settings.coat_roughness ** 2,  # GGX alpha
                                             coat_weight=settings.coat_weight)
        except Exception as exc:
            return self.fail(context, exc)
        context.scene.woodscan.export_dir = str(scene_dir)
        self.report({"INFO"}, f"Mitsuba scene {path}")
        return {"FINISHED"}


classes = (
    WOODSCAN_OT_create_sample,
    WOODSCAN_OT_build_rig,
    WOODSCAN_OT_simulate_capture,
    WOODSCAN_OT_fit,
    WOODSCAN_OT_export_mitsuba,
)
register, unregister = bpy.utils.register_classes_factory(classes)
