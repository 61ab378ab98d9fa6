"""Baselines the symmetry fitter is compared against (issue 7).

- SRM05: Marschner et al. 2005 as the thesis describes it (section 4.3): a dense
  hemisphere capture, the fiber axis from a plane fit of the highlight cone,
  one highlight width for the whole sample, colours by least squares.
- Black box: a general-purpose optimiser (scipy.optimize.least_squares,
  multi-start) on the full docs/spec.md section 2 model, per pixel: the accuracy ceiling
  of the orbit data, at a cost the thesis's method avoids.

Both take signals in BRDF units (docs/spec.md section 2, "values": "brdf") with the
clear coat still in them; shapes: ``P`` pixels, ``n`` lights.
"""
from __future__ import annotations

import math
import time

import numpy as np

from lab import evaluate
from fitter import fitting, formats, model
from fitter.pipeline import read_orbit  # noqa: F401 - lab callers use baselines.read_orbit
from fitter.sim.simulate import NOISE_SEED_OFFSET, Noise, add_noise

SRM05_LIGHTS = 1800            # thesis Fig. 4.11: 57 x 31 = 1767 light positions
SRM05_MAX_INCIDENCE_DEG = 80.0
SRM05_WIDTHS = np.geomspace(0.03, 0.4, 16)   # candidate sample-wide highlight widths


# --------------------------------------------------------------------------- data

def dense_hemisphere(count=SRM05_LIGHTS, max_incidence_deg=SRM05_MAX_INCIDENCE_DEG, seed=2005):
    """Distant light directions of a dense hemisphere capture (equal solid angle): (count, 3)."""
    return evaluate.hemisphere_directions(count, max_incidence_deg, seed)


def render_signals(maps, wi, wo=(0.0, 0.0, 1.0), noise=0.0, seed=0, chunk=2048,
                   coat_roughness=model.DEFAULT_COAT_ROUGHNESS, coat_weight=model.DEFAULT_COAT_WEIGHT):
    """BRDF samples of every pixel of ``maps`` under distant lights ``wi`` (n, 3), camera
    along ``wo``, with the simulator's relative (shot-like) noise: (H * W, n, 3) float32."""
    flat = {name: getattr(maps, name).reshape((-1,) + getattr(maps, name).shape[2:])
            for name in ("diffuse", "fiber_color", "fiber_direction", "highlight_width")}
    pixels = maps.width * maps.height
    wi = np.asarray(wi, np.float32)[None]
    wo = np.asarray(wo, np.float32)[None]
    out = np.empty((pixels, wi.shape[1], 3), np.float32)
    for start in range(0, pixels, chunk):
        part = slice(start, start + chunk)
        p = {name: a[part][:, None] for name, a in flat.items()}
        out[part] = model.wood_brdf(wi, wo[:, None], ior=maps.ior, coat_roughness=coat_roughness,
                                    coat_weight=coat_weight, **p)
    if noise:
        rng = np.random.default_rng(seed + NOISE_SEED_OFFSET)
        out = add_noise(out, Noise(relative=noise), 1.0, rng)
    return out


def subtract_coat(signal, wi, wo, ior, roughness=model.DEFAULT_COAT_ROUGHNESS, weight=model.DEFAULT_COAT_WEIGHT):
    """The signal without the clear coat's GGX reflection (not fitted, docs/spec.md section 2)."""
    coat = fitting.coat_reflection(wi, wo, ior, fitting.FitOptions(coat_roughness=roughness, coat_weight=weight))
    return signal - coat[..., None]


# --------------------------------------------------------------------------- SRM05

def srm05_axis(signal, wi, wo, ior, top_fraction=0.5):
    """Fiber axis from a plane fit of the highlight cone (Marschner et al. 2005).

    At the highlight psi_h = 0, i.e. (s(wi) + s(wo)) . u = 0: the refracted
    half-vectors of the bright samples lie in the plane through the origin whose
    normal is u. The plane is the weighted total-least-squares fit (the smallest
    eigenvector of sum w h h^T) over the samples brighter than ``top_fraction``
    of the pixel's highlight range, weighted by their brightness above it.

    signal: (P, n, 3) coat-free; wi: (P or 1, n, 3); wo: (P or 1, 3). Returns (P, 3), u_z >= 0.
    """
    grey = signal.mean(axis=-1)
    low = np.percentile(grey, 6.0, axis=-1, keepdims=True)   # diffuse floor, as the thesis
    high = grey.max(axis=-1, keepdims=True)
    weight = np.maximum(grey - (low + top_fraction * (high - low)), 0.0)
    half = model.refract_in(wi, ior) + model.refract_in(wo, ior)[:, None, :]
    half = half / np.linalg.norm(half, axis=-1, keepdims=True)
    half = np.broadcast_to(half, signal.shape)
    scatter = np.einsum("pn,pni,pnj->pij", weight, half, half, dtype=np.float64)
    _, vectors = np.linalg.eigh(scatter + 1e-12 * np.eye(3))
    return model.canonical_axis(vectors[..., 0])


