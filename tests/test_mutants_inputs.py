"""Capture checks that no test exercised (issue 14, section 3): a point light without an
intensity, brackets of mixed bit depth, a mask that is not a file name. Each gives one
line naming the file and the problem, exit status 1, and no output folder."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter import formats
from fitter.sim import rig, simulate, synth
from helpers import edited_capture

ROOT = Path(__file__).resolve().parents[1]
SIZE = 12


def run(*args):
    proc = subprocess.run([sys.executable, "-m", "fitter", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def _capture(folder, photography=None, white=None):
    maps = synth.synthesize(synth.NOISE_PRESETS["oak"], 0, SIZE, SIZE, 1e-5)   # any valid sample: the checks are on the files
    the_rig = rig.Rig(width=SIZE, height=SIZE, pixel_pitch_m=1e-5, seed=0, rings=[rig.Ring(count=12)])
    simulate.simulate(maps, the_rig, simulate.Noise(relative=0.0), folder, dtype="float", photography=photography)
    return folder


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _capture(tmp_path_factory.mktemp("plain") / "capture")


@pytest.fixture(scope="module")
def bracketed(tmp_path_factory):
    return _capture(tmp_path_factory.mktemp("brackets") / "capture",
                    simulate.Photography(brackets=2, bits=8, transfer="srgb"))


_broken = edited_capture


def _expect_one_line(tmp_path, broken, message):
    out = tmp_path / "maps"
    code, lines = run("fit", broken, "-o", out, "--fast")
    assert code == 1
    assert len(lines) == 1 and message in lines[0], lines
    assert str(broken) in lines[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_point_light_without_intensity(plain, tmp_path):
    """Without a white reference a point light's intensity is needed; it is not taken as (1, 1, 1)."""
    broken = _broken(tmp_path, plain, lambda folder, doc: doc["lights"][4].pop("intensity"))
    _expect_one_line(tmp_path, broken, "capture.json: light 4 has 'position_m' but no 'intensity'")


@pytest.mark.parametrize("mask", [3, ["mask.exr"], {"file": "mask.exr"}])
def test_mask_that_is_not_a_file_name(plain, tmp_path, mask):
    broken = _broken(tmp_path, plain, lambda folder, doc: doc.update(mask=mask))
    _expect_one_line(tmp_path, broken, f"capture.json: 'mask' must be a non-empty file name, got {mask!r}")


def _sixteen_bit_bracket(folder, doc):
    name = doc["lights"][5]["exposures"][1]["file"]
    codes = formats.read_image(folder / name)
    formats.write_image(folder / name, np.round(codes * 65535).astype(np.uint16))


def test_brackets_of_mixed_bit_depth(bracketed, tmp_path):
    doc = json.loads((bracketed / "capture.json").read_text())
    first, second = (e["file"] for e in doc["lights"][5]["exposures"])
    assert formats.ImageReader(bracketed / first).bits == 8
    broken = _broken(tmp_path, bracketed, _sixteen_bit_bracket)
    assert formats.ImageReader(broken / second).bits == 16
    _expect_one_line(tmp_path, broken, f"{first}: brackets of one light mix bit depths: {first} (8), {second} (16)")
