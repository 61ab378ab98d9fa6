"""Steep fibers (issue 14, section 1): is a failing pixel a search failure or an identifiability limit?

    .venv/bin/python tests/bench/steep_diagnosis.py [--size 96] [--seed 0] [--second-ring 50:75] [--noise 0.02]
    .venv/bin/python tests/bench/steep_diagnosis.py --shares [--size 64]

Simulates the accuracy bench's "steep 22-28" sample (the `steep` preset with slopes 20-30 degrees,
2% noise, 100 LEDs on one ring at 60 degrees), fits it (FitOptions()), and for the pixels that
re-render more than 5% off from any view (lab.evaluate.anyview_rerender_error) compares the
residual of the fitted parameters with that of the true ones, on the very signal the fitter saw
(coat subtracted): truth's axis and width with its colours solved (as the fitter solves them),
truth's full parameters (its own colours), and the fit refined from the truth (a perfect search),
with and without the fitter's pooling of steep axes, and refined under weights of the relative noise. A pixel whose
truth is lower by more than twice the noise spread of a residual (sqrt(2 / (3 n)) of it) is a
search failure; one whose fit is at or below truth is not decided by the data. The same under the
simulator's own noise model (chi^2 with sigma the noise times the clean value). Then the same
sample under the same ring plus a second one (COUNT:INC) is diagnosed the same way.
With --shares: report.json's steep_fibers on three one-ring samples, and how often the pixels it
counts, and the others, re-render more than 5% off from some view. Prints one JSON line.
"""
import argparse
import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from lab import evaluate
from fitter import fitting, formats, pipeline
from fitter.fitting.orbit import _subtract_coat
from fitter.pipeline.rows import read_orbit
from fitter.sim import rig, simulate, synth

NOISE = 0.02
# The noise generator on purpose: a slope of grain range one sets (the wood presets' comes from the cut).
STEEP = dataclasses.replace(synth.NOISE_PRESETS["steep"], slope_deg=(20.0, 30.0))


def band_data(capture, options):
    signal, geom = read_orbit(capture)
    signal = _subtract_coat(signal, geom, capture.ior, options, capture.width)
    s_in, s_out = geom.refracted(capture.ior)
    t_io = geom.transmittance(capture.ior).astype(np.float32)
    return fitting.BandData(signal, fitting.signal_energy(signal), s_in, s_out, t_io,
                            t_io * np.float32(1 / np.pi))


def params_of(maps):
    u = maps.fiber_direction.reshape(-1, 3).astype(np.float64)
    return np.stack([np.arctan2(u[:, 1], u[:, 0]), np.arcsin(np.clip(u[:, 2], -1, 1)),
                     np.log(np.maximum(maps.highlight_width.reshape(-1), 1e-6))], -1)


def fit_at(data, params):
    """The colours solved at ``params`` (as the fitter does): LobeFit."""
    lobe, _, psi_h = fitting.lobe_and_gradient(data.s_in, data.s_out, params[:, 0], params[:, 1], params[:, 2],
                                               gradient=False)
    k_d, k_f, rss = fitting.solve_colours(data.signal, data.diffuse_basis, data.t_io * lobe, data.energy)
    return fitting.LobeFit(params, k_d, k_f, rss, lobe, psi_h)


def model_signal(data, params, k_d, k_f):
    lobe, _, _ = fitting.lobe_and_gradient(data.s_in, data.s_out, params[:, 0], params[:, 1], params[:, 2],
                                           gradient=False)
    return k_d[:, None, :] * data.diffuse_basis[..., None] + k_f[:, None, :] * (data.t_io * lobe)[..., None]


def maps_from(truth, fit):
    axis = fitting.band_maps(fitting.BandResult(fit.k_d, fit.k_f, fit.params[:, 0], fit.params[:, 1],
                                                fit.params[:, 2], *([np.zeros(fit.rss.size)] * 4)),
                             (truth.height, truth.width))
    return dataclasses.replace(truth, diffuse=axis["diffuse"], fiber_color=axis["fiber_color"],
                               fiber_direction=axis["fiber_direction"], highlight_width=axis["highlight_width"])


def share(mask, within):
    return float(np.mean(mask[within])) if within.any() else None


