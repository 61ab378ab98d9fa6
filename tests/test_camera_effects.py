"""The simulator's camera and LED effects (fitter.sim.camera): each changes the photographs as it says."""
import json
from math import erf

import numpy as np
import pytest

from fitter import formats
from fitter.pipeline.rows import read_orbit
from fitter.sim import camera, rig, simulate

W, H = 24, 16


def _matte(diffuse):
    shape = diffuse.shape[:2]
    return formats.WoodMaps(diffuse=diffuse.astype(np.float32), fiber_color=np.zeros(shape + (3,), np.float32),
                            fiber_direction=np.tile(np.float32([1, 0, 0]), shape + (1,)),
                            highlight_width=np.full(shape, 0.1, np.float32), pixel_pitch_m=1e-4)


def _capture(folder, maps, photography=None, noise=None, **rig_options):
    options = dict(rings=[rig.Ring(count=8, incidence_deg=50, radius_m=0.05)], width=maps.width, height=maps.height,
                   pixel_pitch_m=maps.pixel_pitch_m, values="radiance", **rig_options)
    simulate.simulate(maps, rig.Rig(**options), noise or simulate.Noise(), folder, dtype="float",
                      photography=photography)
    capture = formats.load_capture(folder)
    images = [formats.read_image(folder / light.sources[0][0], (("R", "G", "B"),)) for light in capture.lights]
    return capture, np.stack(images)


