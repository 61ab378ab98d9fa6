"""Add-on preferences: the default work folder for new scenes, the libLLVM of the compiled kernels."""
from __future__ import annotations

import bpy

from .properties import DEFAULT_WORK_DIR


class WOODSCAN_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    default_work_dir: bpy.props.StringProperty(
        name="Default folder", subtype="DIR_PATH", default=DEFAULT_WORK_DIR, options={"PATH_SUPPORTS_BLEND_RELATIVE"},
        description="Work folder of scenes that have not set one (// is the .blend's folder)")

    llvm_path: bpy.props.StringProperty(
        name="libLLVM 19", subtype="FILE_PATH", default="",
        description="libLLVM 19 for the fit's compiled kernels (Dr.Jit, if the extension bundles it); empty: "
                    "$DRJIT_LIBLLVM_PATH or the usual places; without one the fit runs on NumPy. Read by the "
                    "first fit of a Blender session")

    def draw(self, context):
        self.layout.prop(self, "default_work_dir")
        self.layout.prop(self, "llvm_path")


classes = (WOODSCAN_AddonPreferences,)
register, unregister = bpy.utils.register_classes_factory(classes)
