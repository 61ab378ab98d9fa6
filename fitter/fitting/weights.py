"""Per-sample weights (issue 17, item 2): each sample by its expected noise, outliers (cast shadows,
saturated or specular samples) down-weighted by a redescending (Tukey biweight) function.

Expected noise of a sample in BRDF units (the capture's radiance over E cos(theta_i)):

    sigma_k^2 = a m_k^2 + b / c_k^2

with m_k the model's prediction (a: relative, shot-like noise: sigma proportional to the value)
and c_k the flat cosine wi_z of the light (b: read noise, constant in radiance, so amplified by
1 / c_k once divided by the cosine: about 20 times at 3 degrees above the horizon). ``a`` and
``b`` are estimated from the residuals of the band's first fit (non-negative least squares of
r^2 on m^2 and 1 / c^2 over each pixel's samples within 3 robust spreads): the noise comes from
the data, and each pixel's from its own samples, so pixels stay independent of each other.

Robust weights: z_k = r_k / (sigma_k s) with s the pixel's robust spread (1.4826 times the median
|r_k| / sigma_k, at least 0.5); Tukey's biweight w = (1 - (z / 4.685)^2)^2 for |z| < 4.685, else 0 (a dropped
sample). The weight of a sample in the least squares is w_robust / sigma_k^2. Before the first fit,
samples far below the pixel's diffuse level are taken as cast shadows (:func:`shadowed_samples`)
and left out of the starts: a shadow is otherwise explained by a wide lobe over the lit samples.

All functions take per-sample arrays (P pixels, n lights) so compiled kernels can follow them; the
fit uses weights by "whitening" (:func:`whiten`): the signal and both bases are multiplied by
sqrt(w), so every unweighted least-squares step (colours, Levenberg-Marquardt) becomes weighted.
"""

from __future__ import annotations

import numpy as np

from .colours import signal_energy
from .refine import BandData

TUKEY_C = 4.685


def flat_cosines(s_in, ior):
    """wi_z (P or 1, n) from the refracted light directions s(wi) (docs/spec.md section 2):
    wi_xy = ior s_xy."""
    sxy = s_in[..., 0] * s_in[..., 0] + s_in[..., 1] * s_in[..., 1]
    return np.sqrt(np.maximum(1.0 - ior * ior * sxy, 1e-6))


def predict(k_d, k_f, diffuse_basis, fiber_basis):
    """The model's grey prediction (P, n): mean_c k_d * d + mean_c k_f * f."""
    return k_d.mean(-1)[:, None] * diffuse_basis + k_f.mean(-1)[:, None] * fiber_basis


def noise_model(residual, prediction, cosine):
    """Each pixel's (a, b) (P, 1) each, of sigma^2 = a m^2 + b / c^2, from the residuals (P, n) of
    a first fit, its predictions (P, n) and the flat cosines (P or 1, n): non-negative least
    squares of r^2 on (m^2, 1 / c^2) over the pixel's samples that are not outliers. Per
    pixel, so that a pixel's fit does not depend on the others (bands, tiles, masks)."""
    r2 = residual.astype(np.float64) ** 2
    m2 = prediction.astype(np.float64) ** 2
    c2 = np.broadcast_to(1.0 / np.maximum(cosine.astype(np.float64), 1e-3) ** 2, r2.shape)
    # Samples within 3 robust spreads first, then within 3.5 sigma of the model so far (the noise
    # of grazing samples is far above the pixel's spread: a fixed clip would cut it off).
    spread = 1.4826 * np.median(np.abs(residual), axis=-1, keepdims=True) + 1e-30
    use = (np.abs(residual) <= 3 * spread).astype(np.float64)
    for _ in range(4):
        a, b = _nnls2(r2, m2, c2, use)
        use = (r2 <= 3.5 ** 2 * (a[:, None] * m2 + b[:, None] * c2)).astype(np.float64)
    return a[:, None], b[:, None]


