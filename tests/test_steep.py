"""Steep fibers (issue 14, section 1): the ring sees only a lobe's tail, and the fit must still find the
true basin (fitter.fitting.tail); the any-view re-render score (lab.evaluate)."""
import dataclasses

import numpy as np

from lab import evaluate
from fitter import fitting, pipeline
from fitter.sim import synth
from helpers import simulate_capture

# The noise generator on purpose: its slope of grain is a range one sets (the wood presets' comes from the cut).
STEEP = dataclasses.replace(synth.NOISE_PRESETS["steep"], slope_deg=(20.0, 28.0))


def test_steep_preset_covers_20_to_30_degrees():
    maps = synth.synthesize(synth.NOISE_PRESETS["steep"], 0, 64, 64)
    elevation = np.degrees(np.arcsin(np.abs(maps.fiber_direction[..., 2])))
    assert elevation.min() < 15 and elevation.max() > 27
    assert np.mean((elevation >= 20) & (elevation <= 30)) > 0.25


def test_steep_fibers_are_not_fitted_in_the_wrong_basin(tmp_path):
    """Fibers 20 to 28 degrees out of the plane: without the tail search 5% of them are fitted
    near 42 degrees with a wider, brighter lobe (fiber p95 6.9 degrees)."""
    truth = simulate_capture(tmp_path / "cap", STEEP, size=32, noise=0.02)
    maps, _ = pipeline.fit_capture(tmp_path / "cap", None, fitting.FitOptions())
    fiber = truth.fiber_color.mean(-1) > 0
    angle = evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)[fiber]
    elevation = np.degrees(np.arcsin(np.abs(maps.fiber_direction[..., 2])))[fiber]
    assert np.percentile(angle, 95) <= 3.0
    assert np.mean(elevation > 35) < 0.005


def test_pooling_keeps_a_curly_figure(tmp_path):
    """Curly maple turns up to 17 degrees out of the plane within a few pixels: the pooled axis
    takes only neighbours that agree, so the figure is not blurred."""
    truth = simulate_capture(tmp_path / "cap", "maple", size=48, noise=0.02)
    maps, _ = pipeline.fit_capture(tmp_path / "cap", None, fitting.FitOptions())
    s = evaluate.score(maps, truth, anyview=True)
    assert s["fiber_deg_p95"] <= 0.5 and s["anyview_under_5pct"] >= 0.98


def test_thesis_method_has_no_tail_search_no_normals_and_no_robust_refits():
    options = fitting.thesis_options()
    assert options.tail_elevations_deg == () and not options.pool_axes and not options.fit_normals
    assert options.robust_iterations == 0 and options.select_lobe


def test_anyview_rerender_error_sees_what_the_overhead_camera_misses():
    truth = synth.synthesize(synth.NOISE_PRESETS["steep"], 1, 8, 8)
    assert np.all(evaluate.anyview_rerender_error(truth, truth) == 0)
    # A 2 degree turn of a narrow steep fiber: fine from overhead under the capture's ring of
    # lights, far off from other views.
    u = truth.fiber_direction.astype(np.float64)
    turn = np.radians(2.0)
    turned = np.stack([u[..., 0] * np.cos(turn) - u[..., 2] * np.sin(turn), u[..., 1],
                       u[..., 0] * np.sin(turn) + u[..., 2] * np.cos(turn)], -1)
    narrow = dataclasses.replace(truth, highlight_width=np.full_like(truth.highlight_width, 0.06))
    moved = dataclasses.replace(narrow, fiber_direction=turned.astype(np.float32))
    error = evaluate.anyview_rerender_error(moved, narrow)
    assert np.median(error) > 0.05
    # The overhead camera under held-out lights sees the same turn as a smaller error.
    assert np.median(evaluate.rerender_error(moved, narrow)) < 0.5 * np.median(error)


def test_steep_fit_reaches_the_residual_of_the_truth(tmp_path):
    """The search finds the basin: where a steep fiber's fit differs from the truth, the truth does
    not fit the data better (its axis and width, colours solved as the fitter solves them). Without
    the tail search 9% of these pixels have a truth with less than 0.84 of the fit's residual (two
    noise spreads; issue 14: 87% of the failing pixels, 1.9x lower); with it none does
    (tests/bench/steep_diagnosis.py)."""
    from fitter import formats
    from fitter.fitting.orbit import _subtract_coat
    from fitter.pipeline.rows import read_orbit

    truth = simulate_capture(tmp_path / "cap", STEEP, size=32, noise=0.02)
    options = fitting.FitOptions()
    maps, _ = pipeline.fit_capture(tmp_path / "cap", None, options)
    capture = formats.load_capture(tmp_path / "cap")
    signal, geom = read_orbit(capture)
    signal = _subtract_coat(signal, geom, capture.ior, options, capture.width)
    s_in, s_out = geom.refracted(capture.ior)
    t_io = geom.transmittance(capture.ior).astype(np.float32)
    energy = fitting.signal_energy(signal)

    def rss_at(m):
        u = m.fiber_direction.reshape(-1, 3).astype(np.float64)
        az, el = np.arctan2(u[:, 1], u[:, 0]), np.arcsin(np.clip(u[:, 2], -1, 1))
        lobe, _, _ = fitting.lobe_and_gradient(s_in, s_out, az, el, np.log(m.highlight_width.reshape(-1)),
                                               gradient=False)
        return fitting.solve_colours(signal, t_io / np.float32(np.pi), t_io * lobe, energy)[2]

    fiber = (truth.fiber_color.mean(-1) > 0).reshape(-1)
    ratio = (rss_at(truth) / rss_at(maps))[fiber]
    spread = np.sqrt(2.0 / (3 * signal.shape[1]))          # a residual's noise spread, relative
    assert np.mean(ratio < 1 - 2 * spread) < 0.003
    # ... and the fit is at the noise floor: the truth's residual is not systematically lower.
    assert np.median(ratio) > 0.99


def test_one_ring_capture_of_steep_fibers_warns(tmp_path):
    """report.json warns when a one-ring capture has many fibers it cannot pin down (docs/capture.md),
    and not with a second, grazing ring or on planar oak."""
    from fitter.sim import rig

    simulate_capture(tmp_path / "one", STEEP, size=24, noise=0.02)
    _, report = pipeline.fit_capture(tmp_path / "one", None, fitting.FitOptions())
    assert report["steep_fibers"] > 0.9
    assert len(report["warnings"]) == 1 and "out of the plane" in report["warnings"][0]
    assert str(tmp_path / "one" / "capture.json") in report["warnings"][0]
    rings = [rig.Ring(count=100, incidence_deg=60), rig.Ring(count=50, incidence_deg=80)]
    simulate_capture(tmp_path / "two", STEEP, size=24, noise=0.02, rings=rings)
    _, report = pipeline.fit_capture(tmp_path / "two", None, fitting.FitOptions())
    assert report["rings"] == 2 and report["steep_fibers"] > 0.9 and report["warnings"] == []
    simulate_capture(tmp_path / "oak", "oak", size=24, noise=0.02)
    _, report = pipeline.fit_capture(tmp_path / "oak", None, fitting.FitOptions())
    assert report["steep_fibers"] < 0.01 and report["warnings"] == []
