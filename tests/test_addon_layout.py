"""The layout of addon/ and shaders/ (issue 13): modules of a readable size, one place
for each fact (settings, presets, map names, the oslquery recipe, the rig's Blender
pieces), and an extension zip that holds only what the add-on runs.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import ast
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 500


def _python(code):
    """Run ``code`` in a fresh Python at the repository root (bpy as a module); return the result."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="woodscan-layout-user-"))
    return subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def dev_addon(tmp_path_factory):
    """The add-on enabled from the repository (as tests/test_addon.py does, in a repository of its own)."""
    with bpy_support.dev_addon(tmp_path_factory.mktemp("layout_repo"), "woodscan_layout") as module:
        yield module


@pytest.fixture(scope="module")
def zip_names(tmp_path_factory):
    """The file names inside the extension zip that addon/build.py builds."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("woodscan_build_layout", REPO_ROOT / "addon" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    work = tmp_path_factory.mktemp("layout_zip")
    zip_path = build.build(output_dir=work / "dist", staging=work / "staging")
    return set(zipfile.ZipFile(zip_path).namelist())


# --------------------------------------------------------------------------- sizes

def test_no_module_of_addon_or_shaders_over_500_lines():
    sizes = {str(path.relative_to(REPO_ROOT)): len(path.read_text().splitlines())
             for folder in ("addon", "shaders") for path in sorted((REPO_ROOT / folder).rglob("*.py"))}
    assert sizes, "no modules found"
    assert {name: lines for name, lines in sizes.items() if lines > MAX_LINES} == {}


# --------------------------------------------------------------------------- settings, declared once

def _definition(prop):
    """What a property is, as Blender registered it."""
    definition = {"type": prop.type, "name": prop.name, "description": prop.description, "subtype": prop.subtype}
    if prop.type in ("INT", "FLOAT"):
        definition.update(default=prop.default, hard=(prop.hard_min, prop.hard_max),
                          soft=(prop.soft_min, prop.soft_max))
    if prop.type == "FLOAT":
        definition.update(precision=prop.precision, unit=prop.unit)
    if prop.type in ("BOOLEAN", "STRING"):
        definition.update(default=prop.default)
    if prop.type == "ENUM":
        definition.update(default=prop.default,
                          items=[(item.identifier, item.name, item.description) for item in prop.enum_items])
    return definition


OPERATORS = ("create_sample", "build_rig", "simulate_capture", "fit", "apply_material", "export_mitsuba",
             "load_scan", "import_capture", "make_seamless")


def test_operator_properties_are_the_scene_settings(dev_addon):
    """Every operator property named like a scene setting is that setting, as the panel shows it:
    same label, tooltip, default and limits (they were declared twice and had drifted)."""
    settings = {prop.identifier: prop for prop in bpy.context.scene.woodscan.bl_rna.properties}
    shared = 0
    drift = {}
    for operator in OPERATORS:
        rna = getattr(bpy.ops.woodscan, operator).get_rna_type()
        for prop in rna.properties:
            name = prop.identifier
            # create_sample's maps_dir is an existing maps folder to show, not the fit's output.
            if name == "rna_type" or name not in settings or (operator, name) == ("create_sample", "maps_dir"):
                continue
            shared += 1
            if _definition(prop) != _definition(settings[name]):
                drift[f"{operator}.{name}"] = (_definition(prop), _definition(settings[name]))
    assert shared >= 30, shared
    assert drift == {}


def test_only_the_probe_is_called_exact(dev_addon):
    """The artist shader (OSL or node group) is an approximation; the probe is the exact one."""
    settings = bpy.context.scene.woodscan.bl_rna.properties
    wrong = [(prop.identifier, item.identifier, item.description) for prop in settings if prop.type == "ENUM"
             for item in prop.enum_items if "exact" in item.description.lower() and "probe" not in item.description]
    assert wrong == []


def test_presets_and_preview_names_follow_the_fitter():
    """Add a preset to fitter.sim.synth and a map name to fitter.formats: the panel, the batch command
    line and the fit's preview images follow, with no list of their own to edit."""
    result = _python("""
import bpy
from fitter import formats
from fitter.sim import synth
synth.PRESETS["pine"] = synth.PRESETS["oak"]
formats.MAP_NAMES = formats.MAP_NAMES + ("roughness",)
from addon import batch, operators, properties
items = [item[0] for item in properties.PRESET_ITEMS]
assert items == list(synth.PRESETS), items
args = batch.build_parser().parse_args(["sample", "-o", "x", "--preset", "pine"])
assert args.preset == "pine"
assert tuple(operators.PREVIEW_NAMES) == formats.MAP_NAMES, operators.PREVIEW_NAMES
print("ok")
""")
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr[-3000:]


