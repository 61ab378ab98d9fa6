"""Placing a scan on a mesh (issue 15, shaders/texturing.py): real size from the pixel pitch, tiles
that meet without a seam, grain rotation that turns the fiber frame, box projection, the normal
map, and a project folder that can move.

Tiny Cycles renders (one sample at the pixel centre, no bounces), each artist variant (OSL and
node group). A plane in z = 0 seen from above by an orthographic camera; its UVs are its x, y in
metres, so with ``metres_per_uv=1`` one texel of a 1 mm scan spans 1 mm.
"""
import bpy_support  # noqa: F401 - first: bpy test set-up and the oslquery recipe

import math
import shutil

import numpy as np
import pytest

if not bpy_support.bpy_available():
    pytest.skip(f"bpy not importable: {bpy_support.BPY_IMPORT_ERROR}", allow_module_level=True)

import bpy  # noqa: E402

from fitter import formats  # noqa: E402
from fitter.sim import synth  # noqa: E402
from lab import blender_scene as wscene  # noqa: E402
from shaders import materials, texturing  # noqa: E402

N = 16          # scan pixels (square)
PITCH = 1e-3    # 1 mm: the scan is 16 mm across
VARIANTS = ("osl", "node_group")


def _periodic_maps(folder, normal=None):
    """A scan whose diffuse map is seamless (sinusoids of whole periods) and distinct in every texel."""
    maps = synth.synthesize(synth.NOISE_PRESETS["oak"], seed=2, width=N, height=N, pixel_pitch_m=PITCH)
    j, i = np.meshgrid(np.arange(N), np.arange(N))
    phase = 2 * np.pi / N
    diffuse = np.stack([0.45 + 0.2 * np.sin(phase * j) * np.cos(2 * phase * i),
                        0.30 + 0.15 * np.cos(phase * (i + 2 * j)),
                        0.15 + 0.08 * np.sin(phase * (3 * i + j))], axis=-1).astype(np.float32)
    maps.diffuse = diffuse
    maps.extra = {} if normal is None else {"normal": normal}
    formats.write_maps(maps, folder)
    return folder


