"""The wood generator (fitter.sim.wood, docs/wood.md): its maps follow the anatomy and the cut."""
import dataclasses

import numpy as np
import pytest

from fitter import formats, geometry
from fitter.sim import synth, wood

MAPS = ("diffuse", "fiber_color", "fiber_direction", "highlight_width", "height", "normal")


def elevation_deg(fiber):
    return np.degrees(np.arcsin(np.clip(fiber[..., 2], -1, 1)))


def test_deterministic_per_seed_and_valid():
    a = synth.synthesize("oak", 3, 40, 30, 5e-5)
    b = synth.synthesize("oak", 3, 40, 30, 5e-5)
    c = synth.synthesize("oak", 4, 40, 30, 5e-5)
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.extra["height"], b.extra["height"])
    assert not np.array_equal(a.diffuse, c.diffuse)
    np.testing.assert_allclose(np.linalg.norm(a.fiber_direction, axis=-1), 1, rtol=1e-5)
    assert np.all(a.fiber_direction[..., 2] >= 0) and np.all(a.highlight_width > 0)
    assert a.info["synthetic"] == {"preset": "oak", "seed": 3, "generator": "wood"}


@pytest.mark.parametrize("preset", ["oak", "maple", "birdseye", "mahogany"])
def test_bands_equal_the_whole(preset):
    """Every map, normals at band edges included, is the same generated in bands of 7 rows
    as in one band: what lets a sample of any size be made in bounded memory."""
    width, height, pitch = 37, 45, 1e-4
    sp = wood.PRESETS[preset]
    whole = wood.generate_rows(sp, 1, width, height, pitch, 0, height)
    pieces = [band for _, band in wood.bands(sp, 1, width, height, pitch, band_rows=7)]
    for name in MAPS:
        np.testing.assert_array_equal(np.concatenate([p[name] for p in pieces]), whole[name], err_msg=name)


def test_written_band_by_band_reads_back_as_synthesized(tmp_path):
    folder = wood.write_maps("walnut", 2, 33, 21, 5e-5, tmp_path / "maps", band_rows=8)
    read = formats.load_maps(folder)
    made = synth.synthesize("walnut", 2, 33, 21, 5e-5)
    for name in formats.MAP_NAMES:
        np.testing.assert_allclose(getattr(read, name), getattr(made, name), atol=1e-6)
    np.testing.assert_allclose(read.extra["height"], made.extra["height"], atol=1e-12)
    np.testing.assert_allclose(read.extra["normal"], made.extra["normal"], atol=1e-6)
    assert read.pixel_pitch_m == 5e-5


def test_the_normal_is_the_height_maps():
    maps = synth.synthesize("oak_quartered", 0, 128, 96, 1e-4)
    h = maps.extra["height"].astype(np.float64)
    d_row, d_col = np.gradient(h, 1e-4)
    n = np.stack([-d_col, d_row, np.ones_like(h)], -1)      # y is up: rows grow downward
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    np.testing.assert_allclose(maps.extra["normal"], (n + 1) / 2, atol=1e-5)     # stored as (n + 1) / 2
    np.testing.assert_allclose(geometry.decode_normal(maps.extra["normal"]), n, atol=2e-5)
    assert n[..., 2].min() < 0.999      # there is relief


def test_pores_are_dark_depressions():
    sp = wood.PRESETS["oak_quartered"]          # quarter-sawn: the rings cross the sample every 3 mm
    band = wood.generate_rows(sp, 0, 256, 256, 5e-5, 0, 256)
    pore = band["_pore"] > 0.9
    solid = band["_pore"] == 0
    assert pore.mean() > 0.01
    height_um = band["height"] * 1e6
    assert np.median(height_um[pore]) < np.median(height_um[solid]) - 0.5 * sp.pore_depth_um
    assert height_um.max() <= sp.raised_grain_um + 1e-6
    luminance = band["diffuse"].mean(-1)
    assert np.median(luminance[pore]) < 0.6 * np.median(luminance[solid])
    fiber = band["fiber_color"].mean(-1)               # no fibers in an open vessel
    assert np.median(fiber[pore]) < 0.1 * np.median(fiber[solid])


def _plain(species, **changes):
    """A species with nothing but its rings and cut: no distortion, figure, rays."""
    return dataclasses.replace(species, **{"ring_distortion": 0.0, "figure": "none", "ray_contrast": 0.0,
                                           "spiral_deg": 0.0, **changes})


