"""Per-light intensity estimated from the data (issue 17, item 4: dome LEDs differ and a capture may
have no white target): fit a sample of pixels, then each light's gain is the median over them of
observed / predicted (per channel, robust-kept samples only), normalised to a median of 1 over the
lights.
The fit then divides each light's samples by its gain (FitOptions.light_gains).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import formats
from ..fitting.band import fit_band
from ..fitting.lobe import lobe_and_gradient
from ..fitting.normals import FLAT, light_directions, local_geometry
from ..fitting.orbit import coat_reflection
from .rows import read_orbit


def predict(result, geom, ior, radiance):
    """The prediction (P, n, 3) of a fit (BandResult) on ``geom``, in its shading frames."""
    normal = result.normal if result.normal is not None else np.tile(FLAT, (result.diffuse.shape[0], 1))
    local = local_geometry(light_directions(geom, ior), geom.wo, normal, ior, radiance)
    s_in, s_out = local.refracted(ior)
    t_io = local.transmittance(ior)
    lobe = lobe_and_gradient(s_in, s_out, result.azimuth, result.elevation, result.log_beta, gradient=False)[0]
    return (result.diffuse[:, None, :] * (t_io / np.pi)[..., None]
            + result.fiber_color[:, None, :] * (t_io * lobe)[..., None])


def estimate_gains(capture, options, rings, sample_pixels=1024, rounds=2):
    """Per-light, per-channel gains (n, 3) float64 from ``sample_pixels`` evenly strided pixels,
    ``rounds`` times (each round fits with the gains so far); each channel's median over the
    lights is 1 (the overall level and white balance stay the capture's)."""
    total = capture.width * capture.height
    pixels = np.unique(np.linspace(0, total - 1, min(sample_pixels, total)).astype(np.int64))
    signal, geom = read_orbit(capture, pixels)
    if options.subtract_coat:
        signal = signal - coat_reflection(light_directions(geom, capture.ior), geom.wo, capture.ior, options)[..., None]
    radiance = capture.values == "radiance"
    gains = np.ones((len(capture.lights), 3))
    plain = dataclasses.replace(options, estimate_gains=False, light_gains=None)
    for _ in range(rounds):
        result = fit_band(signal / gains[None].astype(np.float32), geom, capture.ior, rings, plain, None, radiance)
        prediction = predict(result, geom, capture.ior, radiance)
        kept = (~result.dropped_mask)[..., None] & (prediction > 1e-6 * prediction.max())
        ratio = np.where(kept, signal / np.maximum(prediction, 1e-30), np.nan)
        step = np.nanmedian(ratio, axis=0)
        gains = np.where(np.isfinite(step) & (step > 0), step, gains)
        gains /= np.median(gains, axis=0, keepdims=True)
    return gains


def with_gains(capture, options, rings):
    """``options`` with ``light_gains`` estimated where ``options.estimate_gains`` asks for them."""
    if not options.estimate_gains or options.light_gains is not None:
        return options
    if len(capture.lights) < 12:
        raise formats.InputError(f"{capture.json_path}: estimating light intensities needs at least 12 lights")
    gains = estimate_gains(capture, options, rings)
    return dataclasses.replace(options, light_gains=tuple(tuple(float(v) for v in g) for g in gains))
