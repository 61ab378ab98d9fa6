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
sys.path.insert(0, str(HERE.parent)); sys.path.insert(0, str(HERE))
import photometric as bench
from helpers import run_fit
from fitter.sim import relief, rig, simulate
tmp = Path(tempfile.mkdtemp())
noise = simulate.Noise(relative=0.01, led_error=0.1, seed=3)
truth = bench.stone(40, 2e-5)
the_rig = rig.Rig(rings=bench.rings([30, 60], 30), width=40, height=40, pixel_pitch_m=2e-5, values="radiance")
simulate.simulate(truth, the_rig, noise, tmp / "cap", dtype="float", surface=relief.Relief(True, False, 1.0))
rng = np.random.default_rng(noise.seed + simulate.NOISE_SEED_OFFSET)
factor = simulate._led_factor(noise, 60, rng)
t=time.perf_counter(); _, nominal = run_fit(tmp / "cap"); t1=time.perf_counter()-t
t=time.perf_counter(); _, rep = run_fit(tmp / "cap", estimate_gains=True); t2=time.perf_counter()-t
g = np.array(rep["light_gains"]["gains"])
print("corr", [round(np.corrcoef(g[:, c], factor[:, c])[0, 1], 3) for c in range(3)])
f = factor / np.median(factor, axis=0)
print("gain error rms %", round(100*np.sqrt(np.mean((g/f-1)**2)),2), "led spread %", round(100*np.std(f),2))
print("p50 nominal", nominal["fit_error_percentiles"]["p50"], "estimated", rep["fit_error_percentiles"]["p50"])
print("time nominal %.1f s, with gains %.1f s" % (t1, t2))
