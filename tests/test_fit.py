"""The symmetry fitter recovers known wood from simulated captures (fitter.fitting)."""
import math

import numpy as np
import pytest

from lab import evaluate
from fitter import fitting, formats, model, pipeline
from fitter.sim import rig, synth
from fitter.acquire.calibrate import BandSource
from helpers import add_mask, errors, run_fit, simulate_capture

# The fitter's accuracy targets below were set on the smooth maps of the noise generator
# (synth.NOISE_PRESETS); the wood presets (docs/wood.md: pores, rays with radial fibers, relief)
# are measured against them in tests/bench/relief_fit.py.
NOISE = synth.NOISE_PRESETS


def test_irls_recovers_a_gaussian():
    x = np.linspace(-1, 1, 100)[None].repeat(3, 0).astype(np.float32)
    mu = np.array([0.1, -0.3, 0.0])[:, None]
    sigma = np.array([0.1, 0.25, 0.05])[:, None]
    y = (2.0 * np.exp(-0.5 * ((x - mu) / sigma) ** 2)).astype(np.float32)
    got_mu, got_sigma, amplitude, steps = fitting.irls_gaussian(x, y)
    np.testing.assert_allclose(got_mu, mu[:, 0], atol=1e-4)
    np.testing.assert_allclose(got_sigma, sigma[:, 0], rtol=1e-3)
    np.testing.assert_allclose(amplitude, 2.0, rtol=1e-3)
    assert np.all(steps <= 10)


def test_irls_enforces_negative_curvature():
    """A rising signal (c >= 0 unconstrained) still gives a finite positive width."""
    x = np.linspace(-1, 1, 50)[None].astype(np.float32)
    y = np.exp(2.0 * x).astype(np.float32)
    mu, sigma, _, _ = fitting.irls_gaussian(x, y)
    assert np.isfinite(sigma).all() and (sigma > 0).all()


@pytest.mark.parametrize("axis_deg", [0.0, 23.3, 91.7, 144.1])
def test_symmetry_axis_of_a_mirrored_signal(axis_deg):
    """An orbit signal symmetric about one axis (and with peaks off it) gives that axis."""
    count = 100
    az = 2 * np.pi * np.arange(count) / count
    axis = math.radians(axis_deg)
    rel = az - axis
    grey = (0.2 + np.exp(-((np.cos(rel) - 0.3) ** 2) / 0.01) + 0.3 * np.cos(rel)).astype(np.float32)[None]
    matrix, mask, g0 = fitting.resample_ring(az)
    rings = [(np.arange(count), matrix, mask, g0, fitting.RingTransform(len(mask)))]
    found = fitting.symmetry_axis(grey, rings)[0]
    diff = (math.degrees(found) - axis_deg + 90) % 180 - 90
    assert abs(diff) < 0.05


def test_sorted_indices_rank_negative_and_positive_values():
    """The bit-pattern sort (fitting.sorted_indices) orders rows like a sort, negative values
    included (only values within 2^-16 relative may swap), and top_indices gives the
    largest values, the largest last."""
    rng = np.random.default_rng(5)
    y = rng.normal(size=(300, 100)).astype(np.float32)      # half of them negative
    order = fitting.sorted_indices(y)
    np.testing.assert_array_equal(np.sort(order, axis=-1), np.broadcast_to(np.arange(100), y.shape))
    np.testing.assert_allclose(np.take_along_axis(y, order, -1), np.sort(y, axis=-1), rtol=2 ** -15, atol=1e-30)
    top = np.take_along_axis(y, fitting.top_indices(y, 40), -1)
    np.testing.assert_allclose(top, np.sort(y, axis=-1)[:, 60:], rtol=2 ** -15)


