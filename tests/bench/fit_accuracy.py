"""Accuracy of the fitter against the truth on simulated captures (issue 2, section 6).

    .venv/bin/python tests/bench/fit_accuracy.py [--size 96] [--noise 0.02] [--backend numpy]

Each case simulates a preset under 100 LEDs on one ring at 60 degrees (one case adds a
second ring) with the given noise, fits it with the thesis method alone (--fast) and with the
model refinement, and scores the maps against the truth over the case's
pixels: fiber-axis angle error (sign-invariant) median and p95, highlight
width / k_d / k_f relative error medians, and the share of pixels whose
re-render under 200 held-out hemisphere directions is within 5% and 15%, and
the same from any view (lab.evaluate.anyview_rerender_error: 60 view
directions up to 70 degrees off the normal, each under 60 held-out lights).
``--backend``: the fit's kernels (fitter.kernels; default numpy, the reference). Prints a Markdown
table, then one JSON line.
"""
import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from lab import evaluate
from fitter import fitting, pipeline
from fitter.sim import rig, simulate, synth

STEEP_22_28 = dataclasses.replace(synth.NOISE_PRESETS["steep"], slope_deg=(20.0, 30.0))
CASES = {
    # name: (preset, rig options, pitch, which pixels are scored)
    "oak, planar": ("oak", {}, 1e-5, "planar"),
    "walnut, planar": ("walnut", {}, 1e-5, "planar"),
    "maple, planar": ("maple", {}, 1e-5, "planar"),
    "mahogany, planar": ("mahogany", {}, 1e-5, "planar"),
    "oak, LED hoop + pinhole, radiance": ("oak", dict(camera="pinhole", camera_height_m=0.4, values="radiance",
                                                      intensity=0.05), 5e-4, "planar"),
    "tilted 10-28 deg": ("tilted", {}, 1e-5, "all"),
    "steep 10-30 deg": ("steep", {}, 1e-5, "all"),
    "steep 22-28 deg": (STEEP_22_28, {}, 1e-5, "all"),
    # One ring cannot fix these axes (tests/bench/steep_diagnosis.py); a grazing second ring can.
    "steep 22-28 deg, + 50 LEDs at 75": (STEEP_22_28, dict(rings=[rig.Ring(count=100, incidence_deg=60),
                                                                  rig.Ring(count=50, incidence_deg=75)]), 1e-5, "all"),
    "maple, curly figure": ("maple", {}, 1e-5, "all"),
    "mahogany, ribbon figure": ("mahogany", {}, 1e-5, "all"),
}
METHODS = {"thesis": fitting.thesis_options(), "thesis+LM": fitting.FitOptions()}


def run(size, noise, seed, workdir, backend="numpy"):
    rows = []
    for name, (preset, rig_options, pitch, region_kind) in CASES.items():
        truth = synth.synthesize(synth.NOISE_PRESETS[preset] if isinstance(preset, str) else preset, seed, size, size, pitch)   # the table's presets
        capture = Path(workdir) / name.replace(" ", "_").replace(",", "").replace("+", "")
        simulate.simulate(truth, rig.Rig(width=size, height=size, pixel_pitch_m=pitch, seed=seed, **rig_options),
                          simulate.Noise(relative=noise, seed=seed), capture, dtype="float")
        elevation = np.degrees(np.arcsin(truth.fiber_direction[..., 2]))
        region = elevation <= 12.0 if region_kind == "planar" else np.ones_like(elevation, bool)
        for method, options in METHODS.items():
            start = time.perf_counter()
            maps, report = pipeline.fit_capture(capture, None, options, run=pipeline.RunOptions(backend=backend))
            row = {"case": name, "method": method, "seconds": round(time.perf_counter() - start, 2)}
            row.update(evaluate.score(maps, truth, region, anyview=True))
            row["fit_cases"] = report["fit_cases"]
            rows.append(row)
            print(f"# {name:<36} {method:<9} fiber {row['fiber_deg_median']:.3f}/{row['fiber_deg_p95']:.3f} deg, "
                  f"any view {100 * row['anyview_under_5pct']:.1f}%/{100 * row['anyview_under_15pct']:.1f}%, "
                  f"{row['seconds']} s", file=sys.stderr)
    return rows


def table(rows):
    lines = ["| case | method | fiber median | fiber p95 | width | k_d | k_f | re-render <5% | <15% "
             "| any view <5% | <15% | fit s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['method']} | {r['fiber_deg_median']:.3f} deg | {r['fiber_deg_p95']:.3f} deg | "
                     f"{100 * r['width_rel_median']:.2f}% | {100 * r['diffuse_rel_median']:.2f}% | "
                     f"{100 * r['fiber_color_rel_median']:.2f}% | {100 * r['rerender_under_5pct']:.1f}% | "
                     f"{100 * r['rerender_under_15pct']:.1f}% | {100 * r['anyview_under_5pct']:.1f}% | "
                     f"{100 * r['anyview_under_15pct']:.1f}% | {r['seconds']:.2f} |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--noise", type=float, default=0.02)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", choices=("numpy", "llvm", "cuda", "auto"), default="numpy")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="woodscan-accuracy-") as workdir:
        rows = run(args.size, args.noise, args.seed, workdir, args.backend)
    print(f"size {args.size} x {args.size}, noise {args.noise}, 100 LEDs at 60 degrees, seed {args.seed}, "
          f"kernels {args.backend}\n")
    print(table(rows))
    print(json.dumps({"size": args.size, "noise": args.noise, "rows": rows}))


if __name__ == "__main__":
    main()
