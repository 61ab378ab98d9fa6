"""Score fitted maps against the truth: parameter errors and re-render error under
light directions the fit never saw (the thesis's Fig. 4.17 measure)."""
from __future__ import annotations

import numpy as np

from fitter import model
from fitter.fitting import normals as _normals


def surface_normals(maps):
    """Unit normals (H, W, 3) of a maps folder's ``normal`` map ((n + 1) / 2), or None (flat)."""
    rgb = maps.extra.get("normal") if getattr(maps, "extra", None) else None
    if rgb is None or np.all(np.asarray(rgb) == np.float32([0.5, 0.5, 1.0])):
        return None
    return _normals.decode(rgb)


def sample_frame_axes(maps):
    """The fiber axes (H, W, 3) of ``maps`` in the sample frame (they are stored in the shading
    frame of the ``normal`` map, where there is one)."""
    n = surface_normals(maps)
    return maps.fiber_direction if n is None else _normals.to_sample_frame(maps.fiber_direction, n)


def fiber_angle_deg(fitted, truth):
    """Angle between fiber axes, sign-invariant (u and -u are one axis): (...,)."""
    dot = np.abs(np.sum(np.asarray(fitted, np.float64) * truth, axis=-1))
    return np.degrees(np.arccos(np.clip(dot, 0.0, 1.0)))


def relative_error(fitted, truth, floor=1e-6):
    return np.abs(np.asarray(fitted, np.float64) - truth) / np.maximum(np.abs(truth), floor)


def hemisphere_directions(count=200, max_incidence_deg=85.0, seed=12345):
    """``count`` directions spread evenly (Fibonacci spiral, equal solid angle) over the
    hemisphere up to ``max_incidence_deg``; a random rotation keeps them off any rig's ring."""
    rng = np.random.default_rng(seed)
    i = np.arange(count) + 0.5
    cos_max = np.cos(np.radians(max_incidence_deg))
    z = 1 - (1 - cos_max) * i / count
    phi = np.pi * (1 + 5 ** 0.5) * i + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def relit(maps, wi, wo):
    """The fitted maps' radiance over the flat cosine (H * W, n, 3) under distant lights wi
    (1, n, 3), camera along wo (3,): what a radiance capture's samples hold (f_r in each pixel's
    shading frame, where ``maps`` has a ``normal`` map, times max(n . wi, 0) / wi_z)."""
    flat = lambda name: getattr(maps, name).reshape((-1,) + getattr(maps, name).shape[2:])  # noqa: E731
    p = {name: flat(name)[:, None] for name in ("diffuse", "fiber_color", "fiber_direction", "highlight_width")}
    n = surface_normals(maps)
    wi = np.asarray(wi, np.float32)
    if n is None:
        return model.wood_brdf(wi, np.asarray(wo, np.float32)[None, None], ior=maps.ior, **p)
    n = n.reshape(-1, 3)[:, None]
    wi_l = _normals.to_shading_frame(wi, n).astype(np.float32)
    wo_l = _normals.to_shading_frame(np.broadcast_to(np.asarray(wo, np.float32), wi.shape), n).astype(np.float32)
    return model.wood_brdf(wi_l, wo_l, ior=maps.ior, **p) * (np.maximum(wi_l[..., 2], 0.0) / wi[..., 2])[..., None]


def heldout_error(predicted, observed):
    """Per-pixel relative RMS difference (P,) of predicted and observed samples (P, n, 3)."""
    return np.sqrt(np.sum((predicted - observed) ** 2, (1, 2)) / np.maximum(np.sum(observed ** 2, (1, 2)), 1e-30))


