"""A normal per pixel (issue 17, item 1): the model of docs/spec.md section 2 in each pixel's shading
frame, photometric stereo for a start, and a Gauss-Newton refinement of the normal jointly with the
fitted lobe and colours.

Frame (as the simulator's relief, fitter/sim/relief.py, and the maps' ``normal`` of docs/spec.md
section 4): ``n`` the normal, ``T`` the sample's +x projected into the tangent plane, ``B = n x T``.
Light and view directions are taken into that frame; the fiber axis is fitted in it (the fiber
frame follows the normal). A radiance capture divides by the flat cosine wi_z, so its samples hold
f_r max(n . wi, 0) / wi_z: the factor enters the transmittances ``t_io`` (and so both bases). A
``brdf`` capture holds f_r itself: there the normal enters only through the frame.

Everything takes per-pixel normals (P, 3) and per-sample arrays (P, n), so compiled kernels can
follow it.
"""

from __future__ import annotations

import math

import numpy as np

from .. import model
from .colours import solve_colours
from .lobe import lobe_and_gradient
from .orbit import OrbitGeometry

FLAT = np.array([0.0, 0.0, 1.0])


def light_directions(geom, ior):
    """wi (P or 1, n, 3) of ``geom``: its own, or from the cached refracted directions
    (s_xy = wi_xy / ior, docs/spec.md section 2)."""
    if geom.wi is not None:
        return geom.wi
    s_in = geom.cache["s_in"]
    wx, wy = s_in[..., 0] * ior, s_in[..., 1] * ior
    wz = np.sqrt(np.maximum(1.0 - wx * wx - wy * wy, 0.0))
    return np.stack([wx, wy, wz], -1).astype(np.float32)


def shading_frames(normal):
    """(T, B) (P, 3) of unit normals (P, 3): T = +x projected into the tangent plane, B = n x T."""
    nx = normal[..., 0]
    inv = 1.0 / np.sqrt(np.maximum(1.0 - nx * nx, 1e-12))
    t = np.stack([(1.0 - nx * nx) * inv, -nx * normal[..., 1] * inv, -nx * normal[..., 2] * inv], -1)
    return t, np.cross(normal, t)


def decode(rgb):
    """Unit normals (..., 3) of a normal map's RGB (..., 3) ((n + 1) / 2, docs/spec.md section 4)."""
    n = 2.0 * np.asarray(rgb, np.float64) - 1.0
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def to_sample_frame(u, normal):
    """Vectors (..., 3) given in the shading frames of ``normal`` (..., 3), in the sample frame."""
    shape = np.broadcast_shapes(np.shape(u), np.shape(normal))
    n = np.broadcast_to(normal, shape).reshape(-1, 3)
    t, b = shading_frames(n)
    uu = np.broadcast_to(u, shape).reshape(-1, 3)
    return (uu[:, :1] * t + uu[:, 1:2] * b + uu[:, 2:3] * n).reshape(shape)


def to_shading_frame(w, normal):
    """Sample-frame vectors (..., 3) in the shading frames of ``normal`` (..., 3)."""
    shape = np.broadcast_shapes(np.shape(w), np.shape(normal))
    n = np.broadcast_to(normal, shape).reshape(-1, 3)
    t, b = shading_frames(n)
    ww = np.broadcast_to(w, shape).reshape(-1, 3)
    return np.stack([np.sum(ww * t, -1), np.sum(ww * b, -1), np.sum(ww * n, -1)], -1).reshape(shape)


def local_geometry(wi, wo, normal, ior, cosine_ratio):
    """OrbitGeometry (per pixel) of flat-frame directions wi (P or 1, n, 3), wo (P or 1, 3) seen in
    the shading frames of ``normal`` (P, 3): refracted directions and transmittances cached, the
    transmittances times max(n . wi, 0) / wi_z where ``cosine_ratio`` (radiance captures)."""
    normal = normal.astype(np.float32)
    t, b = shading_frames(normal)
    pixels, count = normal.shape[0], wi.shape[1]
    wi_l = model.component_planes((pixels, count), np.float32)
    for k, axis in enumerate((t, b, normal)):              # component planes: no (P, n, 3) einsum
        out = wi_l[..., k]
        np.multiply(wi[..., 0], axis[:, 0:1], out=out)
        out += wi[..., 1] * axis[:, 1:2]
        out += wi[..., 2] * axis[:, 2:3]
    wo_b = np.broadcast_to(wo, normal.shape)
    wo_l = np.stack([np.sum(wo_b * axis, -1) for axis in (t, b, normal)], -1)
    s_in = model.refract_in(wi_l, ior)
    s_out = model.refract_in(wo_l, ior)
    t_io = model.transmittance(wi_l, ior) * model.transmittance(wo_l, ior)[:, None]
    if cosine_ratio:
        t_io *= np.maximum(wi_l[..., 2], 0.0) / np.maximum(wi[..., 2], 1e-6)
    else:
        t_io *= wi_l[..., 2] > 0
    return OrbitGeometry(None, wo_l.astype(np.float32), {"s_in": s_in, "s_out": s_out.astype(np.float32),
                                                          "t_io": t_io.astype(np.float32)})