def test_ring_transform_interpolates_and_differentiates_its_sequence():
    """RingTransform: evaluate() reproduces a band-limited sequence between grid points, and
    derivatives() gives its first and second derivatives there (against the formula)."""
    n = 100
    dft = fitting.RingTransform(n)
    k = np.arange(n)
    signal = lambda s: 0.3 + np.cos(2 * np.pi * 3 * s / n + 0.4) + 0.5 * np.sin(2 * np.pi * 7 * s / n)
    spectrum = dft.spectrum(signal(k).astype(np.float32)[None])
    positions = np.array([0.25, 17.6, 63.3])
    np.testing.assert_allclose(dft.evaluate(spectrum, positions)[0], signal(positions), atol=2e-5)
    w3, w7 = 2 * np.pi * 3 / n, 2 * np.pi * 7 / n
    first = lambda s: -w3 * np.sin(w3 * s + 0.4) + 0.5 * w7 * np.cos(w7 * s)
    second = lambda s: -w3 ** 2 * np.cos(w3 * s + 0.4) - 0.5 * w7 ** 2 * np.sin(w7 * s)
    d1, d2 = dft.derivatives(dft.slope_terms(np.repeat(spectrum, 3, 0)), positions)
    np.testing.assert_allclose(d1, first(positions), atol=2e-5)
    np.testing.assert_allclose(d2, second(positions), atol=2e-5)


def test_ring_resampling_handles_gaps():
    az = np.radians(np.concatenate([np.arange(0, 300, 5.0)]))
    matrix, mask, g0 = fitting.resample_ring(az)
    assert matrix.shape[0] == 72 and mask.sum() == 60
    np.testing.assert_allclose(matrix.sum(axis=1), 1.0)


def test_clean_capture_is_recovered_exactly(tmp_path):
    truth = simulate_capture(tmp_path / "cap", NOISE["oak"], size=24, noise=0.0)
    maps, report = run_fit(tmp_path / "cap")
    e = errors(maps, truth)
    assert e["fiber_median"] < 0.01 and e["width_median"] < 1e-3
    assert e["diffuse_median"] < 1e-3 and e["fiber_color_median"] < 1e-3
    assert report["refine_accepted_steps_mean"] > 0


@pytest.mark.parametrize("preset", ["oak", "maple", "mahogany"])
def test_noisy_capture_meets_accuracy_targets(tmp_path, preset):
    """2% noise, 100 LEDs at 60 degrees: the issue's targets for fibers near the plane."""
    truth = simulate_capture(tmp_path / "cap", NOISE[preset], size=32, noise=0.02)
    maps, _ = run_fit(tmp_path / "cap")
    elevation = np.degrees(np.arcsin(truth.fiber_direction[..., 2]))
    near_plane = (elevation <= 12) & (truth.fiber_color.mean(-1) > 0)
    angle = evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)[near_plane]
    assert np.median(angle) <= 0.2 and np.percentile(angle, 95) <= 1.0
    e = errors(maps, truth)
    assert e["width_median"] <= 0.02 and e["diffuse_median"] <= 0.02 and e["fiber_color_median"] <= 0.02
    assert e["rerender_5"] >= 0.98


def test_tilted_fibers(tmp_path):
    truth = simulate_capture(tmp_path / "cap", NOISE["tilted"], size=32, noise=0.02)
    maps, report = run_fit(tmp_path / "cap")
    e = errors(maps, truth)
    assert e["fiber_median"] <= 0.5 and e["fiber_p95"] <= 3.0
    assert report["fit_cases"]["one_lobe"] > 0.2   # steep fibers: the ring crosses the cone's edge once


def test_refinement_beats_the_thesis_method(tmp_path):
    truth = simulate_capture(tmp_path / "cap", "tilted", size=32, noise=0.02)
    thesis = errors(pipeline.fit_capture(tmp_path / "cap", None, fitting.thesis_options())[0], truth)
    refined = errors(run_fit(tmp_path / "cap")[0], truth)
    assert refined["fiber_median"] < thesis["fiber_median"]
    assert refined["diffuse_median"] < thesis["diffuse_median"]