def _plane(size_x, size_y, material, centre=(0.0, 0.0)):
    """A plane of size_x x size_y metres in z = 0, UVs = (x, y) in metres."""
    cx, cy = centre
    xs, ys = (cx - size_x / 2, cx + size_x / 2), (cy - size_y / 2, cy + size_y / 2)
    corners = [(xs[0], ys[0], 0.0), (xs[1], ys[0], 0.0), (xs[1], ys[1], 0.0), (xs[0], ys[1], 0.0)]
    mesh = bpy.data.meshes.new("plane")
    mesh.from_pydata(corners, [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, corner in zip(uv.data, corners):
        loop.uv = corner[:2]
    mesh.materials.append(material)
    obj = bpy.data.objects.new("plane", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _sun(direction, strength=3.0):
    data = bpy.data.lights.new("sun", "SUN")
    data.energy = strength
    data.angle = 0.0
    obj = bpy.data.objects.new("sun", data)
    d = np.asarray(direction, float) / np.linalg.norm(direction)  # toward the light
    obj.rotation_euler = (0.0, math.acos(d[2]), math.atan2(d[1], d[0]))
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _render(material, size_m, px, centre=(0.0, 0.0), light=(0.0, 0.0, 1.0), box=False):
    scene = bpy.context.scene
    wscene.setup_render(scene, px, px)
    plane = _plane(size_m, size_m, material, centre)
    if box:
        plane.data.uv_layers.remove(plane.data.uv_layers[0])
    camera = wscene.overhead_camera(size_m, size_m)
    camera.location = (centre[0], centre[1], 1.0)
    if isinstance(light, tuple):
        _sun(light)
    return wscene.render_array(scene)


def _bilinear_wrap(image, col, row):
    """Blender's Linear, REPEAT lookup of ``image`` (row 0 at the top) at continuous texel coordinates."""
    h, w = image.shape[:2]
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = (col - c0)[..., None], (row - r0)[..., None]
    at = lambda r, c: image[r % h, c % w]  # noqa: E731
    return ((1 - fr) * ((1 - fc) * at(r0, c0) + fc * at(r0, c0 + 1))
            + fr * ((1 - fc) * at(r0 + 1, c0) + fc * at(r0 + 1, c0 + 1)))


def _expected_diffuse(diffuse, size_m, px, centre):
    """The diffuse map where each render pixel's centre lands, real size, tiled."""
    centres = (np.arange(px) + 0.5) / px * size_m - size_m / 2
    x = centre[0] + centres[None, :]
    y = centre[1] - centres[:, None]
    scan = N * PITCH
    col = x / scan * N - 0.5
    row_from_bottom = y / scan * N - 0.5
    return _bilinear_wrap(diffuse, col + 0 * row_from_bottom, (N - 1 - row_from_bottom) + 0 * col)


@pytest.fixture(scope="module")
def periodic(tmp_path_factory):
    return _periodic_maps(tmp_path_factory.mktemp("maps") / "periodic")


@pytest.mark.parametrize("variant", VARIANTS)
def test_real_size_from_pitch_and_no_seam_where_tiles_meet(periodic, variant):
    """24 mm of a plane around the corner where four tiles meet, 2 px per texel: the render is the
    16 mm scan at its real size, repeated, interpolated across the seams like everywhere else."""
    bpy_support.clean_file()
    material = materials.make_material(periodic, variant, metres_per_uv=1.0, fiber_gain=0.0, coat_weight=0.0,
                                       normal_map=False)
    size, px, centre = 0.024, 48, (0.016, 0.016)  # the tile corner (u, v) = (1, 1) in the middle
    image = _render(material, size, px, centre)
    expected = _expected_diffuse(formats.load_maps(periodic).diffuse, size, px, centre)
    gain = float(np.sum(image * expected) / np.sum(expected * expected))  # the shading's constant factor
    assert gain > 0
    err = np.abs(image / gain - expected) / expected
    assert err.max() < 0.02, f"render != the scan at its real size, repeated: worst {err.max():.3f}"
    # Across the seam (between pixels 23 and 24) the step is like its neighbours' steps.
    steps = np.abs(np.diff(image.mean(-1), axis=1))
    assert steps[:, 23].mean() < 2.0 * np.median(steps.mean(0)), "a seam where the tiles meet"


@pytest.mark.parametrize("variant", VARIANTS)
def test_scale_and_grain_rotation(periodic, variant):
    """scale=2 doubles the period; rotation_deg=90 turns the scan a quarter turn on the surface."""
    bpy_support.clean_file()
    base = _render(materials.make_material(periodic, variant, metres_per_uv=1.0, fiber_gain=0.0,
                                           coat_weight=0.0, normal_map=False), 0.032, 32)
    bpy_support.clean_file()
    double = _render(materials.make_material(periodic, variant, metres_per_uv=1.0, scale=2.0, fiber_gain=0.0,
                                             coat_weight=0.0, normal_map=False), 0.064, 32)
    np.testing.assert_allclose(double, base, rtol=0.02)
    bpy_support.clean_file()
    turned = _render(materials.make_material(periodic, variant, metres_per_uv=1.0, rotation_deg=90.0,
                                             fiber_gain=0.0, coat_weight=0.0, normal_map=False), 0.032, 32)
    # A quarter turn counter-clockwise: the scan's +x now runs along the surface's +y.
    np.testing.assert_allclose(turned, np.rot90(base, 1), rtol=0.02)


def _uniform_maps(folder, normal=None):
    """A scan that is the same everywhere: fibers at azimuth 30 degrees rising 11.5 degrees, whose
    highlight for an overhead view is lit from azimuth 210 degrees, 40 degrees from the normal."""
    u_xy = math.sqrt(1 - 0.2 ** 2)
    direction = np.array([math.cos(math.radians(30)) * u_xy, math.sin(math.radians(30)) * u_xy, 0.2])
    maps = formats.WoodMaps(diffuse=np.full((4, 4, 3), 0.2, np.float32),
                            fiber_color=np.full((4, 4, 3), 0.3, np.float32),
                            fiber_direction=np.broadcast_to(direction, (4, 4, 3)).astype(np.float32),
                            highlight_width=np.full((4, 4), 0.15, np.float32), pixel_pitch_m=PITCH,
                            extra={} if normal is None else {"normal": np.broadcast_to(normal, (4, 4, 3))
                                                             .astype(np.float32)})
    formats.write_maps(maps, folder)
    return folder


@pytest.mark.parametrize("variant", VARIANTS)
def test_grain_rotation_turns_the_fiber_frame(tmp_path, variant):
    """A uniform scan turned by 90 degrees under a light turned by 90 degrees looks the same: the
    fiber lobe turns with the grain (turning only the lookup would leave the highlight where it was)."""
    folder = _uniform_maps(tmp_path / "uniform")
    values = []
    for rotation, azimuth in ((0.0, 210.0), (90.0, 300.0), (0.0, 300.0)):
        bpy_support.clean_file()
        material = materials.make_material(folder, variant, metres_per_uv=1.0, rotation_deg=rotation,
                                           coat_weight=0.0)
        a, incidence = math.radians(azimuth), math.radians(40)
        light = (math.cos(a) * math.sin(incidence), math.sin(a) * math.sin(incidence), math.cos(incidence))
        values.append(float(_render(material, 0.004, 4, light=light).mean()))
    turned, unturned = values[1] / values[0], values[2] / values[0]
    assert abs(turned - 1.0) < 0.02, f"turned grain under the turned light: {turned:.3f} of the original"
    assert unturned < 0.5, "the scene cannot tell the fiber's azimuth (the test would prove nothing)"


def _interlocked_maps(folder):
    """A scan of fibers along x that dip +30 and -30 degrees in bands (interlocked grain, as the
    mahogany preset's ribbon), crossing the surface plane in narrow steps; the rest uniform."""
    j = np.arange(N)
    elevation = np.radians(30.0) * np.tanh(2.0 * np.sin(2 * np.pi * j / N))
    direction = np.stack([np.cos(elevation), 0 * elevation, np.sin(elevation)], -1)
    maps = formats.WoodMaps(diffuse=np.full((N, N, 3), 0.2, np.float32),
                            fiber_color=np.full((N, N, 3), 0.3, np.float32),
                            fiber_direction=np.broadcast_to(direction[None], (N, N, 3)).astype(np.float32),
                            highlight_width=np.full((N, N), 0.1, np.float32), pixel_pitch_m=PITCH)
    formats.write_maps(maps, folder)
    return folder


@pytest.mark.parametrize("variant", VARIANTS)
def test_derepetition_draws_no_highlight_that_neither_patch_has(tmp_path, variant):
    """Where de-repetition's patches meet, fibers dipping either way must not become a flat axis
    whose highlight the scan hardly has (a bright network along the patch borders, seen on the
    demo's mahogany). Lit across the fibers at 60 degrees, seen from above, only fibers in the
    surface plane shine: de-repetition keeps the plain repeat's mean and its share of bright pixels
    (the lobes of the patches are mixed, not their axes)."""
    folder = _interlocked_maps(tmp_path / "interlocked")
    light = (0.0, math.sin(math.radians(60)), math.cos(math.radians(60)))
    images = {}
    for derepeat in (False, True):
        bpy_support.clean_file()
        material = materials.make_material(folder, variant, metres_per_uv=1.0, derepeat=derepeat, coat_weight=0.0)
        texturing.mapping_node(material.node_tree).inputs["Patch Size"].default_value = 0.25
        # Two scans, four pixels per texel: the scan's own bright lines are resolved at any offset.
        images[derepeat] = _render(material, 2 * N * PITCH, 128, light=light).mean(-1)
    plain, mixed = images[False], images[True]
    bright = 0.5 * plain.max()
    shares = {k: float(np.mean(v > bright)) for k, v in images.items()}
    means = {k: float(v.mean()) for k, v in images.items()}
    assert 0.0 < shares[False] < 0.3, shares             # the scan's own flat fibers: narrow bright lines
    # The axes' structure tensor instead: the mean 14% up and bright pixels 20% more (a network).
    assert shares[True] < 1.1 * shares[False], shares
    assert abs(means[True] / means[False] - 1.0) < 0.05, means


@pytest.mark.parametrize("variant", VARIANTS)
def test_box_projection_matches_uvs_in_metres(periodic, variant):
    """On a z-up face, box projection (object x, y) gives what UVs in metres give."""
    images = []
    for box in (False, True):
        bpy_support.clean_file()
        material = materials.make_material(periodic, variant, metres_per_uv=1.0, box=box, fiber_gain=0.0,
                                           coat_weight=0.0, normal_map=False)
        images.append(_render(material, 0.024, 24, centre=(0.004, -0.003), box=box))
    np.testing.assert_allclose(images[1], images[0], rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("variant", VARIANTS)
def test_normal_map_tilts_the_shading_normal(tmp_path, variant):
    """A hand-made normal.exr, n tilted 20 degrees toward azimuth 30 degrees of the scan's frame,
    RGB = (n + 1) / 2, under a light from +x: the diffuse is the model's T(n.wi) (n.wi) T(n.wo);
    turned 90 degrees with the grain, the tilt turns with it (azimuth 120 degrees on the surface)."""
    tilt, azimuth = math.radians(20), math.radians(30)
    n = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
    folder = _uniform_maps(tmp_path / "bumped", normal=(n + 1) / 2)
    flat_folder = _uniform_maps(tmp_path / "flat")
    wi = np.array([math.sin(math.radians(50)), 0.0, math.cos(math.radians(50))])
    values = {}
    for name, maps_dir, rotation in (("flat", flat_folder, 0.0), ("bumped", folder, 0.0), ("turned", folder, 90.0)):
        bpy_support.clean_file()
        material = materials.make_material(maps_dir, variant, metres_per_uv=1.0, rotation_deg=rotation,
                                           fiber_gain=0.0, coat_weight=0.0)
        values[name] = float(_render(material, 0.004, 4, light=tuple(wi)).mean())

    def transmit(c, eta=1.55):
        s2 = (1 - c * c) / eta ** 2
        ct = math.sqrt(1 - s2)
        rs, rp = (c - eta * ct) / (c + eta * ct), (eta * c - ct) / (eta * c + ct)
        return 1 - 0.5 * (rs * rs + rp * rp)

    def model(normal):
        ci, co = float(normal @ wi), float(normal[2])
        return transmit(ci) * ci * transmit(co)

    turned_n = np.array([-n[1], n[0], n[2]])
    for name, normal in (("bumped", n), ("turned", turned_n)):
        expected = model(normal) / model(np.array([0.0, 0.0, 1.0]))
        assert values[name] / values["flat"] == pytest.approx(expected, rel=0.03), name


@pytest.mark.parametrize("variant", VARIANTS)
def test_project_folder_moves(periodic, tmp_path, variant):
    """Save a .blend beside a copy of the maps (relative paths), move the folder, reopen: the
    images are found (nothing missing, nothing magenta) and the render is the same."""
    project = tmp_path / "project"
    shutil.copytree(periodic, project / "maps")
    bpy_support.clean_file()
    bpy.ops.wm.save_as_mainfile(filepath=str(project / "scene.blend"))  # relative paths need a saved file
    material = materials.make_material(project / "maps", variant, metres_per_uv=1.0, normal_map=False)
    before = _render(material, 0.02, 12, centre=(0.003, 0.001), light=(0.3, 0.2, 1.0))
    bpy.ops.wm.save_as_mainfile(filepath=str(project / "scene.blend"))
    moved = tmp_path / "moved"
    shutil.move(str(project), str(moved))
    bpy.ops.wm.open_mainfile(filepath=str(moved / "scene.blend"))
    images = [image for image in bpy.data.images if image.source == "FILE"]
    assert images and all(image.filepath.startswith("//") for image in images), [i.filepath for i in images]
    for image in images:
        assert (moved / image.filepath[2:]).resolve().is_file(), image.filepath
        image.reload()
        assert image.size[0] > 0, f"{image.filepath}: not found after the move"
    after = wscene.render_array(bpy.context.scene)
    assert not np.allclose(after[..., 1], 0), "magenta: a map is missing"
    np.testing.assert_allclose(after, before, rtol=1e-4, atol=1e-7)
