"""The artist BSDF's fiber and coat against the NumPy model (issue 14: pytest never checked
them; tests/test_shaders.py compares only the diffuse term and the exact probe).

Tiny Cycles frames (16 x 16, one sample, no bounces) of planar oak, for the OSL shader and
the node group: one light on the 60-degree ring at the fiber highlight, one overhead near
the coat's mirror direction with the fiber off. Both variants are built to be exact at the
ring's highlight (docs/shaders.md), and the coat is exact near its mirror direction:
measured, render / model of the fiber term 0.964 to 1.008 per pixel (median 1.001), of
the coat 0.988 to 0.998 (median 0.996). The limits are coarser (10% median, 25% any
pixel); a wrong weight, a lobe turned the wrong way or a coat five times too strong errs
by far more.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import dataclasses
import math

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats
from fitter.sim import simulate, synth
from shaders import materials
from lab import blender_scene as wscene

SIZE = 16
PITCH = 2e-3
CAMERA = {"type": "orthographic"}
# On the thesis ring (60 degrees, 0.25 m) at azimuth 97.4 degrees: the planar oak's fiber highlight.
RING_LIGHT = np.array([0.25 * math.cos(1.7), 0.25 * math.sin(1.7), 0.25 / math.tan(math.radians(60))])
# Nearly overhead: the clear coat's mirror lobe covers the sample.
OVERHEAD_LIGHT = np.array([0.004, -0.003, 0.25])
INTENSITY = np.array([1.0, 0.9, 0.8])


@pytest.fixture(scope="module")
def oak(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps") / "oak"
    # The noise generator on purpose: smooth maps at 2 mm, so a 16 px swatch has no sub-pixel pores or rays.
    maps = synth.synthesize(synth.NOISE_PRESETS["oak"], seed=3, width=SIZE, height=SIZE, pixel_pitch_m=PITCH)
    formats.write_maps(maps, folder)
    return folder, formats.load_maps(folder)


def _render(material, light_position):
    scene = bpy.context.scene
    wscene.setup_render(scene, SIZE, SIZE)
    wscene.sample_plane(SIZE * PITCH, SIZE * PITCH, material)
    wscene.overhead_camera(SIZE * PITCH, SIZE * PITCH)
    wscene.point_light(light_position, INTENSITY)
    return wscene.render_array(scene)


def _model(maps, light_position, **options):
    light = formats.Light("x", position_m=light_position, intensity=INTENSITY)
    return simulate.render_light(maps, light, CAMERA, **options)


def _matte(maps):
    return dataclasses.replace(maps, fiber_color=np.zeros_like(maps.fiber_color))


@pytest.mark.parametrize("variant", ["osl", "node_group"])
def test_fiber_highlight_matches_the_model(oak, variant):
    """Where the model's fiber term outshines its diffuse term, the render's fiber term (render
    minus the model's diffuse and coat) is the model's to within 10% (median) and 25% (every pixel)."""
    folder, maps = oak
    bpy_support.clean_file()
    image = _render(materials.make_material(folder, variant), RING_LIGHT)
    rest = _model(_matte(maps), RING_LIGHT)                  # diffuse + coat
    fiber = _model(maps, RING_LIGHT) - rest
    region = fiber.mean(-1) > rest.mean(-1)
    assert region.mean() > 0.5, region.mean()
    ratio = (image - rest)[region].mean(-1) / fiber[region].mean(-1)
    assert abs(np.median(ratio) - 1) < 0.1, np.median(ratio)
    assert np.abs(ratio - 1).max() < 0.25, (ratio.min(), ratio.max())


@pytest.mark.parametrize("variant", ["osl", "node_group"])
def test_coat_matches_the_model(oak, variant):
    """A light near the mirror direction, fiber off: the coat dominates every pixel; the render
    minus the model's diffuse is the model's coat to within 10% (median) and 25% (every pixel)."""
    folder, maps = oak
    bpy_support.clean_file()
    image = _render(materials.make_material(folder, variant, fiber_gain=0.0), OVERHEAD_LIGHT)
    diffuse = _model(_matte(maps), OVERHEAD_LIGHT, coat_weight=0.0)
    coat = _model(_matte(maps), OVERHEAD_LIGHT) - diffuse
    assert (coat.mean(-1) > 2 * diffuse.mean(-1)).all()
    ratio = (image - diffuse).mean(-1) / coat.mean(-1)
    assert abs(np.median(ratio) - 1) < 0.1, np.median(ratio)
    assert np.abs(ratio - 1).max() < 0.25, (ratio.min(), ratio.max())
