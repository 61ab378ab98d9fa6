"""Fitter features that no sample of the accuracy tests needs, each tested on the case
where it matters (issue 14, section 3), and the thesis method's own accuracy.

Most tests fit synthetic orbit signals with ``fitting.fit_band`` directly: one even
ring of distant lights, camera overhead, the coat off (so nothing is subtracted),
rows of pixels with chosen fiber parameters. Each names the one-line change of
tests/bench/mutants.py that it must catch.
"""
import json
import math

import numpy as np
import pytest
from scipy.optimize import nnls

from lab import baselines, evaluate
from fitter import fitting, formats, model
from fitter.cli import main
from fitter.sim import synth
from helpers import errors, simulate_capture


def ring(count=100, incidence_deg=60.0):
    """Distant lights (count, 3) evenly around one ring, and their azimuths."""
    azimuth = 2 * np.pi * np.arange(count) / count
    theta = math.radians(incidence_deg)
    wi = np.stack([np.sin(theta) * np.cos(azimuth), np.sin(theta) * np.sin(azimuth),
                   np.full(count, np.cos(theta))], -1)
    return wi, azimuth


def row_of_wood(azimuth, elevation_deg, beta):
    """One row of pixels (WoodMaps 1 x P) with these fiber axes and widths, oak-like colours."""
    azimuth = np.asarray(azimuth, float)
    pixels = len(azimuth)
    elevation = np.broadcast_to(np.radians(elevation_deg), azimuth.shape)
    axis = model.canonical_axis(model.fiber_axis(azimuth, elevation))
    return formats.WoodMaps(np.tile(np.float32([0.3, 0.2, 0.1]), (1, pixels, 1)),
                            np.tile(np.float32([0.2, 0.14, 0.08]), (1, pixels, 1)),
                            axis.reshape(1, pixels, 3).astype(np.float32),
                            np.broadcast_to(np.float32(beta), (pixels,)).reshape(1, pixels).copy())


def fold_rings(azimuth):
    matrix, mask, g0 = fitting.resample_ring(azimuth)
    return [(np.arange(len(azimuth)), matrix, mask, g0, fitting.RingTransform(len(mask)))]


def fit_row(maps, wi, azimuth, options, noise=0.0, seed=0):
    """fitting.fit_band on the row's orbit signals; returns the band and the fiber-axis error (degrees)."""
    signal = np.ascontiguousarray(baselines.render_signals(maps, wi, noise=noise, seed=seed, coat_weight=0.0))
    geom = fitting.OrbitGeometry(wi.astype(np.float32)[None], np.float32([[0.0, 0.0, 1.0]]))
    band = fitting.fit_band(signal, geom, maps.ior, fold_rings(azimuth), options)
    axis = model.canonical_axis(model.fiber_axis(band.azimuth, band.elevation))
    return band, evaluate.fiber_angle_deg(axis, maps.fiber_direction.reshape(-1, 3))


# --------------------------------------------------------------------------- the fold axis

@pytest.fixture(scope="module")
def planar_row():
    """Fibers in the surface plane seen from overhead: the orbit signal is symmetric about the
    fiber axis AND the axis 90 degrees away (through the two highlights), so the fold score
    alone cannot choose."""
    rng = np.random.default_rng(11)
    azimuth = rng.uniform(0, np.pi, 120)
    return row_of_wood(azimuth, 0.0, np.repeat([0.05, 0.1, 0.2], 40))


def test_axis_penalty_picks_the_planar_fiber_axis(planar_row):
    """The thesis method (one fold axis, no competition): the penalty on axes through high
    intensity is what picks the fiber over the axis through its highlights.
    Without it (axis_penalty 0) every pixel here is 90 degrees off (measured: 89.99)."""
    wi, azimuth = ring()
    _, angle = fit_row(planar_row, wi, azimuth, fitting.thesis_options(), noise=0.02)
    assert np.percentile(angle, 95) < 0.5 and angle.max() < 1.0, angle.max()


