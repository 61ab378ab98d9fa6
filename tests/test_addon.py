"""The Blender add-on (addon/): enabled from the repository as an extension, every
operator end to end in background on a 32 x 32 sample, bad input, the batch
entry point, and the built zip installed into a fresh extension repository.

Small on purpose (32 x 32, 24 LEDs, one Cycles sample per pixel); the whole
module takes about a minute on two cores.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import json
import math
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

import addon_utils  # noqa: E402
import bpy  # noqa: E402

from fitter import formats  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SIZE = 32
LEDS = 24
PITCH_MM = 0.1


def _add_repo(name, directory):
    bpy.ops.preferences.extension_repo_add(name=name, type="LOCAL", use_custom_directory=True,
                                           custom_directory=str(directory))
    return next(repo for repo in bpy.context.preferences.extensions.repos if repo.name == name)


def _enable(module):
    errors = []
    mod = addon_utils.enable(module, default_set=True, handle_error=lambda exc: errors.append(exc))
    assert not errors, errors
    assert mod is not None, f"{module} did not enable"
    return mod


def _disable(module):
    errors = []
    addon_utils.disable(module, default_set=True, handle_error=lambda exc: errors.append(exc))
    assert not errors, errors


def _clean_scene():
    # read_homefile keeps the preferences (and so the enabled extension), unlike read_factory_settings.
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy.context.scene


def _error_of(operator, **kwargs):
    """Run an operator that must fail; return its one-line error.

    An operator that reports an ERROR and returns CANCELLED reaches a Python
    caller as RuntimeError("Error: <message>") (Blender's bpy.ops), so that is
    the exception this expects; anything else (a traceback inside the
    operator) fails the test.
    """
    with pytest.raises(RuntimeError) as info:
        operator(**kwargs)
    message = str(info.value).strip()
    assert message.startswith("Error: "), message
    assert "\n" not in message and "Traceback" not in message and "internal error" not in message, message
    return message[len("Error: "):]


@pytest.fixture(scope="module")
def dev_addon(tmp_path_factory):
    """The add-on enabled from the repository: addon/ linked as 'woodscan' into a local repo."""
    repo_dir = tmp_path_factory.mktemp("dev_repo")
    (repo_dir / "woodscan").symlink_to(REPO_ROOT / "addon", target_is_directory=True)
    bpy_support.clean_file()
    repo = _add_repo("woodscan_dev", repo_dir)
    module = f"bl_ext.{repo.module}.woodscan"
    _enable(module)
    yield module
    if module in bpy.context.preferences.addons:
        _disable(module)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("woodscan_work")


@pytest.fixture(scope="module")
def captured(dev_addon, work):
    """Create sample -> build rig -> simulate with Cycles, once for the module."""
    scene = _clean_scene()
    assert bpy.ops.woodscan.create_sample(preset="oak", seed=3, size=SIZE, pixel_pitch_mm=PITCH_MM,
                                          sample_dir=str(work / "sample")) == {"FINISHED"}
    assert bpy.ops.woodscan.build_rig(led_count=LEDS, incidence_deg=60.0, radius_m=0.25,
                                      camera_type="orthographic") == {"FINISHED"}
    assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / "capture"), simulation="cycles",
                                             samples=1) == {"FINISHED"}
    return {"scene": scene, "sample": work / "sample", "capture": work / "capture"}


@pytest.fixture(scope="module")
def fitted(captured, work):
    """The fit operator run once on the captured sample: its maps folder, and what it left in the
    scene's settings and images right after it ran (later tests change the scene)."""
    maps_dir = work / "maps"
    assert bpy.ops.woodscan.fit(capture_dir=str(captured["capture"]), maps_dir=str(maps_dir)) == {"FINISHED"}
    settings = bpy.context.scene.woodscan
    images = {name: (bpy.path.abspath(bpy.data.images[f"Woodscan {name}"].filepath),
                     tuple(bpy.data.images[f"Woodscan {name}"].size))
              for name in ("diffuse", "fiber_color", "fiber_direction", "highlight_width")}
    return {"maps_dir": maps_dir, "settings_maps_dir": settings.maps_dir, "report": settings.report, "images": images}


# --------------------------------------------------------------------------- registration

def test_register_unregister_twice(dev_addon):
    for _ in range(2):
        _disable(dev_addon)
        assert not hasattr(bpy.types.Scene, "woodscan")
        assert getattr(bpy.types, "WOODSCAN_OT_fit", None) is None
        assert getattr(bpy.types, "WOODSCAN_PT_fit", None) is None
        _enable(dev_addon)
        assert hasattr(bpy.types.Scene, "woodscan")
        for name in ("WOODSCAN_OT_create_sample", "WOODSCAN_OT_build_rig", "WOODSCAN_OT_simulate_capture",
                     "WOODSCAN_OT_fit", "WOODSCAN_OT_apply_material", "WOODSCAN_OT_export_mitsuba",
                     "WOODSCAN_OT_load_scan", "WOODSCAN_OT_import_capture", "WOODSCAN_OT_make_seamless",
                     "WOODSCAN_OT_mark_asset", "WOODSCAN_OT_setup_osl_render",
                     "WOODSCAN_PT_main", "WOODSCAN_PT_material", "WOODSCAN_PT_simulation", "WOODSCAN_PT_fit"):
            assert getattr(bpy.types, name, None) is not None, name
    # Enabled from the repository, the core packages are the repository's own.
    core = sys.modules[f"{dev_addon}.core"]
    assert not core.BUNDLED
    assert Path(core.fitter.__file__).resolve().parent == REPO_ROOT / "fitter"


# --------------------------------------------------------------------------- operators end to end

def test_create_sample_and_rig(captured):
    scene = captured["scene"]
    maps = formats.load_maps(captured["sample"])
    assert (maps.width, maps.height) == (SIZE, SIZE)
    assert (captured["sample"] / "preview" / "diffuse.png").is_file()
    sample = bpy.data.objects["Woodscan Sample"]
    size = SIZE * PITCH_MM * 1e-3
    assert tuple(round(v, 9) for v in sample.dimensions[:2]) == (round(size, 9), round(size, 9))
    assert any(node.bl_idname == "ShaderNodeGroup" for node in sample.data.materials[0].node_tree.nodes)
    leds = [obj for obj in bpy.data.collections["Woodscan LEDs"].objects]
    assert len(leds) == LEDS and all(obj.type == "LIGHT" and obj.data.type == "POINT" for obj in leds)
    for obj in leds:
        x, y, z = obj.location
        assert math.degrees(math.atan2(math.hypot(x, y), z)) == pytest.approx(60.0, abs=1e-4)
        assert math.hypot(x, y) == pytest.approx(0.25, rel=1e-6)
    camera = scene.camera
    assert camera is not None and camera.data.type == "ORTHO"
    assert camera.data.ortho_scale == pytest.approx(size, rel=1e-6)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (SIZE, SIZE)


def test_cycles_capture_matches_numpy_path(captured, work):
    """The Cycles frames through the probe shader equal the NumPy model (to half precision)."""
    capture = formats.load_capture(captured["capture"])
    assert (capture.width, capture.height, len(capture.lights)) == (SIZE, SIZE, LEDS)
    assert capture.values == "radiance" and capture.camera == {"type": "orthographic"}
    assert capture.extra["simulated"]["renderer"] == "cycles"
    assert formats.load_maps(captured["capture"] / "truth").width == SIZE
    assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / "capture_numpy"),
                                             simulation="numpy") == {"FINISHED"}
    reference = formats.load_capture(work / "capture_numpy")
    for light, ref_light in zip(capture.lights, reference.lights):
        np.testing.assert_allclose(light.position_m, ref_light.position_m, rtol=1e-6)
        cycles_image = formats.read_image(capture.folder / light.file)
        numpy_image = formats.read_image(reference.folder / ref_light.file)
        assert cycles_image.max() > 0.05
        np.testing.assert_allclose(cycles_image, numpy_image, rtol=4e-3, atol=2e-3 * numpy_image.max())
    # No probe scene, material or frame left behind.
    assert "Woodscan Capture" not in bpy.data.scenes
    assert "Woodscan Probe" not in bpy.data.materials


