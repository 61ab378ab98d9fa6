"""Beyond the thesis: a grid search for steep fibers (issue 14, section 1).

A fiber 20 to 30 degrees out of the plane shows a ring at 60 degrees only the tail of its lobe.
A tail is matched almost as well by a wider, brighter lobe further out (about 42 degrees), and the
IRLS width that the fixed elevation starts carry is that of the wrong lobe, so the starts and the
refinement settle there although the true parameters have about half the residual. Here every
pixel fitted beyond ``tail_from_deg`` is searched again over a grid of elevations (on the side its
fit chose) times widths at its fitted azimuth; the grid's best is refined and kept where it lowers
the residual.
"""

from __future__ import annotations

import math

import numpy as np

from .. import kernels, model
from .colours import solve_sums
from .options import BETA_RANGE, ELEVATION_LIMIT
from .refine import BandData, LobeFit, refine


def tail_search(data, fit, options):
    """Search the steep pixels of ``fit`` (:class:`LobeFit` on :class:`BandData` ``data``) again;
    returns (the improved :class:`LobeFit`, the number of pixels searched)."""
    elevation = fit.params[:, 1]
    steep = np.flatnonzero((np.abs(elevation) >= math.radians(options.tail_from_deg)) & (fit.k_f.max(-1) > 0))
    if steep.size == 0 or not options.tail_elevations_deg:
        return fit, 0
    kern = kernels.active()
    sub = data.subset(steep)
    _, _, dd, dy = kern.signal_stats(sub.signal, sub.t_io, sub.weights)
    args = (sub.s_in, sub.s_out, sub.t_io, sub.signal)
    azimuth = fit.params[steep, 0]
    side = np.where(elevation[steep] < 0, -1.0, 1.0)
    best_rss = np.full(steep.size, np.inf)
    best_el = np.zeros(steep.size)
    best_lb = np.zeros(steep.size)
    for magnitude in options.tail_elevations_deg:
        el = side * math.radians(magnitude)
        # Every width at this elevation from one lobe evaluation (fitter.kernels width_sums).
        sums = kern.width_sums(*args, azimuth, el, options.tail_widths, sub.weights)
        for beta, width_sums in zip(options.tail_widths, sums):
            lb = np.full(steep.size, math.log(beta))
            rss = solve_sums(dd, dy, width_sums, sub.energy)[2]
            better = rss < best_rss
            best_rss = np.where(better, rss, best_rss)
            best_el = np.where(better, el, best_el)
            best_lb = np.where(better, lb, best_lb)
    lobe, psi_h = kern.lobe(sub.s_in, sub.s_out, azimuth, best_el, best_lb)
    k_d, k_f, rss = solve_sums(dd, dy, kern.colour_sums(*args, azimuth, best_el, best_lb, sub.weights), sub.energy)
    params = np.stack([azimuth, best_el, best_lb], -1).astype(np.float64)
    found = refine(sub, LobeFit(params, k_d, k_f, rss, lobe, psi_h), max(options.refine_iterations, 1))
    won = found.rss < fit.rss[steep]
    keep = steep[won]
    out = LobeFit(fit.params.copy(), fit.k_d.copy(), fit.k_f.copy(), fit.rss.copy(), fit.lobe.copy(),
                  fit.psi_h.copy(), None if fit.steps is None else fit.steps.copy())
    out.params[keep], out.k_d[keep], out.k_f[keep], out.rss[keep] = (found.params[won], found.k_d[won],
                                                                      found.k_f[won], found.rss[won])
    out.lobe[keep], out.psi_h[keep] = found.lobe[won], found.psi_h[won]
    if out.steps is not None:
        out.steps[keep] += found.steps[won]
    return out, int(steep.size)


