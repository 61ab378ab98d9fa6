"""Speed and peak memory of the NumPy simulator (fitter.sim.simulate), flat and with relief and
shadows (issue 16, section 3: <= 10 s at 512^2 x 100 LEDs on 2 cores; bounded memory at 4096^2).

    .venv/bin/python tests/bench/simulate_speed.py [--size 512] [--leds 100] [--big 4096] [--big-leds 6]
        [-o out/simulate_speed.json]

Each run is a child process (its own peak RSS, VmHWM): synthesize the oak preset at 50 um, then
simulate it (2% noise, half EXRs) into a temporary folder; the time of the simulation alone is
reported (wall, and CPU seconds of all its threads), with the load average of the machine before and
after (it may be shared: then the CPU seconds are the steadier figure). --big runs the
same with relief and shadows at that size with --big-leds LEDs (peak memory does not depend on the LED count: one image at
a time) and reports seconds per LED.
"""
import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import json, sys, tempfile, time
sys.path.insert(0, {root!r})
from fitter.sim import relief, rig, simulate, synth
size, leds, mode = {size}, {leds}, {mode!r}
maps = synth.synthesize("oak", 0, size, size, 5e-5)
surface = {{"flat": None, "relief": relief.Relief(), "shadows": relief.Relief(shadows=True)}}[mode]
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024
synth_mb = hwm()
with tempfile.TemporaryDirectory(dir={tmp!r}) as work:
    start, cpu = time.perf_counter(), time.process_time()
    simulate.simulate(maps, rig.Rig(rings=[rig.Ring(count=leds)], width=size, height=size, pixel_pitch_m=5e-5),
                      simulate.Noise(relative=0.02), work + "/c", surface=surface)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
print(json.dumps({{"size": size, "leds": leds, "mode": mode, "simulate_s": round(seconds, 2), "cpu_s": round(cpu, 2),
                  "s_per_led": round(seconds / leds, 3), "peak_rss_mb": round(hwm()),
                  "peak_rss_after_synth_mb": round(synth_mb)}}))
"""


def child(size, leds, mode, tmp):
    before = os.getloadavg()
    out = subprocess.run([sys.executable, "-c", CHILD.format(root=str(ROOT), size=size, leds=leds, mode=mode, tmp=tmp)],
                         check=True, capture_output=True, text=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["load_average"] = [round(v, 2) for v in before + os.getloadavg()]
    print(json.dumps(row))
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--leds", type=int, default=100)
    parser.add_argument("--big", type=int, default=4096, help="0: skip the big run")
    parser.add_argument("--modes", default="flat,relief,shadows", help="which runs at --size")
    parser.add_argument("--big-leds", type=int, default=6)
    parser.add_argument("--tmp", default="/tmp", help="where the captures are written (and deleted)")
    parser.add_argument("-o", "--output", default=str(ROOT / "out" / "simulate_speed.json"))
    args = parser.parse_args()
    rows = [child(args.size, args.leds, mode, args.tmp) for mode in args.modes.split(",")]
    if args.big:
        rows.append(child(args.big, args.big_leds, "shadows", args.tmp))     # the most memory: normals, shadows
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps({"cpu_count": os.cpu_count(), "rows": rows}, indent=1) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
