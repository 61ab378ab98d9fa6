"""Build the Woodscan demo .blend and render its Cycles preview.

    .venv/bin/python blend/make_demo.py [--out out/demo] [--size 96] [--samples 16]
    blender -b --factory-startup --python-exit-code 1 --python blend/make_demo.py -- [options]

Runs the add-on's own operators: a synthetic sample, the LED rig (100 LEDs at
60 degrees), a Cycles simulation of the capture, the fit, then a bevelled
table top wearing the fitted maps (the wood BSDF node group, images by
relative path). Writes ``OUT/woodscan_demo.blend`` (with ``OUT/sample``, ``capture``,
``maps`` beside it; a build output, not committed) and renders the table to
``docs/img/demo_cycles.png`` (480 x 270).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from addon import batch  # noqa: E402 - after the path set-up


def table_top(name="Table Top", size=(0.5, 0.5, 0.025), bevel=0.006, location=(1.0, 0.0, 0.0)):
    """A bevelled slab with planar UVs over its top: U along +X, V along +Y (the sample frame)."""
    import bmesh
    import bpy
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.scale(bm, vec=size, verts=bm.verts)
    bmesh.ops.bevel(bm, geom=list(bm.edges), offset=bevel, segments=3, affect="EDGES", profile=0.5)
    uv_layer = bm.loops.layers.uv.new("UVMap")
    for face in bm.faces:
        for loop in face.loops:
            x, y, _ = loop.vert.co
            loop[uv_layer].uv = (x / size[0] + 0.5, y / size[1] + 0.5)
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    obj = bpy.data.objects.new(name, mesh)
    obj.location = (location[0], location[1], location[2] + 0.5 * size[2])
    bpy.context.scene.collection.objects.link(obj)
    return obj


def stage_showcase(table):
    """Camera, a low sun that raises the fiber highlight, a dim world."""
    import bpy
    from mathutils import Vector
    scene = bpy.context.scene
    target = Vector(table.location)
    camera_data = bpy.data.cameras.new("Showcase Camera")
    camera_data.lens = 40
    camera = bpy.data.objects.new("Showcase Camera", camera_data)
    camera.location = target + Vector((0.0, -0.95, 0.5))
    camera.rotation_euler = (target - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(camera)
    scene.camera = camera
    sun_data = bpy.data.lights.new("Showcase Sun", "SUN")
    sun_data.energy = 3.0
    sun_data.angle = math.radians(2.0)
    sun = bpy.data.objects.new("Showcase Sun", sun_data)
    # From the side, 60 degrees from the normal (the orbit's own incidence), so the
    # clear coat's mirror image of the sun stays out of the frame.
    sun.rotation_euler = (math.radians(-60.0), 0.0, math.radians(100.0))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("Showcase World")
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.05, 0.055, 0.06, 1.0)
    scene.world = world


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description="Build the Woodscan demo .blend and its Cycles preview.")
    parser.add_argument("--out", default=str(REPO_ROOT / "out" / "demo"), help="folder of the .blend and its data")
    parser.add_argument("--png", default=str(REPO_ROOT / "docs" / "img" / "demo_cycles.png"))
    parser.add_argument("--preset", default="walnut")
    parser.add_argument("--size", type=int, default=96, help="sample width and height, pixels")
    parser.add_argument("--leds", type=int, default=100)
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples of the preview")
    parser.add_argument("--resolution", type=int, nargs=2, default=(480, 270))
    args = parser.parse_args(argv)

    batch._prepare_bpy_module()
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.filepaths.save_version = 0
    batch._register_addon()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    blend_path = out / "woodscan_demo.blend"
    # Saved first, so every path below is stored relative to the .blend ("//sample" ...).
    bpy.ops.wm.save_as_mainfile(filepath=str(blend_path))
    scene = bpy.context.scene
    settings = scene.woodscan
    settings.work_dir = "//"
    timings = {}

    def step(name, operator, **kwargs):
        start = time.perf_counter()
        result = operator(**kwargs)
        timings[name] = time.perf_counter() - start
        print(f"make_demo: {name} {result} {timings[name]:.1f}s", file=sys.stderr)
        if "FINISHED" not in result:
            raise SystemExit(1)

    ops = bpy.ops.woodscan
    step("create_sample", ops.create_sample, preset=args.preset, seed=1, size=args.size, pixel_pitch_mm=0.1,
         sample_dir=str(out / "sample"))
    step("build_rig", ops.build_rig, led_count=args.leds, incidence_deg=60.0, radius_m=0.25)
    step("simulate_capture", ops.simulate_capture, capture_dir=str(out / "capture"), simulation="cycles",
         samples=1, noise_relative=0.01)
    step("fit", ops.fit, capture_dir=str(out / "capture"), maps_dir=str(out / "maps"))
    # The rig stays in the file, out of the showcase render.
    bpy.data.collections["Woodscan Rig"].hide_render = True

    table = table_top()
    # The node-group variant: its images are datablocks stored by relative path (the OSL
    # variant's map paths are absolute string parameters, see shaders/materials.py).
    step("apply_material", ops.apply_material, scan_dir=str(out / "maps"), variant="node_group",
         object_names=table.name, relative_paths=True)
    stage_showcase(table)

    render = scene.render
    render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.shading_system = True
    scene.cycles.samples = args.samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 4
    render.resolution_x, render.resolution_y = args.resolution
    render.resolution_percentage = 100
    render.image_settings.file_format = "PNG"
    render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "AgX"
    png = Path(args.png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    render.filepath = str(png)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend_path))
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    timings["render"] = time.perf_counter() - start
    print(f"make_demo: render {timings['render']:.1f}s -> {png}", file=sys.stderr)
    relative = sorted({image.filepath for image in bpy.data.images if image.source == "FILE"})
    print(f"make_demo: wrote {blend_path} (images: {', '.join(relative)})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
