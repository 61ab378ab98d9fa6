"""Apply Material places the scan (issue 15, "Physical scale"): the panel's Placement (UV in metres,
UV fills the scan, Box projection), Metres per UV, Scale, Grain rotation and De-repetition reach the
material's "Woodscan Mapping" node (shaders/texturing.py), a second Apply changes them in place, the
batch command line takes them, and the Asset Browser preview shows the scan as the material places it.
Small synthesised maps (24 x 16 at 0.4 mm: 9.6 x 6.4 mm), no render.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dev_addon(tmp_path_factory):
    with bpy_support.dev_addon(tmp_path_factory.mktemp("placement_repo"), "woodscan_placement") as module:
        yield module


@pytest.fixture(scope="module")
def cherry(tmp_path_factory):
    """A scan folder cherry/maps, not square, so width and height cannot be swapped unseen."""
    folder = tmp_path_factory.mktemp("scans") / "cherry" / "maps"
    formats.write_maps(synth.synthesize("walnut", 3, 24, 16, pixel_pitch_m=4e-4), folder)
    return folder


def _real_size_m(maps_dir):
    """The scan's width and height in metres, from its maps.json."""
    doc = json.loads((Path(maps_dir) / "maps.json").read_text())
    return doc["width"] * doc["pixel_pitch_m"], doc["height"] * doc["pixel_pitch_m"]


def _plane():
    """A fresh file with a 1 m plane, its UVs 0..1: UVs in metres."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.ops.mesh.primitive_plane_add(size=1.0)
    return bpy.context.active_object


def _mapping(material):
    nodes = [node for node in material.node_tree.nodes
             if node.bl_idname == "ShaderNodeGroup" and node.node_tree.name == "Woodscan Mapping"]
    assert len(nodes) == 1, [node.name for node in material.node_tree.nodes]
    return {socket.name: socket.default_value for socket in nodes[0].inputs}


def _extensions(material):
    return {node.extension for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeTexImage"}


def test_apply_places_the_scan_at_its_real_size(dev_addon, cherry):
    """The panel's defaults (UV in metres, 1 m per UV) on a 1 m plane: the scan's real size from
    maps.json's pixel_pitch_m, not stretched over the plane, and the images repeat."""
    plane = _plane()
    settings = bpy.context.scene.woodscan
    assert (settings.placement, settings.metres_per_uv, settings.scale) == ("uv_metres", 1.0, 1.0)
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group",
                                           object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    mapping = _mapping(material)
    width_m, height_m = _real_size_m(cherry)
    assert (width_m, height_m) == pytest.approx((9.6e-3, 6.4e-3))
    assert mapping["Scan Width"] == pytest.approx(width_m) and mapping["Scan Height"] == pytest.approx(height_m)
    assert mapping["Metres per UV"] == pytest.approx(1.0) and mapping["Scale"] == pytest.approx(1.0)
    assert mapping["Box Projection"] == 0.0 and mapping["De-repetition"] == 0.0
    assert _extensions(material) == {"REPEAT"}
    # The scene's settings are what an operator not given them uses (the panel's values).
    settings.metres_per_uv, settings.grain_rotation_deg = 0.5, 30.0
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="osl", object_names=plane.name) == \
        {"FINISHED"}
    mapping = _mapping(plane.data.materials[0])
    assert mapping["Metres per UV"] == pytest.approx(0.5) and mapping["Grain Rotation"] == pytest.approx(30.0)
    assert mapping["Scan Width"] == pytest.approx(width_m) and _extensions(plane.data.materials[0]) == {"REPEAT"}


def test_second_apply_updates_the_placement_in_place(dev_addon, cherry):
    plane = _plane()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", scale=1.0,
                                           grain_rotation_deg=0.0, object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    pointer = material.as_pointer()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", scale=2.5,
                                           grain_rotation_deg=90.0, object_names=plane.name) == {"FINISHED"}
    assert plane.data.materials[0].as_pointer() == pointer          # the same material, not a new one
    assert [m.name for m in bpy.data.materials if "woodscan_maps_dir" in m] == ["Woodscan cherry"]
    mapping = _mapping(material)
    assert mapping["Scale"] == pytest.approx(2.5) and mapping["Grain Rotation"] == pytest.approx(90.0)
    # De-repetition picks one lookup's fiber direction per sample for the node group's one BSDF (the OSL
    # mixes one BSDF per lookup): turning it on rebuilds the material under its name.
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", scale=2.5,
                                           grain_rotation_deg=90.0, derepeat=True,
                                           object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    assert [m.name for m in bpy.data.materials if "woodscan_maps_dir" in m] == ["Woodscan cherry"]
    assert material.name == "Woodscan cherry" and _mapping(material)["De-repetition"] == 1.0
    assert _mapping(material)["Scale"] == pytest.approx(2.5)
    assert sum(node.bl_idname == "ShaderNodeGroup" and node.node_tree.name == "Woodscan Wood BSDF"
               for node in material.node_tree.nodes) == 1
    assert any(node.bl_idname == "ShaderNodeTexWhiteNoise" for node in material.node_tree.nodes)
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", derepeat=False,
                                           object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    pointer = material.as_pointer()
    # Back to the old mapping (one scan over UV 0..1), still in place: no real size, edges clamped.
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", placement="uv_fill",
                                           object_names=plane.name) == {"FINISHED"}
    assert plane.data.materials[0].as_pointer() == pointer
    mapping = _mapping(material)
    assert (mapping["Scan Width"], mapping["Scan Height"]) == (1.0, 1.0)
    assert _extensions(material) == {"EXTEND"}


