"""Model selection (issue 17, item 3): is there a fiber lobe in a pixel at all?

A noise-aware test between the diffuse model (k_d only: 3 unknowns over the 3 n samples of a pixel)
and the fiber model (k_d, k_f, azimuth, elevation, width: 9 unknowns). The test is the Bayesian
information criterion with the noise estimated from the data (the residual of each model is its
own maximum-likelihood noise variance):

    delta_BIC = N ln(rss_diffuse / rss_lobe) - penalty * (9 - 3) ln N,   N = 3 n

and the lobe is kept where delta_BIC > 0. ``penalty`` (FitOptions.selection_penalty, default 1)
scales the BIC's charge for the six extra unknowns. A pixel whose lobe is not significant is
diffuse: k_f = 0, k_d the diffuse-only least squares, and no fiber axis (the maps' "none" value,
docs/spec.md section 4). One lobe and two lobes have the same unknowns (one fiber axis): which of
the two a fibrous pixel is, is geometry (does the ring cross the highlight cone once or twice),
as before.

The residuals are those of the fit: weighted where the fit is weighted (fitting.weights), so the
test sees the noise model and the dropped samples. Functions take per-sample quantities only, so
compiled kernels can follow them.
"""

from __future__ import annotations

import math

import numpy as np

DIFFUSE_UNKNOWNS = 3
LOBE_UNKNOWNS = 9


def diffuse_fit(energy, moments):
    """The diffuse-only fit, k_d >= 0 per channel: (k_d (P, 3) float32, rss (P,) float64) from
    ``energy`` (P, 3) = sum of f^2 and ``moments`` = colours.diffuse_moments (d . d (P,), d . f (P, 3))."""
    dd, dy = moments
    dd = np.asarray(dd, np.float64)[:, None]
    k_d = np.maximum(dy / np.maximum(dd, 1e-30), 0.0)
    rss = energy - 2 * k_d * dy + k_d * k_d * dd
    return k_d.astype(np.float32), np.maximum(rss.sum(-1), 0.0)


def delta_bic(rss_diffuse, rss_lobe, samples, energy_total, penalty=1.0):
    """delta_BIC (P,) of the lobe against the diffuse model (positive: the lobe is significant).
    ``samples``: N per pixel (3 n); ``energy_total`` (P,): sum of f^2, which sets the floor of
    the residuals (a noiseless capture: both residuals ~0, no lobe claimed from rounding)."""
    floor = 1e-10 * np.maximum(energy_total, 1e-30)
    ratio = (np.maximum(rss_diffuse, 0.0) + floor) / (np.maximum(rss_lobe, 0.0) + floor)
    return samples * np.log(np.maximum(ratio, 1e-30)) - penalty * (LOBE_UNKNOWNS - DIFFUSE_UNKNOWNS) * math.log(samples)


def select_lobe(k_d, k_f, rss, energy, moments, samples, penalty=1.0):
    """Apply the test to a fit: (k_d, k_f, rss, significant (P,) bool), where pixels whose lobe
    is not significant get the diffuse-only k_d, k_f = 0 and the diffuse residual."""
    k_d0, rss0 = diffuse_fit(energy, moments)
    significant = (delta_bic(rss0, rss, samples, energy.sum(-1), penalty) > 0) & (k_f.max(-1) > 0)
    keep = significant[:, None]
    return (np.where(keep, k_d, k_d0).astype(np.float32), np.where(keep, k_f, 0.0).astype(np.float32),
            np.where(significant, rss, rss0), significant)