def test_batch_defaults_are_the_settings():
    """addon/batch.py's defaults are the panel's (properties.SETTINGS), but for apply --variant (osl)."""
    result = _python("""
import bpy
from addon import batch, properties
parser = batch.build_parser()
checks = {("simulate", "leds"): "led_count", ("simulate", "incidence"): "incidence_deg",
          ("simulate", "radius"): "radius_m", ("simulate", "camera_height"): "camera_height_m",
          ("simulate", "intensity"): "led_intensity", ("simulate", "noise"): "noise_relative",
          ("simulate", "bits"): "noise_bits", ("simulate", "samples"): "samples",
          ("simulate", "renderer"): "simulation", ("simulate", "camera"): "camera_type",
          ("sample", "size"): "size", ("sample", "seed"): "seed", ("sample", "pitch_mm"): "pixel_pitch_mm",
          ("fit", "refine"): "refine_iterations", ("apply", "coat_roughness"): "coat_roughness",
          ("apply", "coat_weight"): "coat_weight", ("apply", "fiber_gain"): "fiber_gain",
          ("apply", "diffuse_gain"): "diffuse_gain", ("apply", "ior"): "ior", ("export", "spp"): "export_spp",
          ("apply", "placement"): "placement", ("apply", "metres_per_uv"): "metres_per_uv",
          ("apply", "scale"): "scale", ("apply", "grain_rotation"): "grain_rotation_deg",
          ("apply", "derepeat"): "derepeat"}
positional = {"fit": ["capture"], "apply": ["maps"], "export": ["maps"]}
for (command, option), setting in checks.items():
    args = vars(parser.parse_args([command, *positional.get(command, []), "-o", "x"]))
    assert args[option] == properties.default(setting), (command, option, args[option])
assert vars(parser.parse_args(["apply", "m", "-o", "x"]))["variant"] == "osl"
print("ok")
""")
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr[-3000:]


# --------------------------------------------------------------------------- the oslquery recipe

def test_load_oslquery_imports_blenders_oslquery():
    result = _python("""
import sys
import bpy
from shaders import osl_runtime
path = list(sys.path)
assert osl_runtime.load_oslquery() == ""
assert "oslquery" in sys.modules and sys.path == path
assert osl_runtime.load_oslquery() == ""   # once loaded, nothing more to do
assert sys.modules["OpenImageIO"].__file__.startswith(str(osl_runtime.bundled_site_packages()))
print("ok")
""")
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr[-3000:]


def test_load_oslquery_says_why_when_too_late():
    """Another OpenImageIO loaded first: a reason, not an exception, and oslquery stays unloaded."""
    result = _python("""
import sys
import bpy
import OpenImageIO  # the pip wheel
from shaders import osl_runtime
message = osl_runtime.load_oslquery()
assert "OpenImageIO" in message and "oslquery" not in sys.modules, message
print("ok")
""")
    assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr[-3000:]


# --------------------------------------------------------------------------- the rig's Blender pieces

def _light(data):
    return {"type": data.type, "energy": data.energy, "color": tuple(data.color),
            "radius": data.shadow_soft_size, "soft_falloff": data.use_soft_falloff}


def _camera(data):
    return {"type": data.type, "ortho_scale": data.ortho_scale, "clip": (data.clip_start, data.clip_end)}


def _mesh(mesh):
    co = np.array([v.co[:] for v in mesh.vertices])
    uv = np.array([loop.uv[:] for loop in mesh.uv_layers.active.data])
    return co, uv, [tuple(p.vertices) for p in mesh.polygons]