@pytest.mark.parametrize("runout", [0.0, 3.0, 12.0])
def test_elevation_is_the_runout_of_the_cut(runout):
    """Straight fibers along the stem: the cut plane crosses them at the board's runout angle."""
    sp = _plain(wood.PRESETS["oak"], runout_deg=runout)
    band = wood.generate_rows(sp, 0, 48, 48, 1e-4, 0, 48)
    solid = band["_pore"] == 0
    np.testing.assert_allclose(elevation_deg(band["fiber_direction"])[solid], runout, atol=0.02)


def test_interlocked_grain_shows_on_the_quarter_not_on_the_flat():
    """Ribbon figure: the spiral angle alternates with the radius, so it tilts the fibers out of a
    quarter-sawn face (the cut contains the radius) and only turns them in a flat-sawn one."""
    ribbon = _plain(wood.PRESETS["mahogany"], figure="ribbon", figure_deg=16.0, runout_deg=0.0)
    quarter = wood.generate_rows(dataclasses.replace(ribbon, cut_deg=88.0), 0, 64, 64, 5e-4, 0, 64)
    flat = wood.generate_rows(dataclasses.replace(ribbon, cut_deg=0.0), 0, 64, 64, 5e-4, 0, 64)
    assert np.percentile(elevation_deg(quarter["fiber_direction"]), 95) > 12
    assert np.percentile(elevation_deg(flat["fiber_direction"]), 95) < 2


def test_curly_figure_waves_the_elevation_along_the_grain():
    sp = _plain(wood.PRESETS["maple"], figure="curly", figure_deg=16.0, runout_deg=0.0, grain_azimuth_deg=0.0)
    band = wood.generate_rows(sp, 0, 400, 8, 1e-4, 0, 8)         # 4 cm along the grain
    el = elevation_deg(band["fiber_direction"][4])
    assert el.max() > 8 and np.mean(el < 2) > 0.1                 # stripes of steep and flat fibers


def test_ring_porous_and_diffuse_porous_vessels():
    """Ring-porous oak: its big vessels sit in the earlywood; diffuse-porous maple: small ones
    everywhere in the ring (both quarter-sawn, so that the sample crosses many rings)."""
    def pores(name):
        sp = _plain(wood.PRESETS[name], runout_deg=2.0, cut_deg=86.0)
        band = wood.generate_rows(sp, 0, 256, 256, 5e-5, 0, 256)
        early, late = band["_latewood"] < 0.2, band["_latewood"] > 0.8
        return band["_pore"][early].mean(), band["_pore"][late].mean(), band["_pore"].mean()

    oak_early, oak_late, oak_all = pores("oak")
    maple_early, maple_late, maple_all = pores("maple")
    assert oak_early > 40 * oak_late          # latewood nearly free of open pores
    assert maple_late > 0.4 * maple_early
    assert oak_all > 2 * maple_all


def test_presets_keep_their_names_and_physical_defaults():
    for name in ("oak", "walnut", "maple", "mahogany", "tilted"):
        assert name in synth.PRESETS
    sp = synth.PRESETS["oak"]
    assert sp.size_px * sp.pitch_m == pytest.approx(0.1024)        # 10 cm at 50 um
    steep = synth.synthesize("tilted", 0, 32, 32)
    assert np.median(elevation_deg(steep.fiber_direction)) > 10


def test_the_simulators_truth_carries_height_and_the_normal_it_was_shaded_with(tmp_path):
    """Shaded flat, the truth has the height but no normal map (a maps folder's normal says the frame
    its fiber axes are in); shaded with the relief, it has the preset's normal map."""
    from fitter.sim import relief, rig, simulate
    maps = synth.synthesize("oak_quartered", 0, 24, 16, 1e-4)
    simulate.simulate(maps, rig.Rig(width=24, height=16), simulate.Noise(), tmp_path / "cap")
    truth = formats.load_maps(tmp_path / "cap" / "truth")
    np.testing.assert_allclose(truth.extra["height"], maps.extra["height"], atol=1e-12)
    assert "normal" not in truth.extra
    simulate.simulate(maps, rig.Rig(width=24, height=16), simulate.Noise(), tmp_path / "relief",
                      surface=relief.Relief(normals=True, shadows=False))
    truth = formats.load_maps(tmp_path / "relief" / "truth")
    np.testing.assert_allclose(truth.extra["normal"], maps.extra["normal"], atol=1e-6)


