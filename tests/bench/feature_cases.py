"""Where each fitter feature matters: fiber-axis errors with and without it (issue 14, section 3).

The features no accuracy test needed (the extra elevation starts, the axis 90 degrees
away, the thesis's axis penalty, the Newton steps on the fold axis) are switched off one
at a time, in the refined fit (FitOptions()) and in the thesis method (``--fast``), on:

- the cases of tests/test_mutants_fit.py (one ring of 100 distant lights at 60 degrees,
  camera overhead, fitting.fit_band on rows of chosen fibers);
- sparse rings (24 lights at 60 degrees, 36 at 75) with narrow highlights nearly in the plane;
- the simulated presets of the accuracy tests (oak, tilted; 32 x 32, 2% noise).

Run:  .venv/bin/python tests/bench/feature_cases.py      (about 15 s)
Prints a markdown table: per case and variant the median, p95 and max fiber-axis error in
degrees and the share of pixels more than 10 degrees off.
"""
from __future__ import annotations

import functools
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import numpy as np  # noqa: E402

from lab import evaluate
from fitter import fitting, pipeline  # noqa: E402
from fitter.sim import synth  # noqa: E402
from helpers import simulate_capture  # noqa: E402
from test_mutants_fit import fit_row, ring, row_of_wood  # noqa: E402

REFINED = {"default": {}, "no elevation starts": {"elevation_starts_deg": ()}, "one axis": {"axis_candidates": 1},
           "no penalty": {"axis_penalty": 0.0}, "no Newton": {"newton": 0}}
THESIS = {"--fast": {}, "--fast, no penalty": {"axis_penalty": 0.0}, "--fast, no Newton": {"newton": 0},
          "--fast, both axes": {"axis_candidates": 2}}


def options(variant, thesis):
    variant = dict(variant)
    newton = variant.pop("newton", None)
    return (fitting.thesis_options(**variant) if thesis else fitting.FitOptions(**variant)), newton


def with_newton(steps, call):
    """Run ``call()`` with fit_band's fold axis taking ``steps`` Newton steps (None: as is)."""
    if steps is None:
        return call()
    real = fitting.symmetry_axis
    fitting.symmetry_axis = functools.partial(real, newton_steps=steps)
    try:
        return call()
    finally:
        fitting.symmetry_axis = real


def row_cases():
    rng = np.random.default_rng(11)
    planar = row_of_wood(rng.uniform(0, np.pi, 120), 0.0, np.repeat([0.05, 0.1, 0.2], 40))
    rng = np.random.default_rng(3)
    steep_clean = row_of_wood(rng.uniform(0, np.pi, 200), 30.0, np.repeat([0.2, 0.25], 100))
    steep_noisy = row_of_wood(rng.uniform(0, np.pi, 100), 30.0, 0.25)
    rng = np.random.default_rng(12)
    narrow = row_of_wood(rng.uniform(0, np.pi, 240), np.repeat([0.0, 3.0, 8.0], 80), 0.03)
    sparse = row_of_wood(rng.uniform(0, np.pi, 240), np.tile(np.repeat([1.0, 2.0], 60), 2),
                         np.repeat([0.02, 0.04], 120))
    rng = np.random.default_rng(0)
    sparse24 = row_of_wood(rng.uniform(0, np.pi, 200), np.repeat([0.5, 1.0], 100), 0.06)
    wi, az = ring()
    wi24, az24 = ring(24)
    wi36, az36 = ring(36, 75.0)
    return [("planar, overhead (el 0, beta 0.05-0.2, 2% noise)", planar, wi, az, 0.02),
            ("steep (el 30, beta 0.2-0.25, clean)", steep_clean, wi, az, 0.0),
            ("steep (el 30, beta 0.25, 2% noise)", steep_noisy, wi, az, 0.02),
            ("narrow (el 0-8, beta 0.03, 2% noise)", narrow, wi, az, 0.02),
            ("sparse ring 24 at 60 deg (el 0.5-1, beta 0.06, 2% noise)", sparse24, wi24, az24, 0.02),
            ("sparse ring 36 at 75 deg (el 1-2, beta 0.02-0.04, clean)", sparse, wi36, az36, 0.0)]


def stats(angle):
    return (f"{np.median(angle):.3f} | {np.percentile(angle, 95):.3f} | {angle.max():.2f} | "
            f"{np.mean(angle > 10):.3f}")


def main():
    print("| case | variant | median (deg) | p95 | max | share > 10 deg |")
    print("|---|---|---|---|---|---|")
    for label, maps, wi, az, noise in row_cases():
        for thesis, variants in ((False, REFINED), (True, THESIS)):
            for name, variant in variants.items():
                opts, newton = options(variant, thesis)
                _, angle = with_newton(newton, lambda: fit_row(maps, wi, az, opts, noise=noise))
                print(f"| {label} | {name} | {stats(angle)} |", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for preset in ("oak", "tilted"):
            # The noise presets on purpose: those of the accuracy tests (tests/test_fit.py), smooth maps.
            truth = simulate_capture(Path(tmp) / preset, synth.NOISE_PRESETS[preset], size=32, noise=0.02)
            fibrous = truth.fiber_color.mean(-1) > 0
            for thesis, variants in ((False, REFINED), (True, THESIS)):
                for name, variant in variants.items():
                    opts, newton = options(variant, thesis)
                    maps, _ = with_newton(newton, lambda: pipeline.fit_capture(Path(tmp) / preset, None, opts))
                    angle = evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)[fibrous]
                    print(f"| {preset} 32 x 32, 2% noise | {name} | {stats(angle)} |", flush=True)


if __name__ == "__main__":
    main()
