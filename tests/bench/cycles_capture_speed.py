"""Time of the add-on's Cycles capture (Simulate Capture, Cycles, 1 sample), flat and with relief and
shadows, on this machine's CPU (Cycles' default: a thread per core).

    .venv/bin/python tests/bench/cycles_capture_speed.py [--size 512] [--leds 12] [-o out/cycles_capture_speed.json]

Runs the operator as a user does (Create sample from a maps folder, Build rig, Simulate Capture) on
a quarter-sawn oak sample at 20 um, and reports the wall and CPU seconds per frame (the frames
after the first; the first also compiles and loads), the whole capture, the per-frame figure times
100 LEDs, and the load average while it ran (the machine may be shared).
"""
import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import bpy_support  # noqa: E402 - first: bpy test set-up

import bpy  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402


def cpu_seconds():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_capture(work, name, leds, relief):
    """One Simulate Capture; returns per-frame (wall, cpu) and the total."""
    frames = []
    last = [time.perf_counter(), cpu_seconds()]

    def on_frame(scene, *_):
        now = [time.perf_counter(), cpu_seconds()]
        frames.append((now[0] - last[0], now[1] - last[1]))
        last[:] = now

    bpy.app.handlers.render_post.append(on_frame)
    start = time.perf_counter(), cpu_seconds()
    try:
        assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / name), simulation="cycles", samples=1,
                                                 relief=relief, shadows=relief) == {"FINISHED"}
    finally:
        bpy.app.handlers.render_post.remove(on_frame)
    total = time.perf_counter() - start[0], cpu_seconds() - start[1]
    steady = frames[1:] or frames
    wall = sum(f[0] for f in steady) / len(steady)
    cpu = sum(f[1] for f in steady) / len(steady)
    return {"leds": leds, "relief_and_shadows": relief, "total_wall_s": round(total[0], 2),
            "total_cpu_s": round(total[1], 2), "frame_wall_s": round(wall, 3), "frame_cpu_s": round(cpu, 3),
            "first_frame_wall_s": round(frames[0][0], 2) if frames else None,
            "per_100_leds_wall_s": round(100 * wall + (total[0] - wall * len(frames)), 1)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--leds", type=int, default=12)
    parser.add_argument("-o", "--output", default=str(ROOT / "out" / "cycles_capture_speed.json"))
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="woodscan-cycles-speed-"))
    formats.write_maps(synth.synthesize("oak_quartered", 0, args.size, args.size, 2e-5), work / "maps")
    results = {"size": args.size, "cpu_count": os.cpu_count(),       # Cycles' threads: one per core
               "load_average_before": os.getloadavg(), "runs": []}
    with bpy_support.dev_addon(Path(tempfile.mkdtemp()), "woodscan_speed"):
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        assert bpy.ops.woodscan.create_sample(maps_dir=str(work / "maps"), sample_dir=str(work / "sample")) \
            == {"FINISHED"}
        assert bpy.ops.woodscan.build_rig(led_count=args.leds, incidence_deg=60.0, radius_m=0.25,
                                          camera_type="orthographic") == {"FINISHED"}
        for relief in (False, True):
            results["runs"].append(run_capture(work, f"capture_{relief}", args.leds, relief))
            print(json.dumps(results["runs"][-1]))
    results["load_average_after"] = os.getloadavg()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.output}; load average {results['load_average_before']} -> {results['load_average_after']}")


if __name__ == "__main__":
    main()
