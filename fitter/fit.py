"""The symmetry fitter: thesis Algorithm 1 (Savva 2017, Appendix A) as array code,
then a batched Levenberg-Marquardt refinement on the full SPEC section 2 model.

All per-pixel work runs on arrays of ``P`` pixels (one row band of the
image) at once; the only Python loops are over rings, lights, iterations and
row bands. Shapes in docstrings: ``P`` pixels, ``n`` lights.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np

from . import formats, geometry, model
from .progress import null_progress

FIT_DIFFUSE, FIT_ONE_LOBE, FIT_TWO_LOBES = 0, 1, 2
FIT_CASE_NAMES = {FIT_DIFFUSE: "diffuse", FIT_ONE_LOBE: "one_lobe", FIT_TWO_LOBES: "two_lobes"}
BETA_RANGE = (0.01, 0.6)
ELEVATION_LIMIT = math.radians(80.0)


@dataclasses.dataclass
class FitOptions:
    refine_iterations: int = 8        # 0 = the thesis method alone (--fast)
    irls_iterations: int = 10         # thesis: at most 10 IRLS steps
    irls_tolerance: float = 0.01      # thesis: stop within 1% of the signal
    baseline_percentile: float = 6.0  # thesis: subtract the 6th percentile
    azimuth_samples: int = 720        # fold positions over 180 degrees (0.25 deg)
    axis_penalty: float = 0.5         # weight of the high-intensity penalty on fold axes
    chunk_pixels: int = 32768         # pixels per row band (memory bound)
    subtract_coat: bool = True        # remove the (tiny) GGX coat before fitting
    coat_roughness: float = model.DEFAULT_COAT_ROUGHNESS
    coat_weight: float = model.DEFAULT_COAT_WEIGHT


# --------------------------------------------------------------------------- signal geometry

@dataclasses.dataclass
class OrbitGeometry:
    """Per-pixel light and view directions of one band.

    wi: (P or 1, n, 3) toward each light; wo: (P or 1, 3); both float32.
    """
    wi: np.ndarray
    wo: np.ndarray

    def refracted(self, ior):
        return model.refract_in(self.wi, ior), model.refract_in(self.wo, ior)

    def transmittance(self, ior):
        """T(wi) T(wo): (P or 1, n)."""
        return model.transmittance(self.wi, ior) * model.transmittance(self.wo, ior)[:, None]


def ring_groups(capture, tolerance_deg=2.0):
    """Split the lights into rings by incidence angle at the sample centre.

    Returns a list of (light indices, azimuths at the centre in radians).
    """
    incidence, azimuth = [], []
    for light in capture.lights:
        vec = light.position_m if light.is_point else light.direction
        incidence.append(math.degrees(math.atan2(math.hypot(vec[0], vec[1]), vec[2])))
        azimuth.append(math.atan2(vec[1], vec[0]))
    incidence = np.asarray(incidence)
    order = np.argsort(incidence)
    groups, current = [], [order[0]]
    for a, b in zip(order[:-1], order[1:]):
        if incidence[b] - incidence[a] > tolerance_deg:
            groups.append(current)
            current = []
        current.append(b)
    groups.append(current)
    azimuth = np.asarray(azimuth)
    return [(np.asarray(g), azimuth[g]) for g in groups]


def resample_ring(azimuths):
    """A circular linear-interpolation operator from a ring's lights to an even grid.

    azimuths: (m,) radians, any order, gaps allowed. Returns (matrix (N, m),
    mask (N,) of grid points with a light near on both sides, grid start g0).
    For an evenly spaced ring the matrix is a permutation of the identity.
    """
    order = np.argsort(azimuths % (2 * np.pi))
    az = azimuths[order] % (2 * np.pi)
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
    spacing = float(np.median(gaps))
    count = max(int(round(2 * np.pi / spacing)), len(az))
    g0 = float(az[0])
    grid = g0 + 2 * np.pi * np.arange(count) / count
    matrix = np.zeros((count, len(az)))
    mask = np.zeros(count)
    rel = (az - g0) % (2 * np.pi)
    rel_ext = np.concatenate([rel, [2 * np.pi]])
    for k, theta in enumerate((grid - g0) % (2 * np.pi)):
        j = min(np.searchsorted(rel_ext, theta + 1e-9, side="right") - 1, len(az) - 1)
        j1 = (j + 1) % len(az)
        span = rel_ext[j + 1] - rel_ext[j]
        t = 0.0 if span <= 0 else (theta - rel_ext[j]) / span
        matrix[k, order[j]] += 1 - t
        matrix[k, order[j1]] += t
        mask[k] = 1.0 if span <= 1.6 * spacing else 0.0
    return matrix, mask, g0


def _shifted_irfft(spectrum, length, shift, n):
    """Fourier-interpolate a period-``n`` sequence with rfft ``spectrum`` at s = shift + j n / length."""
    spectrum = spectrum.copy()
    if n % 2 == 0:
        spectrum[..., -1] *= 0.5
    freq = np.arange(spectrum.shape[-1])
    spectrum = spectrum * np.exp(2j * np.pi * freq * shift / n)
    return np.fft.irfft(spectrum, n=length, axis=-1) * (length / n)


def symmetry_scores(grey, rings, samples=720, penalty=0.5):
    """Fold score of every axis azimuth phi_j = j pi / samples (lower is more symmetric).

    grey: (P, n) grey orbit signal; rings: list of (indices, resample matrix,
    mask, g0). The mirror of a light at azimuth t across the axis phi is at
    2 phi - t, so all fold positions are one circular self-convolution,
    computed at once by FFT and evaluated between samples by Fourier
    interpolation (thesis: "supersampling ... to resolve a more precise axis").
    Returns (P, samples) float32.
    """
    total = np.zeros((grey.shape[0], samples), np.float32)
    for indices, matrix, mask, g0 in rings:
        n = len(mask)
        z = grey[:, indices] @ matrix.T.astype(grey.dtype)                 # (P, N)
        mz = mask * z
        a_hat = np.fft.rfft(mz, axis=-1)
        b_hat = np.fft.rfft(mz * z, axis=-1)
        m_hat = np.fft.rfft(mask)
        shift = -g0 * n / np.pi
        fold = 2 * _shifted_irfft(b_hat * m_hat, samples, shift, n) - 2 * _shifted_irfft(a_hat * a_hat, samples, shift, n)
        overlap = np.maximum(_shifted_irfft(m_hat * m_hat, samples, shift, n), 0.5)
        energy = np.sum(mz * z, axis=-1, keepdims=True) / mask.sum()
        mean = np.sum(mz, axis=-1, keepdims=True) / mask.sum()
        variance = np.maximum(energy - mean ** 2, 1e-12 + 1e-6 * energy)
        score = np.maximum(fold, 0) / overlap / variance
        # Thesis: penalise axes through high intensity (a planar fiber's two peaks
        # give a second symmetry axis 90 degrees away, through both peaks).
        z_line = _shifted_irfft(np.fft.rfft(z, axis=-1), 2 * samples, -g0 * n / (2 * np.pi), n)
        on_axis = z_line[:, :samples] + z_line[:, samples:]
        lo, hi = z.min(axis=-1, keepdims=True), z.max(axis=-1, keepdims=True)
        weight = 1.0 + penalty * np.clip((on_axis - 2 * lo) / np.maximum(2 * (hi - lo), 1e-12), 0, 1)
        total += ((score + 0.02) * weight).astype(np.float32)
    return total


def best_axes(scores, count=2):
    """Azimuths (P, count) of the lowest local minima of the circular fold score, refined
    by a parabola through each minimum and its neighbours."""
    samples = scores.shape[-1]
    left, right = np.roll(scores, 1, axis=-1), np.roll(scores, -1, axis=-1)
    is_min = (scores <= left) & (scores < right)
    ranked = np.where(is_min, scores, np.inf)
    picks = np.argsort(ranked, axis=-1)[:, :count]
    rows = np.arange(scores.shape[0])[:, None]
    # Pixels with fewer minima than ``count`` reuse their best one.
    valid = np.isfinite(ranked[rows, picks])
    picks = np.where(valid, picks, picks[:, :1])
    s0, s1, s2 = scores[rows, (picks - 1) % samples], scores[rows, picks], scores[rows, (picks + 1) % samples]
    curvature = s0 - 2 * s1 + s2
    offset = np.where(curvature > 1e-12, 0.5 * (s0 - s2) / np.maximum(curvature, 1e-12), 0.0)
    return (picks + np.clip(offset, -0.5, 0.5)) * (np.pi / samples)


# --------------------------------------------------------------------------- IRLS Gaussian (Guo 2011)

def irls_gaussian(x, y, iterations=10, tolerance=0.01, kappa=-1e-3):
    """Fit y ~ A exp(-(x - mu)^2 / (2 sigma^2)) by Guo's iteratively reweighted
    log-parabola fit: weights y^2 first, then the previous fit's values squared;
    c < 0 enforced by re-solving with c = kappa; at most ``iterations`` steps,
    stopping once the fit is within ``tolerance`` of the signal (thesis 3.4).

    x, y: (P, n) (y already baseline-subtracted; values <= 0 carry no weight).
    Returns mu, sigma, amplitude (P,) and the number of steps taken (P,).
    """
    positive = y > 1e-6 * np.maximum(y.max(axis=-1, keepdims=True), 1e-30)
    log_y = np.log(np.where(positive, y, 1.0))
    weight = np.where(positive, y, 0.0) ** 2
    powers = [np.ones_like(x), x, x * x, x * x * x, x * x * x * x]
    coef = np.zeros((x.shape[0], 3), dtype=np.float64)
    steps = np.zeros(x.shape[0], np.int32)
    active = np.ones(x.shape[0], bool)
    y_norm = np.sqrt(np.sum(np.where(positive, y, 0.0) ** 2, axis=-1)) + 1e-30
    for _ in range(iterations):
        s = [np.sum(weight * p, axis=-1, dtype=np.float64) for p in powers]
        t = [np.sum(weight * log_y * p, axis=-1, dtype=np.float64) for p in powers[:3]]
        normal = np.stack([np.stack(s[0:3], -1), np.stack(s[1:4], -1), np.stack(s[2:5], -1)], -2)
        rhs = np.stack(t, -1)
        normal = normal + np.eye(3) * (1e-9 * (s[0] + s[4]))[:, None, None]
        solution = np.linalg.solve(normal, rhs[..., None])[..., 0]
        # c >= 0 would be a non-physical (negative) width: fix c = kappa, solve for a, b.
        bad = solution[:, 2] >= 0
        if bad.any():
            n2 = np.stack([np.stack(s[0:2], -1), np.stack(s[1:3], -1)], -2)[bad]
            r2 = np.stack([t[0] - kappa * s[2], t[1] - kappa * s[3]], -1)[bad]
            n2 = n2 + np.eye(2) * (1e-9 * (s[0][bad] + s[2][bad]))[:, None, None]
            ab = np.linalg.solve(n2, r2[..., None])[..., 0]
            solution[bad] = np.concatenate([ab, np.full((bad.sum(), 1), kappa)], -1)
        coef = np.where(active[:, None], solution, coef)
        steps += active
        fitted = np.exp(np.clip(coef[:, :1] + coef[:, 1:2] * x + coef[:, 2:3] * x * x, -80, 80)).astype(x.dtype)
        residual = np.sqrt(np.sum(np.where(positive, fitted - y, 0.0) ** 2, axis=-1)) / y_norm
        active &= residual >= tolerance
        weight = np.where(positive, fitted, 0.0) ** 2
        if not active.any():
            break
    a, b, c = coef[:, 0], coef[:, 1], coef[:, 2]
    mu = -b / (2 * c)
    sigma = np.sqrt(-1.0 / (2 * c))
    amplitude = np.exp(np.clip(a - b * b / (4 * c), -80, 80))
    return mu, sigma, amplitude, steps


# --------------------------------------------------------------------------- colours

def solve_colours(signal, diffuse_basis, fiber_basis):
    """Non-negative least squares for k_d and k_f per channel (thesis FitColor).

    signal: (P, n, 3); diffuse_basis, fiber_basis: (P or 1, n) with
    signal ~ k_d * diffuse_basis + k_f * fiber_basis. Returns k_d, k_f (P, 3)
    and the residual sum of squares (P,).
    """
    d, f = np.broadcast_arrays(diffuse_basis, fiber_basis)
    dd = np.sum(d * d, axis=-1, dtype=np.float64)[:, None]
    ff = np.sum(f * f, axis=-1, dtype=np.float64)[:, None] + 1e-30
    df = np.sum(d * f, axis=-1, dtype=np.float64)[:, None]
    dy = np.einsum("pn,pnc->pc", d, signal, dtype=np.float64) if d.shape[0] == signal.shape[0] else np.einsum("n,pnc->pc", d[0], signal)
    fy = np.einsum("pn,pnc->pc", f, signal)
    det = np.maximum(dd * ff - df * df, 1e-30 * dd * ff)
    k_d = (ff * dy - df * fy) / det
    k_f = (dd * fy - df * dy) / det
    only_f = k_d < 0
    only_d = k_f < 0
    k_d = np.where(only_f, 0.0, np.where(only_d, dy / np.maximum(dd, 1e-30), k_d))
    k_f = np.where(only_d, 0.0, np.where(only_f, fy / ff, k_f))
    k_d, k_f = np.maximum(k_d, 0.0), np.maximum(k_f, 0.0)
    predicted = k_d[:, None, :] * d[..., None] + k_f[:, None, :] * f[..., None]
    rss = np.sum((signal - predicted) ** 2, axis=(-1, -2))
    return k_d.astype(np.float32), k_f.astype(np.float32), rss


# --------------------------------------------------------------------------- the fiber lobe and its derivatives

def lobe_and_gradient(s_in, s_out, azimuth, elevation, log_beta, gradient=True):
    """The fiber lobe g(beta, psi_h) / cos^2(psi_d / 2) (SPEC section 2) and its derivatives.

    s_in: (P or 1, n, 3) refracted light directions; s_out: (P or 1, 3)
    refracted view directions; azimuth, elevation, log_beta: (P,).
    Returns lobe (P, n) and, with ``gradient``, d lobe / d(azimuth, elevation,
    log_beta) as (P, n, 3). Also returns psi_h (P, n).
    """
    ca, sa = np.cos(azimuth)[:, None], np.sin(azimuth)[:, None]
    ce, se = np.cos(elevation)[:, None], np.sin(elevation)[:, None]
    beta = np.exp(log_beta)[:, None]
    # u = (ce ca, ce sa, se); du/daz = (-ce sa, ce ca, 0); du/del = (-se ca, -se sa, ce)
    hx_i = s_in[..., 0] * ca + s_in[..., 1] * sa          # s . (ca, sa, 0)
    vx_i = -s_in[..., 0] * sa + s_in[..., 1] * ca         # s . (-sa, ca, 0)
    a_i = ce * hx_i + se * s_in[..., 2]
    so = s_out[:, None, :]
    hx_o = so[..., 0] * ca + so[..., 1] * sa
    vx_o = -so[..., 0] * sa + so[..., 1] * ca
    a_o = ce * hx_o + se * so[..., 2]
    a_i = np.clip(a_i, -0.999999, 0.999999)
    a_o = np.clip(a_o, -0.999999, 0.999999)
    psi_i, psi_o = np.arcsin(a_i), np.arcsin(a_o)
    psi_h, psi_d = psi_o + psi_i, psi_o - psi_i
    half_d = 0.5 * psi_d
    cos_half = np.cos(half_d)
    lobe = np.exp(-0.5 * (psi_h / beta) ** 2) / (beta * model.SQRT_2PI) / (cos_half * cos_half)
    if not gradient:
        return lobe, None, psi_h
    inv_i = 1.0 / np.sqrt(1.0 - a_i * a_i)
    inv_o = 1.0 / np.sqrt(1.0 - a_o * a_o)
    dpsi_i_daz, dpsi_o_daz = ce * vx_i * inv_i, ce * vx_o * inv_o
    dpsi_i_del = (-se * hx_i + ce * s_in[..., 2]) * inv_i
    dpsi_o_del = (-se * hx_o + ce * so[..., 2]) * inv_o
    k_h = -psi_h / (beta * beta)
    k_d = np.tan(half_d)          # d/dpsi_d of -2 ln cos(psi_d / 2)
    d_az = k_h * (dpsi_o_daz + dpsi_i_daz) + k_d * (dpsi_o_daz - dpsi_i_daz)
    d_el = k_h * (dpsi_o_del + dpsi_i_del) + k_d * (dpsi_o_del - dpsi_i_del)
    d_lb = (psi_h / beta) ** 2 - 1.0
    grad = lobe[..., None] * np.stack([d_az, d_el, d_lb], axis=-1)
    return lobe, grad, psi_h


# --------------------------------------------------------------------------- one band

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


def fit_band(signal, geom, ior, rings, options):
    """Fit P pixels. signal: (P, n, 3) BRDF values; geom: OrbitGeometry. Returns BandResult."""
    pixels = signal.shape[0]
    s_in, s_out = geom.refracted(ior)
    t_io = geom.transmittance(ior)                                   # (P or 1, n)
    diffuse_basis = (t_io / np.pi).astype(np.float32)
    grey = signal.mean(axis=-1)

    # Thesis lines 7-11: the fold axis (fiber azimuth), two best candidates.
    scores = symmetry_scores(grey, rings, options.azimuth_samples, options.axis_penalty)
    candidates = best_axes(scores, 2)
    candidates = np.concatenate([candidates, (candidates[:, :1] + np.pi / 2)], axis=-1)

    # Thesis lines 12-16 per candidate: project, IRLS, elevation, colours; keep the best fit.
    k = max(1, int(round(options.baseline_percentile / 100 * (grey.shape[1] - 1))))
    baseline = np.partition(grey, k, axis=-1)[:, k:k + 1]
    y = grey - baseline
    sx = s_in[..., 0] + s_out[:, None, 0]
    sy = s_in[..., 1] + s_out[:, None, 1]
    q = np.broadcast_to(s_in[..., 2] + s_out[:, None, 2], grey.shape).mean(axis=-1)
    best = None
    for c in range(candidates.shape[1]):
        azimuth = candidates[:, c]
        x = (sx * np.cos(azimuth)[:, None] + sy * np.sin(azimuth)[:, None]).astype(np.float32)
        mu, sigma, amplitude, steps = irls_gaussian(x, y, options.irls_iterations, options.irls_tolerance)
        # psi_h ~ cos(el) (x + q tan(el)): the peak sits at x = -q tan(el), width sigma = beta / cos(el).
        elevation = np.clip(np.arctan2(-mu, q), -ELEVATION_LIMIT, ELEVATION_LIMIT)
        beta = np.clip(sigma * np.cos(elevation), *BETA_RANGE)
        bad = ~np.isfinite(elevation) | ~np.isfinite(beta)
        elevation, beta = np.where(bad, 0.0, elevation), np.where(bad, 0.2, beta)
        lobe, _, _ = lobe_and_gradient(s_in, s_out, azimuth, elevation, np.log(beta), gradient=False)
        k_d, k_f, rss = solve_colours(signal, diffuse_basis, (t_io * lobe).astype(np.float32))
        trial = dict(azimuth=azimuth, elevation=elevation, log_beta=np.log(beta), k_d=k_d, k_f=k_f, rss=rss, steps=steps)
        if best is None:
            best = trial
        else:
            better = rss < best["rss"]
            best = {key: np.where(better.reshape((-1,) + (1,) * (val.ndim - 1)), val, best[key]) for key, val in trial.items()}

    params = np.stack([best["azimuth"], best["elevation"], best["log_beta"]], -1).astype(np.float64)
    k_d, k_f, rss = best["k_d"], best["k_f"], best["rss"]
    refine_steps = np.zeros(pixels, np.int32)
    if options.refine_iterations > 0:
        params, k_d, k_f, rss, refine_steps = refine(signal, s_in, s_out, t_io, diffuse_basis, params,
                                                      k_d, k_f, rss, options.refine_iterations)

    lobe, _, psi_h = lobe_and_gradient(s_in, s_out, params[:, 0], params[:, 1], params[:, 2], gradient=False)
    fiber_signal = (k_f.mean(-1)[:, None] * t_io * lobe).max(axis=-1)
    level = np.maximum(grey.mean(axis=-1), 1e-12)
    rms = np.sqrt(rss / (signal.shape[1] * 3))
    fit_case = np.where(fiber_signal < 0.05 * level, FIT_DIFFUSE,
                        np.where((psi_h.min(-1) < 0) & (psi_h.max(-1) > 0), FIT_TWO_LOBES, FIT_ONE_LOBE))
    return BandResult(k_d, k_f, params[:, 0], params[:, 1], params[:, 2], fit_case.astype(np.int32),
                      (rms / level).astype(np.float32), best["steps"], refine_steps)


def refine(signal, s_in, s_out, t_io, diffuse_basis, params, k_d, k_f, rss, iterations):
    """Batched Levenberg-Marquardt on the full model (SPEC section 2).

    The unknowns of one pixel are (azimuth, elevation, log beta) and the six
    colours; each step solves the 9 x 9 damped normal equations of all of
    them (so the strong coupling of k_f and beta is seen), then re-solves the
    colours exactly (non-negative least squares) at the new axis and width:
    variable projection. A step is kept only where it lowers the residual.
    """
    pixels = params.shape[0]
    damping = np.full(pixels, 1e-3)
    steps = np.zeros(pixels, np.int32)
    lo = np.array([-np.inf, -ELEVATION_LIMIT, math.log(BETA_RANGE[0])])
    hi = np.array([np.inf, ELEVATION_LIMIT, math.log(BETA_RANGE[1])])
    d = np.broadcast_to(diffuse_basis, signal.shape[:2]).astype(np.float32)
    dd = np.sum(d.astype(np.float64) ** 2, axis=-1)
    for _ in range(iterations):
        lobe, grad, _ = lobe_and_gradient(s_in, s_out, params[:, 0], params[:, 1], params[:, 2])
        f = (t_io * lobe).astype(np.float32)                               # (P, n)
        g = (t_io[..., None] * grad).astype(np.float32)                    # (P, n, 3) = T dh/dp
        residual = signal - k_d[:, None, :] * d[..., None] - k_f[:, None, :] * f[..., None]
        kf64 = k_f.astype(np.float64)
        gg = np.einsum("pni,pnj->pij", g, g, dtype=np.float64)
        gd = np.einsum("pni,pn->pi", g, d, dtype=np.float64)
        gf = np.einsum("pni,pn->pi", g, f, dtype=np.float64)
        df = np.einsum("pn,pn->p", d, f, dtype=np.float64)
        ff = np.einsum("pn,pn->p", f, f, dtype=np.float64)
        gr = np.einsum("pni,pnc->pic", g, residual, dtype=np.float64)      # (P, 3, 3 channels)
        dr = np.einsum("pn,pnc->pc", d, residual, dtype=np.float64)
        fr = np.einsum("pn,pnc->pc", f, residual, dtype=np.float64)
        # Normal equations J^T J x = J^T r with J = -dr/dx, x = (p[3], k_d[3], k_f[3]).
        jtj = np.zeros((pixels, 9, 9))
        jtr = np.zeros((pixels, 9))
        jtj[:, :3, :3] = gg * np.sum(kf64 ** 2, axis=-1)[:, None, None]
        jtr[:, :3] = np.einsum("pic,pc->pi", gr, kf64)
        for c in range(3):
            jtj[:, :3, 3 + c] = jtj[:, 3 + c, :3] = gd * kf64[:, c:c + 1]
            jtj[:, :3, 6 + c] = jtj[:, 6 + c, :3] = gf * kf64[:, c:c + 1]
            jtj[:, 3 + c, 3 + c] = dd
            jtj[:, 6 + c, 6 + c] = ff
            jtj[:, 3 + c, 6 + c] = jtj[:, 6 + c, 3 + c] = df
            jtr[:, 3 + c] = dr[:, c]
            jtr[:, 6 + c] = fr[:, c]
        diag = np.diagonal(jtj, axis1=1, axis2=2)
        scale = np.maximum(diag, 1e-12 * (1.0 + diag.max(axis=-1, keepdims=True)))
        system = jtj + (damping[:, None] * scale)[:, :, None] * np.eye(9)
        delta = np.linalg.solve(system, jtr[..., None])[:, :3, 0]
        delta[:, :2] = np.clip(delta[:, :2], -0.3, 0.3)
        delta[:, 2] = np.clip(delta[:, 2], -0.7, 0.7)
        trial = np.clip(params + delta, lo, hi)
        trial_lobe, _, _ = lobe_and_gradient(s_in, s_out, trial[:, 0], trial[:, 1], trial[:, 2], gradient=False)
        trial_kd, trial_kf, trial_rss = solve_colours(signal, diffuse_basis, (t_io * trial_lobe).astype(np.float32))
        better = trial_rss < rss
        params = np.where(better[:, None], trial, params)
        k_d = np.where(better[:, None], trial_kd, k_d)
        k_f = np.where(better[:, None], trial_kf, k_f)
        rss = np.where(better, trial_rss, rss)
        damping = np.clip(np.where(better, damping / 5, damping * 5), 1e-9, 1e9)
        steps += better
    return params, k_d, k_f, rss, steps


# --------------------------------------------------------------------------- the whole capture

def band_geometry(capture, row_begin, row_end, dtype=np.float32):
    """OrbitGeometry and the BRDF scale (P or 1, n, 3) dividing radiance values."""
    positions = capture.pixel_positions(row_begin, row_end).reshape(-1, 3)
    distant = all(not light.is_point for light in capture.lights)
    orthographic = capture.camera["type"] == "orthographic"
    view_at = positions[:1] if orthographic else positions
    wo = geometry.view_directions(capture.camera, view_at)
    light_at = positions[:1] if distant else positions
    wi, scale = zip(*(geometry.light_directions(light, light_at) for light in capture.lights))
    wi = np.stack(wi, axis=1)
    scale = np.stack(scale, axis=1)
    return OrbitGeometry(wi.astype(dtype), wo.astype(dtype)), scale.astype(dtype)


def _prepare_rings(capture):
    rings = []
    for indices, azimuths in ring_groups(capture):
        if len(indices) < 6:
            continue  # too few lights in this ring to fold; they still count in the fits
        matrix, mask, g0 = resample_ring(azimuths)
        rings.append((indices, matrix, mask, g0))
    if not rings:
        raise formats.FormatError(f"{capture.json_path}: no ring of at least 6 lights at one incidence angle to find the fiber axis")
    return rings


def fit_capture(capture_dir, maps_dir=None, options=None, progress=null_progress):
    """Fit a capture folder; write the maps folder atomically if ``maps_dir`` is given.

    Returns (WoodMaps, report dict). ``progress(done, total, label)`` is called
    once per row band and may raise progress.Cancelled.
    """
    options = options or FitOptions()
    timings = {"read_s": 0.0, "fit_s": 0.0}
    start = time.perf_counter()
    capture = capture_dir if isinstance(capture_dir, formats.Capture) else formats.load_capture(capture_dir)
    width, height, n = capture.width, capture.height, len(capture.lights)
    rings = _prepare_rings(capture)
    rows_per_band = max(1, min(height, options.chunk_pixels // width))
    out = {name: np.zeros((height, width, 3), np.float32) for name in ("diffuse", "fiber_color", "fiber_direction")}
    highlight_width = np.zeros((height, width), np.float32)
    fit_case = np.zeros((height, width), np.float32)
    fit_error = np.zeros((height, width), np.float32)
    irls_steps, refine_steps, fitted_pixels = [], [], 0
    readers = capture.open_images()
    mask_reader = capture.open_mask()
    try:
        for row_begin in range(0, height, rows_per_band):
            row_end = min(height, row_begin + rows_per_band)
            t0 = time.perf_counter()
            stack = np.empty((row_end - row_begin, width, n, 3), np.float32)
            for index, reader in enumerate(readers):
                stack[:, :, index, :] = reader.read_rows(row_begin, row_end)
            mask = mask_reader.read_rows(row_begin, row_end)[..., 0].reshape(-1) != 0 if mask_reader else None
            timings["read_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            signal = stack.reshape(-1, n, 3)
            geom, scale = band_geometry(capture, row_begin, row_end)
            if capture.values == "radiance":
                signal = signal / np.maximum(scale, 1e-30)
            if options.subtract_coat:
                coat = options.coat_weight * model.ggx_coat(geom.wi, geom.wo[:, None, :], capture.ior, options.coat_roughness)
                signal = signal - coat[..., None]
            band = _fit_masked(signal, geom, capture.ior, rings, options, mask)
            rows = slice(row_begin, row_end)
            shape = (row_end - row_begin, width)
            out["diffuse"][rows] = band.diffuse.reshape(shape + (3,))
            out["fiber_color"][rows] = band.fiber_color.reshape(shape + (3,))
            out["fiber_direction"][rows] = model.canonical_axis(model.fiber_axis(band.azimuth, band.elevation)).reshape(shape + (3,))
            highlight_width[rows] = np.exp(band.log_beta).reshape(shape)
            fit_case[rows] = band.fit_case.reshape(shape)
            fit_error[rows] = band.fit_error.reshape(shape)
            irls_steps.append(band.irls_steps)
            refine_steps.append(band.refine_steps)
            fitted_pixels += band.diffuse.shape[0]
            timings["fit_s"] += time.perf_counter() - t0
            progress(row_end, height, "fit")
    finally:
        for reader in readers:
            reader.close()
        if mask_reader:
            mask_reader.close()
    timings["total_s"] = time.perf_counter() - start
    irls_steps = np.concatenate(irls_steps)
    refine_steps = np.concatenate(refine_steps)
    report = {
        "capture": str(capture.folder), "width": width, "height": height, "lights": n,
        "rings": len(rings), "values": capture.values, "camera": capture.camera["type"],
        "method": "thesis" if options.refine_iterations == 0 else "thesis+lm",
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "pixels_per_second": round(width * height / max(timings["total_s"], 1e-9), 1),
        "irls_steps_mean": float(irls_steps.mean()),
        "refine_iterations": options.refine_iterations,
        "refine_accepted_steps_mean": float(refine_steps.mean()),
        "fit_cases": {name: float(np.mean(fit_case == code)) for code, name in FIT_CASE_NAMES.items()},
        "fit_error_percentiles": {f"p{p}": float(np.percentile(fit_error, p)) for p in (50, 90, 95, 99)},
    }
    maps = formats.WoodMaps(out["diffuse"], out["fiber_color"], out["fiber_direction"], highlight_width,
                            capture.pixel_pitch_m, capture.ior,
                            extra={"fit_case": fit_case, "fit_error": fit_error},
                            info={"fit_report": "report.json"})
    if maps_dir is not None:
        def write_report(folder):
            (folder / "report.json").write_text(json.dumps(report, indent=1) + "\n")
        formats.write_maps(maps, maps_dir, previews=True, extra_files={"report": write_report})
    return maps, report


def _fit_masked(signal, geom, ior, rings, options, mask):
    if mask is None or mask.all():
        return fit_band(signal, geom, ior, rings, options)
    pixels = signal.shape[0]
    result = BandResult(np.zeros((pixels, 3), np.float32), np.zeros((pixels, 3), np.float32),
                        np.zeros(pixels), np.zeros(pixels), np.full(pixels, math.log(0.2)),
                        np.full(pixels, FIT_DIFFUSE, np.int32), np.zeros(pixels, np.float32),
                        np.zeros(pixels, np.int32), np.zeros(pixels, np.int32))
    if mask.any():
        pick = lambda a: a[mask] if a.shape[0] == pixels else a  # noqa: E731
        sub = fit_band(signal[mask], OrbitGeometry(pick(geom.wi), pick(geom.wo)), ior, rings, options)
        for field in dataclasses.fields(BandResult):
            getattr(result, field.name)[mask] = getattr(sub, field.name)
    return result
