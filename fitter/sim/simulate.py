"""The orbit simulator (NumPy fast path): maps + rig + noise -> a capture folder.

Each light's image is docs/spec.md section 2 evaluated per pixel with the exact
geometry of :mod:`fitter.geometry`, then passed through the camera noise
model. The ground-truth maps are written beside the images in ``truth/``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .. import formats, geometry, model
from ..progress import null_progress
from . import relief
from .camera import Photography  # noqa: F401 (simulate.Photography: the camera's options)

# Offsets of the noise generators' seeds from Noise.seed: the photographs' noise (and the LED
# errors), and the white target's.
NOISE_SEED_OFFSET = 104729
WHITE_SEED_OFFSET = 15485863


# Peak memory of a simulation per pixel: measured 229 bytes (one EXR per light) and about 400
# with brackets and a white reference (1024 x 1024, fitter/cli.py simulate).
BYTES_PER_PIXEL = 400


def planned_memory(width, height):
    """Bytes a simulation of a ``width`` x ``height`` preset will hold at its peak (an estimate)."""
    return BYTES_PER_PIXEL * width * height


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
                 coat_weight=model.DEFAULT_COAT_WEIGHT, values="radiance", rows=None, surface=None):
    """The clean image (rows, width, 3) of ``maps`` under one light (a formats.Light).

    ``surface`` (:class:`fitter.sim.relief.Relief`): shade with the height map's normals and/or
    cast its shadows; None: the flat sample of docs/spec.md section 1."""
    rows = rows or (0, maps.height)
    positions = formats.pixel_positions(maps.width, maps.height, maps.pixel_pitch_m, *rows)
    sl = slice(*rows)
    normals = None
    if surface is not None and surface.normals:
        normals = relief.surface_normals(maps, *rows)
        if "height" in maps.extra:
            positions[..., 2] = maps.extra["height"][sl]
    image = _render({name: getattr(maps, name)[sl] for name in formats.MAP_NAMES}, positions, light, camera,
                    ior or maps.ior, coat_roughness, coat_weight, values, normals)
    if surface is not None and surface.shadows:
        wi, _ = geometry.light_directions(light, positions)
        image *= relief.lit_mask(maps.extra["height"], maps.pixel_pitch_m, rows[0], wi)[..., None]
    return image


def _render(arrays, positions, light, camera, ior, coat_roughness=model.DEFAULT_COAT_ROUGHNESS,
            coat_weight=model.DEFAULT_COAT_WEIGHT, values="radiance", normals=None):
    """docs/spec.md section 2 at pixel ``positions`` (..., 3) with map ``arrays`` (name -> (..., c)),
    in the shading frames of unit ``normals`` (..., 3) if given (:mod:`fitter.sim.relief`)."""
    wo = geometry.view_directions(camera, positions)
    wi, irradiance = geometry.light_directions(light, positions)
    if normals is not None:
        t, b = relief.shading_frames(normals)
        irradiance = irradiance / wi[..., 2:3]          # lights are above the plane: wi_z > 0
        wi, wo = relief.to_frame(wi, t, b, normals), relief.to_frame(wo, t, b, normals)
        irradiance = irradiance * np.maximum(wi[..., 2:3], 0.0)
    brdf = model.wood_brdf(wi.astype(np.float32), wo.astype(np.float32), arrays["diffuse"],
                           arrays["fiber_color"], arrays["fiber_direction"], arrays["highlight_width"],
                           ior, coat_roughness, coat_weight)
    if values == "brdf":
        return brdf
    return (brdf * irradiance).astype(np.float32)


def _render_banded(maps, light, camera, values, band_rows=256, surface=None):
    """render_light in row bands (bounded temporaries), into one (H, W, 3) float32 image."""
    image = np.empty((maps.height, maps.width, 3), np.float32)
    for row in range(0, maps.height, band_rows):
        end = min(maps.height, row + band_rows)
        image[row:end] = render_light(maps, light, camera, values=values, rows=(row, end), surface=surface)
    return image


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


def simulate(maps, rig, noise=None, folder=None, progress=null_progress, dtype="half", photography=None,
             inputs=(), force=False, surface=None):
    """Write a capture of ``maps`` under ``rig`` (rig.Rig) to ``folder`` atomically; return its path.

    The capture has the size of the maps. ``photography`` (:class:`Photography`):
    brackets, white reference, vignetting. ``folder`` must pass :func:`formats.check_output_folder`
    (``inputs``: what the maps came from; ``force``). ``surface`` (:class:`relief.Relief`): the
    height map's normals and shadows; None: a flat sample.
    """
    extra = {"rings": [dataclasses.asdict(r) for r in rig.rings]}
    return simulate_lights(maps, rig_lights(rig), rig.camera_json(), rig.values, noise, folder, progress, dtype,
                           extra, photography, inputs, force, surface)


def simulate_lights(maps, lights, camera, values="radiance", noise=None, folder=None, progress=null_progress,
                    dtype="half", extra=None, photography=None, inputs=(), force=False, surface=None):
    """Render ``maps`` under each of ``lights`` (formats.Light) with the NumPy model and write
    the capture, one light at a time (memory: one image, never the stack).

    The full scale comes from a pre-pass on every 4th pixel of every 4th row (the
    stack's 99.9th percentile x 1.25, as :func:`write_capture` computes it; a
    coarser grid for stacks of more than 2^24 such values; without shadows).
    """
    formats.check_output_folder(folder, inputs, force)
    if surface is not None:
        surface.check(maps)
        maps = relief.scaled(maps, surface.scale)
    noise = noise or Noise()
    photography = photography or Photography()
    if photography.white_albedo is not None:
        values = "radiance"   # a white reference calibrates radiance photographs
    full_scale = noise.full_scale
    if not full_scale:
        rng = np.random.default_rng(noise.seed + NOISE_SEED_OFFSET)
        led_factor = _led_factor(noise, len(lights), rng)
        # Every 4th pixel (as write_capture), coarser for big stacks: at most ~2^24 values.
        stride = max(4, int(np.ceil(np.sqrt(len(lights) * maps.width * maps.height * 3 / 2 ** 24))))
        positions = formats.pixel_positions(maps.width, maps.height, maps.pixel_pitch_m)[::stride, ::stride]
        arrays = {name: getattr(maps, name)[::stride, ::stride] for name in formats.MAP_NAMES}
        normals = None
        if surface is not None and surface.normals:
            normals = relief.subsampled_normals(maps, stride)
            if "height" in maps.extra:
                positions[..., 2] = maps.extra["height"][::stride, ::stride]
        falloff = photography.vignette(maps.width, maps.height)[::stride, ::stride] if photography.vignetting else 1.0
        coarse = np.empty((len(lights),) + positions.shape, np.float32)
        for i, light in enumerate(lights):
            coarse[i] = _render(arrays, positions, light, camera, maps.ior, values=values,
                                normals=normals) * led_factor[i] * falloff
            beam = photography.beam(light, positions)
            if beam is not None:
                coarse[i] *= beam
        full_scale = 1.25 * float(np.quantile(coarse, 0.999)) or 1.0
        del coarse
    render = lambda index: _render_banded(maps, lights[index], camera, values, surface=surface)  # noqa: E731
    if surface is not None:
        extra = {**(extra or {}), "relief": dataclasses.asdict(surface)}
        if "normal" not in maps.extra:      # truth carries the normal the capture was shaded with
            normal = geometry.encode_normal(relief.surface_normals(maps, 0, maps.height))
            maps = dataclasses.replace(maps, extra={**maps.extra, "normal": normal})
    return _write(folder, maps, lights, camera, values, render, noise, progress, dtype, extra, photography,
                  full_scale, inputs, force)


def write_capture(folder, maps, lights, camera, values, images, noise=None, progress=null_progress,
                  dtype="half", extra=None, inputs=(), force=False):
    """Apply the noise model to clean ``images`` (one (H, W, 3) per light) and write them, capture.json
    and the truth maps (``truth/``) to ``folder``, atomically. Used by the NumPy simulator and by
    the add-on's Cycles renders alike, so both get the same noise."""
    formats.check_output_folder(folder, inputs, force)
    noise = noise or Noise()
    full_scale = noise.full_scale
    if not full_scale:
        rng = np.random.default_rng(noise.seed + NOISE_SEED_OFFSET)
        led_factor = _led_factor(noise, len(lights), rng)
        full_scale = 1.25 * float(np.quantile(np.stack([im[::4, ::4] * led_factor[i].astype(np.float32)
                                                        for i, im in enumerate(images)]), 0.999)) or 1.0
    return _write(folder, maps, lights, camera, values, lambda index: images[index], noise, progress, dtype,
                  extra, Photography(), full_scale, inputs, force)