def _nnls2(r2, x1, x2, use):
    """Per row, min |use (r2 - a x1 - b x2)| over a, b >= 0: (a (P,), b (P,))."""
    # Equilibrated columns, then the 2 x 2 non-negative least squares by its cases.
    s1 = np.sqrt(np.sum(use * x1 * x1, -1)) + 1e-300
    s2 = np.sqrt(np.sum(use * x2 * x2, -1)) + 1e-300
    x1, x2 = x1 / s1[:, None], x2 / s2[:, None]
    a11, a12, a22 = (np.sum(use * x1 * x1, -1), np.sum(use * x1 * x2, -1), np.sum(use * x2 * x2, -1))
    t1, t2 = np.sum(use * x1 * r2, -1), np.sum(use * x2 * r2, -1)
    det = a11 * a22 - a12 * a12
    good = det > 1e-9 * a11 * a22
    safe = np.where(good, det, 1.0)
    a_both, b_both = (a22 * t1 - a12 * t2) / safe, (a11 * t2 - a12 * t1) / safe
    both = good & (a_both >= 0) & (b_both >= 0)
    a_only, b_only = np.maximum(t1, 0) / np.maximum(a11, 1e-300), np.maximum(t2, 0) / np.maximum(a22, 1e-300)
    # One column alone leaves |r2|^2 - t^2 / a_ii: the larger t * x wins.
    use_a = t1 * a_only >= t2 * b_only
    a = np.where(both, a_both, np.where(use_a, a_only, 0.0))
    b = np.where(both, b_both, np.where(use_a, 0.0, b_only))
    return a / s1, b / s2


def expected_variance(prediction, cosine, a, b, floor=1e-6):
    """sigma^2 (P, n) of :func:`noise_model`, floored at ``floor`` times the pixel's mean square
    (sigma at least 0.1% of the pixel's RMS: residuals below that are a clean capture's rounding and
    model error, not noise to reject samples by)."""
    var = a * prediction.astype(np.float64) ** 2 + b / np.maximum(cosine.astype(np.float64), 1e-3) ** 2
    level = np.mean(prediction.astype(np.float64) ** 2, -1, keepdims=True)
    return np.maximum(var, floor * level + 1e-300)


def tukey_weights(residual, sigma):
    """Robust weights (P, n) in [0, 1] of residuals (P, n) with expected spreads ``sigma`` (P, n):
    Tukey's biweight on r / (sigma s), s the pixel's robust spread of r / sigma, at least 0.5 (a
    pixel whose residuals are well under its noise model is not made twice as strict as that)."""
    z = residual / sigma
    s = np.maximum(1.4826 * np.median(np.abs(z), axis=-1, keepdims=True), 0.5)
    u = z / (TUKEY_C * s)
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def shadowed_samples(grey, diffuse_basis, ratio=0.5, quantile=35.0):
    """Samples (P, n) bool far below any diffuse level: the model is a diffuse term plus a
    non-negative lobe, so a sample under ``ratio`` times the pixel's diffuse level (the
    ``quantile``-th percentile of grey / diffuse_basis, which lobes above and shadows below
    move little) is a cast shadow (or a dead sample), not noise."""
    basis = np.broadcast_to(diffuse_basis, grey.shape)
    ratio_k = grey / np.maximum(basis, 1e-30)
    level = np.percentile(ratio_k, quantile, axis=-1, keepdims=True)
    return (grey < ratio * level * basis) & (level > 0)


def whiten(data, weights):
    """:class:`BandData` with every sample multiplied by sqrt(weights) (P, n): the signal, the
    transmittances and the diffuse basis (the fiber term enters as t_io * lobe)."""
    root = np.sqrt(weights).astype(np.float32)
    signal = data.signal * root[..., None]
    return BandData(signal, signal_energy(signal), data.s_in, data.s_out, data.t_io * root,
                    data.diffuse_basis * root)