def test_pinhole_camera_and_near_leds_in_radiance(tmp_path):
    """A finite LED hoop seen by a pinhole camera, values in radiance: the exact
    per-pixel geometry must be undone (a 5 cm sample under a 25 cm ring)."""
    truth = simulate_capture(tmp_path / "cap", "oak", size=32, noise=0.02, pixel_pitch_m=1.5e-3,
                             camera="pinhole", camera_height_m=0.4, values="radiance", intensity=0.05)
    maps, _ = run_fit(tmp_path / "cap")
    e = errors(maps, truth)
    assert e["fiber_median"] <= 0.2 and e["width_median"] <= 0.02 and e["diffuse_median"] <= 0.02


def test_two_rings_and_a_gap(tmp_path):
    rings = [rig.Ring(count=60, incidence_deg=60, gaps_deg=((100, 140),)), rig.Ring(count=40, incidence_deg=45)]
    truth = simulate_capture(tmp_path / "cap", "tilted", size=24, noise=0.02, rings=rings)
    capture = formats.load_capture(tmp_path / "cap")
    assert len(fitting.ring_groups(capture)) == 2 and len(capture.lights) < 100
    maps, report = run_fit(tmp_path / "cap")
    assert report["rings"] == 2
    e = errors(maps, truth)
    assert e["fiber_median"] <= 0.5 and e["width_median"] <= 0.03


def test_matte_patches_are_labelled_diffuse(tmp_path):
    truth = simulate_capture(tmp_path / "cap", NOISE["oak"], size=40, noise=0.02)
    maps, _ = run_fit(tmp_path / "cap")
    matte = truth.fiber_color.mean(-1) == 0
    assert matte.any()
    case = maps.extra["fit_case"]
    assert np.mean(case[matte] == fitting.FIT_DIFFUSE) > 0.9
    assert np.mean(case[~matte] == fitting.FIT_TWO_LOBES) > 0.9   # oak fibers lie near the plane
    assert np.all(np.isfinite(maps.fiber_direction)) and np.median(maps.fiber_color[matte]) < 0.005
    # Matte pixels take the axis and width of their fibrous neighbours (the truth is smooth there).
    angle = evaluate.fiber_angle_deg(maps.fiber_direction, truth.fiber_direction)[matte]
    assert np.median(angle) < 3.0
    width = evaluate.relative_error(maps.highlight_width, truth.highlight_width)[matte]
    assert np.median(width) < 0.15


def test_mask_limits_the_fit(tmp_path):
    simulate_capture(tmp_path / "cap", "oak", size=16, noise=0.0)
    mask = np.zeros((16, 16), np.float32)
    mask[4:12, 4:12] = 1
    add_mask(tmp_path / "cap", mask)
    maps, _ = run_fit(tmp_path / "cap")
    assert np.all(maps.diffuse[:4] == 0) and np.all(maps.diffuse[4:12, 4:12] > 0)


def test_band_size_does_not_change_the_result(tmp_path):
    simulate_capture(tmp_path / "cap", "walnut", size=20, noise=0.02)
    whole, _ = run_fit(tmp_path / "cap", chunk_pixels=400)
    banded, _ = run_fit(tmp_path / "cap", chunk_pixels=60)
    np.testing.assert_allclose(banded.diffuse, whole.diffuse, rtol=2e-3, atol=1e-5)
    fibers = whole.extra["fit_case"] != fitting.FIT_DIFFUSE   # a matte pixel's axis is unobservable
    np.testing.assert_allclose(banded.fiber_direction[fibers], whole.fiber_direction[fibers], atol=1e-3)


def test_synthesis_is_deterministic():
    a = synth.synthesize("mahogany", 3, 32, 24)
    b = synth.synthesize("mahogany", 3, 32, 24)
    c = synth.synthesize("mahogany", 4, 32, 24)
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.diffuse, c.diffuse)
    np.testing.assert_allclose(np.linalg.norm(a.fiber_direction, axis=-1), 1, rtol=1e-5)
    assert np.all(a.fiber_direction[..., 2] >= 0)