def _led_factor(noise, count, rng):
    return 1.0 + noise.led_error * rng.standard_normal((count, 3)).clip(-3, 3)


def _write(folder, maps, lights, camera, values, render, noise, progress, dtype, extra, photography, full_scale,
           inputs=(), force=False):
    """Noise, camera and files, one light at a time; see :func:`simulate_lights`."""
    from ..acquire import hdr
    rng = np.random.default_rng(noise.seed + NOISE_SEED_OFFSET)
    led_factor = _led_factor(noise, len(lights), rng)
    bracketed = photography.brackets > 0
    # Brackets quantise in the camera (photography.bits), not in the noise model.
    sample_noise = dataclasses.replace(noise, bits=0) if bracketed else noise
    times = hdr.bracket_times(photography.brackets, photography.ratio, 1.0 / full_scale) if bracketed else None
    falloff = photography.vignette(maps.width, maps.height) if photography.vignetting else None
    white = photography.white_albedo is not None
    white_noise = dataclasses.replace(noise, relative=noise.relative / np.sqrt(max(photography.white_frames, 1)),
                                      read=noise.read / np.sqrt(max(photography.white_frames, 1)), bits=0, led_error=0.0)
    white_rng = np.random.default_rng(noise.seed + WHITE_SEED_OFFSET)
    simulated = {"noise": dataclasses.asdict(noise), **(extra or {})}
    if photography.has_effects:
        simulated["photography"] = photography.record()
    out_lights, white_sources = [], []
    with formats.atomic_folder(folder, inputs, force) as staging:

        def record(stem, image, image_noise, image_rng):
            """Write one photograph (EXR or brackets); return [(file, exposure_s)]."""
            if not image_noise.is_clean:
                image = add_noise(image, image_noise, full_scale, image_rng)
            if not bracketed:
                formats.write_image(staging / f"{stem}.exr", image, dtype=dtype)
                return [(f"{stem}.exr", 1.0)]
            sources = []
            for k, seconds in enumerate(times):
                name = f"{stem}_e{k}.{photography.image_format}"
                codes = hdr.expose(image, seconds, photography.transfer, photography.bits)
                formats.write_image(staging / name, codes, compression=f"jpeg:{photography.jpeg_quality}")
                sources.append((name, seconds))
            return sources

        for index, light in enumerate(lights):
            image = render(index) * led_factor[index].astype(np.float32)
            positions = formats.pixel_positions(maps.width, maps.height, maps.pixel_pitch_m) \
                if white or photography.led_beam else None
            beam = photography.beam(light, positions) if photography.led_beam else None
            if beam is not None:
                image = image * beam
            image = photography.optics(image, falloff)
            stem = light.file.rsplit(".", 1)[0] if light.file else f"orbit_{index:03d}"
            sources = record(stem, image, sample_noise, rng)
            out_lights.append(dataclasses.replace(light, file=None if bracketed else sources[0][0],
                                                  exposures=sources if bracketed else None))
            if white:
                # A Lambertian target under the same (true) LED: L = a / pi * E cos (docs/spec.md section 2).
                _, irradiance = geometry.light_directions(light, positions)
                target = (np.asarray(photography.white_albedo) / np.pi * irradiance * led_factor[index]).astype(np.float32)
                if beam is not None:
                    target = target * beam
                target = photography.optics(target, falloff)
                white_sources.append(record(f"white_{index:03d}", target, white_noise, white_rng))
            progress(index + 1, len(lights), "simulate")
        capture = formats.Capture(Path(folder), maps.width, maps.height, maps.pixel_pitch_m, maps.ior,
                                  values, camera, out_lights, extra={"truth": "truth", "simulated": simulated},
                                  transfer=photography.transfer if bracketed else "srgb",
                                  white_reference={"albedo": np.asarray(photography.white_albedo, float),
                                                   "sources": white_sources} if white else None)
        # What fit reads must pass fit's checks: a rig it would refuse is an error here, not there.
        formats.parse_capture(capture.to_json(), Path(folder) / "capture.json")
        formats.write_capture_json(capture, staging)
        formats.write_maps(maps, staging / "truth")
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
