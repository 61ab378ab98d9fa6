"""The artist BSDFs on curved objects stay bounded at grazing angles (issue 15).

Coarse and fast (32 x 32 renders, one sample, point lights only): a 2 cm
cylinder and a bevelled plank wearing a steep-grain scan, lit from behind and
above so their silhouettes and bevels see the light at grazing angles, with the
exact probe shader, the OSL and the node group: no pixel may be brighter than
twice the probe's brightest. Before the fiber lobe was bounded these renders
held pixels up to 1e12 times the probe's brightest. Stricter figures (the
issue's firefly count, on more objects and lights): tests/bench/material_objects.py,
docs/shaders.md.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import sys
from pathlib import Path

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import material_objects as bench  # noqa: E402
import bpy  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

RESOLUTION = 48
LIGHTS = ("point az135 el50", "point az225 el50")


@pytest.fixture(scope="module")
def steep_maps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps") / "tilted"
    # The noise generator's tilted preset on purpose: steep fibers everywhere (10-28 degrees), no pores or rays.
    formats.write_maps(synth.synthesize(synth.NOISE_PRESETS["tilted"], seed=1, width=32, height=32,
                                        pixel_pitch_m=1e-3), folder)
    return folder


def _renders(maps_dir, shape, variant, lights=LIGHTS, diffuse_gain=1.0):
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, RESOLUTION, RESOLUTION)
    if variant == "probe":
        material = materials.make_material(maps_dir, variant, coat_weight=0.0)
        script = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeScript")
        script.inputs["DiffuseGain"].default_value = diffuse_gain
    else:
        material = materials.make_material(maps_dir, variant, coat_weight=0.0, normal_map=False,
                                           diffuse_gain=diffuse_gain)
    _, size = bench.make_object(shape, material)
    bench.camera(size)
    positions = dict(bench.point_lights())
    lamp = None if variant == "probe" else wscene.point_light((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))
    out = {}
    for name in lights:
        if lamp is None:
            materials.set_probe_light(material, positions[name], (1.0, 1.0, 1.0))
        else:
            lamp.location = tuple(float(v) for v in positions[name])
        out[name] = wscene.render_array(scene).mean(-1)
    return out


_PROBES = {}


@pytest.mark.parametrize("variant", ["osl", "node_group"])
@pytest.mark.parametrize("shape", ["cylinder", "plank"])
def test_bounded_at_grazing(steep_maps, shape, variant):
    if shape not in _PROBES:
        _PROBES[shape] = _renders(steep_maps, shape, "probe")
    probe = _PROBES[shape]
    assert all(image.max() > 0 for image in probe.values()), "the probe sees no light: the scene is wrong"
    rendered = _renders(steep_maps, shape, variant)
    for name in LIGHTS:
        p, r = probe[name], rendered[name]
        assert np.isfinite(r).all()
        fireflies = int(np.sum((r > 3.0 * p) & (r > p.max())))
        peak = float(r.max()) / float(p.max())
        assert peak < 2.0, (
            f"{variant} on the {shape}, {name}: brightest pixel {peak:.3g}x the probe's "
            f"({fireflies} pixels above 3x the probe there and its maximum)")


SIDE_LIGHT = ("point az180 el15",)


@pytest.mark.parametrize("variant", ["osl", "node_group"])
def test_fiber_lobe_within_the_models_peak_on_a_sphere(steep_maps, variant):
    """The fiber term alone on the sphere lit from the side at 15 degrees stays near the model's peak.
    Both variants place lobes along the highlight band, each weighted to the model on its ridge: OSL
    1.07x the probe's brightest, node group (version 12) 1.10x, no firefly pixel in either. The single
    lobe gave 1.33x and 22 firefly pixels (OSL FiberLobe 0) and 1.39x and 21 (node group version 9, its
    peak capped at the model's largest value for the view)."""
    probe = _renders(steep_maps, "sphere", "probe", SIDE_LIGHT, diffuse_gain=0.0)
    rendered = _renders(steep_maps, "sphere", variant, SIDE_LIGHT, diffuse_gain=0.0)
    for name in SIDE_LIGHT:
        p, r = probe[name], rendered[name]
        assert p.max() > 0 and np.isfinite(r).all()
        peak = float(r.max()) / float(p.max())
        assert peak < 1.45, f"{variant}, fiber only, {name}: brightest pixel {peak:.3g}x the probe's"


# Lights where the single lobe fitted at the rig's 60-degree ring put its energy in the wrong place
# (docs/shaders.md "On curved objects"): on the camera's side (the camera is at azimuth 270, 15 degrees
# up) and from behind.
BAND_LIGHTS = ("point az270 el50", "point az225 el15", "point az90 el50")


@pytest.mark.parametrize("variant", ["osl", "node_group"])
@pytest.mark.parametrize("shape", ["cylinder", "plank"])
def test_fiber_lobes_follow_the_model_under_any_light(steep_maps, shape, variant):
    """The fiber term alone (lobes along the highlight band: the OSL's FiberLobe 1, the node group's
    version 10 on) against the exact probe on curved objects, under lights away from the rig's ring: rel
    RMSE over the three lights <= 0.15 (the issue's target) and no pixel above 1.5x the probe's
    brightest. Measured here: OSL cylinder 0.046, plank 0.078, brightest 1.03x / 1.04x; node group
    (5 lobes, version 12) 0.077 and 0.103, 1.12x / 0.99x. The single lobe fitted at the ring fails it: the OSL's
    FiberLobe 0 0.61 and 0.71, the node group's version 9 0.600 and 0.710."""
    probe = _renders(steep_maps, shape, "probe", BAND_LIGHTS, diffuse_gain=0.0)
    assert all(image.max() > 0 for image in probe.values()), "the probe sees no light: the scene is wrong"
    rendered = _renders(steep_maps, shape, variant, BAND_LIGHTS, diffuse_gain=0.0)
    err = sum(float(np.sum((rendered[n] - probe[n]) ** 2)) for n in BAND_LIGHTS)
    ref = sum(float(np.sum(probe[n] ** 2)) for n in BAND_LIGHTS)
    rel = (err / ref) ** 0.5
    peak = max(float(rendered[n].max()) / float(probe[n].max()) for n in BAND_LIGHTS)
    assert rel <= 0.15, f"{variant} fiber lobes on the {shape}: rel RMSE {rel:.3f} against the probe"
    assert peak <= 1.5, f"{variant} fiber lobes on the {shape}: brightest pixel {peak:.3g}x the probe's"


RIM_LIGHT = ("point az135 el15",)


@pytest.mark.parametrize("variant", ["osl", "node_group"])
def test_no_fiber_light_on_the_terminator(steep_maps, variant):
    """The fiber term alone on the sphere under a low light from behind, so the top silhouette sees the
    camera and the light both at grazing angles: no firefly pixel (above 3x the probe there and above
    the probe's brightest). A Beckmann lobe's tail does not fall with T(wi) wi_z toward the horizon as
    the model does; the node group narrows each lobe on its horizon side to the model's falloff (the
    horizon fit, version 11). Measured here: none in either variant (brightest pixel 1.86x the probe's
    in the OSL, 1.36x in the node group, version 12); the node group's version 10 left 2 such pixels."""
    probe = _renders(steep_maps, "sphere", "probe", RIM_LIGHT, diffuse_gain=0.0)
    rendered = _renders(steep_maps, "sphere", variant, RIM_LIGHT, diffuse_gain=0.0)
    for name in RIM_LIGHT:
        p, r = probe[name], rendered[name]
        assert p.max() > 0 and np.isfinite(r).all()
        fireflies = int(np.sum((r > 3.0 * p) & (r > p.max())))
        assert fireflies == 0, (f"{variant}, fiber only, {name}: {fireflies} pixels above 3x the probe and its "
                                f"brightest ({float(r.max()) / float(p.max()):.3g}x)")
