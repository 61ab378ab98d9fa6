"""Operators of the Material panel (``addon/scan.py`` holds what they do): load_scan,
import_capture, apply_material, make_seamless, setup_osl_render, mark_asset."""
from __future__ import annotations

import importlib
import json

import bpy
from bpy.props import BoolProperty, StringProperty

from . import scan, scene_data
from .core import fitter as core_fitter, formats, preview
from .core import materials as shader_materials
from .operators import _OBJECT_NAMES, _Settings, _target_objects
from .properties import with_settings

tile = importlib.import_module(f"{core_fitter.__name__}.tile")
lp = importlib.import_module(f"{core_fitter.__name__}.acquire.lp")


def show_scan(context, maps_dir):
    """Make ``maps_dir`` the scene's scan: its previews in the panel, its fit report beside them."""
    formats.map_paths(maps_dir)     # a maps folder, or one line saying what is wrong
    settings = context.scene.woodscan
    settings.scan_dir = str(maps_dir)
    settings.scan_report = json.dumps(scan.read_report(maps_dir))
    scan.load_previews(maps_dir, scan.SCAN_PREVIEW_PREFIX)


@with_settings("maps_dir")
class WOODSCAN_OT_load_scan(bpy.types.Operator, _Settings):
    """Choose a scan (a maps folder written by Fit or by python -m fitter): the scan Apply Material uses"""
    bl_idname = "woodscan.load_scan"
    bl_label = "Load Scan"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Maps folder", subtype="DIR_PATH",
                              description="The scan's maps folder (it holds maps.json)")
    use_fit_output: BoolProperty(name="The fit's output", default=False,
                                 description="Load the maps folder the last Fit wrote, instead of a chosen one")

    def invoke(self, context, event):
        if self.use_fit_output:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            folder = self.folder(context, "maps_dir", "maps") if self.use_fit_output else \
                scene_data.resolve_dir(self.directory)
            if folder is None:
                raise formats.InputError("choose a maps folder (it holds maps.json)")
            show_scan(context, folder)
        except Exception as exc:
            return self.fail(context, exc)
        self.report({"INFO"}, f"scan {scan.scan_name(folder)}: {folder}")
        return {"FINISHED"}


@with_settings("capture_dir")
class WOODSCAN_OT_import_capture(bpy.types.Operator, _Settings):
    """Bring a real capture in for Fit: a capture folder (capture.json), or an RTI light file (.lp) with
    its photographs, converted into a capture folder"""
    bl_idname = "woodscan.import_capture"
    bl_label = "Import Capture"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="Capture", subtype="FILE_PATH",
                             description="An .lp file, or capture.json inside a capture folder")
    filter_glob: StringProperty(default="*.lp;*.json", options={"HIDDEN"})
    photo_pitch_mm: bpy.props.FloatProperty(name="Photo pixel pitch (mm)", default=0.01, min=1e-4, precision=4,
                                            description="Size of one photograph pixel on the sample (an .lp "
                                                        "file does not say)")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            path = scene_data.resolve_dir(self.filepath)
            if path is None:
                raise formats.InputError("choose an .lp file or a capture folder's capture.json")
            if path.suffix.lower() == ".lp":
                folder = self.folder(context, "capture_dir", "capture")
                lp.capture_from_lp(path, folder, pixel_pitch_m=self.photo_pitch_mm * 1e-3)
            else:
                folder = path.parent if path.is_file() else path
                formats.load_capture(folder)        # a capture folder, checked
        except Exception as exc:
            return self.fail(context, exc)
        context.scene.woodscan.capture_dir = str(folder)
        self.report({"INFO"}, f"capture {folder}: press Fit Maps")
        return {"FINISHED"}


@with_settings("scan_dir", "variant", "ior", "coat_roughness", "coat_weight", "fiber_gain", "diffuse_gain",
               "placement", "metres_per_uv", "scale", "grain_rotation_deg", "derepeat",
               "relative_paths", "pack", "material_slot", "setup_render", "mark_asset")
