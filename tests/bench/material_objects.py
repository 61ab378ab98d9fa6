"""The artist BSDFs on curved objects against the exact probe: fireflies and bright rims at silhouettes.

Renders in Cycles a cylinder (a 2 cm chair leg), a bevelled plank and a
sphere wearing a synthetic scan, with the exact probe shader
(``osl/woodscan_probe.osl``: docs/spec.md section 2 for one point light) and
the two artist BSDFs (``osl``: ``osl/woodscan_wood.osl``; ``node_group``:
"Woodscan Wood BSDF"), under

- point lights around the object (8 azimuths x 2 elevations, 0.2 m away,
  1 W/sr; one sample per pixel at the pixel centre, so no noise);
- area lights (5 cm square, a key and a rim light; the artist BSDFs with
  ``--area-samples`` samples, light and BSDF sampling with MIS; the probe as
  the sum of a 6 x 6 grid of point lights over the square, Cycles' area light
  radiance being power / (pi area); with the coat off only: a grid of points
  cannot stand for a square in a coat of roughness 0.05),

with the coat on and off (the coat's point-light highlight is the same in
every variant and would hide the fiber lobe in the peak figures). Per
variant, over the luminance (mean of R, G, B) of every render:

- ``rel_rmse_vs_probe``: sqrt(sum (render - probe)^2 / sum probe^2), per
  object over all its lights, the worst object;
- ``peak_ratio_vs_probe``: the 99.9th-percentile pixel of a render over the
  probe's, the worst render (renders whose probe is dark, under 2% of the
  object's brightest, are left out);
- ``firefly_pixels``: pixels above 3x the probe's value there and above the
  probe's maximum in that render, summed over every render.

Targets (issue 15): firefly_pixels 0, peak_ratio_vs_probe <= 1.5,
rel_rmse_vs_probe <= 0.15 on the curved objects.

Run:  .venv/bin/python tests/bench/material_objects.py [--preset tilted] [--picture out/bench/objects.png]
Last line of output: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bpy_support  # noqa: E402,F401 - must come before fitter.formats (OSL recipe)
import bmesh  # noqa: E402
import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
ARTIST = ("osl", "node_group")
SHAPES = ("cylinder", "plank", "sphere")
AREA_POWER = math.pi  # W: intensity 1 W/sr straight ahead, like the point lights
AREA_SIZE = 0.05
AREA_GRID = 6


# --------------------------------------------------------------------------- objects

def _box_uvs(bm, scale):
    """UVs by the dominant axis of each face's normal, ``scale`` metres per UV unit."""
    uv_layer = bm.loops.layers.uv.new("UVMap")
    for face in bm.faces:
        axis = max(range(3), key=lambda k: abs(face.normal[k]))
        a, b = {0: (1, 2), 1: (0, 2), 2: (0, 1)}[axis]
        for loop in face.loops:
            co = loop.vert.co
            loop[uv_layer].uv = (co[a] / scale + 0.5, co[b] / scale + 0.5)


def _cylinder_uvs(bm, radius, length):
    """U along the axis (the grain runs along the leg), V around it; caps planar."""
    uv_layer = bm.loops.layers.uv.new("UVMap")
    for face in bm.faces:
        if abs(face.normal.z) > 0.5:
            for loop in face.loops:
                loop[uv_layer].uv = (loop.vert.co.x / length + 0.5, loop.vert.co.y / length + 0.5)
            continue
        centre = math.atan2(face.calc_center_median().y, face.calc_center_median().x)
        for loop in face.loops:
            co = loop.vert.co
            angle = math.atan2(co.y, co.x)
            angle += 2 * math.pi * round((centre - angle) / (2 * math.pi))  # no jump across the seam
            loop[uv_layer].uv = (co.z / length + 0.5, angle * radius / length)


