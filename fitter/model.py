"""The finished-wood BRDF of docs/spec.md section 2 (Marschner et al. 2005), as array code.

Every function takes directions as arrays of shape ``(..., 3)`` in the sample
frame (docs/spec.md section 1: ``z`` is the normal, directions point away from the
surface) and broadcasts over the leading axes. float32 stays float32 and
float64 stays float64.
"""
from __future__ import annotations

import numpy as np

DEFAULT_IOR = 1.55
DEFAULT_COAT_ROUGHNESS = 0.05
DEFAULT_COAT_WEIGHT = 1.0
SQRT_2PI = float(np.sqrt(2.0 * np.pi))


def _dot(a, b):
    # Component by component: the same sums, in the same order, as np.sum(a * b, axis=-1), 4x faster.
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def fresnel_dielectric(cos_theta, ior=DEFAULT_IOR):
    """Unpolarized Fresnel reflectance from air into index ``ior``.

    cos_theta: (...,) cosine of the incidence angle, clipped to [0, 1].
    """
    c = np.asarray(cos_theta)
    scalar = c.ndim == 0
    # In place: this runs on every (pixel, light) of a fit.
    c = np.maximum(np.atleast_1d(c), 0.0)
    np.minimum(c, 1.0, out=c)
    cos_t = c * c
    cos_t -= 1.0
    cos_t *= 1.0 / (ior * ior)
    cos_t += 1.0                                   # 1 - sin^2(theta_t)
    np.sqrt(np.maximum(cos_t, 0.0, out=cos_t), out=cos_t)
    b = ior * cos_t
    a = c - b
    b += c
    a /= b                                         # r_s
    a *= a
    b = ior * c
    r_p = b - cos_t
    b += cos_t
    r_p /= b
    r_p *= r_p
    a += r_p
    a *= 0.5
    return a[0] if scalar else a


def transmittance(w, ior=DEFAULT_IOR):
    """T(w) = 1 - F(w_z) (docs/spec.md section 2). w: (..., 3) -> (...,)."""
    t = fresnel_dielectric(w[..., 2], ior)
    return np.subtract(1.0, t, out=t) if isinstance(t, np.ndarray) else 1.0 - t


def refract_in(w, ior=DEFAULT_IOR):
    """s(w): the direction inside the finish of the ray leaving toward w (Snell).

    w: (..., 3) unit, w_z > 0 -> (..., 3) unit.
    """
    out = component_planes(w.shape[:-1], np.result_type(w, np.float32))
    sx, sy, sz = out[..., 0], out[..., 1], out[..., 2]
    np.multiply(w[..., 0], 1.0 / ior, out=sx)
    np.multiply(w[..., 1], 1.0 / ior, out=sy)
    np.multiply(sx, sx, out=sz)
    sz += sy * sy
    np.subtract(1.0, sz, out=sz)
    np.sqrt(np.maximum(sz, 0.0, out=sz), out=sz)
    return out


def component_planes(shape, dtype):
    """An empty (*shape, 3) array of vectors stored as three planes, so that each
    component ``v[..., k]`` is contiguous (fast per-component array code)."""
    return np.moveaxis(np.empty((3,) + tuple(shape), dtype), 0, -1)


def gaussian(beta, x):
    """g(beta, x) = exp(-x^2 / (2 beta^2)) / (beta sqrt(2 pi)) (docs/spec.md section 2)."""
    return np.exp(-0.5 * (x / beta) ** 2) / (beta * SQRT_2PI)


def fiber_angles(wi, wo, fiber_direction, ior=DEFAULT_IOR):
    """(psi_h, psi_d) of docs/spec.md section 2. All inputs (..., 3) -> two (...,) arrays."""
    psi_i = np.arcsin(np.clip(_dot(refract_in(wi, ior), fiber_direction), -1.0, 1.0))
    psi_o = np.arcsin(np.clip(_dot(refract_in(wo, ior), fiber_direction), -1.0, 1.0))
    return psi_o + psi_i, psi_o - psi_i


def fiber_lobe(wi, wo, fiber_direction, highlight_width, ior=DEFAULT_IOR):
    """f_f / k_f = g(beta, psi_h) / cos^2(psi_d / 2), without colour or Fresnel.

    wi, wo, fiber_direction: (..., 3); highlight_width: (...,) -> (...,).
    """
    psi_h, psi_d = fiber_angles(wi, wo, fiber_direction, ior)
    return gaussian(highlight_width, psi_h) / np.cos(0.5 * psi_d) ** 2


def ggx_coat(wi, wo, ior=DEFAULT_IOR, roughness=DEFAULT_COAT_ROUGHNESS):
    """f_s / k_s: isotropic GGX reflection, Smith masking, Fresnel at ``ior``.

    wi, wo: (..., 3) -> (...,). Zero where either direction is below the surface.
    """
    cos_i = wi[..., 2]
    cos_o = wo[..., 2]
    half = wi + wo
    half = half / np.maximum(np.sqrt(_dot(half, half))[..., None], 1e-12)
    cos_h = half[..., 2]
    a2 = roughness * roughness
    denom = cos_h * cos_h * (a2 - 1.0) + 1.0
    distribution = a2 / (np.pi * denom * denom)

    def smith_g1(c):
        c = np.clip(c, 1e-8, 1.0)
        tan2 = (1.0 - c * c) / (c * c)
        return 2.0 / (1.0 + np.sqrt(1.0 + a2 * tan2))

    fresnel = fresnel_dielectric(_dot(wi, half), ior)
    value = fresnel * distribution * smith_g1(cos_i) * smith_g1(cos_o)
    value = value / np.maximum(4.0 * cos_i * cos_o, 1e-12)
    return np.where((cos_i > 0) & (cos_o > 0), value, 0.0).astype(value.dtype, copy=False)


def wood_brdf(wi, wo, diffuse, fiber_color, fiber_direction, highlight_width,
              ior=DEFAULT_IOR, coat_roughness=DEFAULT_COAT_ROUGHNESS,
              coat_weight=DEFAULT_COAT_WEIGHT):
    """f_r(wi, wo) of docs/spec.md section 2, RGB.

    wi, wo, fiber_direction: (..., 3); diffuse, fiber_color: (..., 3);
    highlight_width: (...,); coat_weight: scalar or (..., 3). Returns (..., 3),
    zero where wi or wo is below the surface.
    """
    dtype = np.result_type(wi, wo, diffuse, fiber_color, fiber_direction, highlight_width)
    above = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    t_io = transmittance(wi, ior) * transmittance(wo, ior)
    lobe = fiber_lobe(wi, wo, fiber_direction, highlight_width, ior)
    body = t_io[..., None] * (diffuse / np.pi + fiber_color * lobe[..., None])
    coat = np.asarray(coat_weight) * ggx_coat(wi, wo, ior, coat_roughness)[..., None]
    return np.where(above[..., None], body + coat, 0.0).astype(dtype, copy=False)


def fiber_axis(azimuth, elevation):
    """Unit fiber axis from azimuth (from +x toward +y) and elevation (out of the plane).

    azimuth, elevation: (...,) radians -> (..., 3).
    """
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)], axis=-1)


def canonical_axis(fiber_direction):
    """The sign of docs/spec.md section 4: u and -u are one axis; store u_z >= 0.

    For u_z == 0 exactly the sign is fixed by u_y >= 0 (then u_x >= 0) so that
    maps are deterministic.
    """
    u = np.asarray(fiber_direction)
    key = np.where(u[..., 2] != 0, u[..., 2], np.where(u[..., 1] != 0, u[..., 1], u[..., 0]))
    return np.where((key < 0)[..., None], -u, u)
