"""Speed and memory of the fitter (issue 2, section 7).

    .venv/bin/python tests/bench/fit_speed.py [--size 1024] [--lights 100] [--backend numpy llvm]

Simulates (once, cached under out/bench/) a SIZE x SIZE capture with 100 LEDs
(half-float EXR, as a camera pipeline would write), then runs, each in its own
process so that peak memory is its own:
- decode only (the issue's baseline): every image of the stack read whole
  with OpenImageIO as half floats and dropped, with one thread and with
  OpenImageIO's default of one per core;
- read as the fitter reads, in one process: every band of every image read
  exactly as the fitter reads it (``BandSource(capture).read``: the decode
  in bands plus the layout the fit works on), nothing else; and in two
  processes at once, each reading half of the tiles the fitter's worker
  processes read (fitter.pipeline.workers.tiles);
- ``fit --fast`` (thesis method) and ``fit`` (with the model refinement), as
  the command line runs them: worker processes, maps streamed to the folder.
Peak memory of a fit is its parent's plus each worker's peak (VmHWM).
With several ``--backend`` (the fit's kernels, fitter.kernels) every fit runs once per backend,
the backends interleaved round by round, against the same decode. The load average
(/proc/loadavg) before and after is printed with the figures: the machine may be shared.
Prints a Markdown table, then one JSON line.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

# peak_rss_mb: VmHWM, this process's own peak (ru_maxrss would carry the parent's across exec).
DECODE = """
import sys, time, json
sys.path.insert(0, {root!r})
from fitter import formats, pipeline
from fitter.acquire.calibrate import BandSource
from fitter.pipeline import peak_rss_mb
pipeline.keep_freed_memory()          # as the fitter's worker processes do
capture = formats.load_capture({capture!r})
run = pipeline.RunOptions()
parts = pipeline.tiles(capture, run, workers=2, per_worker=32)[{part}::{parts}]
rows = pipeline.band_rows(capture, run)
start = time.perf_counter()
with BandSource(capture) as bands:
    for r0, r1 in parts:
        for b in range(r0, r1, rows):
            bands.read(b, min(r1, b + rows))
seconds = time.perf_counter() - start
print(json.dumps({{"seconds": seconds, "peak_rss_mb": peak_rss_mb()}}))
"""

RAW_DECODE = """
import sys, time, json
sys.path.insert(0, {root!r})
import OpenImageIO as oiio
from fitter import formats
from fitter.pipeline import peak_rss_mb
capture = formats.load_capture({capture!r})
oiio.attribute("threads", {threads})
oiio.attribute("exr_threads", {threads})
start = time.perf_counter()
for light in capture.lights:
    for file, _ in light.sources:
        image = oiio.ImageInput.open(str(capture.folder / file))
        image.read_image(0, 0, 0, 3, "half")
        image.close()
seconds = time.perf_counter() - start
print(json.dumps({{"seconds": seconds, "peak_rss_mb": peak_rss_mb()}}))
"""

FIT = """
import sys, time, json
sys.path.insert(0, {root!r})
from fitter import fitting, pipeline
from fitter.pipeline import peak_rss_mb
options = fitting.thesis_options() if {fast} else fitting.FitOptions()
start = time.perf_counter()
_, report = pipeline.fit_capture({capture!r}, {output!r}, options, keep_maps=False,
                                 run=pipeline.RunOptions(backend={backend!r}))
seconds = time.perf_counter() - start
workers = report.get("parallel", {{"processes": 0, "worker_peak_rss_mb_max": 0}})
print(json.dumps({{"seconds": seconds, "read_s": report["timings"]["read_s"],
                  "peak_rss_mb": peak_rss_mb() + workers["processes"] * workers["worker_peak_rss_mb_max"]}}))
"""


def load_average():
    """The 1-minute load average (the machine may be shared), or None where /proc is missing."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return None


def run_children(codes):
    """Run child scripts at once: (wall seconds of all, their results)."""
    start = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for code in codes]
    outs = [proc.communicate()[0] for proc in procs]
    if any(proc.returncode for proc in procs):
        raise SystemExit("a benchmark child failed")
    return time.perf_counter() - start, [json.loads(out.strip().splitlines()[-1]) for out in outs]


def run_child(code):
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def cached_capture(size=1024, lights=100):
    """The capture ``ensure_capture`` made, for the benches that time parts of its fit."""
    folder = ROOT / "out" / "bench" / f"speed_{size}_{lights}"
    if not (folder / "capture.json").is_file():
        sys.exit(f"{folder}: run tests/bench/fit_speed.py first")
    return folder


