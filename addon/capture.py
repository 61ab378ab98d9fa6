"""The Cycles capture: one frame per LED through the exact probe shader, written as a capture folder.

Main-thread work (it touches bpy), cut into steps: the interactive Simulate
Capture runs it one frame per timer tick (``jobs.GeneratorJob``), the
blocking path runs it to the end.
"""
from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path

import bpy

import numpy as np

from .core import formats, materials as shader_materials, relief, rig_scene, simulate
from .core import geometry as frames
from .jobs import quiet_stdout


def cycles_capture(context, params):
    """Render one Cycles frame per LED through the exact probe shader; write the capture.

    A generator: yields (done, total, label) after each frame, returns the folder.
    The frames render in a throw-away scene holding only the sample (with the
    probe material) and the rig camera; the probe is an emission shader, so the
    LEDs themselves are not rendered. Closing the generator (ESC) removes all of it.

    With ``params["surface"]`` (a relief.Relief) the sample is its height map as a mesh
    (``rig_scene.relief_mesh``): the probe shades with the normal map and, with shadows,
    traces a ray to the LED through that mesh (docs/shaders.md, "Relief in the capture").
    """
    geometry, maps, noise = params["geometry"], params["maps"], params["noise"]
    surface = params.get("surface")
    if surface is not None:
        surface.check(maps)
        maps = relief.scaled(maps, surface.scale)
    lights, sample, camera = geometry["lights"], geometry["sample"], geometry["camera"]
    materials = shader_materials()
    scene = context.scene
    # make_material(variant="probe") switches the current scene to Cycles + OSL; undo that after.
    saved = (scene.render.engine, scene.cycles.shading_system, scene.cycles.device)
    probe = materials.make_material(params["maps_dir"], variant="probe", name="Woodscan Probe",
                                    relative_paths=False)
    scene.render.engine, scene.cycles.shading_system, scene.cycles.device = saved
    # The probe is seen by camera rays only: no light sampling of its emission (with a fine relief
    # mesh, Cycles would otherwise build a light of every triangle, every frame).
    probe.cycles.emission_sampling = "NONE"
    render_dir = Path(tempfile.mkdtemp(prefix="woodscan-frames-"))
    capture_scene = bpy.data.scenes.new("Woodscan Capture")
    if surface is None:
        mesh = sample.data.copy()
    else:
        mesh = rig_scene.relief_mesh("Woodscan Relief", maps.extra["height"], maps.pixel_pitch_m)
        normals = relief.surface_normals(maps, 0, maps.height) if surface.normals else \
            np.broadcast_to(np.float32([0, 0, 1]), (maps.height, maps.width, 3))
        formats.write_image(render_dir / "normal.exr", frames.encode_normal(normals), dtype="float")
        materials.set_probe_relief(probe, render_dir / "normal.exr", surface.shadows, maps.pixel_pitch_m)
    mesh.materials.clear()
    mesh.materials.append(probe)
    probe_sample = bpy.data.objects.new("Woodscan Probe Sample", mesh)
    try:
        capture_scene.collection.objects.link(probe_sample)
        probe_sample.matrix_world = sample.matrix_world
        capture_scene.collection.objects.link(camera)
        capture_scene.camera = camera
        rig_scene.frame_render_settings(capture_scene, geometry["width"], geometry["height"], params["samples"])
        materials.enable_osl(capture_scene)   # the probe is an OSL shader
        total = len(lights) + 1
        for index, light in enumerate(lights):
            # The probe takes the LED in world space; capture.json has it in the sample frame.
            position_world = geometry["led_objects"][index].matrix_world.translation
            materials.set_probe_light(probe, tuple(position_world), light.intensity)
            capture_scene.frame_current = index + 1
            capture_scene.render.filepath = str(render_dir / light.file)
            with quiet_stdout():     # not one "Saved:" line per LED
                bpy.ops.render.render(write_still=True, scene=capture_scene.name)
            yield index + 1, total, "render"
        images = [formats.read_image(render_dir / light.file, size=(geometry["width"], geometry["height"]))
                  for light in lights]
        simulate.write_capture(params["folder"], maps, lights, geometry["camera_json"], "radiance", images, noise,
                               dtype="half", extra={"renderer": "cycles", "samples": params["samples"],
                                                    "rings": [dataclasses.asdict(r) for r in params["rings"]]},
                               inputs=[params["maps_dir"]], surface=surface)
        yield total, total, "write"
        return Path(params["folder"])
    finally:
        bpy.data.objects.remove(probe_sample)
        bpy.data.meshes.remove(mesh)
        bpy.data.scenes.remove(capture_scene)
        bpy.data.materials.remove(probe)
        shutil.rmtree(render_dir, ignore_errors=True)