def test_axis_90_degrees_away_competes():
    """A sparse ring (24 LEDs, 15 degrees apart, as the add-on's default rig) and narrow
    highlights (0.06 rad) of fibers 0.5 to 1 degree out of the plane: the highlights fall
    between LEDs, and the fold score with the penalty picks the axis through them for about
    a third of the pixels. The refined fit also tries the axis 90 degrees away and keeps the
    lower residual. Measured with axis_candidates=1 (elevation 0.5, 1 degree): p95 88, 90 deg,
    34, 35% of the pixels more than 10 degrees off; with both: p95 0.19, 0.10 deg, none."""
    wi, azimuth = ring(24)
    rng = np.random.default_rng(0)
    for elevation in (0.5, 1.0):
        maps = row_of_wood(rng.uniform(0, np.pi, 100), elevation, 0.06)
        _, angle = fit_row(maps, wi, azimuth, fitting.FitOptions(), noise=0.02)
        assert np.percentile(angle, 95) < 1.0 and np.mean(angle > 10) == 0, (elevation, np.percentile(angle, 95))


def test_newton_steps_put_the_fold_axis_between_grid_axes():
    """symmetry_axis's parabola through three grid axes (1.8 degrees apart) is off by up to
    0.044 degrees for highlights 0.035 rad wide (0.021 for 0.05); its Newton steps on the
    Fourier series bring it within 0.0011 (measured; noiseless signals of the model, so the
    exact axis is known)."""
    wi, azimuth = ring()
    rng = np.random.default_rng(4)
    axes = rng.uniform(0, np.pi, 240)
    maps = row_of_wood(axes, np.repeat([0.0, 3.0, 8.0], 80), np.tile(np.repeat([0.035, 0.05], 40), 3))
    grey = fitting.grey_signal(np.ascontiguousarray(baselines.render_signals(maps, wi, coat_weight=0.0)))
    found = fitting.symmetry_axis(grey, fold_rings(azimuth))
    error = np.abs((np.degrees(found - axes) + 90) % 180 - 90)
    assert error.max() < 0.003, error.max()


# --------------------------------------------------------------------------- steep fibers

def test_elevation_starts_find_steep_fibers():
    """Fibers 30 degrees out of the plane: the 60-degree ring sees only a lobe's tail and the IRLS
    extrapolates their elevation poorly; the fixed elevation starts compete with it.
    Measured without them (elevation_starts_deg=()): clean p95 1.3 deg instead of 0.02, and with
    2% noise p95 89.6 deg (the wrong basin) instead of 5.3."""
    wi, azimuth = ring()
    rng = np.random.default_rng(3)
    clean = row_of_wood(rng.uniform(0, np.pi, 200), 30.0, np.repeat([0.2, 0.25], 100))
    _, angle = fit_row(clean, wi, azimuth, fitting.FitOptions())
    assert np.percentile(angle, 95) < 0.3, np.percentile(angle, 95)
    noisy = row_of_wood(rng.uniform(0, np.pi, 100), 30.0, 0.25)
    _, angle = fit_row(noisy, wi, azimuth, fitting.FitOptions(), noise=0.02)
    assert np.percentile(angle, 95) < 10.0, np.percentile(angle, 95)


# --------------------------------------------------------------------------- IRLS

def test_irls_reweighting_rejects_noise_and_outliers():
    """Guo's IRLS with 2% noise and three outliers per pixel in the tails (a glint, a hot pixel):
    the first step's weights y^2 favour the outliers (sigma off by up to 8x); the reweighting by
    the previous fit's values takes them out again."""
    rng = np.random.default_rng(7)
    pixels, count = 400, 100
    x = np.tile(np.linspace(-1, 1, count), (pixels, 1)).astype(np.float32)
    mu = rng.uniform(-0.3, 0.3, pixels)[:, None]
    sigma = rng.uniform(0.08, 0.2, pixels)[:, None]
    y = np.exp(-0.5 * ((x - mu) / sigma) ** 2) + 0.02 * rng.normal(size=x.shape)
    for p in range(pixels):
        far = np.flatnonzero(np.abs(x[p] - mu[p]) > 3 * sigma[p])
        y[p, rng.choice(far, 3, replace=False)] += rng.uniform(0.2, 0.5, 3)
    got_mu, got_sigma, amplitude, steps = fitting.irls_gaussian(x, y.astype(np.float32))
    assert np.abs(got_mu - mu[:, 0]).max() < 0.01
    assert np.abs(got_sigma / sigma[:, 0] - 1).max() < 0.05
    assert np.abs(amplitude - 1).max() < 0.05
    assert steps.max() <= 10 and steps.mean() > 2      # it did reweight


