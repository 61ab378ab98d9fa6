"""How much a second ring helps on tilted fibers (issue 6).

    .venv/bin/python tests/bench/two_rings.py [--size 48] [--seeds 2]

Simulates the "tilted" preset with its slope of grain widened to 5-40 degrees with
2% noise under four rigs: the thesis ring (100 LEDs at 60 degrees), that ring
plus 50 LEDs at 40 or at 75 degrees, and 60 + 40 LEDs at 60 and 75 degrees
(the thesis ring's light count), fits each (all rings fitted together, fitter.fitting.ring_groups),
and prints fiber-axis and highlight-width errors per band of true fiber
elevation as a Markdown table, then one JSON line.
"""
import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from lab import evaluate
from fitter import fitting, pipeline
from fitter.sim import rig, simulate, synth

RIGS = {
    "1 ring: 100 @ 60": [rig.Ring(count=100, incidence_deg=60)],
    "2 rings: 100 @ 60 + 50 @ 40": [rig.Ring(count=100, incidence_deg=60), rig.Ring(count=50, incidence_deg=40)],
    "2 rings: 100 @ 60 + 50 @ 75": [rig.Ring(count=100, incidence_deg=60), rig.Ring(count=50, incidence_deg=75)],
    "2 rings: 60 @ 60 + 40 @ 75": [rig.Ring(count=60, incidence_deg=60), rig.Ring(count=40, incidence_deg=75)],
}
BANDS = [(0, 10), (10, 20), (20, 30), (30, 40)]
STEEP = dataclasses.replace(synth.NOISE_PRESETS["tilted"], slope_deg=(5.0, 40.0))  # the noise generator's slopes


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, rings in RIGS.items():
            angles, widths, elevations = [], [], []
            for seed in range(args.seeds):
                truth = synth.synthesize(STEEP, seed, args.size, args.size)
                truth = simulate.shaded_truth(truth)                 # simulated flat: no normal map
                the_rig = rig.Rig(rings=[rig.Ring(**vars(r)) for r in rings], width=args.size, height=args.size, seed=seed)
                folder = Path(tmp) / f"{len(results)}-{seed}"
                simulate.simulate(truth, the_rig, simulate.Noise(relative=0.02, seed=seed), folder, dtype="float")
                maps, _ = pipeline.fit_capture(folder)
                fiber = truth.fiber_color.mean(-1) > 0
                angles.append(evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)[fiber])
                widths.append(evaluate.relative_error(maps.highlight_width, truth.highlight_width)[fiber])
                elevations.append(np.degrees(np.arcsin(truth.fiber_direction[..., 2]))[fiber])
            angle, width, elevation = map(np.concatenate, (angles, widths, elevations))
            row = {"lights": sum(len(r.azimuths()) for r in rings)}
            for lo, hi in BANDS:
                sel = (elevation >= lo) & (elevation < hi)
                row[f"{lo}-{hi}"] = {"pixels": int(sel.sum()),
                                     "fiber_deg_median": float(np.median(angle[sel])) if sel.any() else None,
                                     "fiber_deg_p95": float(np.percentile(angle[sel], 95)) if sel.any() else None,
                                     "width_rel_median": float(np.median(width[sel])) if sel.any() else None}
            results[name] = row
    print("| rig | lights | " + " | ".join(f"elev {lo}-{hi} deg: axis median / p95 (deg), width median" for lo, hi in BANDS) + " |")
    print("|---|---|" + "---|" * len(BANDS))
    for name, row in results.items():
        cells = []
        for lo, hi in BANDS:
            b = row[f"{lo}-{hi}"]
            cells.append("-" if b["fiber_deg_median"] is None else
                         f"{b['fiber_deg_median']:.2f} / {b['fiber_deg_p95']:.2f}, {100 * b['width_rel_median']:.1f}% ({b['pixels']} px)")
        print(f"| {name} | {row['lights']} | " + " | ".join(cells) + " |")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