def test_simulation_reads_the_rig_from_the_scene(captured, work):
    led = bpy.data.objects["LED.005"]
    original = led.location.copy()
    led.location = (0.1, -0.2, 0.3)
    try:
        assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / "capture_moved"),
                                                 simulation="numpy") == {"FINISHED"}
    finally:
        led.location = original
    moved = formats.load_capture(work / "capture_moved")
    np.testing.assert_allclose(moved.lights[5].position_m, [0.1, -0.2, 0.3], atol=1e-6)
    assert bpy.context.scene.woodscan.capture_dir == str(work / "capture_moved")


def test_fit_operator(captured, fitted):
    maps_dir = fitted["maps_dir"]
    maps = formats.load_maps(maps_dir)
    truth = formats.load_maps(captured["capture"] / "truth")
    report = json.loads((maps_dir / "report.json").read_text())
    assert report["lights"] == LEDS and report["width"] == SIZE
    # The fit recovers the diffuse colour of a clean capture.
    relative = np.abs(maps.diffuse - truth.diffuse) / np.maximum(truth.diffuse, 1e-3)
    assert np.median(relative) < 0.05, np.median(relative)
    assert fitted["settings_maps_dir"] == str(maps_dir)
    assert json.loads(fitted["report"])["lights"] == LEDS
    for name, (path, size) in fitted["images"].items():
        assert Path(path) == maps_dir / "preview" / f"{name}.png"
        assert size == (SIZE, SIZE)


