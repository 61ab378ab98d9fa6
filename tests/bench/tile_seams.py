"""The seam of repeated maps, before and after ``python -m fitter tile`` (fitter/tile.py).

    .venv/bin/python tests/bench/tile_seams.py [--size 256] [-o out/bench/tile_seams.json]
                                               [--png out/bench/tile_seams.png]

For every synthetic preset (seed 0, size x size): the wrap-around step over the interior's
steps (fitter.tile.seam_ratios: "mean" divides by the mean step between neighbouring columns
or rows, "max" by the largest), the largest step of the tiled maps over the input's largest
(the cut's own seam, inside the band), the spread of the band over that of what it is made of (the detrended input's borders),
and the time. The PNG shows 2 x 2 copies of the walnut's diffuse map, untiled and tiled.
The last line printed is one JSON object.
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from fitter import formats, preview, tile  # noqa: E402
from fitter.sim import synth  # noqa: E402


def _largest_step(array):
    """The largest mean step between neighbouring columns or rows of a map (its values' own units)."""
    steps = []
    for axis in (0, 1):
        diff = np.abs(np.diff(np.log(array) if array.ndim == 2 else array, axis=axis))
        other = tuple(i for i in range(diff.ndim) if i != 1 - axis)
        steps.append(diff.mean(axis=other).max())
    return max(steps)


def measure(preset, size):
    maps = synth.synthesize(preset, 0, size, size)
    start = time.perf_counter()
    result = tile.tile_maps(maps)
    seconds = time.perf_counter() - start
    lap_x, lap_y = result.overlap
    rows = slice(lap_y, size - lap_y)
    spread, cut_seam = {}, {}
    for name in ("diffuse", "fiber_color", "highlight_width"):
        a, b = getattr(maps, name), getattr(result.maps, name)
        cut_seam[name] = round(float(_largest_step(b) / _largest_step(a)), 3)
        a = tile._detrended(name, a)        # the band is made of the detrended input
        if name == "highlight_width":
            a, b = np.log(a), np.log(b)
        sources = np.concatenate([a[rows, :lap_x], a[rows, size - lap_x:]], axis=1)
        spread[name] = round(float(b[lap_y:, :lap_x].std() / sources.std()), 3)
    return maps, result, {"before": result.before, "after": result.after, "cut_seam_over_largest_step": cut_seam,
                          "band_spread_over_sources": spread, "seconds": round(seconds, 3),
                          "overlap_px": list(result.overlap)}


def _png(before, after, path):
    """2 x 2 copies of the untiled (left) and tiled (right) diffuse map, side by side."""
    exposure = preview.auto_exposure(before)
    left = np.tile(before, (2, 2, 1))
    right = np.tile(after, (2, 2, 1))
    gap = np.ones((left.shape[0], 8, 3), np.float32) * float(before.max())
    right = np.pad(right, ((0, left.shape[0] - right.shape[0]), (0, 0), (0, 0)), constant_values=float(before.max()))
    image = preview.linear_to_srgb8(np.concatenate([left, gap, right], axis=1), exposure)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_png(path, image)


def _write_png(path, image):
    import OpenImageIO as oiio
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(image.shape[1], image.shape[0], 3, "uint8"))
    out.write_image(np.ascontiguousarray(image))
    out.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("-o", "--output", default="out/bench/tile_seams.json")
    parser.add_argument("--png", default="out/bench/tile_seams.png")
    args = parser.parse_args()
    results = {}
    for preset in synth.PRESETS:
        maps, result, results[preset] = measure(preset, args.size)
        row = results[preset]
        print(f"{preset:14s} seam/interior mean: " + "  ".join(
            f"{n} {row['before'][n]['mean']:.1f}->{row['after'][n]['mean']:.2f}" for n in formats.MAP_NAMES)
            + f"  ({row['seconds']:.2f} s)", file=sys.stderr)
        if preset == "walnut" and args.png:
            _png(maps.diffuse, result.maps.diffuse, Path(args.png))
    summary = {"size": args.size, "presets": results}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