def test_vignetting_darkens_the_corners_by_v_r2(tmp_path):
    maps = _matte(np.full((H, W, 3), 0.5))
    _, plain = _capture(tmp_path / "a", maps)
    _, vignetted = _capture(tmp_path / "b", maps, simulate.Photography(vignetting=0.3))
    ratio = vignetted / plain
    r2 = ((0.5 - W / 2) ** 2 + (0.5 - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)   # the corner pixel
    np.testing.assert_allclose(ratio[:, 0, 0], 1 - 0.3 * r2, rtol=1e-5)
    assert ratio[:, H // 2, W // 2].min() > 0.99


def test_defocus_blurs_an_edge_as_a_gaussian(tmp_path):
    diffuse = np.full((H, W, 3), 0.1)
    diffuse[:, W // 2:] = 0.6
    maps = _matte(diffuse)
    _, sharp = _capture(tmp_path / "a", maps)
    _, blurred = _capture(tmp_path / "b", maps, simulate.Photography(defocus_px=1.5))
    # Across the edge the relative image (blurred / sharp's far sides) follows the Gaussian's CDF.
    row = blurred[0, H // 2, :, 0]
    low, high = sharp[0, H // 2, 2, 0], sharp[0, H // 2, -3, 0]
    x = np.arange(W) + 0.5 - W // 2          # pixel centres from the edge
    cdf = np.array([0.5 * (1 + erf(v / (1.5 * np.sqrt(2)))) for v in x])
    profile = (row - low) / (high - low)
    np.testing.assert_allclose(profile[W // 2 - 4:W // 2 + 4], cdf[W // 2 - 4:W // 2 + 4], atol=0.03)
    assert np.abs(sharp[0, H // 2, W // 2 - 1, 0] - low) < 0.05 * (high - low)        # sharp: no ramp


def test_gaussian_blur_keeps_a_constant_and_the_mean():
    image = np.random.default_rng(0).random((20, 30, 3)).astype(np.float32)
    out = camera.gaussian_blur(image, 2.0)
    assert abs(out.mean() - image.mean()) < 0.01 and out.std() < 0.6 * image.std()
    np.testing.assert_allclose(camera.gaussian_blur(np.full((9, 7, 1), 3.0), 1.0), 3.0, rtol=1e-6)


def test_led_beam_falls_off_as_cos_m_off_the_leds_axis(tmp_path):
    maps = _matte(np.full((H, W, 3), 0.5))
    capture, plain = _capture(tmp_path / "a", maps)
    _, beamed = _capture(tmp_path / "b", maps, simulate.Photography(led_beam=20.0))
    p = formats.pixel_positions(W, H, 1e-4)
    for i, light in enumerate(capture.lights):
        q = np.asarray(light.position_m)
        to_pixel = (p - q) / np.linalg.norm(p - q, axis=-1, keepdims=True)
        cos = to_pixel @ (-q / np.linalg.norm(q))
        np.testing.assert_allclose(beamed[i] / plain[i], (cos ** 20.0)[..., None] * np.ones(3), rtol=1e-5)
    assert (beamed / plain).min() < 0.997       # the effect is there at this size
    assert capture.lights[0].intensity.tolist() == [1.0, 1.0, 1.0]    # and not in capture.json


def test_intensity_spread_is_recorded_and_photographed(tmp_path):
    maps = _matte(np.full((H, W, 3), 0.5))
    even, plain = _capture(tmp_path / "a", maps)
    spread, varied = _capture(tmp_path / "b", maps, intensity_spread=0.1)
    recorded = np.stack([light.intensity for light in spread.lights])
    assert recorded.std() > 0.03
    for i in range(len(spread.lights)):
        np.testing.assert_allclose(varied[i] / plain[i], np.broadcast_to(recorded[i], (H, W, 3)), rtol=1e-5)


def test_led_error_is_photographed_and_not_recorded(tmp_path):
    maps = _matte(np.full((H, W, 3), 0.5))
    _, plain = _capture(tmp_path / "a", maps)
    erred, images = _capture(tmp_path / "b", maps, noise=simulate.Noise(led_error=0.1, seed=1))
    factor = (images / plain).reshape(len(erred.lights), -1, 3)
    assert np.ptp(factor, axis=1).max() < 1e-5                   # one factor per LED and channel
    assert 0.04 < factor[:, 0].std() < 0.2
    assert all(light.intensity.tolist() == [1.0, 1.0, 1.0] for light in erred.lights)


def test_jpeg_writes_one_8_bit_srgb_jpeg_per_light_that_reads_back(tmp_path):
    from fitter import cli
    args = ["simulate", "--preset", "walnut", "--size", "48", "--pitch", "5e-5", "--noise", "0", "--values",
            "radiance", "-q"]
    assert cli.main([*args, "-o", str(tmp_path / "hdr"), "--float"]) == 0
    assert cli.main([*args, "-o", str(tmp_path / "jpg"), "--jpeg", "--jpeg-quality", "90"]) == 0
    doc = json.loads((tmp_path / "jpg" / "capture.json").read_text())
    files = [light["exposures"] for light in doc["lights"]]
    assert all(len(f) == 1 and f[0]["file"].endswith(".jpg") for f in files) and doc["transfer"] == "srgb"
    assert doc["simulated"]["photography"]["jpeg_quality"] == 90
    import OpenImageIO as oiio
    spec = oiio.ImageInput.open(str(tmp_path / "jpg" / files[0][0]["file"])).spec()
    assert spec.format == oiio.TypeDesc("uint8") and spec.nchannels == 3
    exact, _ = read_orbit(tmp_path / "hdr")
    coded, _ = read_orbit(tmp_path / "jpg")
    bright = exact > 0.2 * exact.max()
    relative = np.abs(coded - exact)[bright] / exact[bright]
    assert np.median(relative) < 0.02            # 8-bit codes and JPEG: about 1%
    assert relative.max() > 1e-3                 # it is not the float capture


def test_jpeg_is_8_bit(tmp_path):
    from fitter import cli
    code = cli.main(["simulate", "-o", str(tmp_path / "c"), "--size", "16", "--brackets", "2",
                     "--image-format", "jpg", "--bracket-bits", "16", "-q"])
    assert code == 1 and not (tmp_path / "c").exists()


def test_photography_without_new_effects_records_what_it_did():
    """capture.json's photography of a capture without defocus, beam or JPEG has the keys it had."""
    record = camera.Photography(vignetting=0.2).record()
    assert set(record) == {"brackets", "ratio", "bits", "transfer", "image_format", "white_albedo",
                           "white_frames", "vignetting"}
    assert camera.Photography(defocus_px=1.0).record()["defocus_px"] == 1.0


def test_the_led_beam_reaches_the_white_reference(tmp_path):
    """The white target is lit by the same LEDs: the beam falls on it too, so the white reference
    takes it out of the BRDF values (as it takes out vignetting)."""
    maps = _matte(np.full((H, W, 3), 0.5))
    spread = {}
    for beam in (0.0, 40.0):
        folder = tmp_path / f"c{beam}"
        simulate.simulate(maps, rig.Rig(rings=[rig.Ring(count=8, incidence_deg=50, radius_m=0.05)], width=W, height=H,
                                        pixel_pitch_m=1e-4, values="radiance"), simulate.Noise(), folder,
                          dtype="float", photography=simulate.Photography(white_albedo=(0.5, 0.5, 0.5), led_beam=beam))
        signal, _ = read_orbit(folder)
        spread[beam] = np.ptp(signal[..., 0] / signal[..., 0].mean(axis=0, keepdims=True))
    # Without the white target's beam the BRDF would vary by the beam's 1 - cos^40 (about 1.5% here).
    assert spread[40.0] < spread[0.0] + 1e-4
