"""Issue 17: real photographs. Model selection (no fibers invented), robust weights, per-pixel
normals, on small synthetic captures (tests/photometric_support.py)."""
import numpy as np

from lab import evaluate
from fitter import fitting
from fitter.fitting import select, weights
import photometric_support as ps
from helpers import run_fit, simulate_capture
from fitter.sim import synth

NONE_AXIS = np.array(fitting.NO_FIBER_AXIS)
FORMAT = "jpg"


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


def shadowed_oak(folder, size=40, shadow_deg=60.0, spikes=0.03, seed=1):
    """Oak under one ring with, in every pixel, a cast shadow over ``shadow_deg`` of the ring's
    azimuths (values x 0.05, at a random azimuth per pixel) and ``spikes`` of the samples x 4
    (saturated or specular outliers). Returns the truth and the injected outlier mask (H, W, n)."""
    truth = synth.synthesize(synth.NOISE_PRESETS["oak"], 0, size, size, 1e-5)
    directions = ps.ring_directions((60.0,))
    images = ps.render(truth, directions)
    rng = np.random.default_rng(seed)
    azimuth = np.degrees(np.arctan2(directions[:, 1], directions[:, 0])) % 360
    start = rng.uniform(0, 360, (size, size))
    shadow = ((azimuth[None, None, :] - start[..., None]) % 360) < shadow_deg
    spike = rng.random(shadow.shape) < spikes
    images = images * np.where(shadow, 0.05, 1.0)[..., None] * np.where(spike, 4.0, 1.0)[..., None]
    ps.write(folder, truth, directions, images, noise=0.02)
    return truth, shadow | spike


def test_robust_weights_recover_the_truth_under_shadows_and_outliers(tmp_path):
    """17% of each pixel's samples in a cast shadow and 3% saturated: with the robust weights the
    fit recovers oak (colours within 2%, axis within 0.3 deg median, >= 75% of pixels re-rendered
    within 5%), the dropped samples are counted in the maps and the report; without them it
    does not (colours off by > 5%)."""
    truth, outliers = shadowed_oak(tmp_path / "cap")
    fibrous = truth.fiber_color.mean(-1) > 0
    maps, report = run_fit(tmp_path / "cap")
    s = evaluate.score(maps, truth)
    assert s["diffuse_rel_median"] < 0.02 and s["fiber_color_rel_median"] < 0.02, s
    assert s["fiber_deg_median"] < 0.3 and s["rerender_under_5pct"] >= 0.75, s    # measured 0.80 (without: 0.11)
    dropped = maps.extra["dropped_samples"]
    injected = outliers.sum(-1)
    assert np.median(np.abs(dropped - injected)[fibrous]) <= 3
    assert abs(report["robust"]["dropped_share"] - outliers.mean()) < 0.05
    plain, _ = run_fit(tmp_path / "cap", robust_iterations=0)
    p = evaluate.score(plain, truth)
    assert p["diffuse_rel_median"] > 0.05 and p["rerender_under_5pct"] < 0.5, p


def test_noise_model_is_estimated_from_residuals():
    """weights.noise_model finds a relative and a read term from residuals drawn with them."""
    rng = np.random.default_rng(0)
    m = rng.uniform(0.05, 1.0, (400, 300))
    c = np.broadcast_to(np.cos(np.radians(rng.uniform(0, 87, 300))), m.shape)
    sigma = np.sqrt(0.02 ** 2 * m ** 2 + 0.005 ** 2 / c ** 2)
    a, b = weights.noise_model(sigma * rng.standard_normal(m.shape), m, c)
    assert abs(np.median(np.sqrt(a)) - 0.02) < 0.002 and abs(np.median(np.sqrt(b)) - 0.005) < 0.0007


def test_tilted_isotropic_sample_gets_its_normal_and_no_fiber(tmp_path):
    """An isotropic sample tilted 10 degrees (a uniform normal: the lights turned in its frame),
    two rings, 2% noise: the fitted normals are within 0.5 degree (median), the pixels stay
    diffuse with k_f = 0, and normal.exr holds them as (n + 1) / 2. Flat (fit_normals=False) the
    tilt's first harmonic is taken for fibers."""
    size = 24
    maps_in = ps.isotropic_maps(size)
    n = np.array([np.sin(np.radians(10.0)), 0.0, np.cos(np.radians(10.0))])
    directions = ps.ring_directions((30.0, 60.0))
    ps.write(tmp_path / "cap", maps_in, directions, ps.render(maps_in, directions, np.broadcast_to(n, (size, size, 3))))
    maps, _ = run_fit(tmp_path / "cap")
    fitted = evaluate.surface_normals(maps)
    fitted = NONE_AXIS if fitted is None else fitted               # (all flat)
    error = np.degrees(np.arccos(np.clip(np.sum(fitted * n, -1), -1, 1)))
    assert np.median(error) < 0.5, np.median(error)
    assert np.mean(maps.extra["fit_case"] == fitting.FIT_DIFFUSE) >= 0.95
    assert np.mean(maps.fiber_color.max(-1) == 0) >= 0.95
    flat, _ = run_fit(tmp_path / "cap", fit_normals=False)
    assert evaluate.surface_normals(flat) is None
    assert np.mean(flat.fiber_color.max(-1) == 0) < 0.5