def test_fit_worker_cancels_without_writing(captured, work, dev_addon):
    """The interactive path's worker thread: ESC (cancel) stops the fit and nothing is written."""
    jobs = sys.modules[f"{dev_addon}.jobs"]
    core = sys.modules[f"{dev_addon}.core"]
    target = work / "maps_cancelled"
    job = jobs.ThreadJob(lambda progress: core.pipeline.fit_capture(
        captured["capture"], target, core.fitting.FitOptions(), progress=progress,
        run=core.pipeline.RunOptions(chunk_pixels=SIZE)))
    job.cancel()
    while not job.finished:
        job.worker.join(0.05)
        job.step()
    assert job.cancelled and job.error is None
    assert not target.exists()
    assert not list(work.glob(".maps_cancelled*"))
    # And run to the end, the same job delivers the fit.
    job = jobs.ThreadJob(lambda progress: core.pipeline.fit_capture(captured["capture"], None,
                                                                    core.fitting.FitOptions(refine_iterations=0),
                                                                    progress=progress))
    while not job.finished:
        job.worker.join(0.05)
        job.step()
    maps, report = job.result
    assert maps.width == SIZE and job.state[0] == job.state[1] == SIZE


def test_cycles_simulation_cancels_cleanly(captured, work, dev_addon):
    """The interactive simulation steps one frame per timer tick; ESC closes it mid-way:
    no capture folder, no probe scene or material left."""
    jobs = sys.modules[f"{dev_addon}.jobs"]
    capture = sys.modules[f"{dev_addon}.capture"]
    scene_data = sys.modules[f"{dev_addon}.scene_data"]
    simulate = sys.modules[f"{dev_addon}.core"].simulate
    target = work / "capture_cancelled"
    params = {"geometry": scene_data.scene_rig(bpy.context.scene), "maps": formats.load_maps(captured["sample"]),
              "maps_dir": captured["sample"], "noise": simulate.Noise(), "folder": target, "samples": 1,
              "rings": []}
    job = jobs.GeneratorJob(capture.cycles_capture(bpy.context, params))
    job.step()
    job.step()
    assert job.state == (2, LEDS + 1, "render") and not job.finished
    assert "Woodscan Capture" in bpy.data.scenes
    job.cancel()
    assert job.cancelled
    assert "Woodscan Capture" not in bpy.data.scenes and "Woodscan Probe" not in bpy.data.materials
    assert not target.exists() and not list(work.glob(".capture_cancelled*"))