def diagnose(folder, truth, noise):
    """The fit of the capture ``folder`` against ``truth``: scores and residuals (a dict)."""
    options = fitting.FitOptions()
    maps, _ = pipeline.fit_capture(folder, None, options)
    fiber = (truth.fiber_color.mean(-1) > 0).reshape(-1)
    anyview = evaluate.anyview_rerender_error(maps, truth).reshape(-1)
    failing = fiber & (anyview >= 0.05)
    median = lambda a: float(np.median(a[failing])) if failing.any() else None  # noqa: E731
    data = band_data(formats.load_capture(folder), options)
    n = data.signal.shape[1]
    spread = math.sqrt(2.0 / (3 * n))
    fitted = fit_at(data, params_of(maps))
    true_params = params_of(truth)
    at_truth = fit_at(data, true_params)
    clean = model_signal(data, true_params, truth.diffuse.reshape(-1, 3).astype(np.float64),
                         truth.fiber_color.reshape(-1, 3).astype(np.float64))
    true_rss = np.sum((data.signal - clean) ** 2, axis=(1, 2))
    # The simulator's noise is relative (a share of each value): its own likelihood, chi^2 with that sigma.
    sigma = noise * np.abs(clean) + 1e-12
    chi2 = lambda m: np.sum(((data.signal - m) / sigma) ** 2, axis=(1, 2))  # noqa: E731
    chi2_fit, chi2_truth = chi2(model_signal(data, fitted.params, fitted.k_d, fitted.k_f)), chi2(clean)
    any_of = lambda fit: evaluate.anyview_rerender_error(maps_from(truth, fit), truth).reshape(-1)  # noqa: E731
    from_truth = fitting.refine(data, at_truth, 8)
    # The same under weights of the relative noise (1 / the clean grey value per sample): an estimator
    # closer to the simulator's likelihood than plain least squares.
    w = (1.0 / np.maximum(clean.mean(-1), 1e-6)).astype(np.float32)
    weighted = fitting.BandData((data.signal * w[..., None]).astype(np.float32), None, data.s_in, data.s_out,
                                data.t_io * w, data.diffuse_basis * w)
    weighted.energy = fitting.signal_energy(weighted.signal)
    from_truth_w = fitting.refine(weighted, fit_at(weighted, true_params), 8)
    # A perfect search, then the fitter's own pooling of steep axes (fitting.pool_axes), here over the
    # whole image (the fitter pools within its row bands of 8192 pixels).
    pooled, _ = fitting.pool_axes(data, from_truth, truth.width, options)
    out = {"lights": n, "fiber_pixels": int(fiber.sum()), "failing_pixels": int(failing.sum()),
           "anyview_under_5pct": share(anyview < 0.05, fiber), "anyview_under_15pct": share(anyview < 0.15, fiber),
           "fiber_deg_p95": float(np.percentile(evaluate.fiber_angle_deg(
               maps.fiber_direction, truth.fiber_direction).reshape(-1)[fiber], 95)),
           "rss_spread": spread,
           "failing_truth_clearly_lower": share(at_truth.rss < fitted.rss * (1 - 2 * spread), failing),
           "failing_fit_at_or_below_truth_within_noise": share(fitted.rss <= at_truth.rss * (1 + 2 * spread), failing),
           "failing_median_truth_over_fit_rss": median(at_truth.rss / np.maximum(fitted.rss, 1e-30)),
           "failing_median_true_colours_over_fit_rss": median(true_rss / fitted.rss),
           "failing_median_chi2_fit": median(chi2_fit), "failing_median_chi2_truth": median(chi2_truth),
           "chi2_samples": 3 * n,
           "failing_median_from_truth_over_fit_rss": median(from_truth.rss / fitted.rss),
           "failing_fit_angle_median_deg": median(evaluate.fiber_angle_deg(
               maps.fiber_direction, truth.fiber_direction).reshape(-1)),
           "failing_true_elevation_median_deg": median(np.degrees(np.abs(true_params[:, 1])))}
    for name, fit in (("from_truth", from_truth), ("from_truth_weighted", from_truth_w),
                      ("from_truth_pooled", pooled)):
        error = any_of(fit)
        out[f"{name}_anyview_under_5pct"] = share(error < 0.05, fiber)
        out[f"{name}_anyview_under_15pct"] = share(error < 0.15, fiber)
    return out


def run(size, seed, second_ring, work, noise=NOISE):
    truth = synth.synthesize(STEEP, seed, size, size, 1e-5)
    rigs = {"100:60": [rig.Ring(count=100, incidence_deg=60)]}
    if second_ring:
        count, inc = second_ring.split(":")
        rigs[f"100:60 + {second_ring}"] = rigs["100:60"] + [rig.Ring(count=int(count), incidence_deg=float(inc))]
    out = {"size": size, "seed": seed, "noise": noise}
    for i, (name, rings) in enumerate(rigs.items()):
        folder = Path(work) / f"rig{i}"
        simulate.simulate(truth, rig.Rig(rings=rings, width=size, height=size, seed=seed),
                          simulate.Noise(relative=noise, seed=seed), folder, dtype="float")
        out[name] = diagnose(folder, truth, noise)
    return out


def warning_shares(size, seed, work, noise=NOISE, degrees=22.0):
    """Per sample, one ring: the share of fibrous pixels fitted ``degrees`` or more out of the plane
    (report.json's steep_fibers) and how many of them, and of the others, re-render more than 5% off
    from some view (the warning's threshold, fitter.pipeline.sinks.STEEP_WARN_DEG)."""
    out = {}
    for name, preset in (("tilted", synth.NOISE_PRESETS["tilted"]), ("steep 10-30", synth.NOISE_PRESETS["steep"]),
                         ("steep 22-28", STEEP)):
        truth = synth.synthesize(preset, seed, size, size, 1e-5)
        folder = Path(work) / name.replace(" ", "_")
        simulate.simulate(truth, rig.Rig(width=size, height=size, seed=seed), simulate.Noise(relative=noise, seed=seed),
                          folder, dtype="float")
        maps, report = pipeline.fit_capture(folder, None, fitting.FitOptions())
        fibrous = maps.extra["fit_case"] != fitting.FIT_DIFFUSE
        steep = fibrous & (np.abs(maps.fiber_direction[..., 2]) >= math.sin(math.radians(degrees)))
        off = evaluate.anyview_rerender_error(maps, truth) >= 0.05
        out[name] = {"steep_fibers": report["steep_fibers"], "warned": bool(report["warnings"]),
                     "steep_off_5pct": share(off, steep), "others_off_5pct": share(off, fibrous & ~steep)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--second-ring", default="50:75", help="COUNT:INCIDENCE of a second ring ('' for none)")
    parser.add_argument("--noise", type=float, default=NOISE)
    parser.add_argument("--shares", action="store_true", help="the steep-fiber warning's shares on three samples instead")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="woodscan-steep-") as work:
        if args.shares:
            return print(json.dumps(warning_shares(args.size, args.seed, work, args.noise)))
        print(json.dumps(run(args.size, args.seed, args.second_ring, work, args.noise)))


if __name__ == "__main__":
    main()