def make_object(shape, material):
    """The object, linked to the scene, smooth shaded, with a UV map; returns (object, size in m)."""
    bm = bmesh.new()
    if shape == "cylinder":
        radius, length = 0.01, 0.06
        bmesh.ops.create_cone(bm, cap_ends=True, segments=64, radius1=radius, radius2=radius, depth=length)
        _cylinder_uvs(bm, radius, length)
        size = length
    elif shape == "plank":
        dims = (0.06, 0.03, 0.012)
        bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.scale(bm, vec=dims, verts=bm.verts)
        bmesh.ops.bevel(bm, geom=list(bm.edges), offset=0.003, segments=4, affect="EDGES", profile=0.5)
        bm.normal_update()
        _box_uvs(bm, dims[0])
        size = dims[0]
    elif shape == "sphere":
        bmesh.ops.create_uvsphere(bm, u_segments=64, v_segments=32, radius=0.015, calc_uvs=True)
        size = 0.03
    else:
        raise ValueError(shape)
    mesh = bpy.data.meshes.new(shape)
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.materials.append(material)
    obj = bpy.data.objects.new(shape, mesh)  # the cylinder upright: its axis is z
    bpy.context.scene.collection.objects.link(obj)
    return obj, size


def _aim(obj, target=(0.0, 0.0, 0.0)):
    obj.rotation_euler = (Vector(target) - obj.location).to_track_quat("-Z", "Y").to_euler()


def camera(size, elevation_deg=15.0, azimuth_deg=-90.0):
    data = bpy.data.cameras.new("Bench Camera")
    data.sensor_fit = "HORIZONTAL"
    data.lens = 50.0
    distance = 1.6 * size * data.lens / data.sensor_width
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    obj = bpy.data.objects.new("Bench Camera", data)
    obj.location = (distance * math.cos(el) * math.cos(az), distance * math.cos(el) * math.sin(az),
                    distance * math.sin(el))
    data.clip_start, data.clip_end = 0.1 * distance, 10 * distance
    _aim(obj)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.scene.camera = obj
    return obj


def point_lights(distance=0.2):
    out = []
    for elevation in (15.0, 50.0):
        for azimuth in range(0, 360, 45):
            el, az = math.radians(elevation), math.radians(azimuth)
            out.append((f"point az{azimuth} el{elevation:.0f}",
                        distance * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])))
    return out


def area_lights(distance=0.2):
    out = []
    for name, azimuth, elevation in (("area key", -45.0, 45.0), ("area rim", 120.0, 20.0)):
        el, az = math.radians(elevation), math.radians(azimuth)
        out.append((name, distance * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                               math.sin(el)])))
    return out


def area_light(position):
    data = bpy.data.lights.new("Bench Area", "AREA")
    data.size = AREA_SIZE
    data.energy = AREA_POWER
    obj = bpy.data.objects.new("Bench Area", data)
    obj.location = tuple(float(v) for v in position)
    _aim(obj)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def area_points(light_obj, grid=AREA_GRID):
    """The area light as grid x grid point lights: (position, intensity W/sr toward the origin)."""
    rotation = light_obj.rotation_euler.to_matrix()  # not matrix_world: stale until the depsgraph updates
    normal = rotation @ Vector((0.0, 0.0, -1.0))
    centre = Vector(light_obj.location)
    radiance = AREA_POWER / (math.pi * AREA_SIZE ** 2)
    points = []
    for i in range(grid):
        for j in range(grid):
            offset = rotation @ Vector(((i + 0.5) / grid - 0.5, (j + 0.5) / grid - 0.5, 0.0)) * AREA_SIZE
            position = centre + offset
            cos_l = max(normal.dot((-position).normalized()), 0.0)
            points.append((np.array(position), radiance * (AREA_SIZE / grid) ** 2 * cos_l))
    return points


# --------------------------------------------------------------------------- renders

