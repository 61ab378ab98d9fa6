"""The Woodscan tab of the 3D View sidebar: Sample, Rig, Simulate, Fit, Material, Export."""
from __future__ import annotations

import json

import bpy

from . import operators


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Woodscan"


class WOODSCAN_PT_main(_Panel, bpy.types.Panel):
    bl_label = "Woodscan"

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.prop(settings, "work_dir")
        if settings.running:
            box = layout.box()
            box.label(text=f"Running: {settings.progress_label}", icon="TIME")
            box.prop(settings, "progress", text="", slider=True)
            box.label(text="ESC cancels")


class WOODSCAN_PT_sample(_Panel, bpy.types.Panel):
    bl_label = "Sample"
    bl_parent_id = "WOODSCAN_PT_main"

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
    bl_parent_id = "WOODSCAN_PT_main"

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
    bl_parent_id = "WOODSCAN_PT_main"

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
        row.enabled = not settings.running
        row.operator(operators.WOODSCAN_OT_simulate_capture.bl_idname, icon="RENDER_ANIMATION")


class WOODSCAN_PT_fit(_Panel, bpy.types.Panel):
    bl_label = "Fit"
    bl_parent_id = "WOODSCAN_PT_main"

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.prop(settings, "capture_dir")
        layout.prop(settings, "maps_dir")
        row = layout.row(align=True)
        row.prop(settings, "fast")
        sub = row.row()
        sub.enabled = not settings.fast
        sub.prop(settings, "refine_iterations")
        row = layout.row()
        row.enabled = not settings.running
        row.operator(operators.WOODSCAN_OT_fit.bl_idname, icon="SHADERFX")
        if settings.running == operators.WOODSCAN_OT_fit.bl_idname:
            layout.prop(settings, "progress", text=settings.progress_label, slider=True)
        self.draw_report(layout, settings)

    @staticmethod
    def draw_report(layout, settings):
        if not settings.report:
            return
        try:
            report = json.loads(settings.report)
        except ValueError:
            return
        box = layout.box()
        box.label(text=f"{report.get('width')}x{report.get('height')}, {report.get('lights')} lights, "
                       f"{report.get('method')}", icon="INFO")
        timings = report.get("timings", {})
        box.label(text=f"{timings.get('total_s', 0):.1f} s, {report.get('pixels_per_second', 0):.0f} px/s")
        cases = report.get("fit_cases", {})
        box.label(text="  ".join(f"{name} {100 * share:.0f}%" for name, share in cases.items()))
        errors = report.get("fit_error_percentiles", {})
        if errors:
            box.label(text=f"fit error p50 {errors.get('p50', 0):.3g}  p95 {errors.get('p95', 0):.3g}")
        grid = box.grid_flow(columns=2, even_columns=True)
        for name in operators.PREVIEW_NAMES:
            image = bpy.data.images.get(f"Woodscan {name}")
            if image is None:
                continue
            cell = grid.column()
            preview = image.preview
            if preview is not None:
                cell.template_icon(icon_value=preview.icon_id, scale=5.0)
            cell.label(text=name.replace("_", " "))


class WOODSCAN_PT_material(_Panel, bpy.types.Panel):
    bl_label = "Material"
    bl_parent_id = "WOODSCAN_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.woodscan
        layout = self.layout
        layout.prop(settings, "maps_dir")
        layout.row().prop(settings, "variant", expand=True)
        col = layout.column(align=True)
        col.prop(settings, "ior")
        col.prop(settings, "coat_roughness")
        col.prop(settings, "coat_weight")
        col.prop(settings, "fiber_gain")
        col.prop(settings, "diffuse_gain")
        row = layout.row()
        row.prop(settings, "relative_paths")
        row.prop(settings, "pack")
        layout.operator(operators.WOODSCAN_OT_apply_material.bl_idname, icon="MATERIAL")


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
    WOODSCAN_PT_sample,
    WOODSCAN_PT_rig,
    WOODSCAN_PT_simulate,
    WOODSCAN_PT_fit,
    WOODSCAN_PT_material,
    WOODSCAN_PT_export,
)
register, unregister = bpy.utils.register_classes_factory(classes)
