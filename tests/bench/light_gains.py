"""Per-light intensities estimated from the data (fit --estimate-gains, fitter/pipeline/gains.py):
a 40 x 40 isotropic stone relief under two rings (30 and 60 deg, 30 LEDs each) whose LEDs differ by
10% from what capture.json says. Prints the gains against the truth, the median fit error with
the nominal and the estimated intensities, and the time. Run: .venv/bin/python tests/bench/light_gains.py"""
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
import photometric as bench  # noqa: E402
from helpers import run_fit  # noqa: E402
from fitter.sim import relief, rig, simulate  # noqa: E402


def led_error_capture(folder, size, led_error=0.1, seed=3):
    """Simulate the stone relief of ``size`` pixels under rings at 30 and 60 deg (30 LEDs each) whose
    LEDs are off by ``led_error`` (relative std) into ``folder``; return their true factors (60, 3)."""
    noise = simulate.Noise(relative=0.01, led_error=led_error, seed=seed)
    the_rig = rig.Rig(rings=bench.rings([30, 60], 30), width=size, height=size, pixel_pitch_m=2e-5, values="radiance")
    simulate.simulate(bench.stone(size, 2e-5), the_rig, noise, folder, dtype="float",
                      surface=relief.Relief(True, False, 1.0))
    rng = np.random.default_rng(noise.seed + simulate.NOISE_SEED_OFFSET)
    return simulate._led_factor(noise, 60, rng)


def main():
    folder = Path(tempfile.mkdtemp()) / "cap"
    factor = led_error_capture(folder, 40)
    start = time.perf_counter()
    _, nominal = run_fit(folder)
    t_nominal = time.perf_counter() - start
    start = time.perf_counter()
    _, report = run_fit(folder, estimate_gains=True)
    t_gains = time.perf_counter() - start
    gains = np.array(report["light_gains"]["gains"])
    print("corr", [round(np.corrcoef(gains[:, c], factor[:, c])[0, 1], 3) for c in range(3)])
    truth = factor / np.median(factor, axis=0)
    print("gain error rms %", round(100 * np.sqrt(np.mean((gains / truth - 1) ** 2)), 2),
          "led spread %", round(100 * np.std(truth), 2))
    print("p50 nominal", nominal["fit_error_percentiles"]["p50"], "estimated", report["fit_error_percentiles"]["p50"])
    print("time nominal %.1f s, with gains %.1f s" % (t_nominal, t_gains))


if __name__ == "__main__":
    main()