def test_apply_material(fitted, work):
    maps_dir = fitted["maps_dir"]
    bpy.ops.wm.save_as_mainfile(filepath=str(work / "scene.blend"))
    bpy.ops.mesh.primitive_cube_add(size=0.2, location=(0.0, 0.0, 0.3))
    cube = bpy.context.active_object
    assert bpy.ops.woodscan.apply_material(scan_dir=str(maps_dir), variant="node_group", coat_roughness=0.1,
                                           fiber_gain=1.5, relative_paths=True) == {"FINISHED"}
    material = cube.data.materials[0]
    textures = [node for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeTexImage"]
    # three lookups per map (shaders/texturing.py); the fit of a radiance capture writes a normal map too
    stems = sorted(Path(node.image.filepath).stem for node in {node.image: node for node in textures}.values())
    assert stems == sorted(list(formats.MAP_NAMES) + ["normal"]), stems
    for node in textures:
        assert node.image.colorspace_settings.is_data, node.image.name
        assert node.image.colorspace_settings.name == "Non-Color"
        assert node.image.filepath.startswith("//"), node.image.filepath
        assert Path(bpy.path.abspath(node.image.filepath)).resolve().parent == maps_dir.resolve()
    group = next(node for node in material.node_tree.nodes
                 if node.bl_idname == "ShaderNodeGroup" and node.node_tree.name == "Woodscan Wood BSDF")
    assert group.inputs["Coat Roughness"].default_value == pytest.approx(0.1)
    assert group.inputs["Fiber Gain"].default_value == pytest.approx(1.5)
    assert group.inputs["IOR"].default_value == pytest.approx(formats.load_maps(maps_dir).ior)

    assert bpy.ops.woodscan.apply_material(scan_dir=str(maps_dir), variant="osl", ior=1.5, setup_render=True,
                                           object_names=cube.name) == {"FINISHED"}
    material = cube.data.materials[0]
    script = next(node for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeScript")
    assert script.inputs["Diffuse"].is_linked  # from Image Texture nodes, as the node group's
    assert script.inputs["Ior"].default_value == pytest.approx(1.5)
    assert bpy.context.scene.render.engine == "CYCLES" and bpy.context.scene.cycles.shading_system

    assert bpy.ops.woodscan.apply_material(scan_dir=str(maps_dir), variant="node_group", pack=True,
                                           object_names=cube.name) == {"FINISHED"}
    textures = [node for node in cube.data.materials[0].node_tree.nodes if node.bl_idname == "ShaderNodeTexImage"]
    assert all(node.image.packed_file is not None for node in textures)


def test_export_mitsuba(fitted, work):
    maps_dir = fitted["maps_dir"]
    bpy.ops.mesh.primitive_plane_add(size=0.3, location=(0.0, 0.0, 0.5))
    plane = bpy.context.active_object
    plane.name = "Table"
    bpy.ops.object.light_add(type="POINT", location=(0.3, 0.3, 1.0))
    plane.select_set(True)
    bpy.context.view_layer.objects.active = plane
    for obj in bpy.context.selected_objects:
        obj.select_set(obj == plane)
    scene_dir = work / "mitsuba"
    assert bpy.ops.woodscan.export_mitsuba(maps_dir=str(maps_dir), export_dir=str(scene_dir),
                                           export_what="selected", export_spp=4) == {"FINISHED"}
    xml = (scene_dir / "scene.xml").read_text()
    assert (scene_dir / "meshes" / "Table.ply").is_file()
    assert 'type="point"' in xml and "Table.ply" in xml
    assert (scene_dir / "maps" / "diffuse.exr").is_file()
    preview_dir = work / "mitsuba_preview"
    assert bpy.ops.woodscan.export_mitsuba(maps_dir=str(maps_dir), export_dir=str(preview_dir),
                                           export_what="preview") == {"FINISHED"}
    assert (preview_dir / "scene.xml").is_file()


def test_pinhole_rig_cycles_matches_numpy(captured, work):
    """A pinhole camera: each pixel's view direction (docs/spec.md section 3) agrees between the paths."""
    assert bpy.ops.woodscan.build_rig(led_count=12, ring_mode="height", ring_height_m=0.2, radius_m=0.2,
                                      camera_type="pinhole", camera_height_m=0.01) == {"FINISHED"}
    assert bpy.context.scene.camera.data.type == "PERSP"
    assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / "pinhole_cycles"), simulation="cycles",
                                             noise_relative=0.0) == {"FINISHED"}
    assert bpy.ops.woodscan.simulate_capture(capture_dir=str(work / "pinhole_numpy"),
                                             simulation="numpy") == {"FINISHED"}
    cycles_capture = formats.load_capture(work / "pinhole_cycles")
    numpy_capture = formats.load_capture(work / "pinhole_numpy")
    assert cycles_capture.camera["type"] == "pinhole"
    np.testing.assert_allclose(cycles_capture.camera["position_m"], [0.0, 0.0, 0.01], atol=1e-7)
    for light in cycles_capture.lights:
        assert math.degrees(math.atan2(math.hypot(*light.position_m[:2]), light.position_m[2])) == \
            pytest.approx(math.degrees(math.atan2(0.2, 0.2)), abs=1e-4)
        cycles_image = formats.read_image(cycles_capture.folder / light.file)
        numpy_image = formats.read_image(numpy_capture.folder / light.file)
        np.testing.assert_allclose(cycles_image, numpy_image, rtol=4e-3, atol=2e-3 * numpy_image.max())


