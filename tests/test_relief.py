"""Relief in the NumPy simulator (fitter.sim.relief): the height map's normals and shadows."""
import json

import numpy as np
import pytest

from fitter import formats, geometry, model
from fitter.sim import relief, rig, simulate, synth


def _maps(width, height, pitch, heights, fiber_color=0.2):
    rng = np.random.default_rng(3)
    shape = (height, width)
    axis = model.fiber_axis(rng.uniform(0, np.pi, shape), rng.uniform(-0.2, 0.4, shape))
    return formats.WoodMaps(diffuse=rng.uniform(0.1, 0.6, shape + (3,)).astype(np.float32),
                            fiber_color=np.full(shape + (3,), fiber_color, np.float32),
                            fiber_direction=model.canonical_axis(axis).astype(np.float32),
                            highlight_width=rng.uniform(0.05, 0.3, shape).astype(np.float32),
                            pixel_pitch_m=pitch, extra={"height": heights.astype(np.float32)})


def _plane(width, height, pitch, slope_x, slope_y):
    p = formats.pixel_positions(width, height, pitch)
    return slope_x * p[..., 0] + slope_y * p[..., 1]


def test_without_relief_the_image_is_the_flat_formula():
    """surface=None is today's flat sample: spec section 2 at z = 0, whatever height the maps carry."""
    maps = _maps(12, 9, 1e-4, _plane(12, 9, 1e-4, 0.5, -0.3) + 1e-3)
    light = formats.Light("a", position_m=np.array([0.2, 0.05, 0.12]), intensity=np.array([1.0, 0.9, 0.8]))
    image = simulate.render_light(maps, light, {"type": "orthographic"}, values="radiance")
    p = formats.pixel_positions(12, 9, 1e-4)
    offset = light.position_m - p
    d2 = np.sum(offset ** 2, -1, keepdims=True)
    wi = offset / np.sqrt(d2)
    wo = np.broadcast_to([0.0, 0.0, 1.0], wi.shape)
    expected = model.wood_brdf(wi.astype(np.float32), wo.astype(np.float32), maps.diffuse, maps.fiber_color,
                               maps.fiber_direction, maps.highlight_width, maps.ior) * (light.intensity * wi[..., 2:] / d2)
    np.testing.assert_array_equal(image, expected.astype(np.float32))


def test_a_level_height_map_shades_as_the_flat_sample():
    maps = _maps(10, 8, 1e-4, np.full((8, 10), 2e-5))
    light = formats.Light("a", direction=np.array([0.6, -0.3, 0.74]), irradiance=np.ones(3))
    flat = simulate.render_light(maps, light, {"type": "orthographic"})
    raised = simulate.render_light(maps, light, {"type": "orthographic"}, surface=relief.Relief())
    np.testing.assert_allclose(raised, flat, rtol=1e-6)


@pytest.mark.parametrize("slopes", [(0.3, 0.0), (-0.2, 0.25), (0.6, -0.4)])
def test_a_tilted_plane_is_the_flat_sample_under_rotated_lights(slopes):
    """A plane h = a x + b y: every pixel is the flat model with light and camera turned into the
    plane's frame (z = its normal, x = +x projected onto it); the light's cosine is wi . n."""
    a, b = slopes
    maps = _maps(10, 8, 1e-4, _plane(10, 8, 1e-4, a, b))
    n = np.array([-a, -b, 1.0]) / np.sqrt(a * a + b * b + 1)
    t = np.array([1.0, 0, 0]) - n[0] * n
    t /= np.linalg.norm(t)
    rotation = np.stack([t, np.cross(n, t), n])             # rows: the plane's frame in the sample frame
    for direction in ([0.5, 0.2, 0.84], [-0.7, 0.3, 0.5], [0.1, -0.8, 0.4]):
        wi = np.asarray(direction) / np.linalg.norm(direction)
        light = formats.Light("a", direction=wi, irradiance=np.array([1.0, 0.5, 0.25]))
        image = simulate.render_light(maps, light, {"type": "orthographic"}, surface=relief.Relief())
        wi_l, wo_l = rotation @ wi, rotation @ np.array([0.0, 0, 1])
        shape = maps.diffuse.shape
        expected = model.wood_brdf(np.broadcast_to(wi_l, shape).astype(np.float32),
                                   np.broadcast_to(wo_l, shape).astype(np.float32), maps.diffuse, maps.fiber_color,
                                   maps.fiber_direction, maps.highlight_width, maps.ior)
        expected = expected * light.irradiance * max(wi_l[2], 0.0)
        np.testing.assert_allclose(image, expected, rtol=2e-5, atol=1e-7)
        if wi_l[2] <= 0:                                     # the light is behind the tilted surface
            assert not image.any()


def test_a_tilted_lambertian_plane_follows_the_cosine_law():
    maps = _maps(6, 6, 1e-4, _plane(6, 6, 1e-4, -0.4, 0.0), fiber_color=0.0)
    n = np.array([0.4, 0.0, 1.0]) / np.sqrt(1.16)
    for x in (-0.8, 0.0, 0.8):
        wi = np.array([x, 0.0, 0.6]) / np.hypot(x, 0.6)
        light = formats.Light("a", direction=wi, irradiance=np.ones(3))
        image = simulate.render_light(maps, light, {"type": "orthographic"}, coat_weight=0.0,
                                      surface=relief.Relief())
        wo_l = n[2]          # the view's cosine, in T(wo)
        t_io = (1 - model.fresnel_dielectric(max(wi @ n, 0.0), maps.ior)) * (1 - model.fresnel_dielectric(wo_l, maps.ior))
        np.testing.assert_allclose(image, maps.diffuse / np.pi * t_io * max(wi @ n, 0.0), rtol=2e-5, atol=1e-8)


