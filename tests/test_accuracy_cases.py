"""tests/bench/fit_accuracy.py's cases (issue 16): every anatomical preset has a row at its own
pitch, --cases picks rows, and the pixel classes the wood rows are split by partition the sample."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import fit_accuracy as bench  # noqa: E402
from fitter.sim import synth  # noqa: E402


def test_every_wood_preset_has_a_row_at_its_own_pitch():
    presets = [case[0] for case in bench.WOOD_CASES.values()]
    assert presets == list(synth.PRESETS)
    for preset, _, pitch, region in bench.WOOD_CASES.values():
        assert (pitch or synth.PRESETS[preset].pitch_m) == synth.PRESETS[preset].pitch_m and region == "all"
    # The regression rows stay the noise generator's.
    assert all(not isinstance(case[0], str) or case[0] in synth.NOISE_PRESETS for case in bench.CASES.values())


def test_cases_picks_rows():
    assert set(bench.pick("wood")) == set(bench.WOOD_CASES)
    assert set(bench.pick("noise")) == set(bench.CASES)
    assert set(bench.pick("all")) == set(bench.CASES) | set(bench.WOOD_CASES)
    assert set(bench.pick("oak (wood),walnut")) == {"oak (wood)", "walnut (wood)", "walnut, planar"}
    with pytest.raises(SystemExit, match="matches no case"):
        bench.pick("pine")


@pytest.mark.parametrize("preset", ["oak", "maple"])
def test_pixel_classes_partition_the_sample(preset):
    truth = synth.synthesize(preset, 0, 128, 128)
    classes = bench.pixel_classes(preset, 0, 128, truth)
    stacked = np.stack(list(classes.values()))
    assert np.all(stacked.sum(0) == 1)                 # each pixel in exactly one class
    assert classes["pore"].any()                       # both presets have vessels in 6.4 mm
    fiber = truth.fiber_color.mean(-1)
    # Pores carry less fiber highlight than clear wood (k_f times one minus the pore's coverage).
    clear = classes["clear, planar"] | classes["clear, steep"]
    assert fiber[classes["pore"]].mean() < fiber[clear].mean()
