"""Guo's IRLS Gaussian fit of the signal projected into the symmetry plane (thesis Algorithm 1,
lines 12-14): elevation and highlight width; and the one sort that gives the baseline and the
brightest samples.
"""

from __future__ import annotations

import numpy as np

from .. import kernels


def sorted_indices(y):
    """Column indices (P, n) that sort each row of y (P, n) increasingly.

    float32 rows are ranked by one vectorised sort of their bit patterns (made
    monotone for negative values) with each column's index in the lowest
    mantissa bits: much faster than argsort or argpartition. Values closer
    than 2^-16 relative may swap, which no fit notices.
    """
    n = y.shape[1]
    bits = max(1, (n - 1).bit_length())
    if y.dtype != np.float32 or bits > 12:
        return np.argsort(y, axis=-1, kind="stable")
    low = (1 << bits) - 1
    key = np.ascontiguousarray(y).view(np.int32)
    key = key ^ ((key >> 31) & np.int32(0x7FFFFFFF))      # negative floats: reverse their order
    key &= np.int32(~low)
    key |= np.arange(n, dtype=np.int32)
    key.sort(axis=-1)
    key &= np.int32(low)
    return key


def top_indices(y, keep):
    """Column indices (P, keep) of the ``keep`` largest values of each row of y (P, n),
    in increasing order of value, the largest last (see :func:`sorted_indices`)."""
    return sorted_indices(y)[:, y.shape[1] - keep:]


def _solve_normal(s, t, ridge):
    """Solve the 3 x 3 moment systems [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] (a b c)^T = t
    by cofactors (vectorised over pixels), with ``ridge`` added to the diagonal."""
    s0, s1, s2, s3, s4 = s[0] + ridge, s[1], s[2], s[3], s[4] + ridge
    s2d = s2 + ridge
    c00, c01, c02 = s2d * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2d * s2
    c11, c12, c22 = s0 * s4 - s2 * s2, s1 * s2 - s0 * s3, s0 * s2d - s1 * s1
    det = s0 * c00 + s1 * c01 + s2 * c02
    det = np.where(det != 0, det, 1e-300)
    a = (c00 * t[0] + c01 * t[1] + c02 * t[2]) / det
    b = (c01 * t[0] + c11 * t[1] + c12 * t[2]) / det
    c = (c02 * t[0] + c12 * t[1] + c22 * t[2]) / det
    return a, b, c


@np.errstate(over="ignore", invalid="ignore", divide="ignore")
def irls_gaussian(x, y, iterations=10, tolerance=0.01, kappa=-1e-3, keep=40, top=None):
    """Fit y ~ A exp(-(x - mu)^2 / (2 sigma^2)) by Guo's iteratively reweighted
    log-parabola fit: weights y^2 first, then the previous fit's values squared;
    c < 0 enforced by re-solving with c = kappa; at most ``iterations`` steps,
    stopping once the fit is within ``tolerance`` of the signal or the
    parabola stops changing (thesis 3.4).

    x, y: (P, n) (y already baseline-subtracted; values <= 0 carry no weight).
    Only the ``keep`` brightest samples of each pixel enter the sums: with
    weights y^2 the others weigh nothing (a 1e-2 smaller value weighs 1e-4).
    The parabola is fitted in x - x_peak (x at the brightest sample), which
    keeps the float32 moments well conditioned; the pixels still iterating are
    compacted once many others have finished. ``top``: :func:`top_indices` of y,
    if known. Returns mu, sigma, amplitude (P,) and the number of steps taken (P,).
    """
    kern = kernels.active()
    pixels, n = x.shape
    if keep and n > keep:
        top = top_indices(y, keep) if top is None else top[:, top.shape[1] - keep:]
        flat = (top + (np.arange(pixels) * n)[:, None]).reshape(-1)
        x = x.reshape(-1)[flat].reshape(pixels, keep)
        y = y.reshape(-1)[flat].reshape(pixels, keep)
        centre = x[:, -1].copy()
    else:
        centre = np.take_along_axis(x, np.argmax(y, axis=-1)[:, None], axis=-1)[:, 0]
    centre = centre.astype(np.float64)
    x = (x - centre[:, None]).astype(np.float32)
    y = y.astype(np.float32)
    positive = y > 1e-6 * np.maximum(y.max(axis=-1, keepdims=True), 1e-30)
    y = np.where(positive, y, 0.0).astype(np.float32)
    log_y = np.log(np.where(positive, y, 1.0))
    x2 = x * x
    powers = [x, x2, x2 * x, x2 * x2]
    y_norm = np.sqrt(np.einsum("pk,pk->p", y, y).astype(np.float64)) + 1e-30
    weight = y * y
    coef = np.zeros((pixels, 3))
    steps = np.zeros(pixels, np.int32)
    index = np.arange(pixels)                    # the pixels of the working arrays
    active = None                                # which of them still iterate (None: all)
    previous = coef
    for _ in range(iterations):
        s, t = kern.irls_sums(x, weight, log_y, powers)  # the weighted moments (fitter.kernels)
        ridge = 1e-9 * (s[0] + s[4]) + 1e-300
        a, b, c = _solve_normal(s, t, ridge)
        # c >= 0 would be a non-physical (negative) width: fix c = kappa, solve for a, b.
        bad = ~(c < 0)
        if bad.any():
            r0, r1 = t[0] - kappa * s[2], t[1] - kappa * s[3]
            n00, n11 = s[0] + ridge, s[2] + ridge
            det = n00 * n11 - s[1] * s[1]
            det = np.where(det != 0, det, 1e-300)
            a = np.where(bad, (n11 * r0 - s[1] * r1) / det, a)
            b = np.where(bad, (n00 * r1 - s[1] * r0) / det, b)
            c = np.where(bad, kappa, c)
        # The stopping rule compares the parabola's coefficients in x itself.
        xc = centre[index]
        solution = np.stack([a - b * xc + c * xc * xc, b - 2 * c * xc, c], -1)
        change = np.max(np.abs(solution - previous) / (np.abs(solution) + 1e-3), axis=-1)
        if active is None:
            coef[index] = solution
            steps[index] += 1
        else:                                    # finished pixels still in the arrays keep their fit
            coef[index[active]] = solution[active]
            steps[index[active]] += 1
        fitted = c.astype(np.float32)[:, None] * x
        fitted += b.astype(np.float32)[:, None]
        fitted *= x
        fitted += a.astype(np.float32)[:, None]
        np.exp(np.clip(fitted, -80, 40, out=fitted), out=fitted)     # exp(40)^2 stays finite in float32
        fitted *= positive
        diff = fitted - y
        residual = np.sqrt(np.einsum("pk,pk->p", diff, diff).astype(np.float64)) / y_norm
        np.multiply(fitted, fitted, out=weight)
        going = ~((residual < tolerance) | (change < 1e-3))
        if active is not None:
            going &= active
        count = np.count_nonzero(going)
        if not count:
            break
        # Copying every array costs about as much as a step: compact only once many have finished.
        if count < 0.75 * len(going):
            index, previous, active = index[going], solution[going], None
            powers = [v[going] for v in powers]
            x, x2 = powers[0], powers[1]
            y, log_y, weight, positive, y_norm = (v[going] for v in (y, log_y, weight, positive, y_norm))
        else:
            previous, active = solution, (None if count == len(going) else going)
    a, b, c = coef[:, 0], coef[:, 1], coef[:, 2]
    mu = -b / (2 * c)
    sigma = np.sqrt(-1.0 / (2 * c))
    amplitude = np.exp(np.clip(a - b * b / (4 * c), -80, 80))
    return mu, sigma, amplitude, steps
