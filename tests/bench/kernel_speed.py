"""The fit's kernels on each backend (fitter.kernels, issue 18): one band, one thread, interleaved.

    .venv/bin/python tests/bench/kernel_speed.py [--backend numpy llvm] [--rounds 5] [--bands 2]

Part 1: every kernel on one band of 8192 pixels x 100 LEDs of random data (as tests/test_kernels.py
makes it), each backend in turn, ``--rounds`` times; the minimum per kernel. Part 2: ``--bands``
bands of the cached 1024 x 1024 x 100 capture of ``fit_speed.py`` (rows 256 on) fitted in this
process as a worker fits them (one thread, band after band), ``fit --fast`` and the refined fit,
the backends interleaved round by round; the minimum milliseconds per band. The machine may be
shared: the load average is printed before and after. Prints a Markdown table, then one JSON line.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_speed import cached_capture, load_average  # noqa: E402
from fitter import fitting, formats, kernels, pipeline  # noqa: E402
from fitter.pipeline import workers  # noqa: E402


def kernel_calls(band):
    s_in, s_out, t_io, signal, (az, el, lb), _ = band
    return {"lobe": lambda k: k.lobe(s_in, s_out, az, el, lb),
            "colour_sums": lambda k: k.colour_sums(s_in, s_out, t_io, signal, az, el, lb),
            "width_sums (5 widths)": lambda k: k.width_sums(s_in, s_out, t_io, signal, az, el, (0.04, 0.07, 0.12, 0.2, 0.34)),
            "lm_system": lambda k: k.lm_system(s_in, s_out, t_io, signal, az, el, lb),
            "signal_stats": lambda k: k.signal_stats(signal, t_io)}


def best(run, rounds, backends):
    """{backend: minimum seconds} of run(backend), the backends interleaved round by round."""
    times = {b: [] for b in backends}
    for _ in range(rounds):
        for b in backends:
            start = time.perf_counter()
            run(b)
            times[b].append(time.perf_counter() - start)
    return {b: min(t) for b, t in times.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", nargs="+", default=["numpy", "llvm"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--bands", type=int, default=2)
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "tests"))
    from test_kernels import random_band
    workers.keep_freed_memory()
    kernels.set_threads(1)
    loaded = {b: kernels.load(b) for b in args.backend}
    load_before = load_average()
    rows = []
    for name, call in kernel_calls(random_band(pixels=8192)).items():
        for b in args.backend:
            call(loaded[b])                              # compile (or load from Dr.Jit's cache) first
        result = best(lambda b: call(loaded[b]), args.rounds, args.backend)
        rows.append({"what": f"kernel {name}", **{b: round(1000 * s, 2) for b, s in result.items()}})
    capture = formats.load_capture(cached_capture())
    run = {b: pipeline.RunOptions(backend=b) for b in args.backend}
    rows_per_band = pipeline.band_rows(capture, pipeline.RunOptions())
    from fitter.acquire.calibrate import BandSource
    with BandSource(capture) as source:
        for label, options in (("band, fit --fast", fitting.thesis_options()), ("band, refined fit", fitting.FitOptions())):
            for b in args.backend:
                pipeline.fit_rows(capture, 0, rows_per_band, options, overlap=False, bands=source, run=run[b])
            end = 256 + rows_per_band * args.bands
            result = best(lambda b: pipeline.fit_rows(capture, 256, end, options, overlap=False, bands=source,
                                                      run=run[b]), max(1, args.rounds // 2), args.backend)
            rows.append({"what": label, **{b: round(1000 * s / args.bands, 1) for b, s in result.items()}})
    loads = [load_before, load_average()]
    print(f"one thread; load average before, after: {loads[0]}, {loads[1]}\n")
    print("| what (ms) | " + " | ".join(args.backend) + " |")
    print("|---|" + "---|" * len(args.backend))
    for r in rows:
        print(f"| {r['what']} | " + " | ".join(str(r[b]) for b in args.backend) + " |")
    print(json.dumps({"rows": rows, "loadavg_before_after": loads}))


if __name__ == "__main__":
    main()