def test_add_on_rig_and_shader_renders_share_plane_led_and_camera(dev_addon):
    """The add-on's sample plane, LED and camera are those the shader tests and the fidelity
    bench render with (lab/blender_scene.py): one definition, not two that drift apart."""
    from lab import blender_scene as wscene
    scene_data = sys.modules[f"{dev_addon}.scene_data"]
    rig = sys.modules[f"{dev_addon}.core"].rig
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    size, pitch, height = 16, 2e-3, 1.0
    sample = scene_data.make_sample(bpy.context, "/nowhere", size, size, pitch)
    hoop = rig.Rig(rings=[rig.Ring(count=6, incidence_deg=60.0, radius_m=0.25)], camera="orthographic",
                   camera_height_m=height, width=size, height=size, pixel_pitch_m=pitch, intensity=2.0,
                   values="radiance")
    leds, camera = scene_data.build_rig(bpy.context, hoop, sample)
    plane = wscene.sample_plane(size * pitch, size * pitch)
    lamp = wscene.point_light(leds[0].location, list(leds[0]["woodscan_intensity"]))
    overhead = wscene.overhead_camera(size * pitch, size * pitch, distance_m=height)
    for ours, theirs in zip(_mesh(sample.data), _mesh(plane.data)):
        np.testing.assert_array_equal(ours, theirs)
    assert _light(leds[0].data) == _light(lamp.data)
    assert _camera(camera.data) == _camera(overhead.data)
    assert tuple(camera.matrix_world.translation) == tuple(overhead.location)


# --------------------------------------------------------------------------- the extension zip

def test_zip_holds_no_repository_only_files(zip_names):
    """addon/build.py and addon/batch.py find the repository beside addon/: they cannot run from the zip."""
    init = ast.parse((REPO_ROOT / "addon" / "__init__.py").read_text())
    imported = {alias.name for node in ast.walk(init) if isinstance(node, ast.ImportFrom) and node.level == 1
                for alias in node.names}
    own = {name for name in zip_names if "/" not in name and name.endswith(".py")}
    assert own == {"__init__.py"} | {f"{name}.py" for name in imported}
    assert not [name for name in zip_names if name.startswith(("tests/", "docs/", "lab/")) or "__pycache__" in name]


RESEARCH = ("lab/baselines.py", "lab/study.py", "lab/cluster.py", "lab/evaluate.py", "lab/blender_scene.py")


def test_zip_holds_no_research_code(zip_names):
    """Evaluation, baselines, clustering, studies and the benchmark renders stay in the repository."""
    assert {"fitter/__init__.py", "shaders/materials.py", "shaders/osl/woodscan_probe.osl"} <= zip_names
    research = sorted(name for name in zip_names if name in RESEARCH or name.startswith("lab/"))
    assert research == []


def test_build_bundles_a_drjit_wheel(tmp_path):
    """addon/build.py --drjit-wheel: the wheel goes into the zip and the manifest names it and its
    platform (the extension then runs the compiled kernels where a libLLVM 19 loads)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("woodscan_build_wheel", REPO_ROOT / "addon" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    wheel = tmp_path / "drjit-1.5.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
    with zipfile.ZipFile(wheel, "w") as fake:           # a stand-in: the build copies it, Blender installs it
        fake.writestr("drjit/__init__.py", "")
    zip_path = build.build(output_dir=tmp_path / "dist", staging=tmp_path / "staging", wheels=[wheel])
    archive = zipfile.ZipFile(zip_path)
    assert f"wheels/{wheel.name}" in archive.namelist()
    manifest = archive.read("blender_manifest.toml").decode()
    assert f'wheels = ["./wheels/{wheel.name}"]' in manifest and 'platforms = ["linux-x64"]' in manifest
    assert build.wheel_platform("drjit-1.5.0-cp311-cp311-win_amd64.whl") == "windows-x64"
    assert build.wheel_platform("drjit-1.5.0-cp311-cp311-macosx_11_0_arm64.whl") == "macos-arm64"