def test_box_projection_reaches_the_node(dev_addon, cherry):
    plane = _plane()
    plane.data.uv_layers.remove(plane.data.uv_layers[0])        # box projection needs no UV map
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", placement="box",
                                           object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    mapping = _mapping(material)
    assert mapping["Box Projection"] == 1.0
    assert mapping["Scan Width"] == pytest.approx(_real_size_m(cherry)[0])   # object coordinates are metres
    assert _extensions(material) == {"REPEAT"}
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", placement="uv_metres",
                                           object_names=plane.name) == {"FINISHED"}
    assert _mapping(material)["Box Projection"] == 0.0


def test_preview_sphere_uses_the_materials_uv_units(dev_addon, cherry):
    """The Asset Browser preview's sphere has UVs in the material's convention (its Metres per UV at
    real size; one scan per UV unit when the scan fills UV 0..1), and leaves the material as it was."""
    scan = sys.modules[f"{dev_addon}.scan"]
    plane = _plane()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", metres_per_uv=0.25,
                                           object_names=plane.name) == {"FINISHED"}
    material = plane.data.materials[0]
    assert scan._preview_uv_unit_m(material) == pytest.approx(0.25)
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", placement="uv_fill",
                                           object_names=plane.name) == {"FINISHED"}
    assert scan._preview_uv_unit_m(material) == pytest.approx(_real_size_m(cherry)[0])
    scan.render_preview(material, Path(tempfile.mkdtemp(prefix="woodscan-preview-test-")) / "p.png", size=16,
                        samples=1)
    assert _extensions(material) == {"EXTEND"}
    assert "Woodscan Preview" not in bpy.data.scenes


def _ply_uvs(path):
    """The (u, v) columns of a binary PLY written by fitter.mitsuba.write_ply (float32 vertex columns)."""
    data = Path(path).read_bytes()
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode("ascii").splitlines()
    count = int(next(line.split()[-1] for line in lines if line.startswith("element vertex")))
    names = [line.split()[-1] for line in lines if line.startswith("property float")]
    import numpy as np
    columns = np.frombuffer(body[:count * 4 * len(names)], "<f4").reshape(count, len(names))
    return columns[:, [names.index("u"), names.index("v")]]


def test_export_mitsuba_places_the_scan_as_the_material_does(dev_addon, cherry, tmp_path):
    """Export Mitsuba takes each object's placement from its Woodscan material: UVs in metres at the
    scan's real size, scaled and turned."""
    import numpy as np
    plane = _plane()                                       # 1 m, UVs 0..1 = metres
    assert bpy.ops.woodscan.apply_material(scan_dir=str(cherry), variant="node_group", scale=2.0,
                                           grain_rotation_deg=90.0, object_names=plane.name) == {"FINISHED"}
    bpy.ops.object.light_add(type="POINT", location=(0.3, 0.3, 1.0))
    bpy.ops.object.camera_add(location=(0.0, 0.0, 3.0))
    bpy.context.scene.camera = bpy.context.active_object
    scene_dir = tmp_path / "placed"
    assert bpy.ops.woodscan.export_mitsuba(maps_dir=str(cherry), export_dir=str(scene_dir), export_what="selected",
                                           object_names=plane.name) == {"FINISHED"}
    uvs = _ply_uvs(scene_dir / "meshes" / f"{plane.name}.ply")
    width_m, height_m = _real_size_m(cherry)
    # 90 deg: U runs along -V of the mesh, V along +U; each over twice the scan's size; v flipped for Mitsuba.
    np.testing.assert_allclose(np.ptp(uvs[:, 0]), 1.0 / (2 * width_m), rtol=1e-5)
    np.testing.assert_allclose(np.ptp(uvs[:, 1]), 1.0 / (2 * height_m), rtol=1e-5)
    assert 'value="repeat"' in (scene_dir / "scene.xml").read_text()


def _batch(*args):
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="woodscan-placement-user-"))
    try:
        return subprocess.run([sys.executable, "-m", "addon.batch", *map(str, args)], cwd=REPO_ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
    finally:
        shutil.rmtree(env["BLENDER_USER_RESOURCES"], ignore_errors=True)


def test_batch_apply_takes_the_placement(cherry, tmp_path):
    blend = tmp_path / "placed.blend"
    result = _batch("apply", cherry, "-o", blend, "--variant", "node_group", "--placement", "box", "--scale", "2",
                    "--grain-rotation", "45", "--derepeat")
    assert result.returncode == 0, result.stderr[-2000:]
    probe = ("import bpy, sys, json; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]); "
             "m = bpy.data.materials['Woodscan cherry']; "
             "n = next(n for n in m.node_tree.nodes if n.bl_idname == 'ShaderNodeGroup' "
             "and n.node_tree.name == 'Woodscan Mapping'); "
             "uv = bpy.data.objects['Woodscan Preview'].data.uv_layers[0].data; "
             "print('PLACED', json.dumps({s.name: s.default_value for s in n.inputs}), max(l.uv[0] for l in uv))")
    out = subprocess.run([sys.executable, "-c", probe, str(blend)], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user")))
    line = next(line for line in out.stdout.splitlines() if line.startswith("PLACED")) if "PLACED" in out.stdout \
        else pytest.fail(out.stdout[-1000:] + out.stderr[-1000:])
    inputs, uv_max = json.loads(line.split(" ", 1)[1].rsplit(" ", 1)[0]), float(line.rsplit(" ", 1)[1])
    assert inputs["Box Projection"] == 1.0 and inputs["De-repetition"] == 1.0
    assert inputs["Scale"] == pytest.approx(2.0) and inputs["Grain Rotation"] == pytest.approx(45.0)
    assert uv_max == pytest.approx(0.1)       # the 10 cm preview plane's UVs are in metres
