"""Checksums of the fitted maps of the accuracy bench's captures: a refactoring must leave them
bit for bit the same.

    .venv/bin/python tests/bench/maps_checksum.py [--size 48] [-o out/maps_checksum.json]
    .venv/bin/python tests/bench/maps_checksum.py --compare out/maps_checksum.json

Simulates every case of tests/bench/fit_accuracy.py (float EXRs, seed 0), fits each with the
thesis method and with the refinement, in one process, and writes the SHA-256 of every map's
bytes. With --compare it prints the cases that differ from a saved file and exits 1 if any do.
"""
import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_accuracy import CASES, METHODS  # noqa: E402
from fitter import pipeline
from fitter.sim import rig, simulate, synth


def checksums(size, seed=0):
    out = {}
    with tempfile.TemporaryDirectory() as work:
        for name, (preset, rig_options, pitch, _) in CASES.items():
            # The noise presets on purpose: the checksums pin the fitter's output on fit_accuracy's regression rows.
            truth = synth.synthesize(synth.NOISE_PRESETS[preset] if isinstance(preset, str) else preset, seed, size, size, pitch)
            capture = Path(work) / f"case_{len(out)}"
            simulate.simulate(truth, rig.Rig(width=size, height=size, pixel_pitch_m=pitch, seed=seed, **rig_options),
                              simulate.Noise(relative=0.02, seed=seed), capture, dtype="float")
            for method, options in METHODS.items():
                maps, _ = pipeline.fit_capture(capture, None, options)
                arrays = {"diffuse": maps.diffuse, "fiber_color": maps.fiber_color,
                          "fiber_direction": maps.fiber_direction, "highlight_width": maps.highlight_width,
                          **maps.extra}
                digest = hashlib.sha256()
                for key in sorted(arrays):
                    digest.update(key.encode() + np.ascontiguousarray(arrays[key]).tobytes())
                out[f"{name} / {method}"] = digest.hexdigest()
                print(f"# {name:<36} {method:<9} {digest.hexdigest()[:16]}", file=sys.stderr)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("-o", "--output", default="out/maps_checksum.json")
    parser.add_argument("--compare", help="a saved checksum file to compare with")
    args = parser.parse_args()
    sums = checksums(args.size)
    if args.compare:
        saved = json.loads(Path(args.compare).read_text())
        differ = [k for k in saved["checksums"] if saved["checksums"][k] != sums.get(k)]
        print(f"{len(saved['checksums']) - len(differ)} of {len(saved['checksums'])} cases bit for bit the same"
              + (f"; differ: {', '.join(differ)}" if differ else ""))
        return 1 if differ or saved["size"] != args.size else 0
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps({"size": args.size, "checksums": sums}, indent=1) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
