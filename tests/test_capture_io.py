"""From a real rig's photos to maps (issue 6): brackets, white reference, colour,
RTI .lp files, the Dask tile fit, and the bad inputs of each."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter.acquire import calibrate, hdr, lp
from fitter import fitting, formats, pipeline
from fitter.sim import rig, simulate, synth
from fitter.acquire.calibrate import BandSource
from helpers import errors

ROOT = Path(__file__).resolve().parents[1]
SIZE = 24


def run(*args):
    proc = subprocess.run([sys.executable, "-m", "fitter", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def simulate_photos(folder, photography=None, noise=0.02, led_error=0.0, preset="oak", pitch=1e-5, **rig_options):
    maps = synth.synthesize(preset, 0, SIZE, SIZE, pitch)
    the_rig = rig.Rig(width=SIZE, height=SIZE, pixel_pitch_m=pitch, seed=0, **rig_options)
    simulate.simulate(maps, the_rig, simulate.Noise(relative=noise, led_error=led_error), folder, dtype="float",
                      photography=photography)
    return maps


def fit_errors(folder, truth):
    maps, report = pipeline.fit_capture(folder, None, fitting.FitOptions())
    return errors(maps, truth), report


# --------------------------------------------------------------------------- HDR merge

def test_merge_recovers_radiance_across_the_range():
    """Radiance over 4 decades from three 8-bit sRGB brackets: every value within the
    quantisation of its best exposure; the top is clipped in the long exposures."""
    radiance = np.geomspace(2e-3, 0.9, 300)[None, :, None].repeat(3, -1).astype(np.float32)
    times = hdr.bracket_times(3, 4.0, 1.0)
    codes = [hdr.expose(radiance, t, "srgb", 8) for t in times]
    assert (codes[2] == 255).mean() > 0.3            # the longest exposure clips the top
    merged, saturated = hdr.merge(codes, times, "srgb", 8)
    assert not saturated.any()
    np.testing.assert_allclose(merged, radiance, rtol=0.03)
    single, _ = hdr.merge(codes[:1], times[:1], "srgb", 8)
    dark = radiance[..., 0] < 0.01
    # The bracket beats the shortest exposure alone where it is dark.
    assert np.abs(merged / radiance - 1)[dark].mean() < 0.5 * np.abs(single / radiance - 1)[dark].mean()


def test_merge_flags_pixels_clipped_in_every_exposure():
    codes = [np.full((1, 2, 3), 255, np.uint8), np.full((1, 2, 3), 255, np.uint8)]
    codes[0][0, 1] = 100
    codes[1][0, 1] = 200
    merged, saturated = hdr.merge(codes, [1.0, 2.0], "linear", 8)
    assert saturated.tolist() == [[True, False]]
    assert merged[0, 0, 0] == pytest.approx(1.0)   # the shortest exposure's value: a lower bound
    assert merged[0, 1, 0] == pytest.approx((100 / 255 * (100 / 255 - 1.5 / 255) + 200 / 255 / 2 * (255 - 1.5 - 200) / 255)
                                            / ((100 - 1.5) / 255 + (255 - 1.5 - 200) / 255), rel=1e-4)


def test_sixteen_bit_linear_tiff_round_trip(tmp_path):
    radiance = np.linspace(0.001, 0.95, 64 * 3).reshape(8, 8, 3).astype(np.float32)
    formats.write_image(tmp_path / "a.tif", hdr.expose(radiance, 1.0, "linear", 16))
    with hdr.ExposureReader(tmp_path, [("a.tif", 1.0)], (8, 8), "linear") as reader:
        assert reader.bits == 16
        np.testing.assert_allclose(reader.read_rows(0, 8), radiance, atol=1e-4)


# --------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def exr_and_brackets(tmp_path_factory):
    root = tmp_path_factory.mktemp("brackets")
    truth = simulate_photos(root / "exr")
    simulate_photos(root / "png", simulate.Photography(brackets=3, bits=8, transfer="srgb"))
    return root, truth


def test_bracketed_8bit_capture_fits_like_float_exr(exr_and_brackets):
    """Issue 6: the same capture as clipped, quantised 8-bit brackets fits within 1.5x the error of float EXR."""
    root, truth = exr_and_brackets
    doc = json.loads((root / "png" / "capture.json").read_text())
    assert doc["transfer"] == "srgb" and len(doc["lights"][0]["exposures"]) == 3
    assert formats.ImageReader(root / "png" / doc["lights"][0]["exposures"][0]["file"]).bits == 8
    reference, _ = fit_errors(root / "exr", truth)
    bracketed, report = fit_errors(root / "png", truth)
    assert report["calibration"]["brackets"]
    for key in ("fiber_median", "fiber_p95", "width_median", "diffuse_median", "fiber_color_median"):
        assert bracketed[key] <= 1.5 * reference[key], (key, bracketed[key], reference[key])


def test_white_reference_replaces_led_calibration(tmp_path):
    """LEDs 10% off their recorded intensity and a vignetting camera: with the white
    target the fit is as good as a calibrated rig; without it, it is not."""
    photo = simulate.Photography(brackets=3, white_albedo=(0.8, 0.75, 0.7), vignetting=0.3)
    truth = simulate_photos(tmp_path / "cap", photo, led_error=0.1, values="radiance", camera="pinhole",
                            camera_height_m=0.4, pitch=1e-3)
    with_white, report = fit_errors(tmp_path / "cap", truth)
    assert report["calibration"]["white_reference"]
    assert with_white["diffuse_median"] <= 0.02 and with_white["fiber_median"] <= 0.2
    doc = json.loads((tmp_path / "cap" / "capture.json").read_text())
    # Light positions are still needed, intensities are not.
    for light in doc["lights"]:
        light.pop("intensity")
    (tmp_path / "cap" / "capture.json").write_text(json.dumps(doc))
    again, _ = fit_errors(tmp_path / "cap", truth)
    assert again == with_white
    doc.pop("white_reference")
    for light in doc["lights"]:
        light["intensity"] = [1.0, 1.0, 1.0]
    (tmp_path / "cap" / "capture.json").write_text(json.dumps(doc))
    without, _ = fit_errors(tmp_path / "cap", truth)
    assert without["diffuse_median"] > 5 * with_white["diffuse_median"]


def _paint_chart(image, patches):
    """Lambertian patches of known albedo (a chart in the frame: BRDF rgb / pi, no finish) into
    a BRDF image; returns the chart json."""
    chart = []
    for (x0, y0, x1, y1), rgb in patches:
        image[y0:y1, x0:x1] = np.asarray(rgb) / np.pi
        chart.append({"rect": [x0, y0, x1, y1], "rgb": list(rgb)})
    return chart


@pytest.mark.parametrize("kind", ["chart", "grey"])
def test_colour_correction_undoes_the_camera(tmp_path, kind):
    """A camera with a colour cast (and crosstalk): a chart's 3x3 matrix or a grey region's
    white balance brings the fitted diffuse colour back."""
    maps = synth.synthesize("walnut", 0, SIZE, SIZE)
    patches = [((0, 0, 4, 4), (0.6, 0.2, 0.1)), ((4, 0, 8, 4), (0.1, 0.5, 0.2)), ((8, 0, 12, 4), (0.15, 0.2, 0.6)),
               ((12, 0, 16, 4), (0.5, 0.5, 0.5))]
    camera = np.array([[1.3, 0.1, 0.0], [0.05, 1.0, 0.05], [0.0, 0.1, 0.7]]) if kind == "chart" else np.diag([1.3, 1.0, 0.7])
    lights = simulate.rig_lights(rig.Rig(width=SIZE, height=SIZE, rings=[rig.Ring(count=60)]))
    images = []
    for light in lights:
        image = simulate.render_light(maps, light, {"type": "orthographic"}, values="brdf")
        chart = _paint_chart(image, patches)
        images.append(np.einsum("ij,hwj->hwi", camera, image).astype(np.float32))
    simulate.write_capture(tmp_path / "cap", maps, lights, {"type": "orthographic"}, "brdf", images)
    doc = json.loads((tmp_path / "cap" / "capture.json").read_text())
    wood = np.ones((SIZE, SIZE), bool)
    wood[:4, :16] = False
    plain, _ = pipeline.fit_capture(tmp_path / "cap")
    doc["color"] = {"chart": chart} if kind == "chart" else {"grey": {"rect": chart[3]["rect"]}}
    (tmp_path / "cap" / "capture.json").write_text(json.dumps(doc))
    corrected, _ = pipeline.fit_capture(tmp_path / "cap")

    def cast(fitted):   # colour error of the diffuse term on the wood (not the chart)
        ratio = fitted.diffuse[wood] / maps.diffuse[wood]
        return float(np.median(np.abs(ratio / ratio.mean(-1, keepdims=True) - 1)))

    assert cast(plain) > 0.1
    assert cast(corrected) < 0.02
    if kind == "chart":   # absolute: the matrix also fixes the level
        assert np.median(np.abs(corrected.diffuse[wood] / maps.diffuse[wood] - 1)) < 0.02


# --------------------------------------------------------------------------- .lp files

def _write_lp(folder, count=8, lines=None, suffix=".png"):
    folder.mkdir(parents=True, exist_ok=True)
    maps = synth.synthesize("oak", 0, 16, 12)
    entries = []
    for k in range(count):
        az = 2 * np.pi * k / count
        direction = np.array([np.sin(1.0) * np.cos(az), np.sin(1.0) * np.sin(az), np.cos(1.0)])
        light = formats.Light("x", direction=direction, irradiance=np.ones(3))
        image = simulate.render_light(maps, light, {"type": "orthographic"})
        name = f"IMG_{k:04d}{suffix}"
        formats.write_image(folder / name, hdr.expose(image, 1.0 / max(image.max(), 1e-6), "srgb", 8)
                            if suffix != ".exr" else image, dtype="float")
        entries.append(f"{name} {2 * direction[0]:.6f} {2 * direction[1]:.6f} {2 * direction[2]:.6f}")
    (folder / "lights.lp").write_text("\n".join([str(count if lines is None else lines)] + entries) + "\n")
    return folder / "lights.lp"


def test_from_lp_makes_a_capture_that_fits(tmp_path):
    lp_file = _write_lp(tmp_path / "rti", count=12)
    code, lines = run("from-lp", lp_file, "-o", tmp_path / "cap", "--pitch", "2e-5", "-q")
    assert code == 0, lines
    capture = formats.load_capture(tmp_path / "cap")
    assert (capture.width, capture.height, len(capture.lights)) == (16, 12, 12)
    assert capture.transfer == "srgb" and capture.pixel_pitch_m == 2e-5
    np.testing.assert_allclose(np.linalg.norm(capture.lights[3].direction), 1.0)
    assert (tmp_path / "cap" / capture.lights[0].file).is_file()
    code, lines = run("fit", tmp_path / "cap", "-o", tmp_path / "maps", "--fast", "-q")
    assert code == 0, lines
    assert np.isfinite(formats.load_maps(tmp_path / "maps").diffuse).all()


# --------------------------------------------------------------------------- Dask

def test_one_blas_thread_holds_until_the_last_of_overlapping_fits_ends():
    # dask's in-process workers run fits in threads whose limits overlap without nesting: the first
    # fit to end must not lift the limit under the other (it did, and the maps then differed).
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from fitter.pipeline.rows import _one_blas_thread

    def blas_threads():
        return {pool["num_threads"] for pool in threadpoolctl.threadpool_info() if pool["user_api"] == "blas"}

    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        if blas_threads() != {2}:
            pytest.skip("this BLAS does not take a thread count")
        first, second = _one_blas_thread(), _one_blas_thread()
        first.__enter__()
        second.__enter__()
        assert blas_threads() == {1}
        first.__exit__(None, None, None)
        assert blas_threads() == {1}
        second.__exit__(None, None, None)
        assert blas_threads() == {2}


def test_dask_tiles_give_the_single_process_maps(tmp_path):
    from fitter.pipeline import distributed
    simulate_photos(tmp_path / "cap", preset="maple")
    options, run = fitting.FitOptions(), pipeline.RunOptions(chunk_pixels=96)      # 4-row bands, 6 of them
    single, _ = pipeline.fit_capture(tmp_path / "cap", None, options, run=run)
    tiled, report = distributed.fit_capture_distributed(tmp_path / "cap", tmp_path / "maps", options, workers=2,
                                                        tile_bands=2, processes=False, run=run)
    assert report["distributed"]["tiles"] == 3
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(tiled, name), getattr(single, name))
    np.testing.assert_array_equal(tiled.extra["fit_case"], single.extra["fit_case"])
    assert formats.load_maps(tmp_path / "maps").width == SIZE
    # As `fit --workers` runs it: the client streams the tiles to the folder.
    none, _ = distributed.fit_capture_distributed(tmp_path / "cap", tmp_path / "streamed", options, workers=2,
                                                  tile_bands=2, processes=False, keep_maps=False, run=run)
    streamed, written = formats.load_maps(tmp_path / "streamed"), formats.load_maps(tmp_path / "maps")
    assert none is None
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(streamed, name), getattr(written, name))


# --------------------------------------------------------------------------- bad input

@pytest.fixture(scope="module")
def bracketed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad") / "capture"
    simulate_photos(folder, simulate.Photography(brackets=2, white_albedo=(0.8, 0.8, 0.8)), values="radiance")
    return folder


def _misaligned(folder, doc):
    formats.write_image(folder / doc["lights"][4]["exposures"][1]["file"], np.zeros((SIZE, SIZE - 2, 3), np.uint8))


def _out_of_order(folder, doc):
    doc["lights"][6]["exposures"].reverse()


def _saturated_white(folder, doc):
    white = doc["white_reference"]["files"][9]["exposures"][0]["file"]
    codes = formats.read_image(folder / white)
    codes[5:7, 3:9] = 1.0
    formats.write_image(folder / white, np.round(codes * 255).astype(np.uint8))


def _chart_outside(folder, doc):
    doc["color"] = {"chart": [{"rect": [0, 0, 4, 4], "rgb": [0.5, 0.2, 0.1]}, {"rect": [4, 0, 8, 4], "rgb": [0.1, 0.5, 0.2]},
                              {"rect": [20, 20, 30, 26], "rgb": [0.1, 0.2, 0.5]}]}


BAD = {
    "misaligned bracket": (_misaligned, "orbit_004_e1.png: image is 22 x 24, expected 24 x 24"),
    "exposures out of order": (_out_of_order, "light 6 'exposures' must be in increasing exposure_s order"),
    "saturated white": (_saturated_white, "white_009_e0.png: white reference is saturated at 12 pixels in rows 5-6"),
    "chart outside": (_chart_outside, "color chart patch 2 rect [20, 20, 30, 26] is outside the 24 x 24 image"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_photos_give_one_line_naming_the_file(bracketed, tmp_path, case):
    edit, message = BAD[case]
    broken = tmp_path / "broken"
    shutil.copytree(bracketed, broken)
    doc = json.loads((broken / "capture.json").read_text())
    edit(broken, doc)
    (broken / "capture.json").write_text(json.dumps(doc))
    out = tmp_path / "maps"
    code, lines = run("fit", broken, "-o", out, "--fast")
    assert code == 1
    assert len(lines) == 1 and message in lines[0], lines
    assert str(broken) in lines[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_lp_count_mismatch_and_bad_line(tmp_path):
    lp_file = _write_lp(tmp_path / "rti", count=6, lines=7)
    code, lines = run("from-lp", lp_file, "-o", tmp_path / "cap")
    assert code == 1 and len(lines) == 1
    assert f"{lp_file}: first line says 7 images but 6 image lines follow" in lines[0]
    assert not (tmp_path / "cap").exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    text = lp_file.read_text().splitlines()
    text[0] = "6"
    text[3] = text[3].rsplit(" ", 1)[0] + " -0.5"
    lp_file.write_text("\n".join(text) + "\n")
    with pytest.raises(formats.FormatError, match="lights.lp: line 4: light direction .* is not above the sample"):
        lp.read_lp(lp_file)


def test_band_source_memory_is_a_band(bracketed):
    """Reading one band of a bracketed, white-referenced capture holds only that band."""
    capture = formats.load_capture(bracketed)
    with BandSource(capture) as bands:
        assert isinstance(bands, calibrate.BandSource) and bands.values == "brdf"
        band = bands.read(3, 5)
    assert band.shape == (2, SIZE, len(capture.lights), 3) and np.isfinite(band).all()