def trimmed(values, dark=0.2, bright=0.05):
    """(P, n) bool: each row's samples but its darkest ``dark`` and brightest ``bright`` share."""
    pixels, n = values.shape
    order = np.argsort(values, axis=-1)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(n)[None].repeat(pixels, 0), axis=-1)
    return (rank >= int(dark * n)) & (rank < n - int(bright * n))


def lambertian_normals(grey, wi, weights=None, dark=0.2, bright=0.05):
    """Trimmed Lambertian photometric stereo: (normals (P, 3), albedo-like scale (P,)) from the
    radiance-like grey (P, n) = signal * wi_z under flat-frame directions wi (P or 1, n, 3). Each
    pixel's darkest ``dark`` and brightest ``bright`` share of samples are dropped (shadows,
    highlights), and ``weights`` (P, n) if given multiply the rest."""
    pixels = grey.shape[0]
    keep = trimmed(grey, dark, bright).astype(np.float64)
    if weights is not None:
        keep = keep * weights
    light = np.broadcast_to(wi, (pixels,) + wi.shape[1:]).astype(np.float64)
    ata = np.einsum("pn,pni,pnj->pij", keep, light, light) + 1e-9 * np.eye(3)
    atb = np.einsum("pn,pni,pn->pi", keep, light, grey.astype(np.float64))
    g = np.linalg.solve(ata, atb[..., None])[..., 0]
    scale = np.linalg.norm(g, axis=-1)
    normal = g / np.maximum(scale, 1e-30)[:, None]
    normal = np.where((normal[:, 2:3] > 0.05) & (scale[:, None] > 0), normal, FLAT)
    return normal, scale


def significant_lambert(lambert, wi, normal, penalty=1.0, dark=0.2, bright=0.05):
    """Photometric-stereo normals (P, 3) kept where they beat the flat normal on the trimmed
    Lambertian samples (BIC, 2 extra unknowns), else flat."""
    pixels = lambert.shape[0]
    keep = trimmed(lambert, dark, bright)
    light = np.broadcast_to(wi, (pixels,) + wi.shape[1:])
    y = np.where(keep, lambert, 0.0).astype(np.float64)

    def rss(nrm):
        x = np.where(keep, np.einsum("pnj,pj->pn", light, nrm), 0.0)
        scale = np.sum(x * y, -1) / np.maximum(np.sum(x * x, -1), 1e-30)
        return np.sum((y - scale[:, None] * x) ** 2, -1)
    flat = np.broadcast_to(FLAT, normal.shape)
    return significant_normals(normal, rss(normal), rss(flat), int(keep[0].sum()), penalty)


def tilt(normal, da, db):
    """normal (P, 3) tilted by (da, db) (P,) radians about its frame's B and -T axes, renormalised."""
    t, b = shading_frames(normal)
    out = normal + da[:, None] * t + db[:, None] * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def params_in(params, from_normal, to_normal):
    """Lobe parameters (P, 3) = (azimuth, elevation, log width) fitted in the shading frames of
    ``from_normal`` (P, 3), as the same fiber axis (in the sample frame) in those of ``to_normal``."""
    u = to_sample_frame(model.fiber_axis(params[:, 0], params[:, 1]), from_normal)
    u = to_shading_frame(u, to_normal)
    u = np.where(u[:, 2:3] < 0, -u, u)
    out = np.array(params, np.float64, copy=True)
    out[:, 0] = np.arctan2(u[:, 1], u[:, 0])
    out[:, 1] = np.arcsin(np.clip(u[:, 2], -1.0, 1.0))
    return out