def _wall(width=40, height=6, pitch=1e-4, wall_col=20, wall_m=5e-4):
    heights = np.zeros((height, width))
    heights[:, wall_col:] = wall_m
    return heights


def test_a_light_below_the_horizon_gives_no_light():
    """A wall 0.5 mm high at column 20 (pitch 0.1 mm) lit from beyond it at 30 degrees elevation
    shades the floor for 0.5 / tan(30) = 0.87 mm = 8.7 pixels before it; lit from the other side, nothing."""
    pitch, heights = 1e-4, _wall()
    maps = _maps(40, 6, pitch, heights)
    elevation = np.radians(30)
    behind = formats.Light("a", direction=np.array([np.cos(elevation), 0, np.sin(elevation)]), irradiance=np.ones(3))
    lit = simulate.render_light(maps, behind, {"type": "orthographic"}, surface=relief.Relief(normals=False, shadows=True))
    free = simulate.render_light(maps, behind, {"type": "orthographic"})
    dark = ~lit.any(axis=-1)
    assert dark[:, 12:20].all() and not dark[:, :11].any() and not dark[:, 20:].any()
    np.testing.assert_array_equal(lit[:, :11], free[:, :11])       # outside the shadow, nothing changes
    facing = formats.Light("b", direction=np.array([-np.cos(elevation), 0, np.sin(elevation)]), irradiance=np.ones(3))
    both = relief.Relief(normals=True, shadows=True)
    assert simulate.render_light(maps, facing, {"type": "orthographic"}, surface=both)[:, :19].all()
    # The light's horizon: just above it the floor is lit again.
    mask = relief.lit_mask(heights, pitch, 0, np.broadcast_to(behind.direction, (6, 40, 3)))
    assert mask[:, 11].all() and not mask[:, 12].any()


def test_shadows_follow_the_lights_azimuth_in_image_rows():
    """+y is image up: a light from +y shades the pixels below (higher rows) a wall across the rows."""
    heights = np.zeros((30, 5))
    heights[:10] = 4e-4                                 # the top ten rows are high
    wi = np.array([0.0, np.cos(np.radians(40)), np.sin(np.radians(40))])
    mask = relief.lit_mask(heights, 1e-4, 0, np.broadcast_to(wi, (30, 5, 3)))
    assert not mask[10:14].any() and mask[15:].all() and mask[:10].all()     # 4 / tan(40) = 4.8 pixels


def test_cli_simulate_relief_writes_what_truth_needs(tmp_path):
    from fitter import cli
    out = tmp_path / "cap"
    assert cli.main(["simulate", "-o", str(out), "--preset", "maple", "--size", "48", "--pitch", "1e-5",
                     "--noise", "0", "--relief", "--shadows", "-q"]) == 0
    doc = json.loads((out / "capture.json").read_text())
    assert doc["simulated"]["relief"] == {"normals": True, "shadows": True, "scale": 1.0}
    truth = formats.load_maps(out / "truth")
    made = synth.synthesize("maple", 0, 48, 48, 1e-5)
    np.testing.assert_allclose(truth.extra["height"], made.extra["height"], atol=1e-12)
    normal = geometry.decode_normal(truth.extra["normal"])
    np.testing.assert_allclose(normal, geometry.height_normals(made.extra["height"], 1e-5), atol=1e-5)
    flat = tmp_path / "flat"
    assert cli.main(["simulate", "-o", str(flat), "--preset", "maple", "--size", "48", "--pitch", "1e-5",
                     "--noise", "0", "-q"]) == 0
    a = formats.read_image(out / "orbit_000.exr", (("R", "G", "B"),))
    b = formats.read_image(flat / "orbit_000.exr", (("R", "G", "B"),))
    assert np.abs(a - b).max() > 0.01 * b.max()          # relief changes the image


def test_relief_needs_a_height_map(tmp_path):
    maps = _maps(8, 8, 1e-4, np.zeros((8, 8)))
    maps.extra.clear()
    with pytest.raises(formats.InputError, match="height map"):
        simulate.simulate(maps, rig.Rig(width=8, height=8), folder=tmp_path / "c", surface=relief.Relief())
    assert not (tmp_path / "c").exists()


def test_a_relief_scale_multiplies_the_height_that_truth_and_shading_use(tmp_path):
    maps = synth.synthesize("walnut", 0, 48, 40, 1e-5)
    simulate.simulate(maps, rig.Rig(width=48, height=40), folder=tmp_path / "c",
                      surface=relief.Relief(shadows=True, scale=4.0))
    truth = formats.load_maps(tmp_path / "c" / "truth")
    np.testing.assert_allclose(truth.extra["height"], 4 * maps.extra["height"], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(geometry.decode_normal(truth.extra["normal"]),
                               geometry.height_normals(4.0 * maps.extra["height"].astype(np.float64), 1e-5), atol=1e-5)
    assert json.loads((tmp_path / "c" / "capture.json").read_text())["simulated"]["relief"]["scale"] == 4.0
    light = formats.Light("a", direction=np.array([0.0, 0.5, 0.866]), irradiance=np.ones(3))
    steep = simulate.render_light(relief.scaled(maps, 4.0), light, {"type": "orthographic"}, surface=relief.Relief())
    mild = simulate.render_light(maps, light, {"type": "orthographic"}, surface=relief.Relief())
    assert not np.allclose(steep, mild, rtol=1e-3)
