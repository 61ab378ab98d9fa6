"""docs/img/relief_captures.jpg: one LED's photograph of a sample, flat and with relief, shadows and
camera effects (the NumPy simulator, fitter.sim.relief and fitter.sim.camera).

    .venv/bin/python docs/make_relief_figure.py

Rows: quarter-sawn oak and curly maple, 256 x 256 at 20 um (5 mm), one LED at 60 degrees incidence from the upper
right (azimuth 45 degrees), 25 cm away, camera overhead. Panels: flat; --relief; --relief
--shadows; the same with --relief-scale 4; and that with --vignetting 0.3 --defocus 1 --jpeg.
One exposure per row (its flat panel's 99.5th percentile).
"""
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from fitter import formats  # noqa: E402
from fitter.acquire import hdr  # noqa: E402
from fitter.pipeline.rows import read_orbit  # noqa: E402
from fitter.sim import relief, simulate, synth  # noqa: E402

SIZE, PITCH = 256, 2e-5
PRESETS = ("oak_quartered", "maple")


def main():
    rows = [panels_of(preset) for preset in PRESETS]
    gap = np.ones((6, rows[0].shape[1], 3), np.float32)
    image = hdr.linear_to_srgb(np.concatenate([rows[0], gap, rows[1]], axis=0))
    out = ROOT / "docs" / "img" / "relief_captures.jpg"
    formats.write_image(out, np.round(image * 255).astype(np.uint8), compression="jpeg:90")
    print(f"wrote {out}")


def panels_of(preset):
    maps = synth.synthesize(preset, 0, SIZE, SIZE, PITCH)
    inc, az = np.radians(60), np.radians(45)
    light = formats.Light("orbit_000.exr", position_m=0.25 * np.array([np.sin(inc) * np.cos(az),
                                                                       np.sin(inc) * np.sin(az), np.cos(inc)]),
                          intensity=np.ones(3))
    camera = {"type": "orthographic"}
    panels = [simulate.render_light(maps, light, camera, values="brdf", surface=s)
              for s in (None, relief.Relief(), relief.Relief(shadows=True))]
    deep = relief.scaled(maps, 4.0)
    panels.append(simulate.render_light(deep, light, camera, values="brdf", surface=relief.Relief(shadows=True)))
    # The last through the whole camera: six LEDs (a capture needs them), the first is this one.
    lights = [light] + [formats.Light(f"orbit_{k:03d}.exr", position_m=np.array(
        [0.25 * np.sin(inc) * np.cos(az + k * np.pi / 3), 0.25 * np.sin(inc) * np.sin(az + k * np.pi / 3),
         0.25 * np.cos(inc)]), intensity=np.ones(3)) for k in range(1, 6)]
    with tempfile.TemporaryDirectory() as work:
        folder = Path(work) / "c"
        simulate.simulate_lights(deep, lights, camera, "brdf", folder=folder, surface=relief.Relief(shadows=True),
                                 photography=simulate.Photography(brackets=1, image_format="jpg", vignetting=0.3,
                                                                  defocus_px=1.0))
        signal, _ = read_orbit(folder)
        panels.append(signal[:, 0].reshape(SIZE, SIZE, 3))
    scale = float(np.quantile(panels[0], 0.995))
    gap = np.ones((SIZE, 6, 3), np.float32)
    row = []
    for panel in panels:
        row += [np.clip(panel / scale, 0, 1), gap]
    return np.concatenate(row[:-1], axis=1)


if __name__ == "__main__":
    main()