def _rss(signal, weights, wi, wo, normal, params, ior, cosine_ratio, frame=None, diffuse_only=False):
    """Colours and residual (k_d, k_f, rss) of the lobe ``params`` (P, 3) at ``normal``, weighted;
    ``params`` in the shading frames of ``frame`` (P, 3) if given (the axis held in the sample frame)."""
    params = params if frame is None else params_in(params, frame, normal)
    geom = local_geometry(wi, wo, normal, ior, cosine_ratio)
    s_in, s_out = geom.refracted(ior)
    t_io = geom.transmittance(ior)
    lobe, _, _ = lobe_and_gradient(s_in, s_out, params[:, 0], params[:, 1], params[:, 2], gradient=False)
    if diffuse_only:
        lobe *= 0.0
    root = np.sqrt(weights).astype(np.float32)
    y = signal * root[..., None]
    t_w = t_io * root
    return solve_colours(y, t_w * np.float32(1.0 / np.pi), t_w * lobe)


def refine_normals(signal, weights, wi, wo, normal, params, ior, cosine_ratio, iterations=4, step=2e-3, frame=None,
                   diffuse_only=False):
    """Gauss-Newton with damping on each pixel's normal (two tilt angles) from ``normal`` (P, 3),
    the lobe ``params`` (P, 3, fitted in the shading frames of ``frame``, default ``normal``) held
    as one fiber axis in the sample frame, and the colours solved at every trial (variable
    projection). ``diffuse_only``: the model without its lobe (k_f = 0). Returns (normal (P, 3),
    rss (P,) weighted, rss at the start (P,)); with ``diffuse_only`` also k_d (P, 3)."""
    pixels = normal.shape[0]
    frame = normal if frame is None else frame
    normal = normal.copy()
    k_d, k_f, rss = _rss(signal, weights, wi, wo, normal, params, ior, cosine_ratio, frame, diffuse_only)
    start = rss.copy()
    lam = np.full(pixels, 1e-2)
    zeros = np.zeros(pixels)
    root = np.sqrt(weights)
    grey = signal.mean(-1)
    for _ in range(iterations):
        def prediction(n_):
            # The grey model (the normal is one for all channels): (P, n).
            geom = local_geometry(wi, wo, n_, ior, cosine_ratio)
            s_in, s_out = geom.refracted(ior)
            t_io = geom.transmittance(ior)
            p = params_in(params, frame, n_)
            lobe = lobe_and_gradient(s_in, s_out, p[:, 0], p[:, 1], p[:, 2], gradient=False)[0] * (not diffuse_only)
            return (k_d.mean(-1)[:, None] * (t_io / np.pi) + k_f.mean(-1)[:, None] * (t_io * lobe)) * root
        base = prediction(normal)
        ja = (prediction(tilt(normal, np.full(pixels, step), zeros)) - base) / step
        jb = (prediction(tilt(normal, zeros, np.full(pixels, step))) - base) / step
        r = grey * root - base
        jtj = np.stack([np.stack([np.sum(ja * ja, -1), np.sum(ja * jb, -1)], -1),
                        np.stack([np.sum(ja * jb, -1), np.sum(jb * jb, -1)], -1)], -2)
        jtr = np.stack([np.sum(ja * r, -1), np.sum(jb * r, -1)], -1)
        damped = jtj + lam[:, None, None] * np.einsum("pii->pi", jtj)[:, :, None] * np.eye(2) + 1e-30 * np.eye(2)
        delta = np.linalg.solve(damped, jtr[..., None])[..., 0]
        delta = np.clip(np.where(np.isfinite(delta), delta, 0.0), -0.2, 0.2)
        trial = tilt(normal, delta[:, 0], delta[:, 1])
        trial = np.where(trial[:, 2:3] > 0.05, trial, normal)
        t_kd, t_kf, t_rss = _rss(signal, weights, wi, wo, trial, params, ior, cosine_ratio, frame, diffuse_only)
        better = t_rss < rss
        normal = np.where(better[:, None], trial, normal)
        k_d = np.where(better[:, None], t_kd, k_d)
        k_f = np.where(better[:, None], t_kf, k_f)
        rss = np.where(better, t_rss, rss)
        lam = np.clip(np.where(better, lam / 5, lam * 5), 1e-6, 1e6)
    if diffuse_only:
        return normal, rss, start, k_d
    return normal, rss, start


def significant_normals(normal, rss_normal, rss_flat, samples, penalty=1.0):
    """The BIC between the flat and the fitted normal (2 extra unknowns): normals (P, 3), flat
    where the tilt does not pay for itself (docs/spec.md section 4, as for the lobe)."""
    gain = samples * np.log((rss_flat + 1e-30) / (rss_normal + 1e-30)) - penalty * 2 * math.log(samples)
    return np.where((gain > 0)[:, None], normal, FLAT)
