"""``python -m fitter``: the commands, and bad input giving one clear line and no output."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter import formats
from fitter.cli import main
from helpers import edited_capture

ROOT = Path(__file__).resolve().parents[1]


def run(*args):
    """Run the CLI in a subprocess: (exit status, stderr lines)."""
    proc = subprocess.run([sys.executable, "-m", "fitter", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli") / "capture"
    assert main(["simulate", "--preset", "walnut", "--size", "16x12", "--leds", "36", "-o", str(folder), "-q"]) == 0
    return folder


def test_simulate_writes_capture_and_truth(capture):
    doc = json.loads((capture / "capture.json").read_text())
    assert doc["format"] == "woodscan-capture" and doc["version"] == 1 and len(doc["lights"]) == 36
    assert (doc["width"], doc["height"]) == (16, 12)
    assert formats.read_image(capture / doc["lights"][0]["file"]).shape == (12, 16, 3)
    truth = formats.load_maps(capture / "truth")
    assert truth.fiber_direction.shape == (12, 16, 3)


def test_fit_writes_spec_maps(capture, tmp_path):
    assert main(["fit", str(capture), "-o", str(tmp_path / "maps"), "-q"]) == 0
    maps = formats.load_maps(tmp_path / "maps")
    for name in formats.MAP_NAMES:
        assert np.isfinite(getattr(maps, name)).all()
    np.testing.assert_allclose(np.linalg.norm(maps.fiber_direction, axis=-1), 1, rtol=1e-5)
    assert (maps.fiber_direction[..., 2] >= 0).all()
    report = json.loads((tmp_path / "maps" / "report.json").read_text())
    assert report["lights"] == 36 and abs(sum(report["fit_cases"].values()) - 1) < 1e-9
    for png in ("diffuse", "fiber_color", "fiber_direction", "highlight_width"):
        assert formats.read_image(tmp_path / "maps" / "preview" / f"{png}.png").shape == (12, 16, 3)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no staging folders left


@pytest.mark.parametrize("fast", [False, True])
def test_fit_estimate_gains_reaches_the_fit(capture, tmp_path, fast):
    """--estimate-gains, with and without --fast: the report carries one gain triple per light."""
    assert main(["fit", str(capture), "-o", str(tmp_path / "maps"), "-q", "--estimate-gains"]
                + (["--fast"] if fast else [])) == 0
    report = json.loads((tmp_path / "maps" / "report.json").read_text())
    assert report["light_gains"]["source"] == "estimated from the data"
    assert np.array(report["light_gains"]["gains"]).shape == (36, 3)


def test_render_and_info(capture, tmp_path):
    assert main(["render", str(capture / "truth"), "-o", str(tmp_path / "r.exr"), "--azimuth", "30", "-q"]) == 0
    image = formats.read_image(tmp_path / "r.exr")
    assert image.shape == (12, 16, 3) and image.max() > 0
    assert main(["render", str(capture / "truth"), "-o", str(tmp_path / "r.png"), "-q"]) == 0
    code, lines = run("info", capture)
    assert code == 0
    code, lines = run("info", capture / "truth")
    assert code == 0


bad_capture = edited_capture


def _corrupt_image(folder, doc):
    (folder / doc["lights"][3]["file"]).write_bytes(b"\x76\x2f\x31\x01 not really an exr" * 10)


def _wrong_size(folder, doc):
    formats.write_image(folder / doc["lights"][5]["file"], np.ones((12, 15, 3)))


def _nan_image(folder, doc):
    image = np.ones((12, 16, 3), np.float32)
    image[4, 4, 1] = np.nan
    formats.write_image(folder / doc["lights"][7]["file"], image, dtype="float")


BAD_INPUTS = {
    "missing image": (lambda f, d: (f / d["lights"][2]["file"]).unlink(), "orbit_002.exr: file not found"),
    "corrupt image": (_corrupt_image, "orbit_003.exr: cannot read image"),
    "wrong size": (_wrong_size, "orbit_005.exr: image is 15 x 12, expected 16 x 12"),
    "NaN": (_nan_image, "orbit_007.exr: contains NaN or Inf"),
    "light count": (lambda f, d: d.update(light_count=40), "'light_count' is 40 but 'lights' lists 36"),
    "missing key": (lambda f, d: d.pop("pixel_pitch_m"), "missing key 'pixel_pitch_m'"),
    "unknown version": (lambda f, d: d.update(version=2), "unknown capture format version 2"),
    "unknown format": (lambda f, d: d.update(format="something-else"), "\"format\" is 'something-else'"),
    "bad values": (lambda f, d: d.update(values="counts"), "'values' must be"),
    "light below": (lambda f, d: d["lights"][0].update(position_m=[0.1, 0.0, -0.1]), "light 0 is not above the sample"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_capture_gives_one_line_and_leaves_output_alone(capture, tmp_path, case):
    edit, message = BAD_INPUTS[case]
    broken = bad_capture(tmp_path, capture, edit)
    out = tmp_path / "maps"
    with formats.atomic_folder(out) as staging:      # an earlier result of ours
        (staging / "keep.txt").write_text("earlier result")
    code, lines = run("fit", broken, "-o", out)
    assert code == 1
    assert len(lines) == 1 and message in lines[0], lines
    assert str(broken) in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    assert sorted(p.name for p in out.iterdir()) == [formats.OUTPUT_MARKER, "keep.txt"]


def test_missing_capture_folder(tmp_path):
    code, lines = run("fit", tmp_path / "nope", "-o", tmp_path / "maps")
    assert code == 1 and len(lines) == 1 and "nope: capture folder not found" in lines[0]
    assert not (tmp_path / "maps").exists()


def test_corrupt_json(tmp_path):
    (tmp_path / "cap").mkdir()
    (tmp_path / "cap" / "capture.json").write_text("{ not json")
    code, lines = run("fit", tmp_path / "cap", "-o", tmp_path / "maps")
    assert code == 1 and len(lines) == 1 and "not valid JSON" in lines[0]


def test_bad_maps_folder(capture, tmp_path):
    maps = tmp_path / "maps"
    shutil.copytree(capture / "truth", maps)
    formats.write_image(maps / "highlight_width.exr", -np.ones((12, 16)), dtype="float")
    code, lines = run("render", maps, "-o", tmp_path / "r.png")
    assert code == 1 and len(lines) == 1 and "highlight_width.exr: highlight width must be positive" in lines[0]
    assert not (tmp_path / "r.png").exists()


def test_usage_errors_exit_non_zero(tmp_path):
    code, _ = run("simulate", "--size", "0x3", "-o", tmp_path / "c")
    assert code == 2 and not (tmp_path / "c").exists()
