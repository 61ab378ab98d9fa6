"""Peak memory and time of a large fit (issue 6): the fitter and the simulator stream.

    .venv/bin/python tests/bench/fit_large.py [--size 4096] [--lights 100] [--brackets 0] [--fast] [--tile K] [--no-fill] [--backend numpy]

Simulates (cached under out/bench/large-*) a SIZE x SIZE capture with LIGHTS
LEDs on the 60 degree ring, one light at a time (half EXR, or with
``--brackets N`` N 8-bit PNG exposures per light plus a white reference),
then fits it as ``fit -o`` does (worker processes, maps streamed to the
folder). Each step runs in its own process and reports its own peak
resident memory (VmHWM from /proc/self/status; ru_maxrss would be inherited
across exec), a fit its parent's plus each worker's. Prints one JSON line
per step.

``--tile K`` builds the SIZE x SIZE capture from the simulated (SIZE/K)^2 one
by repeating each image K x K (the simulator renders a 16 MP light in ~35 s on
a shared 2-core machine, so 100 lights take an hour); the fitter's time and
memory do not depend on what the pixels show.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

STEP = """
import sys, time, json
sys.path.insert(0, {root!r})
from fitter import fitting, pipeline
from fitter.pipeline import peak_rss_mb
from fitter.sim import rig, simulate, synth
start = time.perf_counter()
if {step!r} == "simulate":
    maps = synth.synthesize("oak", 0, {size}, {size})
    the_rig = rig.Rig(rings=[rig.Ring(count={lights})], width={size}, height={size})
    photo = simulate.Photography(brackets={brackets}, white_albedo=(0.8, 0.8, 0.8) if {brackets} else None)
    simulate.simulate(maps, the_rig, simulate.Noise(relative=0.02), {capture!r}, photography=photo)
    extra = {{}}
else:
    options = fitting.thesis_options(fill_matte={fill}) if {fast} else fitting.FitOptions(fill_matte={fill})
    _, report = pipeline.fit_capture({capture!r}, {output!r}, options, keep_maps=False,   # as `fit -o` does
                                     run=pipeline.RunOptions(backend={backend!r}))
    workers = report.get("parallel", {{"processes": 0, "worker_peak_rss_mb_max": 0}})
    extra = {{"pixels_per_second": report["pixels_per_second"], "read_s": report["timings"]["read_s"],
              "processes": workers["processes"], "parent_peak_rss_mb": round(peak_rss_mb(), 1),
              "worker_peak_rss_mb": workers["worker_peak_rss_mb_max"], "backend": report["backend"]["name"]}}
# A fit's peak is its parent's plus each worker's.
peak = peak_rss_mb() + (extra.get("processes", 0) * extra.get("worker_peak_rss_mb", 0))
print(json.dumps({{"step": {step!r}, "seconds": round(time.perf_counter() - start, 1),
                  "peak_rss_mb": round(peak, 1), **extra}}))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=4096)
    parser.add_argument("--lights", type=int, default=100)
    parser.add_argument("--brackets", type=int, default=0)
    parser.add_argument("--fast", action="store_true", help="thesis method only (fit --fast)")
    parser.add_argument("--no-fill", action="store_true", help="fit without the whole-image matte fill")
    parser.add_argument("--tile", type=int, default=1, help="repeat a (SIZE/K)^2 simulated capture K x K")
    parser.add_argument("--backend", default="numpy", choices=("numpy", "llvm", "cuda", "auto"),
                        help="the fit's kernels (fitter.kernels); a GPU's figure: --backend cuda")
    args = parser.parse_args()
    capture = ROOT / "out" / "bench" / f"large-{args.size}-{args.lights}-b{args.brackets}"
    if args.tile > 1:
        capture = capture.with_name(capture.name + f"-tiled{args.tile}")
        if not (capture / "capture.json").is_file():
            tile(capture.with_name(f"large-{args.size // args.tile}-{args.lights}-b{args.brackets}"), capture, args.tile)
    steps = [] if (capture / "capture.json").is_file() else ["simulate"]
    for step in steps + ["fit"]:
        code = STEP.format(root=str(ROOT), step=step, size=args.size, lights=args.lights,
                           brackets=args.brackets, fast=args.fast, capture=str(capture), fill=not args.no_fill,
                           output=str(capture.with_name(capture.name + "-maps")), backend=args.backend)
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if result.returncode:
            sys.exit(f"{step} failed:\n{result.stderr}")
        line = json.loads(result.stdout.strip().splitlines()[-1])
        line.update(size=args.size, lights=args.lights, brackets=args.brackets, fast=args.fast,
                    fill_matte=not args.no_fill, tile=args.tile)
        print(json.dumps(line), flush=True)


def tile(source, target, k):
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from fitter import formats
    if not (source / "capture.json").is_file():
        sys.exit(f"{source}: simulate it first (fit_large.py without --tile, at the smaller size)")
    capture = formats.load_capture(source)
    assert not any(light.exposures for light in capture.lights), "tiling is for EXR captures"
    with formats.atomic_folder(target) as staging:
        for light in capture.lights:
            image = formats.read_image(source / light.file)
            formats.write_image(staging / light.file, np.tile(image, (k, k, 1)))
        capture.width, capture.height = capture.width * k, capture.height * k
        capture.extra = {"tiled_from": str(source), "tile": k}
        formats.write_capture_json(capture, staging)


if __name__ == "__main__":
    main()