def pool_axes(data, fit, width, options):
    """Steep pixels share their fiber axis with their 3 x 3 neighbours: the axis becomes the mean
    of the neighbourhood's fitted unit axes (fibrous pixels only, sign-aligned), then each pixel's
    width and colours are fitted again at that axis (a grid in log width and a parabola), kept where
    the residual grows by less than ``options.pool_tolerance`` times its noise spread. ``fit``:
    :class:`LobeFit` of a band of rows ``width`` pixels wide. Returns (:class:`LobeFit`, pixels kept)."""
    pixels = fit.params.shape[0]
    if width is None or pixels % width or pixels < 2 * width:
        return fit, 0
    fibrous = fit.k_f.max(-1) > 0
    steep = np.flatnonzero(fibrous & (np.abs(fit.params[:, 1]) >= math.radians(options.tail_from_deg)))
    if steep.size == 0:
        return fit, 0
    rows = pixels // width
    near = fibrous
    r, c = np.divmod(steep, width)
    az0, el0 = fit.params[steep, 0], fit.params[steep, 1]
    centre = model.fiber_axis(az0, el0)
    gate = math.cos(math.radians(options.pool_gate_deg))
    total = np.zeros((steep.size, 3))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            rr, cc = r + dy, c + dx
            inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < width)
            j = np.where(inside, rr * width + np.clip(cc, 0, width - 1), 0)
            j = np.clip(j, 0, pixels - 1)
            use = inside & near[j]
            # One axis, two parameterisations: the neighbour's unit axis on this pixel's side.
            u = model.fiber_axis(fit.params[j, 0], fit.params[j, 1])
            cos = np.sum(u * centre, -1)
            u *= np.where(cos < 0, -1.0, 1.0)[:, None]
            # Only neighbours near this pixel's axis: a figure's real turns are kept.
            use &= np.abs(cos) >= gate
            total += np.where(use[:, None], u, 0.0)
    mean = total / np.maximum(np.linalg.norm(total, axis=-1, keepdims=True), 1e-30)
    az_new = np.arctan2(mean[:, 1], mean[:, 0])
    el_new = np.clip(np.arcsin(np.clip(mean[:, 2], -1.0, 1.0)), -ELEVATION_LIMIT, ELEVATION_LIMIT)
    # The width again at the pooled axis: a grid in log width, then a parabola through the best three.
    kern = kernels.active()
    sub = data.subset(steep)
    _, _, dd, dy = kern.signal_stats(sub.signal, sub.t_io, sub.weights)
    args = (sub.s_in, sub.s_out, sub.t_io, sub.signal)
    offsets = np.linspace(-0.4, 0.4, 17)
    lb0 = fit.params[steep, 2]
    table = np.empty((offsets.size, steep.size))
    for i, off in enumerate(offsets):
        table[i] = solve_sums(dd, dy, kern.colour_sums(*args, az_new, el_new, lb0 + off, sub.weights), sub.energy)[2]
    best = np.clip(np.argmin(table, 0), 1, offsets.size - 2)
    cols = np.arange(steep.size)
    y0, y1, y2 = table[best - 1, cols], table[best, cols], table[best + 1, cols]
    curve = y0 - 2 * y1 + y2
    shift = np.where(curve > 0, 0.5 * (y0 - y2) / np.maximum(curve, 1e-300), 0.0)
    step = offsets[1] - offsets[0]
    lb_new = np.clip(lb0 + offsets[best] + np.clip(shift, -1, 1) * step, math.log(BETA_RANGE[0]),
                     math.log(BETA_RANGE[1]))
    lobe, psi_h = kern.lobe(sub.s_in, sub.s_out, az_new, el_new, lb_new)
    k_d, k_f, rss = solve_sums(dd, dy, kern.colour_sums(*args, az_new, el_new, lb_new, sub.weights), sub.energy)
    # Kept where the residual grows by no more than the noise explains: the rss of 3 n samples
    # spreads by about sqrt(2 / (3 n)) of itself.
    limit = fit.rss[steep] * (1.0 + options.pool_tolerance * math.sqrt(2.0 / (3 * sub.signal.shape[1])))
    won = rss <= limit
    keep = steep[won]
    out = LobeFit(fit.params.copy(), fit.k_d.copy(), fit.k_f.copy(), fit.rss.copy(), fit.lobe.copy(),
                  fit.psi_h.copy(), fit.steps)
    out.params[keep] = np.stack([az_new, el_new, lb_new], -1)[won]
    out.k_d[keep], out.k_f[keep], out.rss[keep] = k_d[won], k_f[won], rss[won]
    out.lobe[keep], out.psi_h[keep] = lobe[won], psi_h[won]
    return out, int(keep.size)
