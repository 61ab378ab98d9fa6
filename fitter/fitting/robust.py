"""Robust, noise-weighted refits of a band (issue 17, item 2): iteratively reweighted least squares
around the colours and the Levenberg-Marquardt refinement, with the weights of fitting.weights.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .colours import grey_signal, solve_colours
from .orbit import take_pixels
from .refine import BandData, LobeFit, refine
from .weights import expected_variance, flat_cosines, noise_model, predict, tukey_weights, whiten


@dataclasses.dataclass
class RobustFit:
    """``fit`` (:class:`LobeFit`, its rss weighted), ``data`` the whitened BandData it was fitted
    on, ``robust`` (P, n) the Tukey weights (0: a dropped sample), ``noise`` (a, b) of
    weights.noise_model; ``test_data``: the data whitened with the noise weights and the dropped
    samples left out but no soft Tukey weights, for the model selection (soft weights tuned to
    the lobe's fit would favour the lobe), and ``kept`` those weights (P, n); ``noise_only`` (P, n)
    the expected noise's weights alone."""
    fit: LobeFit
    data: object
    robust: np.ndarray
    noise: tuple
    test_data: object = None
    kept: np.ndarray = None
    noise_only: np.ndarray = None


def robust_refit(data, fit, ior, options, refine_all=False):
    """Reweight and refit ``fit`` (:class:`LobeFit` on the plain BandData ``data``)
    ``options.robust_iterations`` times: the weights from the current fit's residuals, then the
    colours and (``options.refine_iterations`` > 0) the refinement on the whitened data.
    ``refine_all``: refine every fibrous pixel (a fit in new shading frames), not only those
    with dropped samples. Returns :class:`RobustFit`."""
    cosine = flat_cosines(data.s_in, ior)
    grey = grey_signal(data.signal)
    for _ in range(options.robust_iterations):
        prediction = predict(fit.k_d, fit.k_f, data.diffuse_basis, data.t_io * fit.lobe)
        residual = grey - prediction
        noise = noise_model(residual, prediction, cosine)          # again from each fit's residuals
        # The shot-like term of a sample above the model by its own value: a specular or saturated
        # sample is as noisy as it is bright, whatever the model says.
        # The coat taken off the signal left its noise behind: it counts in the expected noise.
        coat = 0.0 if data.coat is None else data.coat
        variance = expected_variance(np.maximum(prediction, grey) + coat, cosine, *noise)
        robust = tukey_weights(residual, np.sqrt(variance))
        weights = robust / variance if options.noise_weights else robust
        weights /= np.maximum(weights.mean(-1, keepdims=True), 1e-300)      # mean 1 per pixel
        white = whiten(data, weights)
        k_d, k_f, rss = solve_colours(white.signal, white.diffuse_basis, white.t_io * fit.lobe, white.energy)
        fit = LobeFit(fit.params, k_d, k_f, rss, fit.lobe, fit.psi_h, fit.steps)
        # The axis and width move only where samples were dropped: elsewhere the fit's own
        # refinement (its starts, tail search and pooled axes) stands, and the weights change the
        # colours alone (measured: refining every pixel again undid the steep fibers' pooled axes).
        moved = np.flatnonzero(((robust == 0).any(-1) | refine_all) & (fit.k_f.max(-1) > 0))
        if options.refine_iterations > 0 and moved.size:
            fit = _refine_some(white, fit, moved, options.refine_iterations)
    kept = (robust > 0) / (variance if options.noise_weights else 1.0)
    kept /= np.maximum(kept.mean(-1, keepdims=True), 1e-300)
    noise_only = 1.0 / variance if options.noise_weights else np.ones_like(variance)
    noise_only /= np.maximum(noise_only.mean(-1, keepdims=True), 1e-300)
    return RobustFit(fit, white, robust.astype(np.float32), noise, whiten(data, kept), kept.astype(np.float32),
                     noise_only.astype(np.float32))


def _refine_some(data, fit, pixels, iterations):
    """:func:`refine` of the ``pixels`` (indices) of ``fit`` on ``data`` (BandData); the others kept."""
    count = data.signal.shape[0]
    pick = lambda a: None if a is None else (take_pixels(a, pixels) if a.shape[0] == count else a)  # noqa: E731
    sub = BandData(take_pixels(data.signal, pixels), data.energy[pixels], pick(data.s_in), pick(data.s_out),
                   pick(data.t_io), pick(data.diffuse_basis))
    start = LobeFit(fit.params[pixels], fit.k_d[pixels], fit.k_f[pixels], fit.rss[pixels], fit.lobe[pixels],
                    fit.psi_h[pixels], None if fit.steps is None else fit.steps[pixels])
    stepped = refine(sub, start, iterations)
    out = LobeFit(fit.params.copy(), fit.k_d.copy(), fit.k_f.copy(), fit.rss.copy(), fit.lobe.copy(),
                  fit.psi_h.copy(), None if fit.steps is None else fit.steps.copy())
    out.params[pixels], out.k_d[pixels], out.k_f[pixels], out.rss[pixels] = (stepped.params, stepped.k_d,
                                                                              stepped.k_f, stepped.rss)
    out.lobe[pixels], out.psi_h[pixels] = stepped.lobe, stepped.psi_h
    if out.steps is not None:
        out.steps[pixels] += stepped.steps
    return out
