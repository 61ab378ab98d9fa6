"""Robust, noise-weighted refits of a band (issue 17, item 2): iteratively reweighted least squares
around the colours and the Levenberg-Marquardt refinement, with the weights of fitting.weights.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .colours import grey_signal, solve_colours
from .refine import LobeFit, refine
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


def robust_refit(data, fit, ior, options):
    """Reweight and refit ``fit`` (:class:`LobeFit` on the plain BandData ``data``)
    ``options.robust_iterations`` times: the weights from the current fit's residuals, then the
    colours and (``options.refine_iterations`` > 0) the refinement on the whitened data.
    Returns :class:`RobustFit`."""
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
        if options.refine_iterations > 0:
            stepped = refine(white, fit, options.refine_iterations)
            stepped.steps = stepped.steps + (0 if fit.steps is None else fit.steps)
            fit = stepped
    kept = (robust > 0) / (variance if options.noise_weights else 1.0)
    kept /= np.maximum(kept.mean(-1, keepdims=True), 1e-300)
    noise_only = 1.0 / variance if options.noise_weights else np.ones_like(variance)
    noise_only /= np.maximum(noise_only.mean(-1, keepdims=True), 1e-300)
    return RobustFit(fit, white, robust.astype(np.float32), noise, whiten(data, kept), kept.astype(np.float32),
                     noise_only.astype(np.float32))
