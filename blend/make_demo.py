"""Build the Woodscan demo .blend and render it, beside what Principled makes of the same scan.

    .venv/bin/python blend/make_demo.py [--out out/demo] [--size 160] [--pitch-mm 0.6] [--samples 12] [--no-derepeat]
    blender -b --factory-startup --python-exit-code 1 --python blend/make_demo.py -- [options]

Runs the add-on's own operators: a synthetic quarter-sawn mahogany sample (160 x 160 at 0.6 mm: 9.6 cm), the
LED rig (100 LEDs at 60 degrees), a Cycles simulation of the capture, the fit, Make Seamless, then
a mahogany table at real size (1.2 x 0.7 m top, 0.75 m high) wearing the tiled scan (the wood BSDF
node group, images by relative path) placed by Apply Material at its real size, in a room with a world
light and an area light.
Renders it at 960 x 540 with Cycles, renders it again with a Principled BSDF (the scan's diffuse
map as base colour, anisotropic specular, clear coat), and writes both side by side to
``--png`` (default ``docs/img/demo_cycles.png``). Writes ``OUT/woodscan_demo.blend`` (with
``OUT/sample``, ``capture``, ``maps``, ``maps_tiled`` beside it; a build output, not committed).

UVs are in metres (1 UV unit = 1 m, a box unwrap), the grain along the top's length and up the legs;
Apply Material's placement "UV in metres" (Metres per UV 1) puts the scan on them at its real size
(``width * pixel_pitch_m``), repeated with de-repetition (``--no-derepeat``: a plain repeat).
The console shows one line per step and the capture's progress,
not Blender's "Saved:" line per frame.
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


def _box(bm, size, centre):
    """An axis-aligned box into ``bm``; returns its faces."""
    import bmesh
    made = bmesh.ops.create_cube(bm, size=1.0)
    verts = made["verts"]
    bmesh.ops.scale(bm, vec=size, verts=verts)
    bmesh.ops.translate(bm, vec=centre, verts=verts)
    return list({face for vert in verts for face in vert.link_faces})


def _box_uvs(bm, faces, uv_layer, grain_axis):
    """UVs in metres (1 UV unit = 1 m), projected per face along its normal's main axis, with U along
    ``grain_axis`` (0 x, 2 z) wherever the face contains it."""
    for face in faces:
        n = face.normal
        main = max(range(3), key=lambda i: abs(n[i]))
        axes = [i for i in range(3) if i != main]
        if grain_axis in axes:
            u_axis = grain_axis
            v_axis = next(i for i in axes if i != grain_axis)
        else:                       # end grain: any orientation
            u_axis, v_axis = axes
        for loop in face.loops:
            co = loop.vert.co
            loop[uv_layer].uv = (co[u_axis], co[v_axis])


def table(name="Table", top=(1.2, 0.7, 0.03), height=0.75, leg=0.045, bevel=0.004):
    """A table at real size (metres): a bevelled top and four legs, UVs in metres, the grain along the
    top's length and up the legs."""
    import bmesh
    import bpy
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    uv_layer = bm.loops.layers.uv.new("UVMap")
    top_faces = _box(bm, top, (0.0, 0.0, height - top[2] / 2))
    inset_x, inset_y = top[0] / 2 - 0.06, top[1] / 2 - 0.06
    leg_faces = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            leg_faces += _box(bm, (leg, leg, height - top[2]), (sx * inset_x, sy * inset_y, (height - top[2]) / 2))
    bmesh.ops.bevel(bm, geom=list(bm.edges), offset=bevel, segments=3, affect="EDGES", profile=0.5)
    bm.faces.ensure_lookup_table()
    leg_zone = height - top[2] - 1e-4
    top_faces = [f for f in bm.faces if f.calc_center_median()[2] > leg_zone]
    leg_faces = [f for f in bm.faces if f.calc_center_median()[2] <= leg_zone]
    _box_uvs(bm, top_faces, uv_layer, grain_axis=0)
    _box_uvs(bm, leg_faces, uv_layer, grain_axis=2)
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def room():
    """A floor and a back wall (matte, warm grey), a world light and an area light."""
    import bpy
    from mathutils import Vector
    scene = bpy.context.scene
    material = bpy.data.materials.new("Floor")
    if material.node_tree is None:
        material.use_nodes = True
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.42, 0.4, 0.37, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.8
    for name, size, location, rotation in (("Floor", 8.0, (0, 0, 0), (0, 0, 0)),
                                           ("Wall", 8.0, (0, 1.6, 4.0), (math.radians(90), 0, 0))):
        mesh = bpy.data.meshes.new(name)
        half = size / 2
        mesh.from_pydata([(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)], [], [(0, 1, 2, 3)])
        mesh.materials.append(material)
        obj = bpy.data.objects.new(name, mesh)
        obj.location, obj.rotation_euler = location, rotation
        scene.collection.objects.link(obj)
    world = bpy.data.worlds.new("Showcase World")
    if world.node_tree is None:
        world.use_nodes = True
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (0.55, 0.62, 0.75, 1.0)      # a cool sky through a window
    background.inputs["Strength"].default_value = 0.35
    scene.world = world
    light_data = bpy.data.lights.new("Window", "AREA")
    light_data.shape = "RECTANGLE"
    light_data.size, light_data.size_y = 1.2, 0.8
    light_data.energy = 300.0
    light_data.color = (1.0, 0.93, 0.84)
    light = bpy.data.objects.new("Window", light_data)
    # From the left and a little in front: its mirror image in the coat falls in front of the table,
    # not on it, and it rakes across the grain to raise the fiber highlight.
    light.location = Vector((-1.8, -0.6, 2.2))
    light.rotation_euler = (Vector((0.0, 0.0, 0.7)) - light.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(light)
    camera_data = bpy.data.cameras.new("Showcase Camera")
    camera_data.lens = 35
    camera = bpy.data.objects.new("Showcase Camera", camera_data)
    camera.location = Vector((0.75, -1.55, 1.3))
    camera.rotation_euler = (Vector((0.0, 0.1, 0.5)) - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(camera)
    scene.camera = camera


def principled_version(material, tile_m):
    """What an artist would build without Woodscan: Principled BSDF, the scan's diffuse map as base
    colour at its real size (a Mapping node scales the UVs in metres by 1 / ``tile_m``, the scan's
    width and height in metres), repeated, anisotropic specular along the UV tangent, a clear coat."""
    import bpy
    diffuse = next(node.image for node in material.node_tree.nodes
                   if node.bl_idname == "ShaderNodeTexImage" and node.image.name.endswith("diffuse"))
    other = bpy.data.materials.new(f"Principled {material.name}")
    if other.node_tree is None:
        other.use_nodes = True
    tree = other.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image, texture.extension = diffuse, "REPEAT"
    coords = tree.nodes.new("ShaderNodeTexCoord")
    mapping = tree.nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = (1.0 / tile_m[0], 1.0 / tile_m[1], 1.0)
    tree.links.new(coords.outputs["UV"], mapping.inputs["Vector"])
    tree.links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    tangent = tree.nodes.new("ShaderNodeTangent")
    tangent.direction_type = "UV_MAP"
    tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    tree.links.new(tangent.outputs["Tangent"], bsdf.inputs["Tangent"])
    bsdf.inputs["Roughness"].default_value = 0.35
    bsdf.inputs["Anisotropic"].default_value = 0.6
    bsdf.inputs["Coat Weight"].default_value = 1.0
    bsdf.inputs["Coat Roughness"].default_value = 0.22     # GGX alpha 0.05, the Woodscan coat's default
    return other


def quiet(call, *args, **kwargs):
    """Run ``call`` with Blender's own stdout lines ("Saved: ...", "Info: Saved as ...") silenced."""
    from addon import jobs
    with jobs.quiet_stdout():
        return call(*args, **kwargs)


def render_to(scene, path):
    """Render the scene's camera into ``path`` (PNG); returns the seconds it took."""
    import bpy
    scene.render.filepath = str(path)
    start = time.perf_counter()
    quiet(bpy.ops.render.render, write_still=True)
    return time.perf_counter() - start


def side_by_side(left, right, out):
    """The two renders in one PNG, left and right."""
    import numpy as np
    import OpenImageIO as oiio
    images = [oiio.ImageBuf(str(p)).get_pixels(oiio.UINT8) for p in (left, right)]
    gap = np.full((images[0].shape[0], 6, images[0].shape[2]), 255, np.uint8)
    both = np.ascontiguousarray(np.concatenate([images[0], gap, images[1]], axis=1))
    output = oiio.ImageOutput.create(str(out))
    output.open(str(out), oiio.ImageSpec(both.shape[1], both.shape[0], both.shape[2], "uint8"))
    output.write_image(both)
    output.close()
    return out


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description="Build the Woodscan demo .blend and its Cycles renders.")
    parser.add_argument("--out", default=str(REPO_ROOT / "out" / "demo"), help="folder of the .blend and its data")
    parser.add_argument("--png", default=str(REPO_ROOT / "docs" / "img" / "demo_cycles.png"),
                        help="the side-by-side render: Woodscan | Principled")
    parser.add_argument("--preset", default="mahogany")
    parser.add_argument("--size", type=int, default=160, help="sample width and height, pixels")
    parser.add_argument("--pitch-mm", type=float, default=0.6, help="sample pixel pitch, millimetres")
    parser.add_argument("--leds", type=int, default=100)
    parser.add_argument("--samples", type=int, default=12, help="Cycles samples of the renders (denoised)")
    parser.add_argument("--resolution", type=int, nargs=2, default=(960, 540))
    parser.add_argument("--derepeat", action=argparse.BooleanOptionalAction, default=True,
                        help="de-repetition (random-offset patches, their lobes mixed; the default) or, with "
                             "--no-derepeat, a plain repeat")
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
    quiet(bpy.ops.wm.save_as_mainfile, filepath=str(blend_path))
    scene = bpy.context.scene
    scene.woodscan.work_dir = "//"
    timings = {}

    def step(name, operator, **kwargs):
        print(f"make_demo: {name} ...", file=sys.stderr)
        start = time.perf_counter()
        result = quiet(operator, **kwargs)
        timings[name] = time.perf_counter() - start
        print(f"make_demo: {name} {'done' if 'FINISHED' in result else result} ({timings[name]:.1f} s)",
              file=sys.stderr)
        if "FINISHED" not in result:
            raise SystemExit(1)

    ops = bpy.ops.woodscan
    step("create_sample", ops.create_sample, preset=args.preset, seed=1, size=args.size,
         pixel_pitch_mm=args.pitch_mm, sample_dir=str(out / "sample"))
    step("build_rig", ops.build_rig, led_count=args.leds, incidence_deg=60.0, radius_m=0.25)
    step("simulate_capture", ops.simulate_capture, capture_dir=str(out / "capture"), simulation="cycles",
         samples=1, noise_relative=0.01)
    step("fit", ops.fit, capture_dir=str(out / "capture"), maps_dir=str(out / "maps"))
    step("make_seamless", ops.make_seamless, scan_dir=str(out / "maps"), output_dir=str(out / "maps_tiled"))
    # The rig stays in the file, out of sight.
    rig = bpy.data.collections["Woodscan Rig"]
    rig.hide_render = rig.hide_viewport = True

    furniture = table()
    room()
    step("apply_material", ops.apply_material, scan_dir=str(out / "maps_tiled"), variant="node_group",
         placement="uv_metres", metres_per_uv=1.0, derepeat=args.derepeat, object_names=furniture.name,
         relative_paths=True)
    wood = furniture.data.materials[0]
    maps = batch._core().load_maps(out / "maps_tiled")
    print(f"make_demo: the scan is {maps.width * maps.pixel_pitch_m * 100:.1f} x "
          f"{maps.height * maps.pixel_pitch_m * 100:.1f} cm on the table", file=sys.stderr)

    render = scene.render
    render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.adaptive_threshold = 0.05
    scene.cycles.use_denoising = True
    scene.cycles.max_bounces = 3
    scene.cycles.diffuse_bounces = scene.cycles.glossy_bounces = 2
    scene.cycles.caustics_reflective = scene.cycles.caustics_refractive = False
    # Clamped as artists do against fireflies. It also hides the node group's fiber lobe at grazing
    # angles (issue 15 item 1: unbounded today; without the clamp the bevel corners and legs flare).
    scene.cycles.sample_clamp_direct = 4.0
    scene.cycles.sample_clamp_indirect = 2.0
    render.resolution_x, render.resolution_y = args.resolution
    render.resolution_percentage = 100
    render.image_settings.file_format = "PNG"
    render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "AgX"
    scene.view_settings.look = "AgX - Medium High Contrast"
    scene.view_settings.exposure = -0.4
    png = Path(args.png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    renders = {"woodscan": out / "cycles_woodscan.png", "principled": out / "cycles_principled.png"}
    print(f"make_demo: rendering {args.resolution[0]}x{args.resolution[1]}, {args.samples} samples ...",
          file=sys.stderr)
    timings["render_woodscan"] = render_to(scene, renders["woodscan"])
    print(f"make_demo: render Woodscan ({timings['render_woodscan']:.1f} s)", file=sys.stderr)
    furniture.data.materials[0] = principled_version(wood, (maps.width * maps.pixel_pitch_m,
                                                            maps.height * maps.pixel_pitch_m))
    timings["render_principled"] = render_to(scene, renders["principled"])
    print(f"make_demo: render Principled ({timings['render_principled']:.1f} s)", file=sys.stderr)
    furniture.data.materials[0] = wood
    side_by_side(renders["woodscan"], renders["principled"], png)
    render.filepath = str(renders["woodscan"])
    quiet(bpy.ops.wm.save_as_mainfile, filepath=str(blend_path))
    relative = sorted({image.filepath for image in bpy.data.images if image.source == "FILE"})
    print(f"make_demo: wrote {blend_path} (images: {', '.join(relative)})", file=sys.stderr)
    print(f"make_demo: wrote {png} (left Woodscan, right Principled anisotropic); "
          f"{sum(timings.values()):.0f} s in all", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