def test_report_names_a_dead_light(tmp_path):
    """A light whose photograph is black (a dead LED) is dropped in every pixel, and report.json
    lists it under lights_dropped, the others under lights_used."""
    maps_in = ps.isotropic_maps(16)
    directions = ps.ring_directions((60.0,), count=40)
    images = ps.render(maps_in, directions)
    images[:, :, 7] = 0.0
    ps.write(tmp_path / "cap", maps_in, directions, images)
    _, report = run_fit(tmp_path / "cap")
    assert report["robust"]["lights_dropped"] == [7]
    assert report["robust"]["lights_used"] == [k for k in range(40) if k != 7]
    assert report["robust"]["light_dropped_share"][7] == 1.0


def test_dome_with_scattered_elevations_is_fitted(tmp_path):
    """Dome lights at scattered elevations (no two within 2 degrees of incidence, 5 to 80 degrees):
    the fit groups them in wider bands for the axis search and fits; an isotropic sample stays
    diffuse and its normal is found (radiance capture)."""
    rng = np.random.default_rng(5)
    incidence = np.radians(np.linspace(5, 80, 60) + rng.uniform(-0.2, 0.2, 60))
    azimuth = rng.uniform(0, 2 * np.pi, 60)
    directions = np.stack([np.sin(incidence) * np.cos(azimuth), np.sin(incidence) * np.sin(azimuth),
                           np.cos(incidence)], -1)
    maps_in = ps.isotropic_maps(16)
    n = np.array([0.0, np.sin(np.radians(6.0)), np.cos(np.radians(6.0))])
    ps.write(tmp_path / "cap", maps_in, directions, ps.render(maps_in, directions, np.broadcast_to(n, (16, 16, 3))))
    maps, report = run_fit(tmp_path / "cap")
    assert report["rings"] >= 1
    assert np.mean(maps.extra["fit_case"] == fitting.FIT_DIFFUSE) >= 0.95
    fitted = evaluate.surface_normals(maps)
    assert fitted is not None and np.median(np.degrees(np.arccos(np.clip(np.sum(fitted * n, -1), -1, 1)))) < 1.0


def test_jpeg_photographs_of_an_isotropic_relief(tmp_path):
    """8-bit sRGB JPEG photographs (quality 90, one exposure) of an isotropic relief with cast
    shadows under two rings: the fit reads them as they come, finds the normals (median < 2 deg)
    and calls >= 90% of the pixels diffuse with k_f = 0 (measured 93%; with the BIC counting 3
    independent channels per light, as for EXR or PNG, 66%: JPEG's YCbCr ties them)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
    import photometric as bench
    from fitter import formats
    from fitter.sim import camera, relief, rig, simulate
    truth = bench.stone(24, 2e-5)
    simulate.simulate(truth, rig.Rig(rings=bench.rings([30, 60], 36), width=24, height=24, pixel_pitch_m=2e-5,
                                     values="radiance"),
                      simulate.Noise(relative=0.01, seed=2), tmp_path / "cap", dtype="float",
                      photography=camera.Photography(brackets=1, image_format=FORMAT, jpeg_quality=90),
                      surface=relief.Relief(True, True, 1.0))
    assert formats.load_capture(tmp_path / "cap").lights[0].sources[0][0].endswith("." + FORMAT)
    maps, _ = run_fit(tmp_path / "cap")
    true_n = evaluate.surface_normals(formats.load_maps(tmp_path / "cap" / "truth"))
    fitted = evaluate.surface_normals(maps)
    error = np.degrees(np.arccos(np.clip(np.sum(fitted * true_n, -1), -1, 1)))
    assert np.median(error) < 2.0, np.median(error)
    assert np.mean(maps.extra["fit_case"] == fitting.FIT_DIFFUSE) >= 0.9
    assert np.mean(maps.fiber_color.max(-1) == 0) >= 0.9


def test_light_intensities_estimated_from_the_data(tmp_path):
    """Dome LEDs that differ by 10% from what capture.json says (the simulator's led_error), no
    white target: estimate_gains recovers each light's factor (correlation > 0.9 with the truth)
    and the isotropic relief fits better (lower median fit error) than with the nominal values."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
    from light_gains import led_error_capture
    factor = led_error_capture(tmp_path / "cap", 20)
    nominal_maps, nominal = run_fit(tmp_path / "cap")
    maps, report = run_fit(tmp_path / "cap", estimate_gains=True)
    gains = np.array(report["light_gains"]["gains"])
    assert gains.shape == (60, 3)
    assert min(np.corrcoef(gains[:, c], factor[:, c])[0, 1] for c in range(3)) > 0.9
    assert report["fit_error_percentiles"]["p50"] < 0.8 * nominal["fit_error_percentiles"]["p50"]