def srm05_fit(signal, wi, wo, ior, highlight_width=None, widths=SRM05_WIDTHS, width_pixels=2048, seed=0):
    """The 2005 method on dense samples: plane-fit axis, one highlight width, LS colours.

    highlight_width: the sample-wide beta (the 2005 paper's user setting); None picks,
    from ``widths``, the one with the least total residual over up to ``width_pixels``
    pixels (the best fixed width a user could have chosen). signal: (P, n, 3).
    Returns dict of diffuse, fiber_color (P, 3), fiber_direction (P, 3), highlight_width (P,),
    and the width used.
    """
    signal = subtract_coat(signal, wi, wo, ior)
    axis = srm05_axis(signal, wi, wo, ior)
    s_in, s_out = model.refract_in(wi, ior), model.refract_in(wo, ior)
    t_io = (model.transmittance(wi, ior) * model.transmittance(wo, ior)[:, None]).astype(np.float32)
    diffuse_basis = t_io / np.float32(np.pi)
    azimuth = np.arctan2(axis[:, 1], axis[:, 0])
    elevation = np.arcsin(np.clip(axis[:, 2], -1, 1))

    def colours(beta, rows):
        per = lambda a: a[rows] if a.shape[0] > 1 else a  # noqa: E731
        lobe, _, _ = fitting.lobe_and_gradient(per(s_in), per(s_out), azimuth[rows], elevation[rows],
                                           np.full(len(rows), math.log(beta)), gradient=False)
        return fitting.solve_colours(signal[rows], per(diffuse_basis), per(t_io) * lobe)

    if highlight_width is None:
        rng = np.random.default_rng(seed)
        rows = np.sort(rng.choice(signal.shape[0], min(width_pixels, signal.shape[0]), replace=False))
        totals = [float(np.sum(colours(beta, rows)[2])) for beta in widths]
        highlight_width = float(widths[int(np.argmin(totals))])
    k_d, k_f, _ = colours(highlight_width, np.arange(signal.shape[0]))
    return {"diffuse": k_d, "fiber_color": k_f, "fiber_direction": axis.astype(np.float32),
            "highlight_width": np.full(signal.shape[0], highlight_width, np.float32),
            "width": highlight_width}


# --------------------------------------------------------------------------- black box

def _pixel_model(params, wi, wo, ior):
    """Coat-free docs/spec.md section 2 model of one pixel: params (9,) = azimuth, elevation,
    log beta, k_d (3), k_f (3); wi (n, 3), wo (3,) -> (n, 3)."""
    u = model.fiber_axis(params[0], params[1])
    return model.wood_brdf(wi, wo[None], params[3:6][None], params[6:9][None], u[None],
                           np.exp(params[2]), ior, coat_weight=0.0)


