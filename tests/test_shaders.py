"""The Blender shaders (shaders/): OSL compiles, every variant renders, the node
group survives save and reload, a missing map is a clear error.

Tiny renders only (16 x 16, one sample): these check behaviour, not fidelity
(that is tests/bench/shader_fidelity.py).
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import math
import shutil

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats, preview
from fitter.sim import simulate, synth
from shaders import materials, osl_source_path
from lab import blender_scene as wscene

SIZE = 16
PITCH = 2e-3
LIGHT = np.array([0.25 * math.cos(1.7), 0.25 * math.sin(1.7), 0.25 / math.tan(math.radians(60))])
INTENSITY = np.array([1.0, 0.9, 0.8])


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps") / "oak"
    formats.write_maps(synth.synthesize("oak", seed=3, width=SIZE, height=SIZE, pixel_pitch_m=PITCH),
                       folder, previews=preview.write_previews)
    return folder


def _render(material, engine="CYCLES", light=True):
    scene = bpy.context.scene
    wscene.setup_render(scene, SIZE, SIZE, engine=engine)
    wscene.sample_plane(SIZE * PITCH, SIZE * PITCH, material)
    wscene.overhead_camera(SIZE * PITCH, SIZE * PITCH)
    if light:
        wscene.point_light(LIGHT, INTENSITY)
    return wscene.render_array(scene)


@pytest.mark.parametrize("name", ["wood", "probe"])
def test_osl_compiles_and_script_node_gets_sockets(name, tmp_path):
    assert bpy_support.OSLQUERY_AVAILABLE, bpy_support.OSL_QUERY_ERROR
    bpy_support.clean_file()
    bpy.context.scene.render.engine = "CYCLES"
    copy = tmp_path / osl_source_path(name).name  # compiling writes .oso beside the source
    shutil.copy(osl_source_path(name), copy)
    material = bpy.data.materials.new("t")
    node = material.node_tree.nodes.new("ShaderNodeScript")
    node.mode = "EXTERNAL"
    node.filepath = str(copy)
    inputs = {s.name for s in node.inputs}
    assert {"Ior", "Tangent", "CoatRoughness", "CoatWeight"} <= inputs
    assert len(node.outputs) == 1 and node.outputs[0].type == "SHADER"
    if name == "probe":
        assert {"DiffuseMap", "FiberColorMap", "FiberDirectionMap", "HighlightWidthMap", "UV",
                "LightPosition", "LightIntensity"} <= inputs
    else:  # the maps come in through Image Texture nodes (shaders/texturing.py)
        assert {"Diffuse", "FiberColor", "FiberDirection", "HighlightWidth", "Normal", "FiberGain",
                "DiffuseGain"} <= inputs


@pytest.mark.parametrize("variant", ["probe", "osl", "node_group"])
def test_every_variant_renders_finite_and_lit(variant, maps_dir):
    bpy_support.clean_file()
    material = materials.make_material(maps_dir, variant)
    if variant == "probe":
        materials.set_probe_light(material, LIGHT, INTENSITY)
    image = _render(material, light=variant != "probe")
    assert image.shape == (SIZE, SIZE, 3)
    assert np.isfinite(image).all()
    assert (image > 0).mean() > 0.99, "black pixels"
    # Not pink: the magenta of a missing texture has G far below R and B.
    assert not np.allclose(image[..., 1], 0)


def test_probe_matches_numpy_model(maps_dir):
    """The exact probe reproduces docs/spec.md section 2 per pixel (target 1 %)."""
    bpy_support.clean_file()
    material = materials.make_material(maps_dir, "probe")
    materials.set_probe_light(material, LIGHT, INTENSITY)
    image = _render(material, light=False)
    maps = formats.load_maps(maps_dir)
    model = simulate.render_light(maps, formats.Light("x", position_m=LIGHT, intensity=INTENSITY),
                                  {"type": "orthographic"})
    np.testing.assert_allclose(image, model, rtol=0.01, atol=1e-6 * model.max())


def test_osl_and_node_group_agree_on_diffuse(maps_dir):
    """With the fiber and coat off, both artist variants give T(wo) <T> k_d cos / pi."""
    images = []
    for variant in ("osl", "node_group"):
        bpy_support.clean_file()
        material = materials.make_material(maps_dir, variant, fiber_gain=0.0, coat_weight=0.0, normal_map=False)
        images.append(_render(material))
    maps = formats.load_maps(maps_dir)
    import dataclasses
    matte = dataclasses.replace(maps, fiber_color=np.zeros_like(maps.fiber_color))
    model = simulate.render_light(matte, formats.Light("x", position_m=LIGHT, intensity=INTENSITY),
                                  {"type": "orthographic"}, coat_weight=0.0)
    for image in images:
        np.testing.assert_allclose(image, model, rtol=0.03)


def test_node_group_builds_on_clean_file_and_survives_reload(maps_dir, tmp_path):
    bpy_support.clean_file()
    group = materials.build_node_group()
    assert materials.build_node_group() is group, "not idempotent"
    assert group.name == materials.NODE_GROUP_NAME
    node_count = len(group.nodes)
    material = materials.make_material(maps_dir, "node_group", name="Wood NG")
    images = {n.image for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage"}
    assert {i.name for i in images} == {f"{m}.exr" for m in formats.MAP_NAMES + ("normal",)}  # three taps each
    assert all(i.colorspace_settings.is_data for i in images)
    before = _render(material)
    blend = tmp_path / "wood.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    group = bpy.data.node_groups[materials.NODE_GROUP_NAME]
    assert len(group.nodes) == node_count
    assert materials.build_node_group() is group
    after = wscene.render_array(bpy.context.scene)
    np.testing.assert_allclose(after, before, rtol=1e-4, atol=1e-7)


def test_osl_material_survives_reload(maps_dir, tmp_path):
    bpy_support.clean_file()
    material = materials.make_material(maps_dir, "osl", name="Wood OSL")
    before = _render(material)
    blend = tmp_path / "wood_osl.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    script = next(n for n in bpy.data.materials["Wood OSL"].node_tree.nodes if n.bl_idname == "ShaderNodeScript")
    assert script.mode == "INTERNAL" and "woodscan_wood" in script.script.name
    after = wscene.render_array(bpy.context.scene)
    np.testing.assert_allclose(after, before, rtol=1e-4, atol=1e-7)


def test_node_group_renders_in_eevee(maps_dir):
    """The node group in EEVEE: its shader builds (EEVEE renders a material it cannot compile or link
    in magenta, as it did the band lobes of version 11 before EEVEE took its lighter ones:
    "Uniform block node_tree too big (81456/65536)"), and the sample's mean is within 25% of Cycles'
    (tests/bench/eevee_compile.py: 0.4% and 14% below it under its two lights, version 12). Skipped only where EEVEE cannot start (an empty scene does not render: no GPU
    context); where it can, any error rendering the node group fails the test."""
    engine = wscene.eevee_engine()
    scene = bpy_support.clean_file()
    wscene.setup_render(scene, 4, 4, engine=engine)
    wscene.overhead_camera(SIZE * PITCH, SIZE * PITCH)
    try:
        wscene.render_array(scene)
    except RuntimeError as exc:  # no GPU context at all on this machine
        pytest.skip(f"EEVEE cannot start here: {exc}")
    bpy_support.clean_file()
    cycles = _render(materials.make_material(maps_dir, "node_group"))
    bpy_support.clean_file()
    material = materials.make_material(maps_dir, "node_group")
    image = _render(material, engine=engine)
    assert np.isfinite(image).all() and image.max() > 0
    assert not np.allclose(image, (1.0, 0.0, 1.0), atol=1e-3), "EEVEE could not build the shader: magenta"
    ratio = float(image.mean()) / float(cycles.mean())
    assert 0.75 < ratio < 1.33, f"EEVEE's mean is {ratio:.3g}x Cycles'"


@pytest.mark.parametrize("missing", ["diffuse.exr", "fiber_direction.exr", "maps.json"])
@pytest.mark.parametrize("variant", ["osl", "node_group"])
def test_missing_map_is_a_clear_error(maps_dir, tmp_path, missing, variant):
    broken = tmp_path / "broken"
    shutil.copytree(maps_dir, broken)
    (broken / missing).unlink()
    bpy_support.clean_file()
    count = len(bpy.data.materials)
    with pytest.raises(materials.MissingMapError, match=missing.replace(".", r"\.")) as info:
        materials.make_material(broken, variant)
    assert isinstance(info.value, formats.FormatError)
    assert len(bpy.data.materials) == count, "left a half-made material behind"
