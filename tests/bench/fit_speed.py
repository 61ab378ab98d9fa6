"""Speed and memory of the fitter (issue 2, section 7).

    .venv/bin/python tests/bench/fit_speed.py [--size 1024] [--lights 100]

Simulates (once, cached under out/bench/) a SIZE x SIZE capture with 100 LEDs
(half-float EXR, as a camera pipeline would write), then runs, each in its own
process so that peak memory is its own: decode only (every band of every
image read exactly as the fitter reads it), `fit --fast` (thesis method) and
`fit` (with the model refinement). Prints a Markdown table, then one JSON line.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

# VmHWM: this process's own peak (ru_maxrss would carry the parent's peak across exec).
PEAK = """
def peak_rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""

DECODE = PEAK + """
import sys, time, json, numpy as np
sys.path.insert(0, {root!r})
from fitter import fit, formats
capture = formats.load_capture({capture!r})
options = fit.FitOptions()
rows = max(1, options.chunk_pixels // capture.width)
start = time.perf_counter()
readers = capture.open_images()
for r0 in range(0, capture.height, rows):
    r1 = min(capture.height, r0 + rows)
    stack = np.empty((r1 - r0, capture.width, len(readers), 3), np.float32)
    for i, reader in enumerate(readers):
        stack[:, :, i, :] = reader.read_rows(r0, r1)
seconds = time.perf_counter() - start
print(json.dumps({{"seconds": seconds, "peak_rss_mb": peak_rss_mb()}}))
"""

FIT = PEAK + """
import sys, time, json
sys.path.insert(0, {root!r})
from fitter import fit
options = fit.thesis_options() if {fast} else fit.FitOptions()
start = time.perf_counter()
maps, report = fit.fit_capture({capture!r}, {output!r}, options)
seconds = time.perf_counter() - start
print(json.dumps({{"seconds": seconds, "read_s": report["timings"]["read_s"],
                  "peak_rss_mb": peak_rss_mb()}}))
"""


def run_child(code):
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def ensure_capture(size, lights):
    folder = ROOT / "out" / "bench" / f"speed_{size}_{lights}"
    if not (folder / "capture.json").is_file():
        from fitter import rig, simulate, synth
        print(f"# simulating {size} x {size} x {lights} -> {folder}", file=sys.stderr)
        maps = synth.synthesize("oak", 0, size, size)
        simulate.simulate(maps, rig.Rig(rings=[rig.Ring(count=lights)], width=size, height=size),
                          simulate.Noise(relative=0.02), folder, dtype="half")
    return folder


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs="+", default=[1024])
    parser.add_argument("--lights", type=int, default=100)
    args = parser.parse_args()
    results = []
    for size in args.size:
        capture = str(ensure_capture(size, args.lights))
        output = str(ROOT / "out" / "bench" / f"speed_{size}_maps")
        # The best of several runs: this machine is shared, and the minimum is the run
        # least disturbed by other work (decode three times, --fast twice, refined once).
        decode = min((run_child(DECODE.format(root=str(ROOT), capture=capture)) for _ in range(3)),
                     key=lambda r: r["seconds"])
        row = {"size": size, "lights": args.lights, "pixels": size * size, "decode_s": round(decode["seconds"], 2),
               "decode_peak_rss_mb": round(decode["peak_rss_mb"])}
        for name, fast in (("fast", True), ("full", False)):
            result = min((run_child(FIT.format(root=str(ROOT), capture=capture, output=output, fast=fast))
                          for _ in range(2 if fast else 1)), key=lambda r: r["seconds"])
            row[f"{name}_s"] = round(result["seconds"], 2)
            row[f"{name}_px_per_s"] = round(size * size / result["seconds"])
            row[f"{name}_over_decode"] = round(result["seconds"] / decode["seconds"], 2)
            row[f"{name}_peak_rss_mb"] = round(result["peak_rss_mb"])
            print(f"# {size}: {name} {result['seconds']:.1f} s", file=sys.stderr)
        results.append(row)
    print("| capture | decode only | fit --fast | fit (refined) | peak RSS decode / fast / full |")
    print("|---|---|---|---|---|")
    for r in results:
        print(f"| {r['size']} x {r['size']} x {r['lights']} | {r['decode_s']} s | {r['fast_s']} s "
              f"({r['fast_px_per_s']} px/s, {r['fast_over_decode']}x decode) | {r['full_s']} s ({r['full_px_per_s']} px/s, "
              f"{r['full_over_decode']}x decode) | {r['decode_peak_rss_mb']} / {r['fast_peak_rss_mb']} / {r['full_peak_rss_mb']} MB |")
    print(json.dumps({"results": results}))


if __name__ == "__main__":
    main()
