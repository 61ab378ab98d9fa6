"""One band of pixels fitted: the fold axis and the axis 90 degrees away, the IRLS elevation and
extra elevation starts, colours, the refinement, and the fit-case label (docs/spec.md section 4).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import model
from .. import kernels
from .colours import _dot_rows, _project, solve_sums
from .irls import irls_gaussian, sorted_indices
from .options import BETA_RANGE, ELEVATION_LIMIT, FIT_DIFFUSE, FIT_ONE_LOBE, FIT_TWO_LOBES
from .orbit import take_pixels
from .refine import BandData, LobeFit, refine
from .symmetry import symmetry_axis
from .tail import pool_axes, tail_search


@dataclasses.dataclass
class BandResult:
    diffuse: np.ndarray
    fiber_color: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    log_beta: np.ndarray
    fit_case: np.ndarray
    fit_error: np.ndarray
    irls_steps: np.ndarray
    refine_steps: np.ndarray


def fit_band(signal, geom, ior, rings, options, width=None, weights=None):
    """Fit P pixels. signal: (P, n, 3) BRDF values; geom: OrbitGeometry. Returns BandResult.
    ``width``: the pixels are rows of this width (steep pixels then pool their axes, tail.pool_axes).
    ``weights`` (P, n): per-sample weights of the colour and refinement sums (None: 1). The hot
    stages run on the backend of :func:`fitter.kernels.active`."""
    kern = kernels.active()
    s_in, s_out = geom.refracted(ior)
    t_io = geom.transmittance(ior).astype(np.float32, copy=False)    # (P or 1, n)
    diffuse_basis = t_io * np.float32(1.0 / np.pi)
    # The grey signal, the energy and the diffuse moments shared by every start's colour fit.
    grey, energy, dd, dy = kern.signal_stats(signal, t_io, weights)
    data = BandData(signal, energy, s_in, s_out, t_io, diffuse_basis, weights)

    # Thesis lines 7-11: the fold axis (fiber azimuth). The best axis and the one
    # 90 degrees away (a planar fiber's second symmetry) are both carried on.
    best_axis = symmetry_axis(grey, rings, options.azimuth_samples, options.axis_penalty)
    candidates = [best_axis, best_axis + np.pi / 2][:options.axis_candidates]

    # Thesis lines 12-16 per candidate: project, IRLS, elevation, colours; keep the better fit.
    # The 1D Gaussian profile is that of one orbit (one incidence): with several
    # rings the IRLS takes the ring of most lights; every light enters the fits.
    orbit = max(rings, key=lambda ring: len(ring[0]))[0]
    every = np.array_equal(np.sort(orbit), np.arange(grey.shape[1]))   # the usual case: one ring (order is free)
    orbit_grey = grey if every else grey[:, orbit]
    k = max(1, int(round(options.baseline_percentile / 100 * (orbit_grey.shape[1] - 1))))
    # One sort gives the baseline and the IRLS's brightest samples (y keeps grey's order).
    order = sorted_indices(orbit_grey)
    baseline = np.take_along_axis(orbit_grey, order[:, k:k + 1], axis=-1)
    y = orbit_grey - baseline
    s_orbit = s_in if every else s_in[:, orbit]
    sx = s_orbit[..., 0] + s_out[:, None, 0]
    sy = s_orbit[..., 1] + s_out[:, None, 1]
    q = np.broadcast_to(s_orbit[..., 2].mean(axis=-1), y.shape[:1]) + s_out[:, 2]
    best = None
    single = len(candidates) * (1 + len(options.elevation_starts_deg)) == 1
    for azimuth in candidates:
        x = sx * np.cos(azimuth).astype(np.float32)[:, None] + sy * np.sin(azimuth).astype(np.float32)[:, None]
        mu, sigma, amplitude, steps = irls_gaussian(x, y, options.irls_iterations, options.irls_tolerance,
                                                    top=order)
        # psi_h ~ cos(el) (x + q tan(el)): the peak sits at x = -q tan(el), width sigma = beta / cos(el).
        elevation = np.clip(np.arctan2(-mu, q), -ELEVATION_LIMIT, ELEVATION_LIMIT)
        beta = np.clip(sigma * np.cos(elevation), *BETA_RANGE)
        bad = ~np.isfinite(elevation) | ~np.isfinite(beta)
        elevation, beta = np.where(bad, 0.0, elevation), np.where(bad, 0.2, beta)
        # Beyond the thesis: steep fibers show the ring only a lobe's tail, from which the
        # IRLS extrapolates the elevation poorly; a few fixed elevations compete with it.
        starts = [elevation] + [np.full_like(elevation, math.radians(e)) for e in options.elevation_starts_deg]
        for start in starts:
            if single:                      # the thesis method: one trial, whose lobe is kept
                lobe, psi_h = kern.lobe(s_in, s_out, azimuth, start, np.log(beta))
                fiber_basis = t_io * lobe
                fw = fiber_basis if weights is None else fiber_basis * weights
                sums = (_dot_rows(fw, fiber_basis, len(grey)), _dot_rows(diffuse_basis, fw, len(grey)),
                        _project(fw, signal))
            else:
                sums = kern.colour_sums(s_in, s_out, t_io, signal, azimuth, start, np.log(beta), weights)
            k_d, k_f, rss = solve_sums(dd, dy, sums, energy)
            trial = dict(azimuth=azimuth, elevation=start, log_beta=np.log(beta), k_d=k_d, k_f=k_f, rss=rss,
                         steps=steps)
            if single:
                trial.update(lobe=lobe, psi_h=psi_h, fiber_basis=fiber_basis)
            if best is None:
                best = trial
            else:
                better = rss < best["rss"]
                # The (P, n) lobe of the winners is evaluated again below, not merged per trial.
                best = {key: np.where(better.reshape((-1,) + (1,) * (val.ndim - 1)), val, best[key])
                        for key, val in trial.items() if key not in ("lobe", "psi_h", "fiber_basis")}

    params = np.stack([best["azimuth"], best["elevation"], best["log_beta"]], -1).astype(np.float64)
    k_d, k_f, rss = best["k_d"], best["k_f"], best["rss"]
    if "lobe" in best:                                      # one trial only (the thesis method)
        lobe, psi_h, fiber_basis = best["lobe"], best["psi_h"], best["fiber_basis"]
    else:
        lobe, psi_h = kern.lobe(s_in, s_out, best["azimuth"], best["elevation"], best["log_beta"])
        fiber_basis = None
    refine_steps = np.zeros(signal.shape[0], np.int32)
    if options.refine_iterations > 0:
        fitted = refine(data, LobeFit(params, k_d, k_f, rss, lobe, psi_h), options.refine_iterations)
        if options.tail_elevations_deg:
            fitted, _ = tail_search(data, fitted, options)
            if options.pool_axes:
                fitted, _ = pool_axes(data, fitted, width, options)
        params, k_d, k_f, rss = fitted.params, fitted.k_d, fitted.k_f, fitted.rss
        refine_steps, lobe, psi_h = fitted.steps, fitted.lobe, fitted.psi_h
        fiber_basis = None
    fiber_basis = t_io * lobe if fiber_basis is None else fiber_basis
    fit_case, fit_error = classify(grey, k_f, fiber_basis, psi_h, rss)
    return BandResult(k_d, k_f, params[:, 0], params[:, 1], params[:, 2], fit_case, fit_error, best["steps"],
                      refine_steps)


def classify(grey, k_f, fiber_basis, psi_h, rss):
    """The fit case and the fit error of docs/spec.md section 4: (fit_case int32 (P,), fit_error
    float32 (P,)). grey (P, n): the signal's grey; fiber_basis (P or 1, n): T(wi) T(wo) times the
    fitted lobe; psi_h (P, n); rss (P,): the residual over n lights and 3 channels."""
    # k_f >= 0, so the brightest fiber term is k_f times the basis's maximum.
    fiber_signal = k_f.mean(-1) * fiber_basis.max(axis=-1)
    level = np.maximum(grey.mean(axis=-1), 1e-12)
    rms = np.sqrt(rss / (grey.shape[1] * 3))
    fit_case = np.where(fiber_signal < 0.05 * level, FIT_DIFFUSE,
                        np.where((psi_h.min(-1) < 0) & (psi_h.max(-1) > 0), FIT_TWO_LOBES, FIT_ONE_LOBE))
    return fit_case.astype(np.int32), (rms / level).astype(np.float32)


def _fit_masked(signal, geom, ior, rings, options, mask, width=None, weights=None):
    if mask is None or mask.all():
        return fit_band(signal, geom, ior, rings, options, width, weights)
    pixels = signal.shape[0]
    result = BandResult(np.zeros((pixels, 3), np.float32), np.zeros((pixels, 3), np.float32),
                        np.zeros(pixels), np.zeros(pixels), np.full(pixels, math.log(0.2)),
                        np.full(pixels, FIT_DIFFUSE, np.int32), np.zeros(pixels, np.float32),
                        np.zeros(pixels, np.int32), np.zeros(pixels, np.int32))
    if mask.any():
        sub = fit_band(take_pixels(signal, mask), geom.subset(mask), ior, rings, options,
                       weights=None if weights is None else weights[mask])
        for field in dataclasses.fields(BandResult):
            getattr(result, field.name)[mask] = getattr(sub, field.name)
    return result


def band_maps(band, shape):
    """A :class:`BandResult` as the maps of docs/spec.md section 4, each reshaped to ``shape`` (rows,
    width): name -> float32 array (fiber_direction the canonical axis, highlight_width beta)."""
    axis = model.canonical_axis(model.fiber_axis(band.azimuth, band.elevation))
    return {"diffuse": band.diffuse.reshape(shape + (3,)),
            "fiber_color": band.fiber_color.reshape(shape + (3,)),
            "fiber_direction": axis.reshape(shape + (3,)).astype(np.float32),
            "highlight_width": np.exp(band.log_beta).reshape(shape).astype(np.float32),
            "fit_case": band.fit_case.reshape(shape).astype(np.float32),
            "fit_error": band.fit_error.reshape(shape)}
