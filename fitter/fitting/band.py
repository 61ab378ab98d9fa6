"""One band of pixels fitted: the fold axis and the axis 90 degrees away, the IRLS elevation and
extra elevation starts, colours, the refinement, and the fit-case label (docs/spec.md section 4).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import kernels, model
from .colours import _dot_rows, _project, diffuse_moments, grey_signal, signal_energy, solve_colours, solve_sums
from .irls import irls_gaussian, sorted_indices
from .lobe import lobe_and_gradient
from .options import (BETA_RANGE, ELEVATION_LIMIT, FIT_DIFFUSE, FIT_ONE_LOBE, FIT_TWO_LOBES, NO_FIBER_AXIS,
                      NO_FIBER_WIDTH)
from .orbit import OrbitGeometry, coat_reflection, take_pixels
from .refine import BandData, LobeFit, refine
from .robust import robust_refit
from .normals import (FLAT, lambertian_normals, light_directions, local_geometry, params_in, refine_normals,
                      shading_frames, significant_normals, _rss)
from .select import delta_bic, select_lobe
from .weights import shadowed_samples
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
    lobe_rejected: np.ndarray = None     # (P,) bool: a lobe was fitted but is not significant (select.py)
    dropped: np.ndarray = None           # (P,) int32: samples of zero robust weight (robust.py)
    noise: np.ndarray = None             # (P, 2) float32: the pixel's noise model (sqrt a, sqrt b) (weights.py)
    normal: np.ndarray = None            # (P, 3) float32: the fitted normal (normals.py), None: flat
    dropped_mask: np.ndarray = None      # (P, n) bool: which samples the robust weights dropped


def fit_band(signal, geom, ior, rings, options, width=None, radiance=False):
    """Fit P pixels. signal: (P, n, 3) BRDF values; geom: OrbitGeometry. Returns BandResult.
    ``width``: the pixels are rows of this width (steep pixels then pool their axes, tail.pool_axes).
    ``radiance``: the samples are radiance over the flat cosine (a radiance capture), so a tilted
    normal scales them by max(n . wi, 0) / wi_z; with ``options.fit_normals`` each pixel's normal is
    then fitted (fitting/normals.py) and the lobe fitted in its shading frame."""
    wi, wo = light_directions(geom, ior), geom.wo
    coat = coat_reflection(wi, wo, ior, options) if options.subtract_coat and options.robust_iterations else None
    if not (options.fit_normals and radiance):
        return _fit_in_frame(signal, geom, coat, ior, rings, options, width)
    pixels = signal.shape[0]
    flat = np.tile(FLAT, (pixels, 1))
    # The flat fit first (the ideal case's), then the normal jointly with its lobe: Gauss-Newton on
    # the normal from the flat one and from trimmed Lambertian photometric stereo, the fiber axis held
    # in the sample frame and the colours solved; the better is kept where it beats flat (BIC).
    first, (weights, _) = _fit_in_frame(signal, geom, coat, ior, rings, options, width, keep_weights=True,
                                        refine_all=True)
    params = np.stack([first.azimuth, first.elevation, first.log_beta], -1)
    # Trimmed Lambertian photometric stereo for the second start (radiance-like: times wi_z, over T T).
    lambert = grey_signal(signal) * wi[..., 2] / np.maximum(geom.transmittance(ior), 1e-6)
    stereo, _ = lambertian_normals(lambert, wi, weights)
    best, best_rss, rss_flat = refine_normals(signal, weights, wi, wo, flat, params, ior, True,
                                              options.normal_iterations, frame=flat)
    other, other_rss, _ = refine_normals(signal, weights, wi, wo, stereo, params, ior, True,
                                         options.normal_iterations, frame=flat)
    better = other_rss < best_rss
    best, best_rss = np.where(better[:, None], other, best), np.where(better, other_rss, best_rss)
    normal = significant_normals(best, best_rss, rss_flat, _samples(signal, options), options.selection_penalty)
    tilted = np.flatnonzero(np.any(normal != FLAT, -1))
    if tilted.size == 0:
        first.normal = flat.astype(np.float32)
        if options.select_lobe:
            _select_with_normals(first, signal, weights, wi, wo, stereo, ior, options)
        return first
    # The tilted pixels fitted again in their shading frames (the whole search: the flat fit's lobe
    # took part of the tilt), with the clear coat taken off in their frames (the band's was taken off
    # flat); then the normal again with that fit's lobe and signal, and the fit again from there
    # (options.normal_rounds fits in all).
    sub = geom.subset(tilted)
    wi_t, signal_t = light_directions(sub, ior), take_pixels(signal, tilted)
    n_t, start = normal[tilted], None               # round 1: the whole search in the shading frame
    for round_ in range(max(1, options.normal_rounds)):
        local = local_geometry(wi_t, sub.wo, n_t, ior, True)
        signal_l, coat_l = _coat_in_frame(signal_t, sub, local, n_t, ior, options)
        again, (_, weights_t) = _fit_in_frame(signal_l, local, coat_l, ior, rings, options, None, start=start,
                                              irls_steps=first.irls_steps[tilted], keep_weights=True,
                                              refine_all=True)
        start = np.stack([again.azimuth, again.elevation, again.log_beta], -1)
        if round_ + 1 < options.normal_rounds:
            weights_t = weights_t * _off_coat(coat_l, signal_l)
            moved, _, _ = refine_normals(signal_l, weights_t, wi_t, sub.wo, n_t, start, ior, True,
                                         options.normal_iterations, frame=n_t)
            start, n_t = params_in(start, n_t, moved), moved
    for field in dataclasses.fields(BandResult):
        value = getattr(again, field.name)
        if value is not None:
            getattr(first, field.name)[tilted] = value
    normal[tilted] = n_t
    first.normal = normal.astype(np.float32)
    if options.select_lobe:
        _select_with_normals(first, signal, weights, wi, wo, stereo, ior, options)
    return first


def _select_with_normals(result, signal, weights, wi, wo, stereo, ior, options):
    """Model selection with each model's own normal (in place): the diffuse model gets a normal of
    its own (Gauss-Newton from photometric stereo, k_f = 0), for a tilt and a broad lobe are alike
    over a ring; a pixel keeps its lobe only where it beats that by the BIC of fitting/select.py."""
    fibrous = np.flatnonzero(result.fiber_color.max(-1) > 0)
    if fibrous.size == 0:
        return
    pick = lambda a: take_pixels(a, fibrous) if a.shape[0] == signal.shape[0] else a  # noqa: E731
    y, w, wi_p, wo_p = take_pixels(signal, fibrous), weights[fibrous], pick(wi), pick(wo)
    params = np.stack([result.azimuth[fibrous], result.elevation[fibrous], result.log_beta[fibrous]], -1)
    n_lobe = result.normal[fibrous].astype(np.float64)
    # The coat taken off in the lobe model's frame for both (the pipeline took it off flat).
    y, coat_y = _coat_in_frame(y, OrbitGeometry(wi_p, wo_p), None, n_lobe.astype(np.float32), ior, options)
    w = w * _off_coat(coat_y, y)
    rss_lobe = _rss(y, w, wi_p, wo_p, n_lobe, params, ior, True)[2]
    starts = [stereo[fibrous], n_lobe]
    fits = [refine_normals(y, w, wi_p, wo_p, n0, params, ior, True, options.normal_iterations, diffuse_only=True)
            for n0 in starts]
    better = fits[1][1] < fits[0][1]
    n_iso = np.where(better[:, None], fits[1][0], fits[0][0])
    rss_iso = np.where(better, fits[1][1], fits[0][1])
    k_iso = np.where(better[:, None], fits[1][3], fits[0][3])
    samples = _samples(signal, options)
    lose = delta_bic(rss_iso, rss_lobe, samples, np.einsum("pnc,pn->p", y * y, w), options.selection_penalty) <= 0
    gone = fibrous[lose]
    result.fiber_color[gone] = 0.0
    result.diffuse[gone] = k_iso[lose]
    result.normal[gone] = n_iso[lose]
    result.fit_case[gone] = FIT_DIFFUSE
    result.lobe_rejected[gone] = True
    level = np.maximum(grey_signal(y[lose]).mean(-1), 1e-12)
    result.fit_error[gone] = (np.sqrt(rss_iso[lose] / np.maximum(3 * w[lose].sum(-1), 1e-30)) / level).astype(np.float32)


def _coat_in_frame(signal, flat, local, normal, ior, options):
    """``signal`` (P, n, 3) with the flat frame's coat (taken off by the pipeline) put back and the
    coat of the shading frames of ``normal`` taken off, times max(n . wi, 0) / wi_z (a copy), and
    that coat (P, n) (None where the options take off no coat)."""
    if not options.subtract_coat:
        return signal, None
    wi = light_directions(flat, ior)
    wi_l = np.einsum("pkj,pnj->pnk", _frames(normal), np.broadcast_to(wi, (normal.shape[0],) + wi.shape[1:]))
    wo_l = np.einsum("pkj,pj->pk", _frames(normal), np.broadcast_to(flat.wo, normal.shape))
    ratio = np.maximum(wi_l[..., 2], 0.0) / np.maximum(wi[..., 2], 1e-6)
    change = coat_reflection(wi, flat.wo, ior, options) - coat_reflection(wi_l.astype(np.float32),
                                                                          wo_l.astype(np.float32), ior, options) * ratio
    return signal + change[..., None].astype(np.float32), coat_reflection(wi_l.astype(np.float32), wo_l.astype(
        np.float32), ior, options) * ratio


def _samples(signal, options):
    """N of the BIC (select.py): lights times the channels whose noise is independent."""
    return (options.selection_channels or 3) * signal.shape[1]


def _off_coat(coat, signal, share=0.05):
    """(P, n) 1 where the clear coat's reflection (P or 1, n, or None) is under ``share`` of the
    pixel's mean signal, else 0: the coat's sharp peak moves with the normal, and the normal's
    refinement does not model it."""
    if coat is None:
        return 1.0
    level = grey_signal(signal).mean(-1, keepdims=True)
    return (coat < share * level).astype(np.float32)


def _frames(normal):
    t, b = shading_frames(normal)
    return np.stack([t, b, normal], 1)


def _fit_in_frame(signal, geom, coat, ior, rings, options, width=None, start=None, irls_steps=None,
                  keep_weights=False, refine_all=False):
    """:func:`fit_band` in the frames of ``geom`` (flat, or each pixel's shading frame). ``start``
    (P, 3): fit from these (azimuth, elevation, log width) with no search (colours, refinement,
    robust weights, selection only). ``keep_weights``: also return the samples' weights (P, n): those of
    the robust fit and those of the expected noise with this frame's cast shadows left out.
    ``coat`` (P or 1, n) or None: the coat taken off the signal (its noise counts in the weights).
    ``refine_all``: the robust refits refine every pixel (robust.robust_refit)."""
    s_in, s_out = geom.refracted(ior)
    t_io = geom.transmittance(ior).astype(np.float32, copy=False)    # (P or 1, n)
    diffuse_basis = t_io * np.float32(1.0 / np.pi)
    grey = grey_signal(signal)
    plain = None
    shadow = np.zeros(signal.shape[:2], bool)
    if options.robust_iterations > 0:
        # Issue 17: cast shadows left out of the starts (zero weight; their grey at the diffuse level).
        shadow = shadowed_samples(grey, diffuse_basis, options.shadow_ratio)
        if shadow.any():
            plain = BandData(signal, signal_energy(signal), s_in, s_out, t_io, diffuse_basis)
            lit = (~shadow).astype(np.float32)
            level = np.percentile(grey / np.maximum(diffuse_basis, 1e-30), 50, axis=-1, keepdims=True)
            grey = np.where(shadow, level * diffuse_basis, grey).astype(np.float32)
            signal, t_io, diffuse_basis = signal * lit[..., None], t_io * lit, diffuse_basis * lit
    # The energy and the diffuse moments shared by every start's colour fit (fitter.kernels).
    _, energy, dd, dy = kernels.active().signal_stats(signal, t_io)
    moments = (dd, dy)
    if start is None:
        params, k_d, k_f, rss, lobe, psi_h, fiber_basis, irls_steps = _search(
            signal, grey, energy, moments, s_in, s_out, t_io, diffuse_basis, rings, options)
    else:
        params = np.asarray(start, np.float64)
        lobe, _, psi_h = lobe_and_gradient(s_in, s_out, params[:, 0], params[:, 1], params[:, 2], gradient=False)
        fiber_basis = t_io * lobe
        k_d, k_f, rss = solve_colours(signal, diffuse_basis, fiber_basis, energy, moments=moments)
    refine_steps = np.zeros(signal.shape[0], np.int32)
    if options.refine_iterations > 0:
        fitted = refine(BandData(signal, energy, s_in, s_out, t_io, diffuse_basis),
                        LobeFit(params, k_d, k_f, rss, lobe, psi_h), options.refine_iterations)
        if options.tail_elevations_deg and start is None:
            data = BandData(signal, energy, s_in, s_out, t_io, diffuse_basis)
            fitted, _ = tail_search(data, fitted, options)
            if options.pool_axes:
                fitted, _ = pool_axes(data, fitted, width, options)
        params, k_d, k_f, rss = fitted.params, fitted.k_d, fitted.k_f, fitted.rss
        refine_steps, lobe, psi_h = fitted.steps, fitted.lobe, fitted.psi_h
        fiber_basis = None
    fiber_basis = t_io * lobe if fiber_basis is None else fiber_basis
    dropped = np.zeros(signal.shape[0], np.int32)
    dropped_mask = np.zeros(signal.shape[:2], bool)
    noise = np.zeros((signal.shape[0], 2), np.float32)
    if options.robust_iterations > 0:
        # Issue 17: reweighted refits (expected noise, outliers down-weighted); the test and the fit
        # error below then see the weighted residuals (fitting/robust.py).
        if plain is not None:                               # the shadows' weights from here on: the residuals'
            signal, energy, t_io, diffuse_basis = plain.signal, plain.energy, plain.t_io, plain.diffuse_basis
            grey = grey_signal(signal)
        robust = robust_refit(BandData(signal, energy, s_in, s_out, t_io, diffuse_basis, coat),
                              LobeFit(params, k_d, k_f, rss, lobe, psi_h, refine_steps), ior, options, refine_all)
        fitted = robust.fit
        params, k_d, k_f, rss = fitted.params, fitted.k_d, fitted.k_f, fitted.rss
        refine_steps, lobe, psi_h = fitted.steps, fitted.lobe, fitted.psi_h
        fiber_basis = t_io * lobe
        test = robust.test_data
        energy = test.energy
        moments = diffuse_moments(test.signal, test.diffuse_basis)
        k_d, k_f, rss = solve_colours(test.signal, test.diffuse_basis, test.t_io * lobe, energy, moments=moments)
        dropped_mask = robust.robust == 0
        dropped = dropped_mask.sum(-1).astype(np.int32)
        noise[:] = np.sqrt(np.concatenate(robust.noise, -1))
    rejected = np.zeros(signal.shape[0], bool)
    if options.select_lobe:
        had_lobe = k_f.max(-1) > 0
        k_d, k_f, rss, significant = select_lobe(k_d, k_f, rss, energy, moments, _samples(signal, options),
                                                 options.selection_penalty)
        rejected = had_lobe & ~significant
    fit_case, fit_error = classify(grey, k_f, fiber_basis, psi_h, rss)
    irls_steps = np.zeros(signal.shape[0], np.int32) if irls_steps is None else irls_steps
    result = BandResult(k_d, k_f, params[:, 0], params[:, 1], params[:, 2], fit_case, fit_error, irls_steps,
                        refine_steps, rejected, dropped, noise, None, dropped_mask)
    if keep_weights:
        # For the normal's refinement: the expected noise, cast shadows (in this frame) left out, but
        # not the samples the robust weights dropped: a wrong normal's grazing residuals look like
        # outliers, and they are what corrects it.
        if options.robust_iterations > 0:
            return result, (robust.kept, robust.noise_only * ~shadow)
        ones = np.ones(rss.shape + (signal.shape[1],), np.float32)
        return result, (ones, ones)
    return result




def _search(signal, grey, energy, moments, s_in, s_out, t_io, diffuse_basis, rings, options):
    """The thesis's search and the extra starts: (params (P, 3), k_d, k_f, rss, lobe, psi_h,
    fiber_basis or None, IRLS steps)."""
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
    kern = kernels.active()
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
                sums = (_dot_rows(fiber_basis, fiber_basis, len(grey)), _dot_rows(diffuse_basis, fiber_basis, len(grey)),
                        _project(fiber_basis, signal))
            else:                           # the fused lobe and colour sums (fitter.kernels)
                sums = kern.colour_sums(s_in, s_out, t_io, signal, azimuth, start, np.log(beta))
            k_d, k_f, rss = solve_sums(moments[0], moments[1], sums, energy)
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
    return params, k_d, k_f, rss, lobe, psi_h, fiber_basis, best["steps"]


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


def _fit_masked(signal, geom, ior, rings, options, mask, width=None, radiance=False):
    if mask is None or mask.all():
        return fit_band(signal, geom, ior, rings, options, width, radiance)
    pixels = signal.shape[0]
    result = BandResult(np.zeros((pixels, 3), np.float32), np.zeros((pixels, 3), np.float32),
                        np.zeros(pixels), np.zeros(pixels), np.full(pixels, math.log(0.2)),
                        np.full(pixels, FIT_DIFFUSE, np.int32), np.zeros(pixels, np.float32),
                        np.zeros(pixels, np.int32), np.zeros(pixels, np.int32), np.zeros(pixels, bool),
                        np.zeros(pixels, np.int32), np.zeros((pixels, 2), np.float32),
                        np.tile(np.float32(FLAT), (pixels, 1)), np.zeros(signal.shape[:2], bool))
    if mask.any():
        sub = fit_band(take_pixels(signal, mask), geom.subset(mask), ior, rings, options, None, radiance)
        for field in dataclasses.fields(BandResult):
            if getattr(sub, field.name) is not None:
                getattr(result, field.name)[mask] = getattr(sub, field.name)
    return result


def band_maps(band, shape):
    """A :class:`BandResult` as the maps of docs/spec.md section 4, each reshaped to ``shape`` (rows,
    width): name -> float32 array (fiber_direction the canonical axis, highlight_width beta).
    Diffuse pixels (fit_case 0) get the "none" axis and width (NO_FIBER_AXIS, NO_FIBER_WIDTH): the
    matte fill (fitting.matte) replaces them where fibrous neighbours are near enough."""
    axis = model.canonical_axis(model.fiber_axis(band.azimuth, band.elevation))
    width = np.exp(band.log_beta)
    none = band.fit_case == FIT_DIFFUSE
    axis = np.where(none[:, None], np.asarray(NO_FIBER_AXIS), axis)
    width = np.where(none, NO_FIBER_WIDTH, width)
    return {"diffuse": band.diffuse.reshape(shape + (3,)),
            "fiber_color": band.fiber_color.reshape(shape + (3,)),
            "fiber_direction": axis.reshape(shape + (3,)).astype(np.float32),
            "highlight_width": width.reshape(shape).astype(np.float32),
            "fit_case": band.fit_case.reshape(shape).astype(np.float32),
            "dropped_samples": (np.zeros(len(none)) if band.dropped is None else band.dropped).reshape(shape).astype(
                np.float32),
            "normal": (np.float32(0.5) * (np.tile(np.float32(FLAT), (len(none), 1)) if band.normal is None
                                          else band.normal) + np.float32(0.5)).reshape(shape + (3,)).astype(np.float32),
            "fit_error": band.fit_error.reshape(shape)}
