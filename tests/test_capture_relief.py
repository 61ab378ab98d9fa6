"""The add-on's capture with relief and shadows: the Cycles frames (a relief mesh, the probe with a
normal map and a shadow ray) against the NumPy simulator's (fitter.sim.relief)."""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import json

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats, geometry
from fitter.sim import relief, synth

SIZE = 48
LEDS = 8
PITCH = 1e-5          # 10 um: the pores are several pixels wide
SCALE = 4.0           # quarter-sawn oak's pores, 4 times as deep: shadows a few pixels long


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    work = tmp_path_factory.mktemp("relief_capture")
    maps = relief.scaled(synth.synthesize("oak_quartered", 0, SIZE, SIZE, PITCH), SCALE)
    formats.write_maps(maps, work / "maps")
    out = {"maps": maps}
    with bpy_support.dev_addon(tmp_path_factory.mktemp("dev_repo"), "woodscan_relief"):
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        assert bpy.ops.woodscan.create_sample(maps_dir=str(work / "maps"), sample_dir=str(work / "sample")) \
            == {"FINISHED"}
        assert bpy.ops.woodscan.build_rig(led_count=LEDS, incidence_deg=60.0, radius_m=0.25,
                                          camera_type="orthographic") == {"FINISHED"}
        for name, simulation, shaded, shadows in (("cycles", "cycles", True, True), ("numpy", "numpy", True, True),
                                                  ("cycles_flat", "cycles", False, False)):
            assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / name), simulation=simulation,
                                                     samples=1, relief=shaded, shadows=shadows) == {"FINISHED"}
            capture = formats.load_capture(work / name)
            out[name] = (capture, np.stack([formats.read_image(capture.folder / light.file)
                                            for light in capture.lights]))
        assert "Woodscan Capture" not in bpy.data.scenes and "Woodscan Relief" not in bpy.data.meshes
    return out


def test_cycles_relief_and_shadows_match_the_numpy_simulator(captures):
    (capture, cycles), (_, numpy_images) = captures["cycles"], captures["numpy"]
    assert capture.extra["simulated"]["relief"] == {"normals": True, "shadows": True, "scale": 1.0}
    dark_c, dark_n = cycles.max(-1) == 0, numpy_images.max(-1) == 0
    assert dark_n.mean() > 0.002                      # there are shadows to compare
    # Shadowed where the NumPy horizon says so (its nearest-pixel march, against Cycles' mesh between
    # pixel centres, may disagree on a pixel at a shadow's edge).
    assert (dark_c & dark_n).sum() >= 0.8 * dark_n.sum() and (dark_c & ~dark_n).sum() <= 0.2 * dark_c.sum()
    lit = ~dark_c & ~dark_n
    np.testing.assert_allclose(cycles[lit], numpy_images[lit], rtol=4e-3, atol=2e-3 * numpy_images.max())


def test_relief_tilts_the_cycles_frames(captures):
    (_, shaded), (_, flat) = captures["cycles"], captures["cycles_flat"]
    tilt = np.degrees(np.arccos(geometry.decode_normal(captures["maps"].extra["normal"])[..., 2]))
    lit = (shaded.max(-1) > 0).all(0)
    change = np.abs(shaded - flat).max(axis=(0, 3)) / flat.max()
    assert change[(tilt > 10) & lit].mean() > 0.02            # a tilted pixel looks different
    assert np.median(change[tilt < 0.1]) < 1e-3               # a level one does not (but in a shadow)


def test_truth_of_a_relief_capture_carries_its_normal_and_height(captures):
    capture, _ = captures["cycles"]
    truth = formats.load_maps(capture.folder / "truth")
    np.testing.assert_allclose(truth.extra["height"], captures["maps"].extra["height"], atol=1e-12)
    np.testing.assert_allclose(truth.extra["normal"], captures["maps"].extra["normal"], atol=1e-6)
    assert json.loads((capture.folder / "capture.json").read_text())["simulated"]["renderer"] == "cycles"
