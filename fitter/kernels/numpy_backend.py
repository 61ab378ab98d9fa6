"""The reference kernels (fitter.kernels): the NumPy array code of :mod:`fitter.fitting` composed into
the kernel interface. Without weights and normals every result is the fitter's own, bit for bit.
"""
from __future__ import annotations

import numpy as np

from .. import model
from ..fitting.colours import _dot_rows, _project, diffuse_moments, grey_signal, signal_energy
from ..fitting.lobe import lobe_and_gradient


def _weighted(basis, weights):
    return basis if weights is None else basis * weights


def _sums(fiber, signal, t_io, weights):
    """(ff, df, fy) of a fiber basis f = T lobe, with d = T / pi and per-sample weights."""
    pixels = signal.shape[0]
    fw = _weighted(fiber, weights)
    diffuse = t_io * np.float32(1.0 / np.pi)
    return _dot_rows(fw, fiber, pixels), _dot_rows(diffuse, fw, pixels), _project(fw, signal)


def tangent_frame(normal):
    """(t, b, n) unit vectors (P, 3) each of the frame that ``normal`` (P, 3) is z of: t is x
    projected into the tangent plane, b = n x t; +z gives the sample frame itself."""
    n = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    t = np.zeros_like(n)
    t[:, 0] = 1.0
    t -= n * n[:, :1]
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    return t, np.cross(n, t), n


def to_frame(w, frame):
    """Directions w (P or 1, ..., 3) in the frame (t, b, n) of :func:`tangent_frame`."""
    t, b, n = frame
    shape = (-1,) + (1,) * (w.ndim - 2) + (3,)
    out = model.component_planes(w.shape[:-1], w.dtype)
    for k, axis in enumerate((t, b, n)):
        out[..., k] = np.sum(w * axis.reshape(shape).astype(w.dtype), axis=-1)
    return out


