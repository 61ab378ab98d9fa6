"""The add-on as an artist uses it (issue 15): the run state is not saved in the file, one
material per scan (reused, named after the scan, in the chosen slot), no silent render-setting
changes, the panel's order and labels, Load Scan / Import Capture / Make Seamless, and the
Asset Browser. Small maps (32 x 32, synthesised, no fit), one Cycles preview render.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dev_addon(tmp_path_factory):
    with bpy_support.dev_addon(tmp_path_factory.mktemp("artist_repo"), "woodscan_artist") as module:
        yield module


@pytest.fixture(scope="module")
def walnut(tmp_path_factory):
    """A scan folder walnut/maps (32 x 32 at 0.2 mm: 6.4 mm), with previews."""
    from fitter import preview
    folder = tmp_path_factory.mktemp("scans") / "walnut" / "maps"
    formats.write_maps(synth.synthesize("walnut", 0, 32, 32, pixel_pitch_m=2e-4), folder,
                       previews=preview.write_previews)
    return folder


def _fresh():
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy.context.scene


def _cube(name="Chair"):
    bpy.ops.mesh.primitive_cube_add(size=0.2)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def _module(dev_addon, name):
    return sys.modules[f"{dev_addon}.{name}"]


# --------------------------------------------------------------------------- run state

def test_run_state_is_not_saved_in_the_file(dev_addon, tmp_path):
    """A file saved while a job runs ("Running: fit 12/32") reopens idle: Simulate and Fit enabled."""
    _fresh()
    properties = _module(dev_addon, "properties")
    gui = _module(dev_addon, "gui")
    state = properties.run_state(bpy.context)
    state.running, state.progress, state.progress_label = "WOODSCAN_OT_fit", 37.5, "fit 12/32"
    assert not gui._idle(bpy.context)
    assert "running" not in bpy.context.scene.woodscan.bl_rna.properties      # not a scene setting any more
    path = tmp_path / "mid_run.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    state.running = ""
    _fresh()
    state = properties.run_state(bpy.context)
    state.running = "WOODSCAN_OT_simulate_capture"      # whatever this session holds...
    bpy.ops.wm.open_mainfile(filepath=str(path))
    state = properties.run_state(bpy.context)
    assert (state.running, state.progress_label) == ("", "")     # ...the file brings none back
    assert gui._idle(bpy.context)


# --------------------------------------------------------------------------- one material per scan

def test_one_material_per_scan_reused_on_a_second_apply(dev_addon, walnut):
    _fresh()
    chair = _cube()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group", coat_roughness=0.1,
                                           object_names=chair.name) == {"FINISHED"}
    material = chair.data.materials[0]
    assert material.name == "Woodscan walnut"
    images = sorted({node.image.name for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeTexImage"})
    names = [*formats.MAP_NAMES, *(["normal"] if (walnut / "normal.exr").is_file() else [])]
    assert images == sorted(f"walnut {name}" for name in names)     # three lookups per map: one image each
    table = _cube("Table")
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group", coat_roughness=0.3,
                                           object_names=f"{chair.name},{table.name}") == {"FINISHED"}
    scan_materials = [m for m in bpy.data.materials if "woodscan_maps_dir" in m]
    assert scan_materials == [material], [m.name for m in bpy.data.materials]
    assert table.data.materials[0] == material and chair.data.materials[0] == material
    group = next(node for node in material.node_tree.nodes
                 if node.bl_idname == "ShaderNodeGroup" and node.node_tree.name == "Woodscan Wood BSDF")
    assert group.inputs["Coat Roughness"].default_value == pytest.approx(0.3)     # updated in place
    assert len([i for i in bpy.data.images if i.name.startswith("walnut ")]) == len(names)
    assert not [i.name for i in bpy.data.images if ".0" in i.name]
    # Another variant: still one material of that name, on every object that had it.
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="osl", object_names=chair.name) == {"FINISHED"}
    scan_materials = [m for m in bpy.data.materials if "woodscan_maps_dir" in m]
    assert [m.name for m in scan_materials] == ["Woodscan walnut"]
    assert scan_materials[0]["woodscan_variant"] == "osl" and table.data.materials[0] == scan_materials[0]


def test_apply_goes_to_the_active_or_the_chosen_slot(dev_addon, walnut):
    _fresh()
    obj = _cube()
    legs, top = bpy.data.materials.new("Legs"), bpy.data.materials.new("Top")
    obj.data.materials.append(legs)
    obj.data.materials.append(top)
    obj.active_material_index = 1
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group",
                                           object_names=obj.name) == {"FINISHED"}
    assert [m.name for m in obj.data.materials] == ["Legs", "Woodscan walnut"]
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group", material_slot=1,
                                           object_names=obj.name) == {"FINISHED"}
    assert [m.name for m in obj.data.materials] == ["Woodscan walnut", "Woodscan walnut"]
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group", material_slot=4,
                                           object_names=obj.name) == {"FINISHED"}
    assert [m.name if m else None for m in obj.data.materials] == ["Woodscan walnut", "Woodscan walnut", None,
                                                                    "Woodscan walnut"]


# --------------------------------------------------------------------------- no silent scene changes

def test_osl_leaves_the_render_settings_and_warns(dev_addon, walnut):
    scene = _fresh()
    scan = _module(dev_addon, "scan")
    scene.render.engine = "BLENDER_EEVEE"
    scene.cycles.device = "GPU"
    scene.cycles.shading_system = False
    obj = _cube()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="osl", object_names=obj.name) == {"FINISHED"}
    assert (scene.render.engine, scene.cycles.device, scene.cycles.shading_system) == ("BLENDER_EEVEE", "GPU", False)
    assert "needs Cycles on the CPU with Open Shading Language" in scan.osl_warning(scene)
    assert "EEVEE" in scan.osl_warning(scene)
    # Asked for: the switch, and the warning is gone.
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="osl", setup_render=True,
                                           object_names=obj.name) == {"FINISHED"}
    assert (scene.render.engine, scene.cycles.device, scene.cycles.shading_system) == ("CYCLES", "CPU", True)
    assert scan.osl_warning(scene) == ""
    scene.render.engine = "BLENDER_EEVEE"
    assert bpy.ops.woodscan.setup_osl_render() == {"FINISHED"} and scan.osl_ready(scene)


def _batch(*args):
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="woodscan-artist-user-"))
    try:
        return subprocess.run([sys.executable, "-m", "addon.batch", *map(str, args)], cwd=REPO_ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
    finally:
        shutil.rmtree(env["BLENDER_USER_RESOURCES"], ignore_errors=True)


def test_batch_apply_switches_the_render_only_with_the_flag(walnut, tmp_path):
    probe = ("import bpy, sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]); s = bpy.context.scene; "
             "print('ENGINE', s.render.engine, s.cycles.device, s.cycles.shading_system)")
    for flag, expected in (((), "ENGINE BLENDER_EEVEE CPU False"), (("--setup-render",), "ENGINE CYCLES CPU True")):
        blend = tmp_path / f"out{len(flag)}.blend"
        result = _batch("apply", walnut, "-o", blend, *flag)
        assert result.returncode == 0, result.stderr[-2000:]
        if not flag:
            assert "needs Cycles on the CPU" in result.stdout + result.stderr
        out = subprocess.run([sys.executable, "-c", probe, str(blend)], capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user")))
        assert expected in out.stdout, out.stdout[-1000:] + out.stderr[-1000:]


# --------------------------------------------------------------------------- scans in, seamless, assets

def test_load_scan_shows_previews_and_report(dev_addon, walnut):
    _fresh()
    (walnut / "report.json").write_text(json.dumps({"width": 32, "height": 32, "lights": 100, "method": "thesis+lm"}))
    doc = json.loads((walnut / "maps.json").read_text())
    (walnut / "maps.json").write_text(json.dumps({**doc, "fit_report": "report.json"}))
    settings = bpy.context.scene.woodscan
    settings.maps_dir = "/somewhere/the/fit/writes"
    assert bpy.ops.woodscan.load_scan(directory=str(walnut)) == {"FINISHED"}
    assert Path(settings.scan_dir) == walnut and settings.maps_dir == "/somewhere/the/fit/writes"
    assert json.loads(settings.scan_report)["lights"] == 100
    for name in formats.MAP_NAMES:
        assert f"Woodscan Scan {name}" in bpy.data.images, name
    with pytest.raises(RuntimeError, match="maps.json"):
        bpy.ops.woodscan.load_scan(directory=str(walnut.parent))


def test_fit_never_writes_over_the_scan(dev_addon, walnut):
    _fresh()
    bpy.context.scene.woodscan.scan_dir = str(walnut)
    before = sorted(p.name for p in walnut.iterdir())
    with pytest.raises(RuntimeError, match="is the scan the Material panel applies"):
        bpy.ops.woodscan.fit(capture_dir=str(walnut.parent / "no_capture"), maps_dir=str(walnut))
    assert sorted(p.name for p in walnut.iterdir()) == before


def test_import_capture_takes_an_lp_file_or_a_capture_folder(dev_addon, tmp_path):
    sys.path.insert(0, str(Path(__file__).parent))
    from test_capture_io import _write_lp
    _fresh()
    settings = bpy.context.scene.woodscan
    lp_file = _write_lp(tmp_path / "rti", count=8)
    target = tmp_path / "capture"
    settings.capture_dir = str(target)
    assert bpy.ops.woodscan.import_capture(filepath=str(lp_file), photo_pitch_mm=0.02) == {"FINISHED"}
    capture = formats.load_capture(target)
    assert len(capture.lights) == 8
    settings.capture_dir = ""
    assert bpy.ops.woodscan.import_capture(filepath=str(target / "capture.json")) == {"FINISHED"}
    assert Path(settings.capture_dir) == target


def test_make_seamless_writes_and_loads_the_tiled_scan(dev_addon, walnut):
    _fresh()
    assert bpy.ops.woodscan.make_seamless(scan_dir=str(walnut)) == {"FINISHED"}
    tiled = walnut.parent / "maps_tiled"
    settings = bpy.context.scene.woodscan
    assert Path(settings.scan_dir) == tiled
    maps = formats.load_maps(tiled)
    assert maps.width < 32 and maps.pixel_pitch_m == pytest.approx(2e-4)
    step = np.abs(maps.diffuse[:, 0] - maps.diffuse[:, -1]).mean()
    inside = np.abs(np.diff(maps.diffuse, axis=1)).mean(axis=(0, 2)).max()
    assert step <= inside
    obj = _cube()
    assert bpy.ops.woodscan.apply_material(variant="node_group", object_names=obj.name) == {"FINISHED"}
    assert obj.data.materials[0].name == "Woodscan walnut tiled"


def test_mark_asset_with_a_rendered_preview(dev_addon, walnut):
    _fresh()
    obj = _cube()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(walnut), variant="node_group", mark_asset=True,
                                           object_names=obj.name) == {"FINISHED"}
    material = obj.data.materials[0]
    assert material.asset_data is not None and "Wood" in material.asset_data.tags
    preview = material.preview
    assert tuple(preview.image_size) == (128, 128)
    pixels = np.array(preview.image_pixels_float[:]).reshape(128, 128, 4)
    centre = pixels[48:80, 48:80, :3]
    assert centre.mean() > 0.02 and pixels[0, 0, 3] < 0.5     # the wood sphere, on a transparent ground
    assert "Woodscan Preview" not in bpy.data.scenes and not [o for o in bpy.data.objects if "Preview" in o.name]


# --------------------------------------------------------------------------- the panel

def test_panel_order_material_first_simulation_collapsed(dev_addon):
    gui = _module(dev_addon, "gui")
    children = [cls for cls in gui.classes if getattr(cls, "bl_parent_id", "") == "WOODSCAN_PT_main"]
    assert [cls.bl_label for cls in children] == ["Material", "Fit", "Capture simulation", "Export"]
    assert "DEFAULT_CLOSED" not in getattr(gui.WOODSCAN_PT_material, "bl_options", set())
    assert "DEFAULT_CLOSED" in gui.WOODSCAN_PT_simulation.bl_options
    simulation = [cls.bl_label for cls in gui.classes if getattr(cls, "bl_parent_id", "") == "WOODSCAN_PT_simulation"]
    assert simulation == ["Sample", "Rig", "Simulate"]


def test_labels_explain_themselves(dev_addon):
    props = bpy.context.scene.woodscan.bl_rna.properties
    assert "0 = from the scan" in props["ior"].name
    names = [props[key].name for key in props.keys() if key != "rna_type"]
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)   # no two "Samples"
    for vague in ("Index", "Fast", "Fiber gain", "Diffuse gain", "Samples", "Maps"):
        assert vague not in names, vague
    assert props["scan_dir"].name == "Scan" and props["maps_dir"].name == "Fit output"
    # Progress: drawn with layout.progress, never a property the user can drag.
    assert "progress" not in props
    source = Path(_module(dev_addon, "gui").__file__).read_text()
    assert "slider=True" not in source and source.count(".progress(") == 1


class _Layout:
    """A stand-in for bpy.types.UILayout that checks what a panel draws: every property exists on
    its data, every operator is registered, progress is drawn once as a bar."""

    def __init__(self, log):
        self.log = log
        self.enabled = self.alert = True

    def _sub(self, *args, **kwargs):
        return _Layout(self.log)

    row = column = box = grid_flow = _sub

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        module, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), name), idname
        self.log.append(("operator", idname))
        return _Props()

    def label(self, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def progress(self, factor=0.0, type="BAR", text=""):
        assert 0.0 <= factor <= 1.0 and type == "BAR"
        self.log.append(("progress", text))

    def template_icon(self, **kwargs):
        self.log.append(("icon", kwargs.get("icon_value")))


class _Props:
    """The operator properties a button sets (as UILayout.operator returns)."""


def _draw_all(gui, context):
    log = []
    for cls in gui.classes:
        cls.draw(type("Panel", (), {"layout": _Layout(log)})(), context)
    return log


def test_every_panel_draws_with_real_properties_and_operators(dev_addon, walnut):
    """The panels' draw() run against a checking stand-in for the layout (background mode draws no UI):
    idle, then mid-run (one progress bar), then with a scan loaded and the OSL warning shown."""
    scene = _fresh()
    gui, properties = _module(dev_addon, "gui"), _module(dev_addon, "properties")
    log = _draw_all(gui, bpy.context)
    assert ("operator", "woodscan.apply_material") in log and not [e for e in log if e[0] == "progress"]
    state = properties.run_state(bpy.context)
    state.running, state.progress, state.progress_label = "WOODSCAN_OT_fit", 40.0, "fit 4/10"
    log = _draw_all(gui, bpy.context)
    assert [e for e in log if e[0] == "progress"] == [("progress", "fit 4/10")]
    state.running = ""
    assert bpy.ops.woodscan.load_scan(directory=str(walnut)) == {"FINISHED"}
    scene.woodscan.variant = "osl"
    scene.render.engine = "BLENDER_EEVEE"
    log = _draw_all(gui, bpy.context)
    assert ("operator", "woodscan.setup_osl_render") in log
    assert any(e[0] == "label" and "EEVEE" in e[1] for e in log)
    assert ("label", "Scan: walnut") in log


def test_demo_table_is_at_real_size_with_the_grain_along_it(dev_addon):
    """blend/make_demo.py's table: UVs in metres (1 UV = 1 m, what Apply's "UV in metres" placement takes),
    U along the top's length and up the legs, so the scan sits at its real size with its grain along the wood."""
    sys.path.insert(0, str(REPO_ROOT / "blend"))
    import make_demo
    _fresh()
    obj = make_demo.table()
    mesh = obj.data
    uv = mesh.uv_layers["UVMap"].data

    def spans(polygons):
        us = [uv[i].uv[0] for p in polygons for i in p.loop_indices]
        vs = [uv[i].uv[1] for p in polygons for i in p.loop_indices]
        return max(us) - min(us), max(vs) - min(vs)

    top = [p for p in mesh.polygons if p.normal.z > 0.99 and p.center.z > 0.74]
    u_span, v_span = spans(top)
    assert u_span == pytest.approx(1.2, rel=0.02) and v_span == pytest.approx(0.7, rel=0.02)
    leg_sides = [p for p in mesh.polygons if abs(p.normal.x) > 0.99 and p.center.z < 0.5
                 and p.center.x > 0 and p.center.y > 0]                        # one leg's two X faces
    u_span, v_span = spans(leg_sides)
    assert u_span > 0.7 * 0.95 and v_span < 0.045     # along the leg: 0.72 m of grain, 4.5 cm across
