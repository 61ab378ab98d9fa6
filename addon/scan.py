"""The scan an artist applies, and its material: names, reuse, slots, render settings, the
Asset Browser. The operators around it are ``scan_ops.py``.

The scan is ``scene.woodscan.scan_dir``; the fit writes ``maps_dir`` and never touches it.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import bpy

from . import scene_data
from .core import formats
from .core import materials as shader_materials
from .jobs import quiet_stdout

# The images that show a loaded scan in the panel: "Woodscan Scan <map>".
SCAN_PREVIEW_PREFIX = "Woodscan Scan"
# Group-node and OSL script inputs that a second Apply updates in place.
_GROUP_INPUTS = {"ior": "IOR", "coat_roughness": "Coat Roughness", "coat_weight": "Coat Weight",
                 "fiber_gain": "Fiber Gain", "diffuse_gain": "Diffuse Gain"}
_SCRIPT_INPUTS = {"ior": "Ior", "coat_roughness": "CoatRoughness", "coat_weight": "CoatWeight",
                  "fiber_gain": "FiberGain", "diffuse_gain": "DiffuseGain"}
# make_material's placement arguments (shaders.texturing.set_placement), updated in place too.
PLACEMENT_KEYS = ("metres_per_uv", "scale", "rotation_deg", "box", "derepeat")


def placement(mode, metres_per_uv, scale, rotation_deg, derepeat):
    """make_material's placement arguments for the panel's Placement ``mode`` (properties.PLACEMENT_ITEMS)."""
    return {"metres_per_uv": None if mode == "uv_fill" else float(metres_per_uv), "scale": float(scale),
            "rotation_deg": float(rotation_deg), "box": mode == "box", "derepeat": bool(derepeat)}


def scan_name(maps_dir):
    """What a scan is called: its folder's name, or the folder above for a generic one
    (``walnut/maps`` is "walnut", ``walnut/maps_tiled`` "walnut tiled")."""
    folder = Path(maps_dir)
    name = folder.name
    for generic in ("maps", "tiled"):
        if name == generic or name.startswith(generic + "_") or name.startswith(generic + "-"):
            rest = name[len(generic):].strip("_- ")
            name = " ".join(part for part in (folder.parent.name, rest or ("" if generic == "maps" else generic))
                            if part)
            break
    return name or "scan"


def material_name(maps_dir):
    return f"Woodscan {scan_name(maps_dir)}"


def load_previews(maps_dir, prefix):
    """The maps folder's preview PNGs as images "<prefix> <map>" (reloaded when present)."""
    images = []
    for name in formats.MAP_NAMES:
        path = Path(maps_dir) / "preview" / f"{name}.png"
        if not path.is_file():
            continue
        image_name = f"{prefix} {name}"
        image = bpy.data.images.get(image_name)
        if image is not None and Path(bpy.path.abspath(image.filepath)) == path:
            image.reload()
        else:
            if image is not None:
                bpy.data.images.remove(image)
            image = bpy.data.images.load(str(path))
            image.name = image_name
            if bpy.data.filepath:
                try:
                    image.filepath = bpy.path.relpath(str(path))
                except ValueError:  # another drive (Windows): keep it absolute
                    pass
        if not bpy.app.background:
            image.preview_ensure()
        images.append(image)
    return images


def read_report(maps_dir):
    """The fit report of a maps folder (maps.json's "fit_report"), or {}."""
    try:
        doc = json.loads((Path(maps_dir) / "maps.json").read_text())
        name = doc.get("fit_report")
        return json.loads((Path(maps_dir) / name).read_text()) if name else {}
    except (OSError, ValueError):
        return {}


def scan_folder(operator, context):
    """The scan folder: the operator's or the scene's scan_dir, else the fit's output."""
    value = operator.setting(context, "scan_dir")
    if not value:
        return operator.folder(context, "maps_dir", "maps")
    return scene_data.resolve_dir(value)


# --------------------------------------------------------------------------- render settings

def osl_ready(scene):
    """True if the scene renders OSL script nodes: Cycles, on the CPU, Open Shading Language on."""
    cycles = getattr(scene, "cycles", None)
    return scene.render.engine == "CYCLES" and cycles is not None and cycles.device == "CPU" and cycles.shading_system


def render_settings(scene):
    cycles = scene.cycles
    return scene.render.engine, cycles.device, cycles.shading_system


def restore_render_settings(scene, saved):
    scene.render.engine, scene.cycles.device, scene.cycles.shading_system = saved