def test_presets_have_their_figure():
    curly = synth.synthesize(NOISE["maple"], 0, 128, 128)
    ribbon = synth.synthesize(NOISE["mahogany"], 0, 128, 128)
    oak = synth.synthesize(NOISE["oak"], 0, 128, 128)
    elevation = lambda m: np.degrees(np.arcsin(m.fiber_direction[..., 2]))  # noqa: E731
    assert elevation(curly).max() > 12 and elevation(ribbon).max() > 12 and elevation(oak).max() < 7
    for maps in (curly, ribbon, oak):
        assert maps.highlight_width.std() > 0.01 and maps.fiber_color.std() > 0.005
    assert np.mean(oak.fiber_color.mean(-1) == 0) > 0.03    # matte patches


def test_smooth_geometry_matches_the_exact_geometry(tmp_path):
    """Point-light geometry from every 8th column, interpolated (fitting.smooth_band_inputs),
    equals the exact per-pixel geometry to float32 rounding: a pinhole camera and
    a radiance capture, so the view direction and 1/d^2 scale vary too."""
    simulate_capture(tmp_path / "cap", "oak", size=48, pixel_pitch_m=2e-5, camera="pinhole",
                     camera_height_m=0.4, values="radiance", intensity=0.05)
    capture = formats.load_capture(tmp_path / "cap")
    assert fitting.smooth_stride(capture) == 8
    options = fitting.FitOptions()
    geom, scale, coat = fitting.smooth_band_inputs(capture, 5, 13, options, scale=True)
    exact, exact_scale = fitting.band_geometry(capture, 5, 13)
    s_in, s_out = exact.refracted(capture.ior)
    np.testing.assert_allclose(geom.cache["s_in"], s_in, atol=1e-6)
    np.testing.assert_allclose(geom.cache["s_out"], s_out, atol=1e-7)
    np.testing.assert_allclose(geom.cache["t_io"], exact.transmittance(capture.ior), atol=1e-6)
    np.testing.assert_allclose(scale, exact_scale, rtol=1e-5)
    exact_coat = model.ggx_coat(exact.wi, exact.wo[:, None, :], capture.ior, options.coat_roughness)
    np.testing.assert_allclose(coat, exact_coat, rtol=1e-3, atol=1e-9)
    # A coarse pitch (2 mm under a 25 cm hoop) would interpolate too coarsely: exact geometry.
    capture.pixel_pitch_m = 2e-3
    assert fitting.smooth_stride(capture) == 1 and fitting.smooth_band_inputs(capture, 0, 8, options) is None


def test_mask_gives_the_unmasked_fit_inside(tmp_path):
    """Pixels are fitted independently: inside a mask the maps equal the unmasked fit
    (48 pixels wide, so the masked pixels take a subset of the interpolated geometry). Without the
    robust refits to 5e-4 (the geometry's rounding, through two refinement steps); with them (the
    default), Tukey's zero weights are a threshold that the geometry's rounding can flip for a
    sample at the cutoff, so nearly all pixels are equal to 1e-4 and every one within 5%."""
    simulate_capture(tmp_path / "cap", "walnut", size=48, noise=0.02)
    mask = np.zeros((48, 48), np.float32)
    mask[5:30, 7:41] = 1
    inside = mask > 0
    fits = {}
    for robust in (0, 3):
        fits[robust] = [run_fit(tmp_path / "cap", refine_iterations=2, robust_iterations=robust)[0]]
    add_mask(tmp_path / "cap", mask)
    for robust in (0, 3):
        fits[robust].append(run_fit(tmp_path / "cap", refine_iterations=2, robust_iterations=robust)[0])
    whole, masked = fits[0]
    for name in ("diffuse", "fiber_color"):
        np.testing.assert_allclose(getattr(masked, name)[inside], getattr(whole, name)[inside], rtol=5e-4, atol=1e-6)
    assert np.all(masked.diffuse[~inside] == 0)
    whole, masked = fits[3]
    for name in ("diffuse", "fiber_color"):
        a, b = getattr(masked, name)[inside], getattr(whole, name)[inside]
        close = np.all(np.abs(a - b) <= 1e-6 + 1e-4 * np.abs(b), -1)
        assert close.mean() >= 0.97, (name, close.mean())
        np.testing.assert_allclose(a, b, rtol=0.05, atol=1e-4)
    assert np.all(masked.diffuse[~inside] == 0)


