"""Make docs/wood.md's object gallery: each preset on a turned cylinder at real size, in Cycles.

    .venv/bin/python docs/make_wood_objects.py      # -> docs/img/wood_objects.jpg (a few minutes, 2 cores)

Per preset: its maps (10.24 x 10.24 cm at 128 um: fitter.sim.wood.write_maps) on a
cylinder 6 cm across and 10 cm long lying along x, the grain along its axis, the
UVs in metres (U along the axis, V around it; the tile's seam behind the
object), shown with the artist node group ("Woodscan Wood BSDF",
``shaders.materials.make_material(..., variant="node_group", metres_per_uv=1.0)``)
and its normal map, under the same light for all: one 8 cm square area light 40 cm
away, up and to the left, and a dim grey world. Same camera, samples and
exposure for every panel; view transform Standard. Panels in the order of
``fitter.sim.wood.PRESETS``, four to a row.
"""
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))
import bpy_support  # noqa: E402,F401 - before fitter.formats (the OSL recipe)
import bmesh  # noqa: E402
import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.acquire import hdr  # noqa: E402
from fitter.sim import wood  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

RADIUS, LENGTH = 0.03, 0.10      # m
TILE = 0.1024                    # the maps' size, m
PITCH = 1.28e-4                  # 800 x 800 maps
PANEL = (288, 216)               # pixels per object
SAMPLES = 16
EXPOSURE = 1.0


def cylinder(material, segments=96):
    """The cylinder along x, smooth, UVs in metres: U = x (+ half a tile), V = the arc from the front."""
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=False, segments=segments, radius1=RADIUS, radius2=RADIUS, depth=LENGTH)
    bmesh.ops.rotate(bm, verts=bm.verts, cent=(0, 0, 0), matrix=Matrix.Rotation(math.pi / 2, 3, "Y"))
    uv = bm.loops.layers.uv.new("UVMap")
    for face in bm.faces:
        centre = face.calc_center_median()
        mid = math.atan2(centre.z, -centre.y)       # 0 facing the camera (-y)
        for loop in face.loops:
            co = loop.vert.co
            angle = math.atan2(co.z, -co.y)
            angle += 2 * math.pi * round((mid - angle) / (2 * math.pi))     # no jump inside a face
            loop[uv].uv = (co.x + TILE / 2, angle * RADIUS + TILE / 2)
    mesh = bpy.data.meshes.new("Turned cylinder")
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.materials.append(material)
    obj = bpy.data.objects.new("Turned cylinder", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def stage(scene):
    wscene.setup_render(scene, PANEL[0], PANEL[1], samples=SAMPLES)
    cycles = scene.cycles
    cycles.diffuse_bounces, cycles.glossy_bounces = 1, 1
    cycles.sample_clamp_direct, cycles.sample_clamp_indirect = 10.0, 2.0      # no fireflies at 16 samples
    scene.view_settings.view_transform = "Standard"
    world = scene.world
    world.use_nodes = True
    background = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    background.inputs["Color"].default_value = (0.30, 0.30, 0.30, 1.0)
    background.inputs["Strength"].default_value = 0.12
    cam_data = bpy.data.cameras.new("Gallery camera")
    cam_data.lens = 85.0
    cam = bpy.data.objects.new("Gallery camera", cam_data)
    el = math.radians(18.0)
    distance = 0.30
    cam.location = (0.0, -distance * math.cos(el), distance * math.sin(el))
    cam.rotation_euler = (Vector((0, 0, 0)) - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(cam)
    scene.camera = cam
    light_data = bpy.data.lights.new("Gallery key", "AREA")
    light_data.size = 0.08
    light_data.energy = 0.9
    light = bpy.data.objects.new("Gallery key", light_data)
    az, le = math.radians(-125.0), math.radians(40.0)
    light.location = (0.4 * math.cos(le) * math.cos(az), 0.4 * math.cos(le) * math.sin(az), 0.4 * math.sin(le))
    light.rotation_euler = (Vector((0, 0, 0)) - light.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(light)


def render_preset(name, work):
    maps_dir = work / name
    wood.write_maps(name, 1, int(round(TILE / PITCH)), int(round(TILE / PITCH)), PITCH, maps_dir)
    bpy_support.clean_file()
    scene = bpy.context.scene
    stage(scene)
    material = materials.make_material(maps_dir, "node_group", metres_per_uv=1.0)
    cylinder(material)
    return wscene.render_array(scene, work)


def main():
    started = time.time()
    panels = []
    with tempfile.TemporaryDirectory(prefix="woodscan-gallery-") as tmp:
        for name in wood.PRESETS:
            t0 = time.time()
            image = render_preset(name, Path(tmp))
            panels.append(hdr.linear_to_srgb(np.clip(image * EXPOSURE, 0, 1)))
            print(f"{name}: {time.time() - t0:.1f} s", file=sys.stderr)
    gap = 4
    rows = []
    for k in range(0, len(panels), 4):
        row = panels[k:k + 4] + [np.ones_like(panels[0])] * (4 - len(panels[k:k + 4]))
        rows.append(np.concatenate(sum([[p, np.ones((p.shape[0], gap, 3))] for p in row], [])[:-1], 1))
        rows.append(np.ones((gap, rows[-1].shape[1], 3)))
    picture = np.concatenate(rows[:-1], 0)
    out = ROOT / "docs" / "img" / "wood_objects.jpg"
    formats.write_image(out, np.round(np.clip(picture, 0, 1) * 255).astype(np.uint8))
    print(f"{out} in {time.time() - started:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
