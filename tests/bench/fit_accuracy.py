"""Accuracy of the fitter against the truth on simulated captures (issue 2, section 6; issue 16).

    .venv/bin/python tests/bench/fit_accuracy.py [--size 96] [--wood-size 128] [--noise 0.02] [--cases wood] [--backend numpy]

Two kinds of case. The regression rows are the noise generator's presets
(synth.NOISE_PRESETS: smooth maps, matte stains) at 10 um, --size pixels, the
rows the method's targets were set on. The wood rows are the anatomical presets
(synth.PRESETS, docs/wood.md) at their own pitch (50 um), a --wood-size crop at
the centre of the preset's 10 x 10 cm board, scored over every pixel with a fiber
highlight and split by pixel class (pores, rays, clear wood below and above 12
degrees of fiber elevation). --cases picks rows: "noise", "wood", or names
(comma-separated substrings of the case names). --backend: the fit's kernels (fitter.kernels;
default numpy, the reference).

Each case simulates a preset under 100 LEDs on one ring at 60 degrees (one case adds a
second ring) with the given noise, fits it with the thesis method alone (--fast) and with the
model refinement, and scores the maps against the truth over the case's
pixels: fiber-axis angle error (sign-invariant) median and p95, highlight
width / k_d / k_f relative error medians, and the share of pixels whose
re-render under 200 held-out hemisphere directions is within 5% and 15%, and
the same from any view (lab.evaluate.anyview_rerender_error: 60 view
directions up to 70 degrees off the normal, each under 60 held-out lights).
Prints a Markdown table, then one JSON line.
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
from fitter.sim import rig, simulate, synth, wood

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
# The anatomical presets at their physical pitch (None: the preset's, 50 um), every fiber pixel scored.
WOOD_CASES = {f"{name} (wood)": (name, {}, None, "all") for name in synth.PRESETS}
METHODS = {"thesis": fitting.thesis_options(), "thesis+LM": fitting.FitOptions()}


def pixel_classes(preset, seed, size, truth):
    """Boolean maps of a wood case's pixel classes: touched by a vessel (pore), by a ray, clear wood with
    the fiber within 12 degrees of the surface (planar) or steeper (steep)."""
    fields = wood.generate_rows(preset, seed, size, size, truth.pixel_pitch_m, 0, size)
    pore = fields["_pore"] > 0.02
    ray = (fields["_ray"] > 0.02) & ~pore
    steep = np.degrees(np.arcsin(np.abs(truth.fiber_direction[..., 2]))) > 12.0
    return {"pore": pore, "ray": ray, "clear, planar": ~pore & ~ray & ~steep, "clear, steep": ~pore & ~ray & steep}


def split(maps, truth, region, classes, seen):
    """Per class: share of the scored pixels, fiber median/p95, width and k_f medians, any view <5%."""
    fiber = region & (truth.fiber_color.mean(-1) > 0)
    angle = evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)
    width = evaluate.relative_error(maps.highlight_width, truth.highlight_width)
    k_f = evaluate.relative_error(maps.fiber_color, truth.fiber_color)
    out = {}
    for name, mask in classes.items():
        m = mask & fiber
        if not m.any():
            continue
        out[name] = {"share": float(m.sum() / fiber.sum()), "fiber_deg_median": float(np.median(angle[m])),
                     "fiber_deg_p95": float(np.percentile(angle[m], 95)),
                     "width_rel_median": float(np.median(width[m])),
                     "fiber_color_rel_median": float(np.median(k_f[m])),
                     "anyview_under_5pct": float(np.mean(seen[m] < 0.05))}
    return out


def run(cases, size, wood_size, noise, seed, workdir, backend="numpy"):
    rows = []
    for name, (preset, rig_options, pitch, region_kind) in cases.items():
        anatomical = name in WOOD_CASES
        n = wood_size if anatomical else size
        if anatomical:
            truth = synth.synthesize(preset, seed, n, n, pitch)          # the preset's own pitch: real size
        else:                                                            # the regression rows' noise presets
            truth = synth.synthesize(synth.NOISE_PRESETS[preset] if isinstance(preset, str) else preset,
                                     seed, n, n, pitch)
        truth = simulate.shaded_truth(truth)                     # simulated flat: no normal map
        capture = Path(workdir) / name.replace(" ", "_").replace(",", "").replace("+", "").replace("(", "").replace(")", "")
        simulate.simulate(truth, rig.Rig(width=n, height=n, pixel_pitch_m=truth.pixel_pitch_m, seed=seed, **rig_options),
                          simulate.Noise(relative=noise, seed=seed), capture, dtype="float")
        elevation = np.degrees(np.arcsin(truth.fiber_direction[..., 2]))
        region = elevation <= 12.0 if region_kind == "planar" else np.ones_like(elevation, bool)
        classes = pixel_classes(preset, seed, n, truth) if anatomical else None
        for method, options in METHODS.items():
            start = time.perf_counter()
            maps, report = pipeline.fit_capture(capture, None, options, run=pipeline.RunOptions(backend=backend))
            row = {"case": name, "method": method, "size": n, "pitch_m": truth.pixel_pitch_m,
                   "seconds": round(time.perf_counter() - start, 2)}
            row.update(evaluate.score(maps, truth, region))
            seen = evaluate.anyview_rerender_error(maps, truth)
            fiber = region & (truth.fiber_color.mean(-1) > 0)
            row["anyview_under_5pct"] = float(np.mean(seen[fiber] < 0.05))
            row["anyview_under_15pct"] = float(np.mean(seen[fiber] < 0.15))
            row["unscored_matte"] = int((region & ~fiber).sum())     # no fiber highlight in the truth
            if classes is not None:
                row["classes"] = split(maps, truth, region, classes, seen)
            row["fit_cases"] = report["fit_cases"]
            rows.append(row)
            print(f"# {name:<36} {method:<9} fiber {row['fiber_deg_median']:.3f}/{row['fiber_deg_p95']:.3f} deg, "
                  f"any view {100 * row['anyview_under_5pct']:.1f}%/{100 * row['anyview_under_15pct']:.1f}%, "
                  f"{row['seconds']} s", file=sys.stderr, flush=True)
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


def class_table(rows):
    lines = ["| case | method | pixel class | share | fiber median | fiber p95 | width | k_f | any view <5% |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for name, c in r.get("classes", {}).items():
            lines.append(f"| {r['case']} | {r['method']} | {name} | {100 * c['share']:.1f}% | "
                         f"{c['fiber_deg_median']:.3f} deg | {c['fiber_deg_p95']:.3f} deg | "
                         f"{100 * c['width_rel_median']:.2f}% | {100 * c['fiber_color_rel_median']:.2f}% | "
                         f"{100 * c['anyview_under_5pct']:.1f}% |")
    return "\n".join(lines)


def pick(selection):
    """The cases of --cases: all, noise, wood, or comma-separated substrings of case names."""
    everything = {**CASES, **WOOD_CASES}
    if selection in (None, "all"):
        return everything
    if selection == "noise":
        return dict(CASES)
    if selection == "wood":
        return dict(WOOD_CASES)
    words = [w.strip() for w in selection.split(",") if w.strip()]
    chosen = {name: case for name, case in everything.items() if any(w in name for w in words)}
    if not chosen:
        raise SystemExit(f"fit_accuracy.py: --cases {selection!r} matches no case; cases: {', '.join(everything)}")
    return chosen


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96, help="the noise presets' size (10 um pixels)")
    parser.add_argument("--wood-size", type=int, default=128, help="the wood presets' crop (their own pitch)")
    parser.add_argument("--noise", type=float, default=0.02)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cases", default="all", help="all | noise | wood | comma-separated parts of case names")
    parser.add_argument("--backend", choices=("numpy", "llvm", "cuda", "auto"), default="numpy")
    args = parser.parse_args()
    cases = pick(args.cases)
    with tempfile.TemporaryDirectory(prefix="woodscan-accuracy-") as workdir:
        rows = run(cases, args.size, args.wood_size, args.noise, args.seed, workdir, args.backend)
    print(f"noise presets {args.size} x {args.size} at 10 um, wood presets {args.wood_size} x {args.wood_size} "
          f"at their pitch; noise {args.noise}, 100 LEDs at 60 degrees, seed {args.seed}, kernels {args.backend}\n")
    print(table(rows))
    if any("classes" in r for r in rows):
        print()
        print(class_table(rows))
    print(json.dumps({"size": args.size, "wood_size": args.wood_size, "noise": args.noise, "rows": rows}))


if __name__ == "__main__":
    main()