def _relative_rms(fitted, truth, wi, wo, chunk):
    """Per-pixel relative RMS difference of f_r(wi, wo) cos(wi) of two maps over the sample
    pairs (wi, wo): wi (1, k, 3), wo (1, k, 3) or (3,). (height, width)."""
    flat = lambda m, name: getattr(m, name).reshape((-1,) + getattr(m, name).shape[2:])  # noqa: E731
    names = ("diffuse", "fiber_color", "fiber_direction", "highlight_width")
    out = np.empty(fitted.width * fitted.height)
    for start in range(0, out.size, chunk):
        part = slice(start, start + chunk)

        def shade(maps):
            p = {name: flat(maps, name)[part][:, None] for name in names}
            n = surface_normals(maps)
            if n is None:
                return model.wood_brdf(wi, wo, ior=maps.ior, **p) * wi[..., 2:3]
            # In each pixel's shading frame (issue 17): lights and view taken into it, cosine n . wi.
            n = n.reshape(-1, 3)[part][:, None]
            wi_l = _normals.to_shading_frame(wi, n).astype(np.float32)
            wo_l = _normals.to_shading_frame(np.broadcast_to(wo, wi.shape), n).astype(np.float32)
            return model.wood_brdf(wi_l, wo_l, ior=maps.ior, **p) * np.maximum(wi_l[..., 2:3], 0.0)

        a, b = shade(fitted), shade(truth)
        out[part] = np.sqrt(np.sum((a - b) ** 2, axis=(1, 2)) / np.maximum(np.sum(b * b, axis=(1, 2)), 1e-30))
    return out.reshape(fitted.height, fitted.width)


def rerender_error(fitted, truth, directions=None, chunk=4096):
    """Per-pixel relative RMS difference of the BRDF (times cosine) of two maps over
    held-out distant lights, camera overhead: (height, width)."""
    directions = hemisphere_directions() if directions is None else directions
    return _relative_rms(fitted, truth, directions.astype(np.float32)[None], np.array([0.0, 0.0, 1.0], np.float32),
                         chunk)


def anyview_rerender_error(fitted, truth, views=60, lights=60, max_view_deg=70.0, chunk=256):
    """Per-pixel relative RMS difference of the BRDF (times cosine) of two maps seen from
    ``views`` directions up to ``max_view_deg`` off the normal, each lit by ``lights`` held-out
    distant lights over the hemisphere (85 degrees): how an artist sees the material, not the
    capture's overhead camera. (height, width)."""
    wo = hemisphere_directions(views, max_view_deg, seed=777)
    wi = hemisphere_directions(lights, 85.0, seed=4242)
    wo = np.repeat(wo, lights, axis=0).astype(np.float32)[None]          # (1, V*L, 3)
    wi = np.tile(wi, (views, 1)).astype(np.float32)[None]
    return _relative_rms(fitted, truth, wi, wo, chunk)


def score(fitted, truth, region=None, anyview=False):
    """Median/p95 errors (degrees, fractions) over ``region`` (default: pixels whose
    truth has a fiber highlight). Colours are compared per channel. ``anyview``: also the share of
    pixels within 5% and 15% from any view (:func:`anyview_rerender_error`)."""
    fiber = truth.fiber_color.mean(-1) > 0
    region = fiber if region is None else (region & fiber)
    angle = fiber_angle_deg(sample_frame_axes(fitted), sample_frame_axes(truth))[region]
    rerender = rerender_error(fitted, truth)
    out = {
        "pixels": int(region.sum()),
        "fiber_deg_median": float(np.median(angle)), "fiber_deg_p95": float(np.percentile(angle, 95)),
        "width_rel_median": float(np.median(relative_error(fitted.highlight_width, truth.highlight_width)[region])),
        "diffuse_rel_median": float(np.median(relative_error(fitted.diffuse, truth.diffuse)[region])),
        "fiber_color_rel_median": float(np.median(relative_error(fitted.fiber_color, truth.fiber_color)[region])),
        "rerender_under_5pct": float(np.mean(rerender[region] < 0.05)),
        "rerender_under_15pct": float(np.mean(rerender[region] < 0.15)),
    }
    if anyview:
        seen = anyview_rerender_error(fitted, truth)[region]
        out["anyview_under_5pct"] = float(np.mean(seen < 0.05))
        out["anyview_under_15pct"] = float(np.mean(seen < 0.15))
    return out
