"""Before / after picture of a scan on a plank: as the material placed it before issue 15 (the scan
stretched over UV 0..1, EXTEND) and at its real size (pixel pitch), tiled with de-repetition.

A bevelled 60 x 12 x 2.5 cm plank with box UVs in metres, seen from 12 degrees above its top face,
a grey world and a 30 cm area light; Cycles, node group (``--variant osl`` for the OSL).

Run:  .venv/bin/python tests/bench/placement_picture.py [--samples 16] [--out out/bench/placement.png]
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import bpy_support  # noqa: E402,F401 - must come before fitter.formats (OSL recipe)
import bmesh  # noqa: E402
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import material_objects  # noqa: E402 - its box UVs and camera aim
from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 640, 240


def plank(material):
    bm = bmesh.new()
    dims = (0.6, 0.12, 0.025)
    bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.scale(bm, vec=dims, verts=bm.verts)
    bmesh.ops.bevel(bm, geom=list(bm.edges), offset=0.004, segments=4, affect="EDGES", profile=0.5)
    bm.normal_update()
    material_objects._box_uvs(bm, 1.0)  # UVs in metres
    mesh = bpy.data.meshes.new("plank")
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.materials.append(material)
    obj = bpy.data.objects.new("plank", mesh)
    bpy.context.scene.collection.objects.link(obj)


def render(maps_dir, variant, samples, work, **placement):
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, WIDTH, HEIGHT, samples=samples)
    scene.cycles.diffuse_bounces = scene.cycles.glossy_bounces = 1
    scene.world.color = (0.25, 0.25, 0.25)
    plank(materials.make_material(maps_dir, variant, **placement))
    camera = bpy.data.cameras.new("cam")
    camera.lens = 50
    cam = bpy.data.objects.new("cam", camera)
    el = math.radians(12)
    cam.location = (0.0, -0.75 * math.cos(el), 0.75 * math.sin(el) + 0.0125)
    material_objects._aim(cam, (0.0, 0.0, 0.0125))
    scene.collection.objects.link(cam)
    scene.camera = cam
    light = bpy.data.lights.new("area", "AREA")
    light.size, light.energy = 0.3, 40.0
    lamp = bpy.data.objects.new("area", light)
    lamp.location = (-0.25, 0.45, 0.5)
    material_objects._aim(lamp)
    scene.collection.objects.link(lamp)
    return wscene.render_array(scene, work)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="walnut")
    parser.add_argument("--size", type=int, default=96, help="scan pixels (square) at 0.5 mm: a 4.8 cm scan")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--variant", default="node_group", choices=("node_group", "osl"))
    parser.add_argument("--out", default=str(REPO / "out" / "bench" / "placement.png"))
    args = parser.parse_args(argv)
    started = time.time()
    with tempfile.TemporaryDirectory(prefix="woodscan-placement-") as tmp:
        maps_dir = Path(tmp) / "maps"
        formats.write_maps(synth.synthesize(args.preset, seed=1, width=args.size, height=args.size,
                                            pixel_pitch_m=5e-4), maps_dir)
        before = render(maps_dir, args.variant, args.samples, Path(tmp), normal_map=False)
        after = render(maps_dir, args.variant, args.samples, Path(tmp), metres_per_uv=1.0, derepeat=True,
                       normal_map=False)
    scale = float(np.quantile(after, 0.99)) or 1.0
    rows = [np.clip(image / scale, 0, 1) ** (1 / 2.2) for image in (before, after)]
    picture = np.concatenate([rows[0], np.ones((4, WIDTH, 3)), rows[1]], axis=0)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    formats.write_image(out, np.round(picture * 255).astype(np.uint8))
    print(f"picture: {out} ({time.time() - started:.0f} s)")


if __name__ == "__main__":
    main()
