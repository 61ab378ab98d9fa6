"""The Woodscan tab of the 3D View sidebar, in the order an artist reads it:

- Material (open): the scan to apply (Load Scan, its previews and report), the shader, the
  placement (UV in metres, UV fills the scan, box; scale, grain rotation, de-repetition) and the
  shader's settings, Apply Material, Make Seamless, Add to Asset Browser;
- Fit: a capture (Import Capture: an .lp file or a capture folder) -> the fit's own output folder;
- Capture simulation (closed): Sample, Rig, Simulate, the synthetic capture for trying the method;
- Export (closed): a Mitsuba 3 scene.

One progress bar, in the top panel, while a job runs (it is drawn, not a property to drag).
"""
from __future__ import annotations

import json

import bpy

from . import operators, scan, scan_ops
from .properties import run_state


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Woodscan"


def _idle(context):
    return not run_state(context).running


class WOODSCAN_PT_main(_Panel, bpy.types.Panel):
    bl_label = "Woodscan"

    def draw(self, context):
        layout = self.layout
        layout.prop(context.scene.woodscan, "work_dir")
        state = run_state(context)
        if state.running:
            box = layout.box()
            box.progress(factor=state.progress / 100.0, type="BAR", text=state.progress_label or "running")
            box.label(text="ESC cancels", icon="CANCEL")


def _previews(layout, prefix):
    grid = layout.grid_flow(columns=2, even_columns=True)
    for name in operators.PREVIEW_NAMES:
        image = bpy.data.images.get(f"{prefix} {name}")
        if image is None:
            continue
        cell = grid.column()
        if image.preview is not None:
            cell.template_icon(icon_value=image.preview.icon_id, scale=5.0)
        cell.label(text=name.replace("_", " "))


def _report(layout, text):
    """A fit report's summary lines (report.json, docs/spec.md section 4)."""
    if not text:
        return
    try:
        report = json.loads(text)
    except ValueError:
        return
    if not report:
        return
    box = layout.box()
    box.label(text=f"{report.get('width')}x{report.get('height')} px, {report.get('lights')} lights, "
                   f"{report.get('method')}", icon="INFO")
    timings = report.get("timings", {})
    box.label(text=f"fitted in {timings.get('total_s', 0):.1f} s ({report.get('pixels_per_second', 0):.0f} px/s)")
    cases = report.get("fit_cases", {})
    if cases:
        box.label(text="  ".join(f"{name.replace('_', ' ')} {100 * share:.0f}%" for name, share in cases.items()))
    errors = report.get("fit_error_percentiles", {})
    if errors:
        box.label(text=f"fit error: median {errors.get('p50', 0):.3g}, 95% under {errors.get('p95', 0):.3g}")


class WOODSCAN_PT_material(_Panel, bpy.types.Panel):
    bl_label = "Material"
    bl_parent_id = "WOODSCAN_PT_main"

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        row = layout.row(align=True)
        row.prop(settings, "scan_dir")
        row = layout.row(align=True)
        row.operator(scan_ops.WOODSCAN_OT_load_scan.bl_idname, icon="FILE_FOLDER")
        fitted = row.operator(scan_ops.WOODSCAN_OT_load_scan.bl_idname, text="Load Fitted Scan", icon="SHADERFX")
        fitted.use_fit_output = True
        if settings.scan_dir:
            layout.label(text=f"Scan: {scan.scan_name(settings.scan_dir)}", icon="TEXTURE")
            _previews(layout, scan.SCAN_PREVIEW_PREFIX)
            _report(layout, settings.scan_report)
        layout.row().prop(settings, "variant", expand=True)
        if settings.variant == "osl":
            warning = scan.osl_warning(context.scene)
            if warning:
                box = layout.box()
                box.alert = True
                for i, part in enumerate(warning.split("; ")):
                    box.label(text=part, icon="ERROR" if i == 0 else "BLANK1")
                box.operator(scan_ops.WOODSCAN_OT_setup_osl_render.bl_idname, icon="SCENE")
        col = layout.column(align=True)
        col.prop(settings, "placement")
        row = col.row()
        row.enabled = settings.placement == "uv_metres"
        row.prop(settings, "metres_per_uv")
        col.prop(settings, "scale")
        col.prop(settings, "grain_rotation_deg")
        col.prop(settings, "derepeat")
        col = layout.column(align=True)
        col.prop(settings, "ior")
        col.prop(settings, "coat_roughness")
        col.prop(settings, "coat_weight")
        col.prop(settings, "fiber_gain")
        col.prop(settings, "diffuse_gain")
        col = layout.column(align=True)
        col.prop(settings, "material_slot")
        row = col.row()
        row.prop(settings, "relative_paths")
        row.prop(settings, "pack")
        col.prop(settings, "mark_asset")
        layout.operator(scan_ops.WOODSCAN_OT_apply_material.bl_idname, icon="MATERIAL")
        row = layout.row(align=True)
        row.operator(scan_ops.WOODSCAN_OT_make_seamless.bl_idname, icon="MOD_ARRAY")
        row.operator(scan_ops.WOODSCAN_OT_mark_asset.bl_idname, icon="ASSET_MANAGER")