class WOODSCAN_OT_apply_material(bpy.types.Operator, _Settings):
    """Give the selected objects the scan's wood material at its real size: one material per scan, made on the
    first Apply and reused (its settings and placement updated) on the next, in each object's active material slot"""
    bl_idname = "woodscan.apply_material"
    bl_label = "Apply Material"
    bl_options = {"REGISTER", "UNDO"}

    object_names: _OBJECT_NAMES

    def execute(self, context):
        scene = context.scene
        saved = scan.render_settings(scene)
        variant = self.setting(context, "variant")
        try:
            objects = _target_objects(context, self.object_names)
            maps_dir = scan.scan_folder(self, context)
            ior = self.setting(context, "ior")
            values = {"ior": ior if ior > 0 else None, "coat_roughness": self.setting(context, "coat_roughness"),
                      "coat_weight": self.setting(context, "coat_weight"),
                      "fiber_gain": self.setting(context, "fiber_gain"),
                      "diffuse_gain": self.setting(context, "diffuse_gain"),
                      **scan.placement(self.setting(context, "placement"), self.setting(context, "metres_per_uv"),
                                       self.setting(context, "scale"), self.setting(context, "grain_rotation_deg"),
                                       self.setting(context, "derepeat"))}
            material, reused = scan.scan_material(maps_dir, variant, values,
                                                  self.setting(context, "relative_paths"), self.setting(context, "pack"))
            if self.setting(context, "mark_asset"):
                scan.mark_asset(context, material)
        except Exception as exc:
            return self.fail(context, exc)
        finally:
            # shaders.materials switches the scene to Cycles + OSL for an OSL material: not unasked.
            scan.restore_render_settings(scene, saved)
        if variant == "osl" and self.setting(context, "setup_render"):
            shader_materials().enable_osl(scene)
        scan.assign(objects, material, self.setting(context, "material_slot"))
        missing_uv = [obj.name for obj in objects if not obj.data.uv_layers]
        if missing_uv and not values["box"]:
            self.report({"WARNING"}, f"no UV map on {', '.join(missing_uv)}: the maps need one (or Placement: "
                                     f"Box projection)")
        if variant == "osl" and scan.osl_warning(scene):
            self.report({"WARNING"}, scan.osl_warning(scene))
        self.report({"INFO"}, f"{material.name} ({material['woodscan_variant']}, {'reused' if reused else 'new'}) "
                              f"on {len(objects)} object(s)")
        return {"FINISHED"}


class WOODSCAN_OT_setup_osl_render(bpy.types.Operator):
    """Switch this scene to Cycles on the CPU with Open Shading Language, which the OSL shader needs"""
    bl_idname = "woodscan.setup_osl_render"
    bl_label = "Set Up Cycles for OSL"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        shader_materials().enable_osl(context.scene)
        self.report({"INFO"}, "render: Cycles, CPU, Open Shading Language")
        return {"FINISHED"}


@with_settings("scan_dir")
class WOODSCAN_OT_make_seamless(bpy.types.Operator, _Settings):
    """Write a seamless copy of the scan beside it (<scan>_tiled: python -m fitter tile) and load it as the
    scan, so the maps repeat without a seam"""
    bl_idname = "woodscan.make_seamless"
    bl_label = "Make Seamless"
    bl_options = {"REGISTER", "UNDO"}

    output_dir: StringProperty(name="Output", subtype="DIR_PATH", options={"PATH_SUPPORTS_BLEND_RELATIVE"},
                               description="Maps folder to write (default: beside the scan, <scan>_tiled)")

    def execute(self, context):
        try:
            source = scan.scan_folder(self, context)
            output = scene_data.resolve_dir(self.output_dir) if self.output_dir else \
                source.parent / f"{source.name}_tiled"
            result = tile.tile_folder(source, output, previews=preview.write_previews)
            show_scan(context, output)
        except Exception as exc:
            return self.fail(context, exc)
        self.report({"INFO"}, f"seamless scan {output}: {tile.summary(result)}")
        return {"FINISHED"}


class WOODSCAN_OT_mark_asset(bpy.types.Operator, _Settings):
    """Mark the active object's Woodscan material as an asset, with a rendered preview, for the Asset Browser"""
    bl_idname = "woodscan.mark_asset"
    bl_label = "Add to Asset Browser"
    bl_options = {"REGISTER", "UNDO"}

    material_name: StringProperty(name="Material", description="Material to mark (default: the active object's)")

    def execute(self, context):
        try:
            material = bpy.data.materials.get(self.material_name) if self.material_name else \
                getattr(context.object, "active_material", None)
            if material is None or "woodscan_maps_dir" not in material:
                raise formats.InputError("no Woodscan material: apply one first (or give material_name)")
            scan.mark_asset(context, material)
        except Exception as exc:
            return self.fail(context, exc)
        self.report({"INFO"}, f"{material.name} is an asset")
        return {"FINISHED"}


classes = (
    WOODSCAN_OT_load_scan,
    WOODSCAN_OT_import_capture,
    WOODSCAN_OT_apply_material,
    WOODSCAN_OT_setup_osl_render,
    WOODSCAN_OT_make_seamless,
    WOODSCAN_OT_mark_asset,
)
register, unregister = bpy.utils.register_classes_factory(classes)
