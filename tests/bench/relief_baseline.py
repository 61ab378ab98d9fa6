"""How today's fitter (which assumes a flat sample) does on captures with relief and shadows, against
the same samples without them: the baseline of issue 17.

    .venv/bin/python tests/bench/relief_baseline.py [--size 128] [--pitch 2e-5] [--noise 0.02]
        [-o out/relief_baseline.json]

Each preset is simulated (NumPy, 100 LEDs at 60 degrees, seed 0) flat, with --relief, with
--relief --shadows, and with --relief and with both at --relief-scale 4; each capture is fitted with the default
method (thesis + Levenberg-Marquardt) and scored against its truth (lab.evaluate.score) over two
regions: every pixel with a fiber highlight, and the pixels whose normal is tilted by more than
2 degrees ("tilted"). The share of pixels the fit calls diffuse (fit_case 0) and the median
fit_error are over the whole image. Prints a Markdown table, then writes JSON.
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from fitter import fitting, geometry, pipeline  # noqa: E402
from fitter.sim import relief, rig, simulate, synth  # noqa: E402
from lab import evaluate  # noqa: E402

PRESETS = ("oak_quartered", "walnut", "maple", "mahogany")
SCORES = ("pixels", "fiber_deg_median", "fiber_deg_p95", "width_rel_median", "diffuse_rel_median",
          "fiber_color_rel_median", "rerender_under_5pct", "rerender_under_15pct")
CONDITIONS = {   # name: relief.Relief or None
    "flat": None,
    "relief": relief.Relief(),
    "relief + shadows": relief.Relief(shadows=True),
    "relief x4": relief.Relief(scale=4.0),
    "relief x4 + shadows": relief.Relief(shadows=True, scale=4.0),
}


def run(size, pitch, noise, workdir):
    rows = []
    for preset in PRESETS:
        base = synth.synthesize(preset, 0, size, size, pitch)
        for condition, surface in CONDITIONS.items():
            capture = Path(workdir) / f"{preset}_{condition.replace(' ', '_').replace('+', '')}"
            simulate.simulate(base, rig.Rig(width=size, height=size, pixel_pitch_m=pitch), simulate.Noise(relative=noise),
                              capture, dtype="float", surface=surface)
            truth = relief.scaled(base, surface.scale) if surface is not None else base
            tilt = np.degrees(np.arccos(np.clip(geometry.decode_normal(truth.extra["normal"])[..., 2], -1, 1)))
            start = time.perf_counter()
            maps, report = pipeline.fit_capture(capture, None, fitting.FitOptions())
            row = {"preset": preset, "condition": condition, "fit_s": round(time.perf_counter() - start, 2),
                   "tilted_share": float(np.mean(tilt > 2.0)),
                   "diffuse_share": report["fit_cases"]["diffuse"],
                   "fit_error_median": float(np.median(maps.extra["fit_error"]))}
            for region_name, region in (("all", None), ("tilted", tilt > 2.0)):
                fibrous = truth.fiber_color.mean(-1) > 0
                if not (fibrous if region is None else fibrous & region).any():
                    row.update({f"{region_name}_{k}": float("nan") for k in SCORES})
                    continue
                scored = evaluate.score(maps, truth, region)
                row.update({f"{region_name}_{k}": v for k, v in scored.items()})
            # The diffuse colour over every tilted pixel, fibrous or not (pores have little k_f).
            kd = evaluate.relative_error(maps.diffuse, truth.diffuse)[tilt > 2.0]
            row["tilted_any_diffuse_rel_median"] = float(np.median(kd)) if kd.size else float("nan")
            row["tilted_diffuse_share"] = float(np.mean(maps.extra["fit_case"][tilt > 2.0] == 0)) \
                if kd.size else float("nan")
            row["tilted_fit_error_median"] = float(np.median(maps.extra["fit_error"][tilt > 2.0])) \
                if kd.size else float("nan")
            rows.append(row)
            print(f"# {preset:<14} {condition:<20} fiber {row['all_fiber_deg_median']:.2f} deg, tilted "
                  f"{row['tilted_fiber_deg_median']:.2f} deg, diffuse {100 * row['diffuse_share']:.1f}%",
                  file=sys.stderr)
    return rows


def table(rows):
    lines = ["| preset | capture | tilted > 2 deg | fiber median (p95), all | k_d | k_f "
             "| fiber median (p95), tilted | k_f, tilted | k_d, all tilted | called diffuse: all, tilted "
             "| fit_error median: all, tilted |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['preset']} | {r['condition']} | {100 * r['tilted_share']:.1f}% "
            f"| {r['all_fiber_deg_median']:.2f} ({r['all_fiber_deg_p95']:.1f}) deg "
            f"| {100 * r['all_diffuse_rel_median']:.1f}% | {100 * r['all_fiber_color_rel_median']:.1f}% "
            f"| {r['tilted_fiber_deg_median']:.2f} ({r['tilted_fiber_deg_p95']:.1f}) deg "
            f"| {100 * r['tilted_fiber_color_rel_median']:.1f}% | {100 * r['tilted_any_diffuse_rel_median']:.1f}% "
            f"| {100 * r['diffuse_share']:.1f}%, {100 * r['tilted_diffuse_share']:.1f}% "
            f"| {100 * r['fit_error_median']:.1f}%, {100 * r['tilted_fit_error_median']:.1f}% |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--pitch", type=float, default=2e-5)
    parser.add_argument("--noise", type=float, default=0.02)
    parser.add_argument("-o", "--output", default=str(ROOT / "out" / "relief_baseline.json"))
    args = parser.parse_args()
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as work:
        rows = run(args.size, args.pitch, args.noise, work)
    print(table(rows))
    doc = {"size": args.size, "pitch": args.pitch, "noise": args.noise, "load_average": [load, os.getloadavg()],
           "rows": rows}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps({"wrote": args.output, "cases": len(rows)}))


if __name__ == "__main__":
    main()
