"""Shared helpers for the fitter tests: simulate a small capture and score a fit."""
import numpy as np

from fitter import fit, rig, simulate, synth


def simulate_capture(folder, preset="oak", size=40, noise=0.02, seed=0, **rig_options):
    maps = synth.synthesize(preset, seed, size, size, rig_options.pop("pixel_pitch_m", 1e-5))
    the_rig = rig.Rig(width=size, height=size, pixel_pitch_m=maps.pixel_pitch_m, seed=seed, **rig_options)
    simulate.simulate(maps, the_rig, simulate.Noise(relative=noise, seed=seed), folder, dtype="float")
    return maps


def fiber_angle_deg(fitted, truth):
    dot = np.abs(np.sum(fitted * truth, axis=-1))
    return np.degrees(np.arccos(np.clip(dot, 0, 1)))


def errors(fitted, truth):
    """Median/p95 errors over pixels that have a fiber highlight in the truth."""
    fiber = truth.fiber_color.mean(-1) > 0
    angle = fiber_angle_deg(fitted.fiber_direction, truth.fiber_direction)[fiber]
    rel = lambda a, b: np.abs(a - b) / np.maximum(np.abs(b), 1e-6)  # noqa: E731
    return {
        "fiber_median": float(np.median(angle)), "fiber_p95": float(np.percentile(angle, 95)),
        "width_median": float(np.median(rel(fitted.highlight_width, truth.highlight_width)[fiber])),
        "diffuse_median": float(np.median(rel(fitted.diffuse, truth.diffuse))),
        "fiber_color_median": float(np.median(rel(fitted.fiber_color, truth.fiber_color)[fiber])),
    }


def run_fit(folder, **options):
    return fit.fit_capture(folder, None, fit.FitOptions(**options))
