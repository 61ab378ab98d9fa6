"""The orbit simulator (NumPy fast path): maps + rig + noise -> a capture folder.

Each light's image is SPEC section 2 evaluated per pixel with the exact
geometry of :mod:`fitter.geometry`, then passed through the camera noise
model. The ground-truth maps are written beside the images in ``truth/``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from . import formats, geometry, model
from .progress import null_progress


@dataclasses.dataclass
class Noise:
    """Camera and LED noise.

    relative:   shot-like noise, std as a fraction of each value ("2% noise" = 0.02)
    read:       read noise, std as a fraction of full scale
    bits:       quantise to this many bits over [0, full scale] (0: no quantisation)
    led_error:  relative std of each LED's true intensity against the value written
                in capture.json (an error the fitter cannot know)
    full_scale: value of the brightest code; 0 picks the stack's 99.9th percentile x 1.25
    """
    relative: float = 0.0
    read: float = 0.0
    bits: int = 0
    led_error: float = 0.0
    full_scale: float = 0.0
    seed: int = 0

    @property
    def is_clean(self):
        return not (self.relative or self.read or self.bits or self.led_error)


def render_light(maps, light, camera, ior=None, coat_roughness=model.DEFAULT_COAT_ROUGHNESS,
                 coat_weight=model.DEFAULT_COAT_WEIGHT, values="radiance", rows=None):
    """The clean image (rows, width, 3) of ``maps`` under one light (a formats.Light)."""
    rows = rows or (0, maps.height)
    positions = formats.pixel_positions(maps.width, maps.height, maps.pixel_pitch_m, *rows)
    wo = geometry.view_directions(camera, positions)
    wi, irradiance = geometry.light_directions(light, positions)
    sl = slice(*rows)
    brdf = model.wood_brdf(wi.astype(np.float32), wo.astype(np.float32), maps.diffuse[sl],
                           maps.fiber_color[sl], maps.fiber_direction[sl], maps.highlight_width[sl],
                           ior or maps.ior, coat_roughness, coat_weight)
    if values == "brdf":
        return brdf
    return (brdf * irradiance).astype(np.float32)


def rig_lights(rig):
    """The capture lights (formats.Light) of a rig.Rig, files named orbit_NNN.exr."""
    lights = []
    for index, (kind, vector, rgb) in enumerate(rig.lights()):
        name = f"orbit_{index:03d}.exr"
        if kind == "point":
            lights.append(formats.Light(name, position_m=vector, intensity=rgb))
        else:
            lights.append(formats.Light(name, direction=vector, irradiance=rgb if rig.values == "radiance" else None))
    return lights


def simulate(maps, rig, noise=None, folder=None, progress=null_progress, dtype="half"):
    """Write a capture of ``maps`` under ``rig`` (rig.Rig) to ``folder`` atomically; return its path.

    The capture has the size of the maps.
    """
    extra = {"rings": [dataclasses.asdict(r) for r in rig.rings]}
    return simulate_lights(maps, rig_lights(rig), rig.camera_json(), rig.values, noise, folder, progress, dtype, extra)


def simulate_lights(maps, lights, camera, values="radiance", noise=None, folder=None, progress=null_progress,
                    dtype="half", extra=None):
    """Render ``maps`` under each of ``lights`` (formats.Light) with the NumPy model and write
    the capture (see :func:`write_capture`)."""
    images = []
    for index, light in enumerate(lights):
        images.append(render_light(maps, light, camera, values=values))
        progress(index + 1, 2 * len(lights), "simulate")
    return write_capture(folder, maps, lights, camera, values, images, noise,
                         lambda done, total, label: progress(len(lights) + done, 2 * len(lights), label),
                         dtype, extra)


def write_capture(folder, maps, lights, camera, values, images, noise=None, progress=null_progress,
                  dtype="half", extra=None):
    """Apply the noise model to clean ``images`` (one (H, W, 3) per light) and write them, capture.json
    and the truth maps (``truth/``) to ``folder``, atomically. Used by the NumPy simulator and by
    the add-on's Cycles renders alike, so both get the same noise."""
    noise = noise or Noise()
    rng = np.random.default_rng(noise.seed + 104729)
    led_factor = 1.0 + noise.led_error * rng.standard_normal((len(lights), 3)).clip(-3, 3)
    images = [image * led_factor[index].astype(np.float32) for index, image in enumerate(images)]
    full_scale = noise.full_scale
    if not full_scale:
        full_scale = 1.25 * float(np.quantile(np.stack([im[::4, ::4] for im in images]), 0.999)) or 1.0
    simulated = {"noise": dataclasses.asdict(noise), **(extra or {})}
    capture = formats.Capture(Path(folder), maps.width, maps.height, maps.pixel_pitch_m, maps.ior,
                              values, camera, lights, extra={"truth": "truth", "simulated": simulated})
    with formats.atomic_folder(folder) as staging:
        for index, (light, image) in enumerate(zip(lights, images)):
            if not noise.is_clean:
                image = add_noise(image, noise, full_scale, rng)
            formats.write_image(staging / light.file, image, dtype=dtype)
            progress(index + 1, len(lights), "write")
        formats.write_capture_json(capture, staging)
        formats.write_maps(maps, staging / "truth", previews=False)
    return Path(folder)


def add_noise(image, noise, full_scale, rng):
    """Shot-like, read noise and quantisation of :class:`Noise` on one clean image (not the LED error)."""
    out = image.astype(np.float64)
    if noise.relative:
        out = out + noise.relative * np.abs(out) * rng.standard_normal(out.shape)
    if noise.read:
        out = out + noise.read * full_scale * rng.standard_normal(out.shape)
    if noise.bits:
        levels = 2 ** noise.bits - 1
        out = np.round(np.clip(out / full_scale, 0.0, 1.0) * levels) / levels * full_scale
    return np.maximum(out, 0.0).astype(np.float32)