@pytest.fixture(scope="module")
def birdseye_board():
    """A 4 x 2.4 cm flat-sawn bird's eye board at 0.1 mm, grain along x, with nothing but its rings
    and eyes; the eyes' cores (``_eye`` > 0.5) labelled."""
    from scipy import ndimage
    sp = _plain(wood.PRESETS["birdseye"], figure="birdseye", runout_deg=0.0, grain_azimuth_deg=0.0)
    band = wood.generate_rows(sp, 0, 400, 240, 1e-4, 0, 240)
    labels, count = ndimage.label(band["_eye"] > 0.5)
    return band, labels, count


def test_birdseye_eyes_vary_in_size_and_are_long_along_the_grain(birdseye_board):
    from scipy import ndimage
    band, labels, count = birdseye_board
    assert count >= 10
    areas = ndimage.sum(np.ones(labels.shape), labels, range(1, count + 1))
    assert areas.std() / areas.mean() > 0.5                 # many small eyes, a few big ones
    boxes = ndimage.find_objects(labels)
    along = np.array([b[1].stop - b[1].start for b in boxes], float)
    across = np.array([b[0].stop - b[0].start for b in boxes], float)
    big = areas >= 6
    assert big.sum() >= 5 and np.median(along[big] / across[big]) > 1.2


def test_birdseye_fibers_swirl_round_the_eyes_and_dive_into_them(birdseye_board):
    """Within 1 mm of an eye the fiber axis turns in the face (azimuth) and dives (elevation); far
    from every eye it runs straight along the grain."""
    from scipy import ndimage
    band, labels, _ = birdseye_board
    fiber = band["fiber_direction"].astype(np.float64)
    azimuth = np.degrees(np.abs(np.arctan2(fiber[..., 1], fiber[..., 0])))
    azimuth = np.minimum(azimuth, 180 - azimuth)
    elevation = np.abs(elevation_deg(fiber))
    distance_mm = ndimage.distance_transform_edt(labels == 0) * 0.1
    near, far = (distance_mm > 0) & (distance_mm < 1.0), distance_mm > 6.0
    assert near.mean() > 0.02 and far.mean() > 0.05
    assert np.percentile(azimuth[near], 90) > 10 and np.percentile(azimuth[far], 99) < 3
    assert np.percentile(elevation[near], 90) > 4 and np.percentile(elevation[far], 99) < 1


def test_quarter_sawn_oak_flakes_are_ragged_and_of_every_size_and_their_border_has_no_highlight():
    """Wandering ray sheets met by a face 3 degrees off the radius: many flakes, of very different
    areas, ragged (they fill less of their bounding box than an ellipse's pi / 4), as long across
    the ring stripes as along them or longer; at a flake's border the fiber axis switches from along the
    grain to across it with nothing in between (a gradual turn passes the azimuths between, and one of
    them catches the light: a bright outline)."""
    from scipy import ndimage
    sp = dataclasses.replace(wood.PRESETS["oak_quartered"], grain_azimuth_deg=0.0)
    band = wood.generate_rows(sp, 1, 800, 800, 1.28e-4, 0, 800)       # 10 x 10 cm, grain along x
    ray = band["_ray"]
    labels, count = ndimage.label(ray > 0.5)
    areas = ndimage.sum(np.ones(ray.shape), labels, range(1, count + 1))
    boxes = ndimage.find_objects(labels)
    along = np.array([b[1].stop - b[1].start for b in boxes], float)
    across = np.array([b[0].stop - b[0].start for b in boxes], float)
    big = areas >= 20
    assert big.sum() >= 10
    assert areas[big].std() / areas[big].mean() > 0.5
    assert np.median(areas[big] / (along[big] * across[big])) < 0.65
    assert np.median(across[big] / along[big]) > 0.9
    fiber = band["fiber_direction"].astype(np.float64)
    azimuth = np.degrees(np.abs(np.arctan2(fiber[..., 1], fiber[..., 0])))
    azimuth = np.minimum(azimuth, 180 - azimuth)
    border = (ray > 0.3) & (ray < 0.7)
    assert border.sum() > 1000
    assert np.mean((azimuth[border] > 25) & (azimuth[border] < 65)) < 0.05
