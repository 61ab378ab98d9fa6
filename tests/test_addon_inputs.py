"""The add-on's inputs (issue 12, section 6): a maps folder is checked with the
fitter's own reader before ``woodscan.apply_material`` creates anything, and
``addon.batch apply`` checks it before it touches the output .blend, which it
then writes atomically.

Small on purpose: 8 x 8 maps written with the fitter's functions.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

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

from fitter import formats
from fitter.sim import synth

REPO_ROOT = Path(__file__).resolve().parents[1]
SIZE = 8


# --------------------------------------------------------------------------- set-up

@pytest.fixture(scope="module")
def dev_addon(tmp_path_factory):
    """The add-on enabled from the repository (as tests/test_addon.py does, in a repository of its own)."""
    with bpy_support.dev_addon(tmp_path_factory.mktemp("inputs_repo"), "woodscan_inputs") as module:
        yield module


@pytest.fixture(scope="module")
def good_maps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs") / "good_maps"
    formats.write_maps(synth.synthesize("oak", 1, SIZE, SIZE), folder)
    return folder


def _break(folder, case):
    """Spoil one map of a copy of a good maps folder; return the file that is now bad."""
    if case == "text":
        bad = folder / "diffuse.exr"
        bad.write_text("this is not an image\n")
    elif case == "truncated":
        bad = folder / "fiber_color.exr"
        data = bad.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    elif case == "missing":
        bad = folder / "highlight_width.exr"
        bad.unlink()
    elif case == "nan":
        bad = folder / "fiber_color.exr"
        image = formats.read_image(bad)
        image[3, 4, 1] = np.nan
        formats.write_image(bad, image, dtype="float")
    elif case == "size":
        bad = folder / "diffuse.exr"
        formats.write_image(bad, np.full((SIZE // 2, SIZE // 2, 3), 0.5, np.float32), dtype="float")
    elif case == "channels":
        bad = folder / "diffuse.exr"
        formats.write_image(bad, np.full((SIZE, SIZE), 0.5, np.float32), dtype="float")
    elif case == "width_zero":
        bad = folder / "highlight_width.exr"
        image = formats.read_image(bad, (("Y",),))
        image[0, 0] = 0.0
        formats.write_image(bad, image, dtype="float")
    else:
        raise AssertionError(case)
    return bad


BAD_CASES = ("text", "truncated", "missing", "nan", "size", "channels", "width_zero")


@pytest.fixture
def bad_maps(good_maps, tmp_path, request):
    folder = tmp_path / f"maps_{request.param}"
    shutil.copytree(good_maps, folder)
    return folder, _break(folder, request.param)


def _counts():
    return {kind: len(getattr(bpy.data, kind)) for kind in ("materials", "images", "node_groups", "texts", "meshes")}


def _cube():
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.ops.mesh.primitive_cube_add(size=0.2)
    return bpy.context.active_object


def _error_of(operator, **kwargs):
    """The one-line error of an operator that must report an ERROR and return CANCELLED."""
    with pytest.raises(RuntimeError) as info:
        operator(**kwargs)
    message = str(info.value).strip()
    assert message.startswith("Error: "), message
    assert "\n" not in message and "Traceback" not in message and "internal error" not in message, message
    return message[len("Error: "):]


# --------------------------------------------------------------------------- the core check (no bpy)

def test_validate_maps_accepts_a_good_folder(good_maps):
    path, doc, files = formats.validate_maps(good_maps)
    assert path == good_maps / "maps.json" and doc["width"] == SIZE
    assert set(files) == set(formats.MAP_NAMES)


@pytest.mark.parametrize("bad_maps", BAD_CASES, indirect=True)
def test_validate_maps_names_the_bad_file(bad_maps):
    folder, bad = bad_maps
    with pytest.raises(formats.FormatError) as info:
        formats.validate_maps(folder)
    message = str(info.value)
    assert str(bad) in message and "\n" not in message, message


def test_validate_maps_rejects_a_bad_ior(good_maps, tmp_path):
    folder = tmp_path / "maps"
    shutil.copytree(good_maps, folder)
    text = (folder / "maps.json").read_text()
    import json
    doc = json.loads(text)
    doc["ior"] = "abc"
    (folder / "maps.json").write_text(json.dumps(doc))
    with pytest.raises(formats.FormatError, match="maps.json.*ior"):
        formats.validate_maps(folder)


# --------------------------------------------------------------------------- the operator

@pytest.mark.parametrize("variant", ["node_group", "osl"])
def test_apply_material_good_maps(dev_addon, good_maps, variant):
    cube = _cube()
    assert bpy.ops.woodscan.apply_material(scan_dir=str(good_maps), variant=variant,
                                           object_names=cube.name) == {"FINISHED"}
    assert cube.data.materials[0]["woodscan_variant"] == variant


@pytest.mark.parametrize("variant", ["node_group", "osl"])
@pytest.mark.parametrize("bad_maps", BAD_CASES, indirect=True)
def test_apply_material_bad_map_creates_nothing(dev_addon, bad_maps, variant):
    folder, bad = bad_maps
    cube = _cube()
    before = _counts()
    engine = bpy.context.scene.render.engine
    message = _error_of(bpy.ops.woodscan.apply_material, scan_dir=str(folder), variant=variant,
                        object_names=cube.name)
    assert str(bad) in message, message
    assert _counts() == before
    assert len(cube.data.materials) == 0
    # Nor was the scene switched to Cycles + OSL for a material that was never made.
    assert bpy.context.scene.render.engine == engine


def test_apply_material_failure_after_creation_rolls_back(dev_addon, good_maps, monkeypatch):
    """Should building the material fail past the checks (here: the group), what it made is removed."""
    materials = sys.modules[f"{dev_addon}.core"].materials()

    def broken():
        bpy.data.node_groups.new("half-built", "ShaderNodeTree")
        raise formats.FormatError("simulated failure while building the group")

    monkeypatch.setattr(materials, "build_node_group", broken)
    cube = _cube()
    before = _counts()
    message = _error_of(bpy.ops.woodscan.apply_material, scan_dir=str(good_maps), variant="node_group",
                        object_names=cube.name)
    assert "simulated failure" in message
    assert _counts() == before


# --------------------------------------------------------------------------- batch apply

def _batch(*args):
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="woodscan-batch-user-"))
    try:
        return subprocess.run([sys.executable, "-m", "addon.batch", *map(str, args)], cwd=REPO_ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
    finally:
        shutil.rmtree(env["BLENDER_USER_RESOURCES"], ignore_errors=True)


def _state(path):
    stat = path.stat()
    return path.read_bytes(), stat.st_mtime_ns


@pytest.fixture(scope="module")
def existing_blend(good_maps, tmp_path_factory):
    """A .blend that batch apply wrote from good maps; the batch tests try to spoil it."""
    folder = tmp_path_factory.mktemp("batch")
    blend = folder / "existing.blend"
    result = _batch("apply", good_maps, "-o", blend, "--variant", "node_group")
    assert result.returncode == 0, result.stderr[-2000:]
    assert blend.read_bytes()[:7] == b"BLENDER" or blend.read_bytes()[:4] == b"\x28\xb5\x2f\xfd"  # zstd
    assert sorted(p.name for p in folder.iterdir()) == ["existing.blend"]  # no temporary sibling left
    return blend


def _woodscan_lines(stderr):
    return [line for line in stderr.splitlines() if line.startswith("woodscan:")]


@pytest.mark.parametrize("bad_maps", ["missing", "text", "nan"], indirect=True)
def test_batch_apply_bad_maps_leaves_the_blend(existing_blend, bad_maps):
    folder, bad = bad_maps
    before = _state(existing_blend)
    result = _batch("apply", folder, "-o", existing_blend, "--variant", "node_group")
    assert result.returncode == 1, result.stderr[-2000:]
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    lines = _woodscan_lines(result.stderr)
    assert len(lines) == 1 and str(bad) in lines[0], result.stderr[-2000:]
    assert _state(existing_blend) == before
    assert sorted(p.name for p in existing_blend.parent.iterdir()) == ["existing.blend"]


def test_batch_apply_failure_in_the_middle_leaves_the_blend(existing_blend, good_maps):
    """The maps are good but the operator fails (no such object): the .blend is as it was."""
    before = _state(existing_blend)
    result = _batch("apply", good_maps, "-o", existing_blend, "--objects", "NoSuchObject")
    assert result.returncode == 1, result.stderr[-2000:]
    assert "NoSuchObject" in result.stderr and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert _state(existing_blend) == before
    assert sorted(p.name for p in existing_blend.parent.iterdir()) == ["existing.blend"]


def test_batch_apply_refuses_to_overwrite_what_is_not_a_blend(good_maps, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    before = _state(notes)
    result = _batch("apply", good_maps, "-o", notes)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    lines = _woodscan_lines(result.stderr)
    assert len(lines) == 1 and str(notes) in lines[0] and "not a .blend" in lines[0], result.stderr[-2000:]
    assert _state(notes) == before


# --------------------------------------------------------------------------- folder modes

def test_written_maps_folder_follows_the_umask(dev_addon, tmp_path):
    """create_sample writes a maps folder: its mode is 0o777 & ~umask, as mkdir would give."""
    previous = os.umask(0o022)
    try:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        folder = tmp_path / "sample"
        assert bpy.ops.woodscan.create_sample(size=SIZE, sample_dir=str(folder)) == {"FINISHED"}
    finally:
        os.umask(previous)
    modes = {str(p): oct(p.stat().st_mode & 0o777) for p in [folder, *folder.rglob("*")] if p.is_dir()}
    assert modes == {p: oct(0o777 & ~0o022) for p in modes}
