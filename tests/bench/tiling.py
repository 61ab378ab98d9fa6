"""Tiling a scan over a large surface: its period with a plain repeat and with de-repetition.

Renders in Cycles a plane many scans wide, seen from above (orthographic, one sample at the pixel
centre, no bounces), with the node group at the scan's real size (``metres_per_uv=1``), under a sun
40 degrees from the normal, twice: a plain REPEAT and ``derepeat=True`` (random-offset patches on a
triangle grid, variance-preserving blend: shaders/texturing.py). Figures of the luminance:

- ``autocorr_at_period``: the normalised autocorrelation (mean removed, circular: the plane is a
  whole number of scans wide) at a shift of one scan period, the mean of the x and y shifts; 1 is
  an exact repeat;
- ``autocorr_at_half_period``: the same at half a period, what the texture's own structure gives;
- ``seam_step_ratio``: the mean step between neighbouring pixels across the tile boundaries over
  the mean step elsewhere (1: no seam; the scan's own edges decide it, ``fitter tile`` makes them
  seamless);
- ``mean``, ``std``: of the luminance (de-repetition must keep them);
- ``p999``: its 99.9th percentile (highlights that neither patch has, drawn where patches meet,
  raise it: ``bright_tail_ratio`` is de-repetition's over the plain repeat's).

Run:  .venv/bin/python tests/bench/tiling.py [--tiles 8] [--px-per-tile 32] [--picture out/bench/tiling.png]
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

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def render_plane(maps_dir, tiles, px_per_tile, derepeat, variant="node_group", work=None):
    """Luminance (px, px) of a plane ``tiles`` scans wide."""
    doc = json.loads((Path(maps_dir) / "maps.json").read_text())
    scan = doc["width"] * doc["pixel_pitch_m"]
    size, px = tiles * scan, tiles * px_per_tile
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, px, px)
    material = materials.make_material(maps_dir, variant, metres_per_uv=1.0, derepeat=derepeat, normal_map=False)
    corners = [(0.0, 0.0, 0.0), (size, 0.0, 0.0), (size, size, 0.0), (0.0, size, 0.0)]
    mesh = bpy.data.meshes.new("plane")
    mesh.from_pydata(corners, [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, corner in zip(uv.data, corners):
        loop.uv = corner[:2]
    mesh.materials.append(material)
    scene.collection.objects.link(bpy.data.objects.new("plane", mesh))
    camera = wscene.overhead_camera(size, size)
    camera.location = (size / 2, size / 2, 1.0)
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy, sun.angle = 3.0, 0.0
    lamp = bpy.data.objects.new("sun", sun)
    lamp.rotation_euler = (0.0, math.radians(40), math.radians(200))
    scene.collection.objects.link(lamp)
    return wscene.render_array(scene, work).mean(-1)


def figures(image, period):
    centred = image - image.mean()
    spectrum = np.fft.fft2(centred)
    auto = np.real(np.fft.ifft2(spectrum * np.conj(spectrum))) / np.sum(centred ** 2)
    half = period // 2
    steps_x = np.abs(np.diff(image, axis=1))
    steps_y = np.abs(np.diff(image, axis=0))
    at_seam = np.zeros(image.shape[1] - 1, bool)
    at_seam[period - 1::period] = True
    seam = (steps_x[:, at_seam].mean() + steps_y[at_seam, :].mean()) / 2
    inside = (steps_x[:, ~at_seam].mean() + steps_y[~at_seam, :].mean()) / 2
    return {"autocorr_at_period": round(float((auto[0, period] + auto[period, 0]) / 2), 4),
            "autocorr_at_half_period": round(float((auto[0, half] + auto[half, 0]) / 2), 4),
            "seam_step_ratio": round(float(seam / inside), 3),
            "mean": round(float(image.mean()), 5), "std": round(float(image.std()), 5),
            "p999": round(float(np.quantile(image, 0.999)), 5)}


def save_picture(plain, derep, path):
    scale = float(np.quantile(plain, 0.995)) or 1.0
    tiles = [np.clip(t / scale, 0, 1) ** (1 / 2.2) for t in (plain, derep)]
    picture = np.concatenate([tiles[0], np.ones((plain.shape[0], 4)), tiles[1]], axis=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    formats.write_image(path, np.round(np.repeat(picture[..., None], 3, -1) * 255).astype(np.uint8))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="walnut")
    parser.add_argument("--size", type=int, default=64, help="scan size in pixels (square), pitch 1 mm")
    parser.add_argument("--tiles", type=int, default=8, help="scans across the plane")
    parser.add_argument("--px-per-tile", type=int, default=32)
    parser.add_argument("--variant", default="node_group", choices=("node_group", "osl"))
    parser.add_argument("--picture", default=str(REPO / "out" / "bench" / "tiling.png"))
    args = parser.parse_args(argv)
    started = time.time()
    out = {"preset": args.preset, "variant": args.variant, "tiles": args.tiles, "px_per_tile": args.px_per_tile}
    with tempfile.TemporaryDirectory(prefix="woodscan-tiling-") as tmp:
        maps_dir = Path(tmp) / "maps"
        formats.write_maps(synth.synthesize(args.preset, seed=1, width=args.size, height=args.size,
                                            pixel_pitch_m=1e-3), maps_dir)
        images = {}
        for name, derepeat in (("repeat", False), ("derepeat", True)):
            t0 = time.time()
            images[name] = render_plane(maps_dir, args.tiles, args.px_per_tile, derepeat, args.variant, Path(tmp))
            out[name] = {**figures(images[name], args.px_per_tile), "seconds": round(time.time() - t0, 1)}
            print(name, out[name])
    out["bright_tail_ratio"] = round(out["derepeat"]["p999"] / max(out["repeat"]["p999"], 1e-12), 3)
    if args.picture:
        save_picture(images["repeat"], images["derepeat"], Path(args.picture))
        print(f"picture: {args.picture}")
    out["seconds"] = round(time.time() - started, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