def osl_warning(scene):
    """The one line the panel and the operator show when the OSL shader will not render, or ''."""
    if osl_ready(scene):
        return ""
    engine = {"BLENDER_EEVEE_NEXT": "EEVEE", "BLENDER_EEVEE": "EEVEE", "BLENDER_WORKBENCH": "Workbench"}.get(
        scene.render.engine, scene.render.engine.title())
    if scene.render.engine == "CYCLES":
        engine = f"Cycles on the {scene.cycles.device}" + ("" if scene.cycles.shading_system else " without OSL")
    return (f"The OSL shader needs Cycles on the CPU with Open Shading Language; this scene renders with {engine}, "
            f"so it will not show. Use Set Up Cycles for OSL, or the Node group shader")


# --------------------------------------------------------------------------- one material per scan

def find_scan_material(maps_dir):
    """The material made for the scan ``maps_dir`` by an earlier Apply, or None."""
    key = str(Path(maps_dir).resolve())
    for material in bpy.data.materials:
        if material.get("woodscan_maps_dir") == key and material.get("woodscan_variant") in ("osl", "node_group") \
                and material.get("woodscan_role") != "sample":
            return material
    return None


def _update_inputs(material, values):
    """Set the design parameters on an existing scan material's group or script node."""
    for node in material.node_tree.nodes:
        names = _GROUP_INPUTS if node.bl_idname == "ShaderNodeGroup" else \
            _SCRIPT_INPUTS if node.bl_idname == "ShaderNodeScript" else None
        if names is None:
            continue
        for key, socket in names.items():
            if socket in node.inputs and values.get(key) is not None:
                node.inputs[socket].default_value = values[key]