def blackbox_fit(signal, wi, wo, ior, starts=None, max_nfev=400):
    """Per-pixel scipy.optimize.least_squares (trust region, bounded) on all nine unknowns,
    from several starts, keeping the least residual.

    A Python loop over pixels: this is what a general-purpose optimiser costs, the
    thesis's point. signal: (P, n, 3); wi: (P or 1, n, 3); wo: (P or 1, 3).
    Returns the dict of :func:`srm05_fit` (without "width") plus "nfev" (P,) and "seconds".
    """
    from scipy.optimize import least_squares

    starts = starts if starts is not None else [(az, el) for az in np.radians([0, 45, 90, 135])
                                                for el in np.radians([0.0, 20.0])]
    signal = subtract_coat(signal, wi, wo, ior).astype(np.float64)
    wi, wo = np.asarray(wi, np.float64), np.asarray(wo, np.float64)
    pixels = signal.shape[0]
    lo = np.array([-2 * np.pi, -fitting.ELEVATION_LIMIT, math.log(fitting.BETA_RANGE[0])] + [0.0] * 6)
    hi = np.array([2 * np.pi, fitting.ELEVATION_LIMIT, math.log(fitting.BETA_RANGE[1])] + [2.0] * 3 + [20.0] * 3)
    out = {"diffuse": np.zeros((pixels, 3), np.float32), "fiber_color": np.zeros((pixels, 3), np.float32),
           "fiber_direction": np.zeros((pixels, 3), np.float32), "highlight_width": np.zeros(pixels, np.float32),
           "nfev": np.zeros(pixels, np.int32)}
    start_time = time.perf_counter()
    # A loop over pixels on purpose: this is the general-purpose per-pixel optimiser
    # of issue 7 (the accuracy ceiling to compare against), run on a subsample.
    for p in range(pixels):
        w_i, w_o = wi[p if wi.shape[0] > 1 else 0], wo[p if wo.shape[0] > 1 else 0]
        y = signal[p]
        diffuse0 = np.clip(np.percentile(y, 6.0, axis=0) * np.pi / 0.9, 0.0, 1.0)
        fiber0 = np.clip(0.25 * (y.max(axis=0) - y.min(axis=0)), 1e-4, 10.0)  # peak ~ k_f / (beta sqrt(2 pi))
        best, nfev = None, 0
        for azimuth, elevation in starts:
            x0 = np.concatenate([[azimuth, elevation, math.log(0.1)], diffuse0, fiber0])
            result = least_squares(lambda x: (_pixel_model(x, w_i, w_o, ior) - y).ravel(), np.clip(x0, lo, hi),
                                   bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev)
            nfev += result.nfev
            if best is None or result.cost < best.cost:
                best = result
        x = best.x
        out["fiber_direction"][p] = model.canonical_axis(model.fiber_axis(x[0], x[1]))
        out["highlight_width"][p] = math.exp(x[2])
        out["diffuse"][p], out["fiber_color"][p] = x[3:6], x[6:9]
        out["nfev"][p] = nfev
    out["seconds"] = time.perf_counter() - start_time
    return out


def as_maps(result, height, width, pixel_pitch_m=1e-5, ior=model.DEFAULT_IOR):
    """A baseline's per-pixel dict as formats.WoodMaps of (height, width)."""
    shape = (height, width)
    return formats.WoodMaps(result["diffuse"].reshape(shape + (3,)), result["fiber_color"].reshape(shape + (3,)),
                            result["fiber_direction"].reshape(shape + (3,)),
                            result["highlight_width"].reshape(shape), pixel_pitch_m, ior)


# --------------------------------------------------------------------------- photometric stereo (issue 17)

def trimmed_lambertian(signal, wi, dark=0.2, bright=0.05):
    """Trimmed Lambertian photometric stereo (Woodham 1980, with each pixel's darkest ``dark`` and
    brightest ``bright`` share of samples dropped): a normal and an RGB albedo per pixel.

    signal: (P, n, 3) radiance over the flat cosine (a radiance capture's BRDF-like values: the
    Lambertian part is albedo / pi * max(n . wi, 0) / wi_z); wi: (P or 1, n, 3). Returns
    (normal (P, 3), albedo (P, 3))."""
    grey = signal.mean(-1) * wi[..., 2]
    normal, _ = fitting.lambertian_normals(grey, wi, dark=dark, bright=bright)
    # The albedo per channel by least squares over the same samples, at the normal.
    pixels = grey.shape[0]
    keep = fitting.normals.trimmed(grey, dark, bright)
    shade = np.maximum(np.einsum("pnj,pj->pn", np.broadcast_to(wi, (pixels,) + wi.shape[1:]), normal), 0.0) / np.pi
    x = np.where(keep, shade, 0.0)
    y = signal * wi[..., 2:3]
    albedo = np.einsum("pn,pnc->pc", x, y) / np.maximum(np.sum(x * x, -1), 1e-30)[:, None]
    return normal, np.maximum(albedo, 0.0)


def lambertian_predict(normal, albedo, wi):
    """The trimmed Lambertian model's radiance over the flat cosine (P, n, 3) under wi (P or 1, n, 3)."""
    pixels = normal.shape[0]
    shade = np.maximum(np.einsum("pnj,pj->pn", np.broadcast_to(wi, (pixels,) + wi.shape[1:]), normal), 0.0)
    return albedo[:, None, :] / np.pi * (shade / np.maximum(wi[..., 2], 1e-6))[..., None]