def test_refinement_of_a_pixel_does_not_depend_on_the_others(tmp_path):
    """fitting.refine steps every pixel on its own: refining a subset of a band's pixels gives
    exactly what refining the whole band gives them, though the whole band's working
    arrays keep pixels that have finished (until a quarter of them have) and the
    subset's do not."""
    simulate_capture(tmp_path / "cap", "walnut", size=24, noise=0.02)
    capture = formats.load_capture(tmp_path / "cap")
    with BandSource(capture) as bands:
        signal = np.ascontiguousarray(bands.read(0, 24).reshape(24 * 24, -1, 3).transpose(2, 0, 1)).transpose(1, 2, 0)
    geom, _ = fitting.band_geometry(capture, 0, 24, scale=False)
    rng = np.random.default_rng(2)
    pixels = signal.shape[0]
    params = np.stack([rng.uniform(0, np.pi, pixels), rng.uniform(-0.3, 0.3, pixels),
                       np.log(rng.uniform(0.05, 0.3, pixels))], -1)

    def refined(index):
        sub = geom.subset(index) if geom.wi.shape[0] > 1 else geom
        s_in, s_out = sub.refracted(capture.ior)
        t_io = sub.transmittance(capture.ior).astype(np.float32)
        diffuse = t_io / np.float32(np.pi)
        y, p = signal[index], params[index]
        energy = fitting.signal_energy(y)
        lobe, _, psi_h = fitting.lobe_and_gradient(s_in, s_out, p[:, 0], p[:, 1], p[:, 2], gradient=False)
        k_d, k_f, rss = fitting.solve_colours(y, diffuse, t_io * lobe, energy)
        fitted = fitting.refine(fitting.BandData(y, energy, s_in, s_out, t_io, diffuse),
                                fitting.LobeFit(p, k_d, k_f, rss, lobe, psi_h), 8)
        return [fitted.params, fitted.k_d, fitted.k_f, fitted.rss, fitted.steps, fitted.lobe, fitted.psi_h]

    whole = refined(np.arange(pixels))
    subset = rng.choice(pixels, pixels // 3, replace=False)
    part = refined(np.sort(subset))
    assert (whole[4] > 3).any() and len(set(whole[4].tolist())) > 3      # pixels finish at different steps
    for a, b in zip(whole, part):
        np.testing.assert_array_equal(a[np.sort(subset)], b)


def test_lobe_gradient_matches_finite_differences():
    """d lobe / d(azimuth, elevation, log width) of fitting.lobe_and_gradient (the LM steps'
    Jacobian) against central differences, per-pixel geometry, float64."""
    rng = np.random.default_rng(1)
    wi = rng.normal(size=(50, 40, 3))
    wi[..., 2] = np.abs(wi[..., 2]) + 0.3
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
    wo = rng.normal(size=(50, 3))
    wo[..., 2] = np.abs(wo[..., 2]) + 0.5
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    s_in, s_out = model.refract_in(wi), model.refract_in(wo)
    params = [rng.uniform(0, 3, 50), rng.uniform(-0.5, 0.5, 50), np.log(rng.uniform(0.05, 0.3, 50))]
    lobe, grad, _ = fitting.lobe_and_gradient(s_in, s_out, *params)
    np.testing.assert_allclose(lobe, model.fiber_lobe(wi, wo[:, None], model.fiber_axis(params[0], params[1])[:, None],
                                                     np.exp(params[2])[:, None]), rtol=1e-9)
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-6
        up = fitting.lobe_and_gradient(s_in, s_out, *(p + d for p, d in zip(params, step)), gradient=False)[0]
        down = fitting.lobe_and_gradient(s_in, s_out, *(p - d for p, d in zip(params, step)), gradient=False)[0]
        numeric = (up - down) / 2e-6
        assert np.max(np.abs(grad[..., k] - numeric)) < 1e-6 * np.max(np.abs(numeric))
