"""A flat sample under an overhead orthographic camera, as the capture rig sees it.

Used by the fidelity benchmark and the tests. The sample plane lies in z = 0
centred on the origin, so world space is the sample frame of docs/spec.md section 1
(x = +U = image right, y = +V = image up). The plane, the light, the camera
and the frame's render settings are the add-on's rig's (``shaders.capture_rig``).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import bpy
import numpy as np

from shaders import capture_rig  # absolute: this file moves to lab/ (issue 13)


def sample_plane(width_m, height_m, material=None, name="Woodscan Sample"):
    """A plane of width_m x height_m in z = 0 with UVs 0..1 (U along +x)."""
    mesh = capture_rig.plane_mesh(name, width_m, height_m)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if material is not None:
        mesh.materials.append(material)
    return obj


def overhead_camera(width_m, height_m, distance_m=1.0):
    """Orthographic camera looking down -z that frames the sample exactly."""
    data = capture_rig.overhead_camera("Woodscan Camera", "orthographic", max(width_m, height_m), distance_m)
    camera = bpy.data.objects.new("Woodscan Camera", data)
    camera.location = (0.0, 0.0, distance_m)
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera
    return camera


def small_scan(folder, size_px=16):
    """A size_px x size_px synthetic scan (the noise generator's steep "tilted" preset, 1 mm pixels)
    written to ``folder`` unless it is there already; returns ``folder``."""
    from fitter import formats
    from fitter.sim import synth
    folder = Path(folder)
    if not (folder / "maps.json").exists():
        formats.write_maps(synth.synthesize(synth.NOISE_PRESETS.get("tilted", "tilted"), seed=1, width=size_px,
                                            height=size_px, pixel_pitch_m=1e-3), folder)
    return folder


def lit_sample(material, size_m, light_position_m):
    """The sample plane of size_m x size_m with ``material``, the overhead camera framing it and one
    white point light at ``light_position_m``."""
    sample_plane(size_m, size_m, material)
    overhead_camera(size_m, size_m)
    point_light(light_position_m, (1.0, 1.0, 1.0))


def eevee_engine():
    """The render engine identifier of EEVEE in this Blender ("BLENDER_EEVEE_NEXT" in 4.2-4.x, else "BLENDER_EEVEE")."""
    engines = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE"


def setup_render(scene, width_px, height_px, engine="CYCLES", samples=1, threads=2):
    """The capture frame's settings (``capture_rig.frame_render_settings``, Cycles' default pixel
    filter) on ``threads`` threads, a black world and every bounce off; with ``engine`` EEVEE,
    its samples instead."""
    capture_rig.frame_render_settings(scene, width_px, height_px, samples, pixel_filter="BLACKMAN_HARRIS")
    scene.render.engine = engine
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    world = scene.world or bpy.data.worlds.new("Woodscan Black")
    scene.world = world
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        for node in world.node_tree.nodes:
            if node.bl_idname == "ShaderNodeBackground":
                node.inputs["Strength"].default_value = 0.0
    if engine == "CYCLES":
        cycles = scene.cycles
        cycles.diffuse_bounces = cycles.glossy_bounces = cycles.transmission_bounces = 0
        cycles.transparent_max_bounces = 0
        cycles.sample_clamp_direct = cycles.sample_clamp_indirect = 0.0
        cycles.use_light_tree = False
        cycles.seed = 0
    else:
        scene.eevee.taa_render_samples = samples


def point_light(position_m, intensity_rgb, name="Woodscan LED"):
    """A point light of radiant intensity I (W/sr per channel) at ``position_m``, as the rig's LEDs."""
    light = bpy.data.objects.new(name, capture_rig.point_light(name, intensity_rgb))
    light.location = tuple(float(v) for v in position_m)
    bpy.context.scene.collection.objects.link(light)
    return light


def render_array(scene, folder=None):
    """Render the scene and return linear RGB (height, width, 3) float32, row 0 at the top."""
    folder = Path(folder or tempfile.mkdtemp(prefix="woodscan-render-"))
    path = folder / "render.exr"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    try:
        pixels = np.array(image.pixels[:], dtype=np.float32)
        width, height = image.size
        channels = image.channels
    finally:
        bpy.data.images.remove(image)
    pixels = pixels.reshape(height, width, channels)[::-1, :, :3]  # Blender stores bottom row first
    return np.ascontiguousarray(pixels)