# --------------------------------------------------------------------------- bad input

def test_bad_input_is_a_clear_error(captured, work):
    missing = work / "no_such_capture"
    message = _error_of(bpy.ops.woodscan.fit, capture_dir=str(missing), maps_dir=str(work / "maps_bad"))
    assert str(missing) in message and "not found" in message
    assert not (work / "maps_bad").exists()

    wrong = work / "capture_v2"
    shutil.copytree(captured["capture"], wrong)
    doc = json.loads((wrong / "capture.json").read_text())
    doc["version"] = 2
    (wrong / "capture.json").write_text(json.dumps(doc))
    message = _error_of(bpy.ops.woodscan.fit, capture_dir=str(wrong), maps_dir=str(work / "maps_bad"))
    assert "capture.json" in message and "version" in message
    assert not (work / "maps_bad").exists()

    message = _error_of(bpy.ops.woodscan.apply_material, scan_dir=str(work / "no_maps"), object_names="Woodscan Sample")
    assert "no_maps" in message
    message = _error_of(bpy.ops.woodscan.export_mitsuba, maps_dir=str(work / "no_maps"),
                        export_dir=str(work / "mitsuba_bad"), export_what="preview")
    assert "no_maps" in message and not (work / "mitsuba_bad").exists()

    _clean_scene()
    message = _error_of(bpy.ops.woodscan.build_rig)
    assert "sample" in message
    message = _error_of(bpy.ops.woodscan.simulate_capture, capture_dir=str(work / "capture_bad"))
    assert "sample" in message and not (work / "capture_bad").exists()


# --------------------------------------------------------------------------- batch and the built zip