# --------------------------------------------------------------------------- colours

def test_colour_solve_is_non_negative_least_squares():
    """fitting.solve_colours against scipy's NNLS per pixel and channel, on signals whose
    unconstrained least squares has a negative k_d, a negative k_f, or both."""
    rng = np.random.default_rng(5)
    pixels, lights, ridge = 300, 40, 1e-4
    diffuse = rng.uniform(0.2, 1.0, (pixels, lights)).astype(np.float32)
    lobe = (rng.uniform(0, 1, (pixels, lights)) ** 4 * 3).astype(np.float32)
    k_true = rng.uniform(-0.3, 0.6, (pixels, 2, 3))
    signal = (k_true[:, :1] * diffuse[..., None] + k_true[:, 1:] * lobe[..., None]
              + 0.02 * rng.normal(size=(pixels, lights, 3))).astype(np.float32)
    k_d, k_f, rss = fitting.solve_colours(signal, diffuse, lobe, ridge=ridge)
    assert (k_d >= 0).all() and (k_f >= 0).all()
    expected = np.zeros((pixels, 2, 3))
    for p in range(pixels):
        dd = float(diffuse[p].astype(np.float64) @ diffuse[p])
        a = np.vstack([np.stack([diffuse[p], lobe[p]], -1), [[0.0, math.sqrt(ridge * dd)]]])
        for c in range(3):
            expected[p, :, c] = nnls(a, np.append(signal[p, :, c], 0.0))[0]
    assert (expected == 0).any(axis=(1, 2)).mean() > 0.5      # the constraints are active
    np.testing.assert_allclose(k_d, expected[:, 0], atol=2e-4)
    np.testing.assert_allclose(k_f, expected[:, 1], atol=2e-4)
    fitted = k_d[:, None] * diffuse[..., None] + k_f[:, None] * lobe[..., None]
    np.testing.assert_allclose(rss, ((signal - fitted) ** 2).sum(axis=(1, 2)), rtol=1e-3, atol=1e-6)


# --------------------------------------------------------------------------- --fast

@pytest.mark.parametrize("preset, limits", [
    # measured at 32 x 32, 2% noise: oak 0.047 / 0.118 deg, 0.42% 0.41% 0.47%;
    # tilted 0.342 / 1.05 deg, 1.05% 1.64% 2.88% (the README's thesis rows, at 96 x 96)
    ("oak", dict(fiber_median=0.1, fiber_p95=0.25, width_median=0.008, diffuse_median=0.008,
                 fiber_color_median=0.01)),
    ("tilted", dict(fiber_median=0.6, fiber_p95=2.0, width_median=0.02, diffuse_median=0.03,
                    fiber_color_median=0.05)),
])
def test_fast_fit_accuracy(tmp_path, preset, limits):
    """``fit --fast`` (the thesis method alone) to absolute limits: a 6th-percentile baseline
    (a 30th one triples the oak width and colour errors: 1.39%, 1.33%, 1.18%)."""
    # The noise presets on purpose: the limits were set on their smooth maps (as tests/test_fit.py).
    truth = simulate_capture(tmp_path / "cap", synth.NOISE_PRESETS[preset], size=32, noise=0.02)
    assert main(["fit", str(tmp_path / "cap"), "-o", str(tmp_path / "maps"), "--fast", "-q"]) == 0
    report = json.loads((tmp_path / "maps" / "report.json").read_text())
    assert report["refine_accepted_steps_mean"] == 0          # --fast: no model refinement
    e = errors(formats.load_maps(tmp_path / "maps"), truth)
    for key, limit in limits.items():
        assert e[key] <= limit, (key, e[key], limit)
    assert e["rerender_5"] >= 0.99
