"""Steep fibers (issue 14, section 1): is a failing pixel a search failure or an identifiability limit?

    .venv/bin/python tests/bench/steep_diagnosis.py [--size 96] [--seed 0] [--second-ring 50:75]

Simulates the accuracy bench's "steep 22-28" sample (the `steep` preset with slopes 20-30 degrees,
2% noise, 100 LEDs on one ring at 60 degrees), fits it (FitOptions()), and for the pixels that
re-render more than 5% off from any view (lab.evaluate.anyview_rerender_error) compares the
residual of the fitted parameters with that of the true ones, on the very signal the fitter saw
(coat subtracted): truth's axis and width with its colours solved (as the fitter solves them),
truth's full parameters (its own colours), and the fit refined from the truth (a perfect search),
with and without the fitter's pooling of steep axes. A pixel whose
truth is lower by more than twice the noise spread of a residual (sqrt(2 / (3 n)) of it) is a
search failure; one whose fit is at or below truth is not decided by the data. The same under the
simulator's own noise model (chi^2 with sigma 2% of the clean value). Then the same
sample under the same ring plus a second one (COUNT:INC) is fitted and scored. Prints one JSON line.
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


def run(size, seed, second_ring, work):
    truth = synth.synthesize(STEEP, seed, size, size, 1e-5)
    folder = Path(work) / "one"
    simulate.simulate(truth, rig.Rig(width=size, height=size, seed=seed), simulate.Noise(relative=NOISE, seed=seed),
                      folder, dtype="float")
    options = fitting.FitOptions()
    maps, _ = pipeline.fit_capture(folder, None, options)
    fiber = (truth.fiber_color.mean(-1) > 0).reshape(-1)
    anyview = evaluate.anyview_rerender_error(maps, truth).reshape(-1)
    failing = fiber & (anyview >= 0.05)
    data = band_data(formats.load_capture(folder), options)
    n = data.signal.shape[1]
    spread = math.sqrt(2.0 / (3 * n))
    fitted = fit_at(data, params_of(maps))
    true_params = params_of(truth)
    at_truth = fit_at(data, true_params)
    clean = model_signal(data, true_params, truth.diffuse.reshape(-1, 3).astype(np.float64),
                         truth.fiber_color.reshape(-1, 3).astype(np.float64))
    true_rss = np.sum((data.signal - clean) ** 2, axis=(1, 2))
    # The simulator's noise is relative (2% of each value): its own likelihood, chi^2 with that sigma.
    sigma = NOISE * np.abs(clean) + 1e-12
    chi2 = lambda m: np.sum(((data.signal - m) / sigma) ** 2, axis=(1, 2))  # noqa: E731
    chi2_fit, chi2_truth = chi2(model_signal(data, fitted.params, fitted.k_d, fitted.k_f)), chi2(clean)
    from_truth = fitting.refine(data, at_truth, 8)
    from_truth_any = evaluate.anyview_rerender_error(maps_from(truth, from_truth), truth).reshape(-1)
    # A perfect search, then the fitter's own pooling of steep axes (fitting.pool_axes).
    pooled, _ = fitting.pool_axes(data, from_truth, size, options)
    pooled_any = evaluate.anyview_rerender_error(maps_from(truth, pooled), truth).reshape(-1)
    ratio = at_truth.rss / np.maximum(fitted.rss, 1e-30)
    search = failing & (at_truth.rss < fitted.rss * (1 - 2 * spread))
    undecided = failing & (fitted.rss <= at_truth.rss * (1 + 2 * spread))
    out = {"size": size, "seed": seed, "fiber_pixels": int(fiber.sum()), "failing_pixels": int(failing.sum()),
           "anyview_under_5pct": share(anyview < 0.05, fiber), "anyview_under_15pct": share(anyview < 0.15, fiber),
           "rss_spread": spread,
           "failing_truth_clearly_lower": share(search, failing),
           "failing_fit_at_or_below_truth_within_noise": share(undecided, failing),
           "failing_median_truth_over_fit_rss": float(np.median(ratio[failing])) if failing.any() else None,
           "failing_median_true_colours_over_fit_rss": float(np.median((true_rss / fitted.rss)[failing]))
           if failing.any() else None,
           "failing_median_chi2_fit": float(np.median(chi2_fit[failing])) if failing.any() else None,
           "failing_median_chi2_truth": float(np.median(chi2_truth[failing])) if failing.any() else None,
           "chi2_samples": 3 * n,
           "from_truth_anyview_under_5pct": share(from_truth_any < 0.05, fiber),
           "from_truth_anyview_under_15pct": share(from_truth_any < 0.15, fiber),
           "from_truth_pooled_anyview_under_5pct": share(pooled_any < 0.05, fiber),
           "from_truth_pooled_anyview_under_15pct": share(pooled_any < 0.15, fiber),
           "from_truth_fit_rss_over_fit_rss_median_failing": float(np.median((from_truth.rss / fitted.rss)[failing]))
           if failing.any() else None,
           "failing_fit_angle_median_deg": float(np.median(evaluate.fiber_angle_deg(
               maps.fiber_direction, truth.fiber_direction).reshape(-1)[failing])) if failing.any() else None,
           "failing_true_elevation_median_deg": float(np.median(np.degrees(true_params[failing, 1])))
           if failing.any() else None}
    if second_ring:
        count, inc = second_ring.split(":")
        rings = [rig.Ring(count=100, incidence_deg=60), rig.Ring(count=int(count), incidence_deg=float(inc))]
        folder2 = Path(work) / "two"
        simulate.simulate(truth, rig.Rig(rings=rings, width=size, height=size, seed=seed),
                          simulate.Noise(relative=NOISE, seed=seed), folder2, dtype="float")
        maps2, _ = pipeline.fit_capture(folder2, None, options)
        s = evaluate.score(maps2, truth, anyview=True)
        out["second_ring"] = {"rings": f"100:60 + {second_ring}", **{k: s[k] for k in (
            "fiber_deg_median", "fiber_deg_p95", "anyview_under_5pct", "anyview_under_15pct")}}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--second-ring", default="50:75", help="COUNT:INCIDENCE of a second ring ('' for none)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="woodscan-steep-") as work:
        print(json.dumps(run(args.size, args.seed, args.second_ring, work)))


if __name__ == "__main__":
    main()