class WOODSCAN_PT_fit(_Panel, bpy.types.Panel):
    bl_label = "Fit"
    bl_parent_id = "WOODSCAN_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.prop(settings, "capture_dir")
        layout.operator(scan_ops.WOODSCAN_OT_import_capture.bl_idname, icon="IMPORT")
        layout.prop(settings, "maps_dir")
        row = layout.row(align=True)
        row.prop(settings, "fast")
        sub = row.row()
        sub.enabled = not settings.fast
        sub.prop(settings, "refine_iterations")
        row = layout.row()
        row.enabled = _idle(context)
        row.operator(operators.WOODSCAN_OT_fit.bl_idname, icon="SHADERFX")
        if settings.report:
            _report(layout, settings.report)
            _previews(layout, "Woodscan")


class WOODSCAN_PT_simulation(_Panel, bpy.types.Panel):
    bl_label = "Capture simulation"
    bl_parent_id = "WOODSCAN_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        self.layout.label(text="A synthetic sample under the LED rig, to try the fit", icon="INFO")


class WOODSCAN_PT_sample(_Panel, bpy.types.Panel):
    bl_label = "Sample"
    bl_parent_id = "WOODSCAN_PT_simulation"

    def draw(self, context):
        settings = context.scene.woodscan
        col = self.layout.column(align=True)
        col.prop(settings, "preset")
        col.prop(settings, "seed")
        col.prop(settings, "size")
        col.prop(settings, "pixel_pitch_mm")
        self.layout.operator(operators.WOODSCAN_OT_create_sample.bl_idname, icon="MESH_PLANE")
        if settings.sample_dir:
            self.layout.label(text=settings.sample_dir, icon="FILE_FOLDER")


class WOODSCAN_PT_rig(_Panel, bpy.types.Panel):
    bl_label = "Rig"
    bl_parent_id = "WOODSCAN_PT_simulation"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.woodscan
        col = self.layout.column(align=True)
        col.prop(settings, "led_count")
        col.row().prop(settings, "ring_mode", expand=True)
        col.prop(settings, "incidence_deg" if settings.ring_mode == "incidence" else "ring_height_m")
        col.prop(settings, "radius_m")
        col.prop(settings, "led_intensity")
        col = self.layout.column(align=True)
        col.prop(settings, "camera_type")
        col.prop(settings, "camera_height_m")
        col = self.layout.column(align=True)
        col.prop(settings, "noise_relative")
        col.prop(settings, "noise_bits")
        self.layout.operator(operators.WOODSCAN_OT_build_rig.bl_idname, icon="LIGHT_POINT")


class WOODSCAN_PT_simulate(_Panel, bpy.types.Panel):
    bl_label = "Simulate"
    bl_parent_id = "WOODSCAN_PT_simulation"

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.row().prop(settings, "simulation", expand=True)
        if settings.simulation == "cycles":
            layout.prop(settings, "samples")
        row = layout.row(align=True)
        row.prop(settings, "relief", toggle=True)
        row.prop(settings, "shadows", toggle=True)
        layout.prop(settings, "capture_dir")
        row = layout.row()
        row.enabled = _idle(context)
        row.operator(operators.WOODSCAN_OT_simulate_capture.bl_idname, icon="RENDER_ANIMATION")


class WOODSCAN_PT_export(_Panel, bpy.types.Panel):
    bl_label = "Export"
    bl_parent_id = "WOODSCAN_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.prop(settings, "export_what")
        layout.prop(settings, "export_dir")
        layout.prop(settings, "export_spp")
        layout.operator(operators.WOODSCAN_OT_export_mitsuba.bl_idname, icon="EXPORT")


classes = (
    WOODSCAN_PT_main,
    WOODSCAN_PT_material,
    WOODSCAN_PT_fit,
    WOODSCAN_PT_simulation,
    WOODSCAN_PT_sample,
    WOODSCAN_PT_rig,
    WOODSCAN_PT_simulate,
    WOODSCAN_PT_export,
)
register, unregister = bpy.utils.register_classes_factory(classes)