def _material_images(material):
    return [node.image for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeTexImage" and node.image]


def name_images(material, scan):
    """The material's map images named after the scan: "<scan> diffuse" ..., "<scan> normal" (the
    optional normal map)."""
    for image in _material_images(material):
        stem = Path(bpy.path.abspath(image.filepath)).stem if image.filepath else image.name
        if stem in formats.MAP_NAMES or stem == "normal":
            image.name = f"{scan} {stem}"


def _place(material, doc, values):
    """The placement ``values`` (PLACEMENT_KEYS) on the material's Woodscan Mapping node and images."""
    texturing = shader_materials().texturing
    pitch = float(doc.get("pixel_pitch_m", 1e-5))
    texturing.set_placement(material.node_tree, texturing.mapping_node(material.node_tree),
                            (doc["width"] * pitch, doc["height"] * pitch),
                            **{key: values[key] for key in PLACEMENT_KEYS})


def scan_material(maps_dir, variant, values, relative_paths, pack):
    """The material of the scan: the one an earlier Apply made, updated (same variant: the shader's
    settings and the placement, on the BSDF and the Woodscan Mapping node), or rebuilt in its place
    (another variant, or one without a Mapping node: every user of the old one gets the new one, under
    its name). ``values``: make_material's design and placement (PLACEMENT_KEYS) arguments.
    Returns (material, reused)."""
    name = material_name(maps_dir)
    old = find_scan_material(maps_dir)
    # Reused where only inputs change: the same variant, a Mapping node, and built with de-repetition
    # or without as asked (turning it on or off rebuilds the material).
    if old is not None and old.get("woodscan_variant") == variant \
            and shader_materials().texturing.mapping_node(old.node_tree) is not None \
            and shader_materials().built_with_derepeat(old) == bool(values.get("derepeat")):
        _, doc = shader_materials().map_files(maps_dir, validate=True)   # the same checks as a new material
        if values.get("ior") is None:
            values = {**values, "ior": float(doc.get("ior", 1.55))}
        _update_inputs(old, values)
        _place(old, doc, values)
        for image in _material_images(old):
            if image.source == "FILE" and not image.packed_file:
                image.reload()   # a scan fitted again into the same folder
        return old, True
    material = shader_materials().make_material(maps_dir, variant=variant, name=name, relative_paths=relative_paths,
                                                pack=pack, **values)
    if old is not None:
        old.user_remap(material)
        bpy.data.materials.remove(old)
        material.name = name
    name_images(material, scan_name(maps_dir))
    return material, False


def assign(objects, material, slot):
    """Put ``material`` into slot ``slot`` (1-based; 0: the active one) of each object."""
    for obj in objects:
        materials = obj.data.materials
        index = obj.active_material_index if slot == 0 else slot - 1
        while len(materials) <= index:
            materials.append(None)
        if len(obj.material_slots) > index and obj.material_slots[index].link == "OBJECT":
            obj.material_slots[index].material = material
        else:
            materials[index] = material


# --------------------------------------------------------------------------- asset preview

def _preview_uv_unit_m(material):
    """How many metres one UV unit of the preview sphere spans, so the sphere shows ``material`` as the
    material places the scan: its Metres per UV when the scan sits at real size (images REPEAT; box
    projection ignores the UVs), else (the scan fills UV 0..1) one scan's width from maps.json."""
    placed = shader_materials().texturing.placement_of(material.node_tree)
    if placed is not None and placed["metres_per_uv"] is not None:
        return placed["metres_per_uv"]
    try:
        doc = json.loads((Path(material["woodscan_maps_dir"]) / "maps.json").read_text())
        return doc["width"] * float(doc.get("pixel_pitch_m", 1e-5))
    except (KeyError, OSError, ValueError, TypeError):
        return 0.1


def render_preview(material, path, size=128, samples=16):
    """A Cycles render of ``material`` on a 10 cm sphere, lit by a sun and a grey world, into ``path``.
    The sphere's UVs are in the material's own convention (:func:`_preview_uv_unit_m`), so a scan at
    its real size shows at its real size; the material is not changed."""
    import math

    import bmesh
    scene = bpy.data.scenes.new("Woodscan Preview")
    made = []
    try:
        mesh = bpy.data.meshes.new("Woodscan Preview Sphere")
        bm = bmesh.new()
        uv_layer = bm.loops.layers.uv.new("UVMap")
        bmesh.ops.create_uvsphere(bm, u_segments=48, v_segments=24, radius=0.05, calc_uvs=True)
        # calc_uvs spans 0..1 round and pole to pole: in metres, then in the material's UV units, the
        # point facing the camera (-y) at UV 0.5 (the middle of a scan that fills UV 0..1).
        unit = _preview_uv_unit_m(material)
        loops = [loop for face in bm.faces for loop in face.loops]
        u0, v0 = min(loops, key=lambda loop: loop.vert.co.y)[uv_layer].uv
        for loop in loops:
            u, v = loop[uv_layer].uv
            loop[uv_layer].uv = (0.5 + (u - u0) * 2 * math.pi * 0.05 / unit, 0.5 + (v - v0) * math.pi * 0.05 / unit)
        bm.to_mesh(mesh)
        bm.free()
        for polygon in mesh.polygons:
            polygon.use_smooth = True
        mesh.materials.append(material)
        sphere = bpy.data.objects.new("Woodscan Preview Sphere", mesh)
        scene.collection.objects.link(sphere)
        camera_data = bpy.data.cameras.new("Woodscan Preview Camera")
        camera_data.lens = 85
        camera = bpy.data.objects.new("Woodscan Preview Camera", camera_data)
        camera.location = (0.0, -0.279, 0.111)
        camera.rotation_euler = (math.radians(68.2), 0.0, 0.0)
        scene.collection.objects.link(camera)
        scene.camera = camera
        sun_data = bpy.data.lights.new("Woodscan Preview Sun", "SUN")
        sun_data.energy = 4.0
        sun = bpy.data.objects.new("Woodscan Preview Sun", sun_data)
        sun.rotation_euler = (math.radians(50), 0.0, math.radians(-40))
        scene.collection.objects.link(sun)
        world = bpy.data.worlds.new("Woodscan Preview World")
        world.color = (0.25, 0.25, 0.27)
        scene.world = world
        made = [(bpy.data.objects, sphere), (bpy.data.objects, camera), (bpy.data.objects, sun),
                (bpy.data.meshes, mesh), (bpy.data.cameras, camera_data), (bpy.data.lights, sun_data),
                (bpy.data.worlds, world)]
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.shading_system = material.get("woodscan_variant") == "osl"
        scene.cycles.samples = samples
        scene.cycles.use_denoising = False
        scene.cycles.sample_clamp_direct = 4.0      # no fireflies on the silhouette in a 128 px icon
        scene.cycles.sample_clamp_indirect = 2.0
        scene.render.resolution_x = scene.render.resolution_y = size
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = True
        scene.render.image_settings.file_format = "PNG"
        scene.render.image_settings.color_mode = "RGBA"
        scene.render.filepath = str(path)
        with quiet_stdout():
            bpy.ops.render.render(write_still=True, scene=scene.name)
    finally:
        for collection, block in made:
            collection.remove(block)
        bpy.data.scenes.remove(scene)
    return Path(path)


def mark_asset(context, material, size=128):
    """Mark ``material`` as an asset, its preview a Cycles render of it (the scan's name, "Wood" tag)."""
    folder = Path(tempfile.mkdtemp(prefix="woodscan-preview-"))
    try:
        png = render_preview(material, folder / "preview.png", size=size)
        material.asset_mark()
        with context.temp_override(id=material):
            bpy.ops.ed.lib_id_load_custom_preview(filepath=str(png))
        data = material.asset_data
        data.description = f"Woodscan scan {material.get('woodscan_maps_dir', '')}"
        if "Wood" not in data.tags:
            data.tags.new("Wood")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return material