def render_object(maps_dir, shape, variant, resolution, coat_weight, area_samples, work, gains=(1.0, 1.0),
                  settings=None):
    """{light name: (H, W) luminance} for one object and one variant (area lights only without coat);
    gains: (diffuse, fiber), to look at the terms apart."""
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, resolution, resolution)
    if variant == "probe":
        material = materials.make_material(maps_dir, variant, coat_weight=coat_weight)
        if tuple(gains) != (1.0, 1.0):
            script = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeScript")
            script.inputs["DiffuseGain"].default_value, script.inputs["FiberGain"].default_value = gains
    else:
        material = materials.make_material(maps_dir, variant, coat_weight=coat_weight, normal_map=False, diffuse_gain=gains[0],
                                           fiber_gain=gains[1])
        for node in material.node_tree.nodes:  # --set: the OSL artist BSDF's own inputs
            if node.bl_idname == "ShaderNodeScript":
                for key, value in (settings or {}).items():
                    socket = node.inputs.get(key)
                    if socket is None:
                        raise SystemExit(f"--set {key}: the OSL artist BSDF has no input {key!r}")
                    socket.default_value = int(value) if socket.type == "INT" else value
    _, size = make_object(shape, material)
    camera(size)
    out = {}
    if variant == "probe":
        for name, position in point_lights():
            materials.set_probe_light(material, position, (1.0, 1.0, 1.0))
            out[name] = wscene.render_array(scene, work).mean(-1)
        for name, position in area_lights() if coat_weight == 0 else ():
            lamp = area_light(position)
            total = 0.0
            for point, intensity in area_points(lamp):
                materials.set_probe_light(material, point, (intensity,) * 3)
                total = total + wscene.render_array(scene, work).mean(-1)
            bpy.data.objects.remove(lamp)
            out[name] = total
        return out
    lamp = wscene.point_light((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))
    for name, position in point_lights():
        lamp.location = tuple(float(v) for v in position)
        out[name] = wscene.render_array(scene, work).mean(-1)
    bpy.data.objects.remove(lamp)
    scene.cycles.samples = area_samples
    for name, position in area_lights() if coat_weight == 0 else ():
        lamp = area_light(position)
        out[name] = wscene.render_array(scene, work).mean(-1)
        bpy.data.objects.remove(lamp)
    scene.cycles.samples = 1
    return out


def compare(probe, render):
    """Figures of one object (dicts of light -> luminance image) against the probe."""
    names = list(probe)
    err = sum(float(np.sum((render[n] - probe[n]) ** 2)) for n in names)
    ref = sum(float(np.sum(probe[n] ** 2)) for n in names)
    brightest = max(float(np.quantile(probe[n], 0.999)) for n in names)
    ratios, fireflies = {}, {}
    for n in names:
        p999 = float(np.quantile(probe[n], 0.999))
        if p999 > 0.02 * brightest:
            ratios[n] = float(np.quantile(render[n], 0.999)) / p999
        count = int(np.sum((render[n] > 3.0 * probe[n]) & (render[n] > probe[n].max())))
        if count:
            fireflies[n] = count
    worst = max(ratios, key=ratios.get)
    return {"rel_rmse_vs_probe": math.sqrt(err / ref), "peak_ratio_vs_probe": ratios[worst],
            "worst_light": worst, "firefly_pixels": sum(fireflies.values()), "firefly_lights": fireflies}


def run(maps_dir, resolution=64, area_samples=64, shapes=SHAPES, coat_weights=(1.0, 0.0), variants=ARTIST,
        work=None, log=print, gains=(1.0, 1.0), settings=None):
    """Per variant: the worst figures over objects and coat settings, and the per-object detail."""
    results = {v: {} for v in variants}
    images = {}
    for coat in coat_weights:
        for shape in shapes:
            probe = render_object(maps_dir, shape, "probe", resolution, coat, area_samples, work, gains)
            images[(coat, shape, "probe")] = probe
            for variant in variants:
                t0 = time.time()
                rendered = render_object(maps_dir, shape, variant, resolution, coat, area_samples, work, gains,
                                         settings)
                images[(coat, shape, variant)] = rendered
                found = compare(probe, rendered)
                found["seconds"] = round(time.time() - t0, 1)
                results[variant][f"{shape} coat {coat:g}"] = found
                log(f"{shape:8s} coat {coat:g} {variant:10s} " + " ".join(
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in found.items()))
    summary = {}
    for variant, per in results.items():
        summary[variant] = {
            "rel_rmse_vs_probe": round(max(f["rel_rmse_vs_probe"] for f in per.values()), 4),
            "peak_ratio_vs_probe": round(max(f["peak_ratio_vs_probe"] for f in per.values()), 3),
            "firefly_pixels": int(sum(f["firefly_pixels"] for f in per.values())),
            "objects": {k: {kk: (round(vv, 4) if isinstance(vv, float) else vv) for kk, vv in f.items()}
                        for k, f in per.items()},
        }
    return summary, images


