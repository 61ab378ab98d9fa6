"""The colours k_d, k_f by non-negative linear least squares per channel (thesis Algorithm 1, line 16),
with the signal's grey, energy and diffuse moments shared by every start.
"""

from __future__ import annotations

import numpy as np


def signal_energy(signal):
    """Sum over lights of signal^2 per channel: (P, n, 3) -> (P, 3) float64."""
    return np.stack([np.einsum("pn,pn->p", signal[..., c], signal[..., c]) for c in range(3)], -1).astype(np.float64)


def grey_signal(signal):
    """The channel mean (P, n) of a signal (P, n, 3)."""
    grey = np.add(signal[..., 0], signal[..., 1])
    grey += signal[..., 2]
    grey *= 1.0 / 3.0
    return grey


def _project(basis, signal):
    """sum_j basis_j signal_jc: (P or 1, n), (P, n, 3) -> (P, 3) float64."""
    if basis.shape[0] == 1:
        return np.stack([signal[..., c] @ basis[0] for c in range(3)], -1).astype(np.float64)
    return np.stack([np.einsum("pn,pn->p", basis, signal[..., c]) for c in range(3)], -1).astype(np.float64)


def diffuse_moments(signal, diffuse_basis):
    """(d . d (P,), d . signal (P, 3)) float64: the part of :func:`solve_colours` that does
    not depend on the lobe, for callers that solve many lobes against one signal."""
    pixels = signal.shape[0]
    return np.broadcast_to(_dot_rows(diffuse_basis, diffuse_basis, pixels), (pixels,)), _project(diffuse_basis, signal)


def solve_colours(signal, diffuse_basis, fiber_basis, energy=None, ridge=1e-4, moments=None):
    """Non-negative least squares for k_d and k_f per channel (thesis FitColor).

    signal: (P, n, 3); diffuse_basis, fiber_basis: (P or 1, n) with
    signal ~ k_d * diffuse_basis + k_f * fiber_basis; energy: signal_energy(signal);
    moments: :func:`diffuse_moments` (computed here if not given).
    A tiny ridge on k_f keeps it at zero where the lobe misses every light
    (matte wood: the fiber colour is then unobservable). Returns k_d, k_f
    (P, 3) float32 and the residual sum of squares (P,) over lights and channels.
    """
    pixels = signal.shape[0]
    energy = signal_energy(signal) if energy is None else energy
    d = diffuse_basis
    dd, dy = diffuse_moments(signal, d) if moments is None else moments
    sums = (_dot_rows(fiber_basis, fiber_basis, pixels), _dot_rows(d, fiber_basis, pixels), _project(fiber_basis, signal))
    return solve_sums(dd, dy, sums, energy, ridge)


def solve_sums(dd, dy, sums, energy, ridge=1e-4):
    """:func:`solve_colours` from its sums: dd (P,), dy (P, 3) the diffuse moments, ``sums`` = (ff (P,),
    df (P,), fy (P, 3)) the fiber basis's (fitter.kernels ``colour_sums``), energy (P, 3)."""
    ff, df, fy = sums
    dd = dd[:, None]
    ff = ff[:, None] + ridge * dd + 1e-30
    df = df[:, None]
    det = np.maximum(dd * ff - df * df, 1e-12 * dd * ff) + 1e-300     # + : a pixel with no weight left
    k_d = (ff * dy - df * fy) / det
    k_f = (dd * fy - df * dy) / det
    only_f = k_d < 0
    only_d = k_f < 0
    k_d = np.where(only_f, 0.0, np.where(only_d, dy / np.maximum(dd, 1e-300), k_d))
    k_f = np.where(only_d, 0.0, np.where(only_f, fy / ff, k_f))
    k_d, k_f = np.maximum(k_d, 0.0), np.maximum(k_f, 0.0)
    # |y - k_d d - k_f f|^2 from the moments, without forming the prediction.
    rss = energy - 2 * (k_d * dy + k_f * fy) + k_d * k_d * dd + 2 * k_d * k_f * df + k_f * k_f * (ff - ridge * dd)
    return k_d.astype(np.float32), k_f.astype(np.float32), np.maximum(rss.sum(-1), 0.0)


def _dot_rows(a, b, count):
    """sum over n of a * b for (P or 1, n) rows -> (count,) float64."""
    if a.shape[0] == 1 and b.shape[0] == 1:
        return np.full(count, float(a[0] @ b[0]))
    if a.shape[0] == 1:
        a, b = b, a
    if b.shape[0] == 1:
        return (a @ b[0]).astype(np.float64)
    return np.einsum("pn,pn->p", a, b).astype(np.float64)