class NumpyBackend:
    name = "numpy"
    description = "numpy"

    def lobe(self, s_in, s_out, azimuth, elevation, log_beta):
        lobe, _, psi_h = lobe_and_gradient(s_in, s_out, azimuth, elevation, log_beta, gradient=False)
        return lobe, psi_h

    def colour_sums(self, s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None):
        lobe, _, _ = lobe_and_gradient(s_in, s_out, azimuth, elevation, log_beta, gradient=False)
        return _sums(t_io * lobe, signal, t_io, weights)

    def width_sums(self, s_in, s_out, t_io, signal, azimuth, elevation, betas, weights=None):
        """[(ff, df, fy)] for each width of ``betas`` at one axis: one lobe evaluation, at beta = 1
        it is exp(-psi_h^2 / 2) / (sqrt(2 pi) cos^2(psi_d / 2)), and every width follows from
        psi_h and that denominator."""
        pixels = signal.shape[0]
        unit, _, psi_h = lobe_and_gradient(s_in, s_out, azimuth, elevation, np.zeros(pixels), gradient=False)
        half_sq = psi_h * psi_h
        half_sq *= 0.5
        unit *= np.exp(half_sq)
        out = []
        for beta in betas:
            lobe = np.exp(half_sq * np.float32(-1.0 / (beta * beta)))
            lobe *= unit
            lobe *= np.float32(1.0 / beta)
            out.append(_sums(t_io * lobe, signal, t_io, weights))
        return out

    def lm_system(self, s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None):
        """The Levenberg-Marquardt normal equations' sums: the basis is T dlobe/dp for the three
        parameters, the diffuse basis d = T / pi and the lobe f = T lobe, one contiguous (P, n)
        plane each; gram (P, 5, 5) = sum w b_i b_j, moments (P, 5, 3) = sum w b_i y_c."""
        count = signal.shape[0]
        current, grad, _ = lobe_and_gradient(s_in, s_out, azimuth, elevation, log_beta)
        f = t_io * current
        basis = [grad[..., k] for k in range(3)] + [t_io * np.float32(1.0 / np.pi), f]
        for k in range(3):
            basis[k] *= t_io
        weighted = [_weighted(b, weights) for b in basis]
        gram = np.empty((count, 5, 5))
        for i in range(5):
            for j in range(i, 5):
                gram[:, i, j] = gram[:, j, i] = _dot_rows(weighted[i], basis[j], count)
        moments = np.stack([np.stack([_dot_rows(b, signal[..., c], count) for c in range(3)], -1)
                            for b in weighted], 1)
        return gram, moments

    def signal_stats(self, signal, t_io, weights=None):
        diffuse = t_io * np.float32(1.0 / np.pi)
        grey = grey_signal(signal)
        if weights is None:
            dd, dy = diffuse_moments(signal, diffuse)
            return grey, signal_energy(signal), dd, dy
        pixels = signal.shape[0]
        energy = np.stack([_dot_rows(signal[..., c] * weights, signal[..., c], pixels) for c in range(3)], -1)
        dw = diffuse * weights
        return grey, energy, np.broadcast_to(_dot_rows(dw, diffuse, pixels), (pixels,)), _project(dw, signal)

    def irls_sums(self, x, weight, log_y, powers=None):
        """s = (sum w, sum w x, sum w x^2, sum w x^3, sum w x^4), t = (sum w l, sum w l x, sum w l x^2)
        with l = log y, over the samples (P, k) of each pixel; float64 (5, P) and (3, P). ``powers``:
        [x, x^2, x^3, x^4] if the caller keeps them (the IRLS does, across its steps)."""
        wl = weight * log_y
        if powers is None:
            x2 = x * x
            powers = [x, x2, x2 * x, x2 * x2]
        x2 = powers[1]
        s = [np.sum(weight, axis=-1)] + [np.einsum("pk,pk->p", weight, v) for v in powers]
        t = [np.sum(wl, axis=-1), np.einsum("pk,pk->p", wl, x), np.einsum("pk,pk->p", wl, x2)]
        return [v.astype(np.float64) for v in s], [v.astype(np.float64) for v in t]

    def point_geometry(self, lights, positions, camera, ior, coat_roughness, coat_weight, normal=None,
                       intensity=None):
        """Exact per-pixel geometry of point LEDs at ``lights`` (n, 3) for pixel ``positions`` (P, 3)
        in z = 0: refracted s_in (P, n, 3) and s_out (P, 3), T(wi) T(wo) (P, n), the coat's GGX term
        times its weight (P, n) and, given the LEDs' ``intensity`` (n, 3), the radiance scale
        I cos / d^2 (P, n, 3) (else None); all float32. ``normal`` (P, 3): directions are taken into
        each pixel's tangent frame (:func:`tangent_frame`) first, and cos is to the normal."""
        positions = np.asarray(positions, np.float32)
        wi = np.asarray(lights, np.float32)[None] - positions[:, None, :]
        dist2 = np.sum(wi * wi, axis=-1)
        wi /= np.sqrt(dist2)[..., None]
        if camera.get("type") == "pinhole":
            wo = np.asarray(camera["position_m"], np.float32) - positions
            wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
        else:
            wo = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (len(positions), 1))
        if normal is not None:
            frame = tangent_frame(np.asarray(normal, np.float64))
            wi, wo = to_frame(wi, frame), to_frame(wo, frame)
        t_io = model.transmittance(wi, ior)
        t_io *= model.transmittance(wo, ior)[:, None]
        coat = (coat_weight * model.ggx_coat(wi, wo[:, None, :], ior, coat_roughness)).astype(np.float32)
        scale = None
        if intensity is not None:
            scale = (np.asarray(intensity, np.float32)[None] * (wi[..., 2] / dist2)[..., None]).astype(np.float32)
        return model.refract_in(wi, ior), model.refract_in(wo, ior), t_io.astype(np.float32), coat, scale