def save_picture(images, path, coat=0.0, lights=("point az315 el50", "point az135 el15", "area rim")):
    """Rows: lights (key, rim, area rim) x objects; columns: probe | osl | node_group; coat off; one exposure
    per row (the probe's 99.5th percentile); luminance, gamma 2.2, 2x nearest."""
    rows = []
    for light in lights:
        for shape in SHAPES:
            tiles = [images[(coat, shape, v)][light] for v in ("probe",) + ARTIST if (coat, shape, v) in images]
            scale = float(np.quantile(tiles[0], 0.995)) or 1.0
            tiles = [np.clip(t / scale, 0, 1) ** (1 / 2.2) for t in tiles]
            gap = np.ones((tiles[0].shape[0], 2))
            rows.append(np.concatenate(sum([[t, gap] for t in tiles], [])[:-1], axis=1))
            rows.append(np.ones((2, rows[-1].shape[1])))
    picture = np.concatenate(rows[:-1], axis=0)
    picture = np.repeat(np.repeat(picture, 2, axis=0), 2, axis=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    formats.write_image(path, np.round(np.repeat(picture[..., None], 3, -1) * 255).astype(np.uint8))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tilted", help="fitter.sim.synth preset of the scan (tilted: steep grain)")
    parser.add_argument("--size", type=int, default=64, help="scan size in pixels (square)")
    parser.add_argument("--resolution", type=int, default=64, help="render size in pixels (square)")
    parser.add_argument("--area-samples", type=int, default=64)
    parser.add_argument("--shapes", default=",".join(SHAPES))
    parser.add_argument("--variants", default=",".join(ARTIST))
    parser.add_argument("--coat-weights", default="1,0", help="coat weights to render with (the worst counts)")
    parser.add_argument("--terms", default="all", choices=("all", "diffuse", "fiber"),
                        help="render only the diffuse or the fiber term (with --coat-weights 0: the terms apart)")
    parser.add_argument("--set", action="append", default=[], metavar="INPUT=VALUE",
                        help="an input of the OSL artist BSDF's script node (osl variant), e.g. FiberLobe=0 (the single lobe)")
    parser.add_argument("--picture", default=str(REPO / "out" / "bench" / "material_objects.png"))
    args = parser.parse_args(argv)
    if any("=" not in item for item in args.set):
        parser.error("--set takes INPUT=VALUE, e.g. FiberLobe=0")
    started = time.time()
    with tempfile.TemporaryDirectory(prefix="woodscan-objects-") as tmp:
        maps_dir = Path(tmp) / "maps"
        preset = synth.NOISE_PRESETS.get(args.preset, args.preset)    # the figures in docs/shaders.md: noise presets
        formats.write_maps(synth.synthesize(preset, seed=1, width=args.size, height=args.size,
                                            pixel_pitch_m=1e-3), maps_dir)
        summary, images = run(maps_dir, args.resolution, args.area_samples, args.shapes.split(","),
                              [float(c) for c in args.coat_weights.split(",")], args.variants.split(","),
                              work=Path(tmp), gains={"all": (1.0, 1.0), "diffuse": (1.0, 0.0),
                                                     "fiber": (0.0, 1.0)}[args.terms],
                              settings={k: float(v) for k, v in (item.split("=", 1) for item in args.set)})
    if args.picture and set(args.shapes.split(",")) == set(SHAPES):
        save_picture(images, Path(args.picture))
        print(f"picture: {args.picture}")
    summary["preset"] = args.preset
    summary["terms"] = args.terms
    summary["resolution"] = args.resolution
    summary["seconds"] = round(time.time() - started, 1)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