def _batch(*args, cwd=REPO_ROOT):
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="woodscan-batch-user-"))
    return subprocess.run([sys.executable, "-m", "addon.batch", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_batch_module_entry(captured, work):
    result = _batch("fit", captured["capture"], "-o", work / "maps_batch", "--fast")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "woodscan fit maps: 32/32" in result.stderr
    assert formats.load_maps(work / "maps_batch").width == SIZE
    result = _batch("fit", work / "missing_capture", "-o", work / "maps_batch_bad")
    assert result.returncode == 1
    assert "missing_capture" in result.stderr and "Traceback" not in result.stderr
    assert not (work / "maps_batch_bad").exists()


def test_built_zip_installs_and_fits(captured, work, dev_addon):
    import importlib.util
    spec = importlib.util.spec_from_file_location("woodscan_build", REPO_ROOT / "addon" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    zip_path = build.build(output_dir=work / "dist", staging=work / "staging")
    import zipfile
    names = set(zipfile.ZipFile(zip_path).namelist())
    assert {"blender_manifest.toml", "__init__.py", "operators.py", "jobs.py", "capture.py", "fitter/pipeline/local.py",
            "fitter/formats/maps.py", "shaders/materials.py", "shaders/osl/woodscan_probe.osl"} <= names
    assert not any("__pycache__" in name or name.endswith("build.py") or "woodscan-output" in name for name in names)

    _disable(dev_addon)
    installed_dir = work / "installed_repo"
    installed_dir.mkdir()
    repo = _add_repo("woodscan_installed", installed_dir)
    module = f"bl_ext.{repo.module}.woodscan"
    try:
        result = bpy.ops.extensions.package_install_files(repo=repo.module, filepath=str(zip_path),
                                                          enable_on_install=True)
        assert result == {"FINISHED"}, result
        assert module in bpy.context.preferences.addons
        assert (installed_dir / "woodscan" / "fitter" / "pipeline" / "local.py").is_file()
        core = sys.modules[f"{module}.core"]
        assert core.BUNDLED
        assert Path(core.fitter.__file__).resolve().is_relative_to(installed_dir.resolve())
        _clean_scene()
        maps_dir = work / "maps_installed"
        assert bpy.ops.woodscan.fit(capture_dir=str(captured["capture"]), maps_dir=str(maps_dir),
                                    fast=True) == {"FINISHED"}
        assert formats.load_maps(maps_dir).width == SIZE
        assert (maps_dir / "report.json").is_file()
    finally:
        if module in bpy.context.preferences.addons:
            _disable(module)
        _enable(dev_addon)


# --------------------------------------------------------------------------- the -o rules (issue 12)

def test_fit_and_export_refuse_the_blend_folder(dev_addon, tmp_path):
    """maps_dir="//" once deleted the saved .blend and its textures: now CANCELLED, nothing touched."""
    capture = tmp_path / "capture"
    maps = tmp_path / "maps"
    subprocess.run([sys.executable, "-m", "fitter", "simulate", "--size", "8", "--leds", "12", "-q", "-o", capture],
                   check=True, cwd=REPO_ROOT)
    subprocess.run([sys.executable, "-m", "fitter", "fit", capture, "--fast", "-q", "-o", maps], check=True,
                   cwd=REPO_ROOT)
    _clean_scene()
    project = tmp_path / "project"
    project.mkdir()
    blend = project / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    (project / "texture.png").write_bytes(b"an artist's texture")
    before = {p.name: p.read_bytes() for p in project.iterdir()}
    message = _error_of(bpy.ops.woodscan.fit, capture_dir=str(capture), maps_dir="//", fast=True)
    assert "did not write" in message and "scene.blend" in message or "texture.png" in message, message
    message = _error_of(bpy.ops.woodscan.export_mitsuba, maps_dir=str(maps), export_dir="//", export_what="preview")
    assert "did not write" in message, message
    message = _error_of(bpy.ops.woodscan.fit, capture_dir=str(capture), maps_dir=str(capture), fast=True)
    assert "input" in message, message
    assert {p.name: p.read_bytes() for p in project.iterdir()} == before