def ensure_capture(size, lights):
    folder = ROOT / "out" / "bench" / f"speed_{size}_{lights}"
    if not (folder / "capture.json").is_file():
        from fitter.sim import rig, simulate, synth
        print(f"# simulating {size} x {size} x {lights} -> {folder}", file=sys.stderr)
        maps = synth.synthesize("oak", 0, size, size)
        simulate.simulate(maps, rig.Rig(rings=[rig.Ring(count=lights)], width=size, height=size),
                          simulate.Noise(relative=0.02), folder, dtype="half")
    return folder


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs="+", default=[1024])
    parser.add_argument("--lights", type=int, default=100)
    parser.add_argument("--backend", nargs="+", default=["numpy"], choices=("numpy", "llvm", "cuda", "auto"),
                        help="the fit's kernels; several: side by side, interleaved")
    args = parser.parse_args()
    results = []
    for size in args.size:
        capture = str(ensure_capture(size, args.lights))
        load_before = load_average()
        output = str(ROOT / "out" / "bench" / f"speed_{size}_maps")
        # The best of several runs: this machine is shared, and the minimum is the run
        # least disturbed by other work (decode three times, --fast twice, refined once).
        raw = {threads: min((run_child(RAW_DECODE.format(root=str(ROOT), capture=capture, threads=threads))
                             for _ in range(3)), key=lambda r: r["seconds"])["seconds"] for threads in (1, 0)}
        one = min((run_child(DECODE.format(root=str(ROOT), capture=capture, part=0, parts=1)) for _ in range(3)),
                  key=lambda r: r["seconds"])
        # Two at once: the slower one's own reading time (interpreter start-up left out).
        two = min((run_children([DECODE.format(root=str(ROOT), capture=capture, part=k, parts=2) for k in range(2)])[1]
                   for _ in range(3)), key=lambda r: max(c["seconds"] for c in r))
        row = {"size": size, "lights": args.lights, "pixels": size * size,
               "raw_decode_1thread_s": round(raw[1], 2), "raw_decode_s": round(raw[0], 2),
               "decode_s": round(one["seconds"], 2),
               "decode_peak_rss_mb": round(one["peak_rss_mb"]), "decode2_s": round(max(c["seconds"] for c in two), 2),
               "decode2_peak_rss_mb": round(sum(c["peak_rss_mb"] for c in two))}
        decode = {"seconds": one["seconds"]}
        for name, fast in (("fast", True), ("full", False)):
            runs = {backend: [] for backend in args.backend}
            for _ in range(2 if fast else 1):                   # backends interleaved round by round
                for backend in args.backend:
                    runs[backend].append(run_child(FIT.format(root=str(ROOT), capture=capture, output=output,
                                                              fast=fast, backend=backend)))
            for backend in args.backend:
                result = min(runs[backend], key=lambda r: r["seconds"])
                key = name if backend == args.backend[0] and len(args.backend) == 1 else f"{name}_{backend}"
                row[f"{key}_s"] = round(result["seconds"], 2)
                row[f"{key}_px_per_s"] = round(size * size / result["seconds"])
                row[f"{key}_over_raw_decode_1thread"] = round(result["seconds"] / raw[1], 2)
                row[f"{key}_over_raw_decode"] = round(result["seconds"] / raw[0], 2)
                row[f"{key}_over_decode"] = round(result["seconds"] / decode["seconds"], 2)
                row[f"{key}_over_decode2"] = round(result["seconds"] / row["decode2_s"], 2)
                row[f"{key}_peak_rss_mb"] = round(result["peak_rss_mb"])
                print(f"# {size}: {name} {backend} {result['seconds']:.1f} s", file=sys.stderr)
        row["loadavg_before_after"] = [load_before, load_average()]
        results.append(row)
    names = ["fast", "full"] if len(args.backend) == 1 else [f"{n}_{b}" for b in args.backend for n in ("fast", "full")]
    print("| capture | kernels | decode only, 1 thread / 2 | read as the fitter reads, 1 process / 2 | fit --fast "
          "| fit (refined) | peak RSS: read 1 / 2, fast, full | load average before, after |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        for backend in args.backend:
            fast, full = (n for n in names if len(args.backend) == 1 or n.endswith("_" + backend))
            ratio = lambda n: f"{r[n + '_over_raw_decode_1thread']}x / {r[n + '_over_raw_decode']}x"  # noqa: E731
            print(f"| {r['size']} x {r['size']} x {r['lights']} | {backend} | {r['raw_decode_1thread_s']} / "
                  f"{r['raw_decode_s']} s | {r['decode_s']} / {r['decode2_s']} s | {r[fast + '_s']} s "
                  f"({r[fast + '_px_per_s']} px/s; {ratio(fast)}) | {r[full + '_s']} s ({r[full + '_px_per_s']} px/s; "
                  f"{ratio(full)}) | {r['decode_peak_rss_mb']} / {r['decode2_peak_rss_mb']}, {r[fast + '_peak_rss_mb']}, "
                  f"{r[full + '_peak_rss_mb']} MB | {r['loadavg_before_after'][0]}, {r['loadavg_before_after'][1]} |")
    print(json.dumps({"results": results}))


if __name__ == "__main__":
    main()
