"""Issue 17: real photographs. Model selection (no fibers invented), robust weights, per-pixel
normals, on small synthetic captures (tests/photometric_support.py)."""
import numpy as np

from fitter import fitting, pipeline
from fitter.fitting import select
import photometric_support as ps
from helpers import run_fit, simulate_capture
from fitter.sim import synth

NONE_AXIS = np.array(fitting.NO_FIBER_AXIS)


def test_isotropic_capture_is_diffuse_with_no_fiber(tmp_path):
    """A Lambertian + coat capture (k_f = 0) with 2% noise: >= 95% diffuse, k_f = 0 there, and no
    fiber axis invented (the maps' none value), and the report says how it was decided."""
    maps_in = ps.isotropic_maps(40)
    directions = ps.ring_directions((60.0,))
    ps.write(tmp_path / "cap", maps_in, directions, ps.render(maps_in, directions), noise=0.02)
    maps, report = run_fit(tmp_path / "cap")
    case = maps.extra["fit_case"]
    assert np.mean(case == fitting.FIT_DIFFUSE) >= 0.95
    no_fiber = maps.fiber_color.max(-1) == 0
    assert np.mean(no_fiber) >= 0.95
    assert float(maps.fiber_color.mean()) < 1e-3
    none = np.all(maps.fiber_direction == NONE_AXIS, -1)
    assert np.mean(none) >= 0.95
    assert report["model_selection"]["test"] == "BIC" and "ln" in report["model_selection"]["rule"]
    assert report["model_selection"]["lobe_rejected_share"] > 0.5


def test_stray_fibers_do_not_give_their_axis_to_a_fiberless_material(tmp_path):
    """1% of the pixels (isolated) carry a real fiber: they keep it, and the fiberless pixels
    around them keep the none value: the matte fill needs a share of fibrous neighbours."""
    maps_in = ps.isotropic_maps(40)
    stray = np.zeros((40, 40), bool)
    stray[5::10, 5::10] = True
    maps_in.fiber_color[stray] = (0.2, 0.14, 0.08)
    directions = ps.ring_directions((60.0,))
    ps.write(tmp_path / "cap", maps_in, directions, ps.render(maps_in, directions), noise=0.02)
    maps, _ = run_fit(tmp_path / "cap")
    assert np.all(maps.extra["fit_case"][stray] != fitting.FIT_DIFFUSE)
    none = np.all(maps.fiber_direction == NONE_AXIS, -1)
    assert np.mean(none[~stray]) >= 0.95


def test_wood_keeps_its_fibers_and_fills_its_matte_pixels(tmp_path):
    """Oak (strong lobes, 6% matte patches): the test keeps every fibrous pixel's lobe, and matte
    pixels among fibers still take their neighbours' axis (not the none value)."""
    truth = simulate_capture(tmp_path / "cap", synth.NOISE_PRESETS["oak"], size=40, noise=0.02)
    maps, report = run_fit(tmp_path / "cap")
    fibrous = truth.fiber_color.mean(-1) > 0
    assert np.mean(maps.extra["fit_case"][fibrous] != fitting.FIT_DIFFUSE) >= 0.99
    matte = ~fibrous
    assert matte.any() and not np.any(np.all(maps.fiber_direction[matte] == NONE_AXIS, -1))


def test_bic_of_a_clear_lobe_and_of_noise():
    """delta_BIC: a residual halved over 300 samples is significant, a 5% drop is not."""
    rss_d = np.array([1.0, 1.0])
    rss_l = np.array([0.5, 0.95])
    bic = select.delta_bic(rss_d, rss_l, 300, np.array([100.0, 100.0]))
    assert bic[0] > 0 > bic[1]
