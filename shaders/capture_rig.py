"""The capture rig in Blender: the sample plane, an LED (a point light of given radiant
intensity), the overhead camera and the render settings of one capture frame.

The one place for these facts. The add-on builds its rig with them
(``addon/scene_data.py``) and renders its capture frames with them
(``addon/capture.py``); the fidelity bench and the shader tests set up their
renders with them too (``lab/blender_scene.py``). Distances are metres; the sample
plane is centred on its object's origin with normal +Z, so the object's local
frame is the sample frame of docs/spec.md section 1 (x = +U = image right, y = +V = up).
"""
from __future__ import annotations

import contextlib
import math

import bpy
import numpy as np

# A Blender point light of power P (W) has radiant intensity P / (4 pi) W/sr.
WATTS_PER_INTENSITY = 4.0 * math.pi


def plane_mesh(name, size_x, size_y):
    """A quad of ``size_x`` x ``size_y`` metres centred at the origin, normal +Z, UVs over [0, 1]^2.

    UV (0, 0) is the sample's bottom-left corner: Blender puts an image's first
    (top) row at v = 1, which is the sample's top edge (y up, docs/spec.md section 1).
    """
    mesh = bpy.data.meshes.new(name)
    hx, hy = 0.5 * size_x, 0.5 * size_y
    mesh.from_pydata([(-hx, -hy, 0), (hx, -hy, 0), (hx, hy, 0), (-hx, hy, 0)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, corner in zip(uv.uv, ((0, 0), (1, 0), (1, 1), (0, 1))):
        loop.vector = corner
    mesh.update()
    return mesh


def point_light(name, intensity_rgb):
    """A point light datablock of radiant intensity ``intensity_rgb`` (W/sr per channel):
    power 4 pi max(I), colour I / max(I), an ideal point (radius 0, no soft falloff)."""
    intensity = np.asarray(intensity_rgb, dtype=np.float64)
    peak = float(intensity.max())
    light = bpy.data.lights.new(name, "POINT")
    light.color = tuple(intensity / peak) if peak > 0 else (1.0, 1.0, 1.0)
    light.energy = WATTS_PER_INTENSITY * peak
    light.shadow_soft_size = 0.0
    with contextlib.suppress(AttributeError):  # Blender < 4.0 has no soft falloff
        light.use_soft_falloff = False
    return light


def point_light_intensity(light):
    """Radiant intensity RGB (W/sr) of a point light datablock."""
    return np.asarray(light.color, dtype=np.float64) * light.energy / WATTS_PER_INTENSITY


def overhead_camera(name, camera, extent_m, height_m):
    """A camera datablock that frames a square of ``extent_m`` seen from ``height_m`` straight above:
    ``camera`` "orthographic" (docs/spec.md section 3) or "pinhole"."""
    data = bpy.data.cameras.new(name)
    if camera == "pinhole":
        data.type = "PERSP"
        data.sensor_fit = "AUTO"
        data.angle = 2.0 * math.atan(0.5 * extent_m / height_m)
    else:
        data.type = "ORTHO"
        data.ortho_scale = extent_m
    data.clip_start = min(0.01, 0.1 * height_m)
    data.clip_end = 10.0 * height_m
    return data


def frame_render_settings(scene, width, height, samples=1, pixel_filter="BOX"):
    """Cycles on the CPU, linear, noiseless, direct light only, one EXR frame of width x height.

    The probe shader (an emission) and the rig's lights render through these;
    the OSL shading system is the material's business (``materials.enable_osl``).
    pixel_filter: Cycles' pixel filter type, a hundredth of a pixel wide. The
    capture's is "BOX"; ``lab/blender_scene.py`` keeps Cycles' default
    "BLACKMAN_HARRIS" (with more than one sample per pixel the 0.01-pixel box
    moves the node group's renders off the model, where Blackman-Harris does not).
    """
    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x, render.resolution_y = width, height
    render.resolution_percentage = 100
    render.pixel_aspect_x = render.pixel_aspect_y = 1.0
    render.film_transparent = False
    render.use_compositing = False
    render.use_sequencer = False
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = samples
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.max_bounces = 0
    # A filter a hundredth of a pixel wide: every sample sees the pixel centre (docs/spec.md section 1).
    cycles.pixel_filter_type = pixel_filter
    cycles.filter_width = 0.01
    view = scene.view_settings
    view.view_transform = "Standard"
    view.look = "None"
    view.exposure = 0.0
    view.gamma = 1.0
    image_settings = render.image_settings
    image_settings.file_format = "OPEN_EXR"
    image_settings.color_mode = "RGB"
    image_settings.color_depth = "32"
    image_settings.exr_codec = "ZIP"


def relief_mesh(name, heights, pitch_m):
    """The sample as geometry: a grid with one vertex at each pixel centre at its height (metres)
    above the plane, and one more ring of vertices outside (the edge heights continued), so the
    whole image lies inside; normal +Z side up, UVs at the pixel centres, smooth shaded.

    heights: (H, W), image row 0 at the top (docs/spec.md section 1). The sample's frame is the
    object's, as for :func:`plane_mesh`. The probe shader shades with the normal map, not with this
    mesh's normals (docs/shaders.md): the mesh places each pixel at its height and casts shadows.
    """
    h = np.pad(np.asarray(heights, np.float64), 1, mode="edge")
    rows, cols = h.shape
    height, width = rows - 2, cols - 2
    col = np.arange(cols) - 1.0
    row = np.arange(rows) - 1.0
    x = (col + 0.5 - width / 2) * pitch_m
    y = (height / 2 - row - 0.5) * pitch_m
    xx, yy = np.meshgrid(x, y)
    verts = np.stack([xx, yy, h], -1).reshape(-1, 3)
    index = np.arange(rows * cols).reshape(rows, cols)
    # Quads counter-clockwise seen from +Z: (r+1, c), (r+1, c+1), (r, c+1), (r, c); row r+1 is lower.
    quads = np.stack([index[1:, :-1], index[1:, 1:], index[:-1, 1:], index[:-1, :-1]], -1).reshape(-1)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.astype(np.float32).ravel())
    mesh.loops.add(len(quads))
    mesh.loops.foreach_set("vertex_index", quads.astype(np.int32))
    faces = len(quads) // 4
    mesh.polygons.add(faces)
    mesh.polygons.foreach_set("loop_start", (4 * np.arange(faces)).astype(np.int32))
    uv_x = (col + 0.5) / width
    uv_y = 1.0 - (row + 0.5) / height
    uvs = np.stack(np.meshgrid(uv_x, uv_y), -1).reshape(-1, 2)[quads]
    layer = mesh.uv_layers.new(name="UVMap")
    layer.uv.foreach_set("vector", uvs.astype(np.float32).ravel())
    mesh.polygons.foreach_set("use_smooth", np.ones(faces, bool))
    mesh.update()
    mesh.validate()
    return mesh
