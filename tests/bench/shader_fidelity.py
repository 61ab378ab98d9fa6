"""Fidelity of the Blender shaders against the NumPy model (docs/spec.md section 2).

Renders in Cycles a flat sample (synthetic maps: "oak" = planar fibers,
"tilted" = steep slope of grain) under single point lights, once per light,
with each material variant (probe, osl, node_group), and compares each
image with fitter.sim.simulate.render_light:

- rel_rmse: sqrt(sum (render - model)^2 / sum model^2) over all pixels,
  channels and lights (orbit and hemisphere together);
- rel_rmse_fiber: the same over the (pixel, light) pairs where the model's
  fiber term is larger than its diffuse term (the highlight);
- peak_shift_deg: per pixel, the azimuth of the brightest orbit LED (parabolic
  refinement over the 3.6 deg spacing), render against model; median of
  |difference| over pixels with a clear highlight.

Lights: the 100-LED orbit at 60 deg (radius 0.25 m) and 50 positions over
the hemisphere (Fibonacci spiral, incidence 0-80 deg, alternately 0.12 m and
0.5 m away: near and far). --orbit-step / --hemisphere-step subsample them.

Run:  .venv/bin/python tests/bench/shader_fidelity.py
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
import bpy  # noqa: E402
import numpy as np  # noqa: E402

from fitter import formats
from fitter.sim import rig, simulate, synth
from shaders import materials
from lab import blender_scene as wscene

REPO = Path(__file__).resolve().parents[2]
CAMERA = {"type": "orthographic"}


def orbit_lights(step=1):
    return [formats.Light(f"orbit_{i:03d}", position_m=np.asarray(pos, float), intensity=np.asarray(rgb, float))
            for i, (kind, pos, rgb) in enumerate(rig.default_rig().lights())][::step]


def hemisphere_lights(count=50, step=1):
    lights = []
    golden = math.pi * (3 - math.sqrt(5))
    max_cos = math.cos(math.radians(80))
    for i in range(count):
        cos_t = 1 - (i + 0.5) / count * (1 - max_cos)
        sin_t = math.sqrt(1 - cos_t * cos_t)
        az = i * golden
        distance = 0.12 if i % 2 == 0 else 0.5
        pos = distance * np.array([sin_t * math.cos(az), sin_t * math.sin(az), cos_t])
        lights.append(formats.Light(f"hemi_{i:03d}", position_m=pos, intensity=np.full(3, distance ** 2 * 4)))
    return lights[::step]


def render_variant(maps_dir, maps, variant, lights, work):
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, maps.width, maps.height)
    material = materials.make_material(maps_dir, variant, normal_map=False)
    size = (maps.width * maps.pixel_pitch_m, maps.height * maps.pixel_pitch_m)
    wscene.sample_plane(*size, material)
    wscene.overhead_camera(*size)
    lamp = None
    images = []
    for light in lights:
        if variant == "probe":
            materials.set_probe_light(material, light.position_m, light.intensity)
        else:
            if lamp is None:
                lamp = wscene.point_light(light.position_m, light.intensity)
            lamp.location = tuple(light.position_m)
            peak = float(np.max(light.intensity))
            lamp.data.energy = 4 * math.pi * peak
            lamp.data.color = tuple(np.asarray(light.intensity) / peak)
        images.append(wscene.render_array(scene, work))
    return np.stack(images)


def peak_azimuths(stack):
    """stack: (n_lights, H, W) over the orbit -> (H, W) azimuth (deg) of the maximum, parabolic refinement."""
    n = stack.shape[0]
    k = np.argmax(stack, axis=0)
    take = lambda idx: np.take_along_axis(stack, (idx % n)[None], 0)[0]
    y0, y1, y2 = take(k - 1), take(k), take(k + 1)
    denom = y0 - 2 * y1 + y2
    delta = np.where(np.abs(denom) > 1e-12, 0.5 * (y0 - y2) / np.where(denom == 0, 1, denom), 0.0)
    return (k + np.clip(delta, -0.5, 0.5)) * 360.0 / n


def metrics(render, model, fiber_mask, orbit_count):
    err = render - model
    out = {"rel_rmse": float(np.sqrt(np.sum(err ** 2) / np.sum(model ** 2)))}
    mask = np.broadcast_to(fiber_mask[..., None], err.shape)
    out["rel_rmse_fiber"] = float(np.sqrt(np.sum(err[mask] ** 2) / max(np.sum(model[mask] ** 2), 1e-30)))
    for name, part in (("orbit", slice(0, orbit_count)), ("hemisphere", slice(orbit_count, None))):
        out[f"rel_rmse_{name}"] = float(np.sqrt(np.sum(err[part] ** 2) / np.sum(model[part] ** 2)))
    lum_model = model[:orbit_count].mean(-1)
    lum_render = render[:orbit_count].mean(-1)
    clear = lum_model.max(0) > 2.0 * np.median(lum_model, axis=0)
    shift = np.abs((peak_azimuths(lum_render) - peak_azimuths(lum_model) + 180.0) % 360.0 - 180.0)
    out["peak_shift_deg"] = float(np.median(shift[clear])) if clear.any() else float("nan")
    out["peak_pixels"] = int(clear.sum())
    return out, shift, clear


def save_compare(images, path):
    """Side by side (exact | osl | node_group), shared exposure, sRGB-ish PNG, 4x nearest."""
    scale = np.quantile(images[0], 0.995) or 1.0
    tiles = [np.clip(im / scale, 0, 1) ** (1 / 2.2) for im in images]
    gap = np.ones((tiles[0].shape[0], 2, 3))
    strip = np.concatenate(sum([[t, gap] for t in tiles], [])[:-1], axis=1)
    strip = np.repeat(np.repeat(strip, 4, axis=0), 4, axis=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    formats.write_image(path, np.round(strip * 255).astype(np.uint8))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=32, help="sample size in pixels (square)")
    parser.add_argument("--pitch", type=float, default=1.5e-3, help="pixel pitch, metres")
    parser.add_argument("--orbit-step", type=int, default=1)
    parser.add_argument("--hemisphere-step", type=int, default=1)
    parser.add_argument("--variants", default="probe,osl,node_group")
    parser.add_argument("--picture", default=str(REPO / "out" / "bench" / "shader_compare.png"),
                        help="the comparison figure (the committed one in the docs is a copy of it)")
    args = parser.parse_args(argv)
    variants = args.variants.split(",")
    orbit = orbit_lights(args.orbit_step)
    lights = orbit + hemisphere_lights(step=args.hemisphere_step)
    results = {v: {} for v in variants}
    started = time.time()
    with tempfile.TemporaryDirectory(prefix="woodscan-bench-") as tmp:
        tmp = Path(tmp)
        for label, preset in (("planar", "oak"), ("tilted", "tilted")):
            maps = synth.synthesize(preset, seed=1, width=args.size, height=args.size, pixel_pitch_m=args.pitch)
            maps_dir = tmp / f"maps_{preset}"
            formats.write_maps(maps, maps_dir)
            maps = formats.load_maps(maps_dir)  # what the shaders read (float32 EXR)
            model = np.stack([simulate.render_light(maps, light, CAMERA) for light in lights])
            no_fiber = np.stack([simulate.render_light(_without_fiber(maps), light, CAMERA) for light in lights])
            fiber_mask = (model - no_fiber).mean(-1) > no_fiber.mean(-1)
            renders = {}
            for variant in variants:
                t0 = time.time()
                renders[variant] = render_variant(maps_dir, maps, variant, lights, tmp)
                found, _, _ = metrics(renders[variant], model, fiber_mask, len(orbit))
                found["seconds"] = round(time.time() - t0, 1)
                results[variant][label] = found
                print(f"{label:7s} {variant:10s} " + " ".join(f"{k}={v:.4g}" for k, v in found.items()), flush=True)
            if label == "planar" and args.picture and {"osl", "node_group"} <= set(variants):
                # The orbit LED with the most fiber highlight in the model.
                k = int(np.argmax(((model - no_fiber)[: len(orbit)]).sum(axis=(1, 2, 3))))
                save_compare([model[k], renders["osl"][k], renders["node_group"][k]], Path(args.picture))
                print(f"picture: {args.picture} (orbit LED {k}, azimuth {k * 360 / len(orbit):.1f} deg)")
    summary = {}
    for variant in variants:
        planar, tilted = results[variant]["planar"], results[variant]["tilted"]
        summary[variant] = {
            "rel_rmse_planar": round(planar["rel_rmse"], 5),
            "rel_rmse_tilted": round(tilted["rel_rmse"], 5),
            "peak_shift_deg": round(float(np.nanmax([planar["peak_shift_deg"], tilted["peak_shift_deg"]])), 3),
            "rel_rmse_fiber_planar": round(planar["rel_rmse_fiber"], 5),
            "rel_rmse_fiber_tilted": round(tilted["rel_rmse_fiber"], 5),
            "rel_rmse_orbit_planar": round(planar["rel_rmse_orbit"], 5),
            "rel_rmse_hemisphere_planar": round(planar["rel_rmse_hemisphere"], 5),
            "rel_rmse_orbit_tilted": round(tilted["rel_rmse_orbit"], 5),
            "rel_rmse_hemisphere_tilted": round(tilted["rel_rmse_hemisphere"], 5),
            "peak_shift_planar_deg": round(planar["peak_shift_deg"], 3),
            "peak_shift_tilted_deg": round(tilted["peak_shift_deg"], 3),
        }
    summary["lights"] = {"orbit": len(orbit), "hemisphere": len(lights) - len(orbit)}
    summary["size_px"] = args.size
    summary["seconds"] = round(time.time() - started, 1)
    print(json.dumps(summary))


def _without_fiber(maps):
    import dataclasses
    return dataclasses.replace(maps, fiber_color=np.zeros_like(maps.fiber_color))


if __name__ == "__main__":
    main()
