"""``python -m fitter tile`` (fitter/tile.py): seamless maps by a wrap-around minimum-error cut.

Continuity across the wrap, the fiber axis blended as an axis (u and -u are one), colours and
widths keeping their statistics, and the -o rules of docs/spec.md section 6.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter import formats, tile

ROOT = Path(__file__).resolve().parents[1]


def _field(rng, height, width, length=4.0):
    """Smooth stationary noise, zero mean and unit std, NOT periodic on (height, width)."""
    big_h, big_w = 2 * height, 2 * width                    # a window of a larger periodic field
    noise = rng.standard_normal((big_h, big_w))
    fy, fx = np.fft.fftfreq(big_h)[:, None], np.fft.fftfreq(big_w)[None, :]
    smooth = np.real(np.fft.ifft2(np.fft.fft2(noise) * np.exp(-2 * (np.pi * length) ** 2 * (fx ** 2 + fy ** 2))))
    window = smooth[height // 3: height // 3 + height, width // 5: width // 5 + width]
    return (window - window.mean()) / window.std()


def _maps(height=96, width=128, seed=0, flip_signs=True):
    """Maps of stationary noise; in-plane fiber axes (u_z = 0: u and -u are both valid), with the sign
    of each pixel's axis drawn at random when ``flip_signs``."""
    rng = np.random.default_rng(seed)
    diffuse = np.stack([0.2 + 0.05 * _field(rng, height, width) for _ in range(3)], -1)
    fiber = np.stack([np.maximum(0.3 + 0.08 * _field(rng, height, width), 0.0) for _ in range(3)], -1)
    angle = 0.4 * _field(rng, height, width, length=8.0)
    axis = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], -1)
    if flip_signs:
        axis = axis * rng.choice([-1.0, 1.0], size=(height, width, 1))
    width_map = np.exp(np.log(0.12) + 0.25 * _field(rng, height, width))
    return formats.WoodMaps(diffuse=diffuse.astype(np.float32), fiber_color=fiber.astype(np.float32),
                            fiber_direction=axis.astype(np.float32), highlight_width=width_map.astype(np.float32),
                            pixel_pitch_m=1e-4, ior=1.5)


def _axis_step(a, b):
    """sin of the angle between neighbouring axes (0 for u and -u)."""
    return np.sqrt(np.clip(1.0 - np.sum(a * b, -1) ** 2, 0.0, 1.0))


@pytest.fixture(scope="module")
def tiled():
    maps = _maps()
    return maps, tile.tile_maps(maps, overlap=24)


# --------------------------------------------------------------------------- continuity

def test_the_wrap_is_no_seam(tiled):
    maps, result = tiled
    out = result.maps
    assert (out.width, out.height) == (maps.width - 24, maps.height - 24)
    for name in formats.MAP_NAMES:
        # The input's own edges: a seam many times any step inside it.
        assert result.before[name]["mean"] > 3.0, (name, result.before[name])
        # The output's wrap: a step like those inside (stationary noise: no structure to excuse more).
        assert result.after[name]["mean"] < 1.6, (name, result.after[name])
        assert result.after[name]["max"] <= 1.0, (name, result.after[name])


def test_the_cut_leaves_no_seam_inside(tiled):
    """The cut's own seam (inside the band): no column or row step of the output is far above the input's."""
    maps, result = tiled
    for name in ("diffuse", "highlight_width"):
        a, b = getattr(maps, name), getattr(result.maps, name)
        for axis in (0, 1):
            step_in = np.abs(np.diff(a, axis=axis)).mean(axis=tuple(i for i in range(a.ndim) if i != 1 - axis))
            step_out = np.abs(np.diff(b, axis=axis)).mean(axis=tuple(i for i in range(b.ndim) if i != 1 - axis))
            assert step_out.max() < 1.5 * step_in.max(), (name, axis, step_out.max(), step_in.max())


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_a_brightness_trend_leaves_no_seam_inside(seed):
    """A scan lighter at its top than at its bottom (a trend no cut can hide): the trend is taken
    off first (the smooth component), so the rows' mean brightness steps no more than the input's."""
    maps = _maps(seed=seed)
    maps.diffuse = maps.diffuse * np.linspace(1.3, 0.7, maps.height, dtype=np.float32)[:, None, None]
    out = tile.tile_maps(maps, overlap=24).maps
    step_in = np.abs(np.diff(maps.diffuse.mean(axis=(1, 2)))).max()
    step_out = np.abs(np.diff(out.diffuse.mean(axis=(1, 2)))).max()
    assert step_out < step_in, (step_out, step_in)
    assert abs(out.diffuse.mean() / maps.diffuse.mean() - 1) < 0.05


def test_tiled_maps_repeat_continuously(tiled):
    """Two copies side by side (np.tile): the step across the join is like one inside."""
    _, result = tiled
    for name in ("diffuse", "fiber_color"):
        twice = np.concatenate([getattr(result.maps, name)] * 2, axis=1)
        w = result.maps.width
        steps = np.abs(np.diff(twice, axis=1)).mean(axis=(0, 2))
        assert steps[w - 1] < 1.6 * np.median(steps), (name, steps[w - 1], np.median(steps))


# --------------------------------------------------------------------------- the fiber axis

def test_blend_axes_treats_u_and_minus_u_as_one_axis():
    u = np.array([[0.6, 0.8, 0.0]])
    half = tile.blend_axes(u, -u, np.array([0.5]))
    assert abs(abs(float(np.sum(half * u))) - 1.0) < 1e-6
    x = np.array([[1.0, 0.0, 0.0]])
    sixty = -np.array([[np.cos(np.pi / 3), np.sin(np.pi / 3), 0.0]])      # 60 degrees, stored the other way
    mid = tile.blend_axes(x, sixty, np.array([0.5]))[0]
    assert np.allclose(np.abs(mid), [np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0], atol=1e-6)
    tilted = tile.blend_axes(np.array([[0.0, 0.6, -0.8]]), np.array([[0.0, 0.6, -0.8]]), np.array([0.3]))[0]
    assert tilted[2] > 0 and np.allclose(tilted, [0.0, -0.6, 0.8], atol=1e-6)   # stored with u_z >= 0


def _angle(a, b):
    """Angle between axes, radians in [0, pi/2]."""
    return np.arccos(np.clip(np.abs(np.sum(a * b, -1)), 0.0, 1.0))


def test_fiber_axis_blends_as_an_axis(tiled):
    """Axes with random signs. Below the row band, the output's first columns blend the input's last
    columns (R) into its first (L), row for row: every output axis is unit and lies between its two
    source axes (component-wise, u and -u would cancel into an arbitrary direction)."""
    maps, result = tiled
    lap_x, lap_y = result.overlap
    out = result.maps.fiber_direction
    assert np.abs(np.linalg.norm(out, axis=-1) - 1).max() < 1e-4
    rows = slice(lap_y, maps.height - lap_y)
    got = out[lap_y:, :lap_x]
    right = maps.fiber_direction[rows, maps.width - lap_x:]
    left = maps.fiber_direction[rows, :lap_x]
    between = _angle(got, right) + _angle(got, left) - _angle(right, left)
    assert between.max() < 1e-3, between.max()
    blended = (_angle(got, right) > 1e-4) & (_angle(got, left) > 1e-4)
    assert blended.sum() > lap_x, "the feather blended no axes: nothing tested"


# --------------------------------------------------------------------------- statistics

def test_colours_and_widths_keep_their_statistics(tiled):
    """Every output pixel is an input pixel but a narrow feather: the band's spread is the input's
    (a cross-fade of the whole overlap would average two unrelated textures and flatten it)."""
    maps, result = tiled
    lap_x, lap_y = result.overlap
    for name in ("diffuse", "fiber_color", "highlight_width"):
        a, b = getattr(maps, name), getattr(result.maps, name)
        if name == "highlight_width":
            a, b = np.log(a), np.log(b)
        band = b[lap_y:, :lap_x]                   # the column band, below the row band
        rows = slice(lap_y, maps.height - lap_y)
        sources = np.concatenate([a[rows, :lap_x], a[rows, maps.width - lap_x:]], axis=1)   # what it is made of
        assert band.std() > 0.95 * sources.std(), (name, band.std() / sources.std())
        for q in (5, 50, 95):
            assert abs(np.percentile(b, q) - np.percentile(a, q)) < 0.25 * a.std(), (name, q)   # the crop alone moves them a little


def test_extra_maps_take_the_cut_without_blending():
    maps = _maps(64, 64, seed=3)
    maps.extra["fit_case"] = np.random.default_rng(1).integers(0, 3, (64, 64)).astype(np.float32)
    out = tile.tile_maps(maps, overlap=12).maps
    assert set(np.unique(out.extra["fit_case"])) <= {0.0, 1.0, 2.0}
    assert out.extra["fit_case"].shape == (52, 52)


# --------------------------------------------------------------------------- the command

def _run(*args):
    proc = subprocess.run([sys.executable, "-m", "fitter", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tile") / "maps"
    formats.write_maps(_maps(48, 40, seed=5), folder)
    return folder


def test_tile_command_writes_a_seamless_maps_folder(maps_dir, tmp_path):
    out = tmp_path / "tiled"
    code, lines = _run("tile", maps_dir, "-o", out, "--overlap", "8")
    assert code == 0, lines
    tiled = formats.load_maps(out)
    assert (tiled.width, tiled.height) == (32, 40)
    assert tiled.pixel_pitch_m == pytest.approx(1e-4) and tiled.ior == pytest.approx(1.5)
    doc = json.loads((out / "maps.json").read_text())
    assert doc["tiled"]["overlap_px"] == [8, 8]
    assert all(doc["tiled"]["seam_gradient_ratio_after"][n]["max"] <= 1.0 for n in formats.MAP_NAMES)
    assert (out / "preview" / "diffuse.png").is_file() and formats.is_woodscan_folder(out)
    # The -o rules: a folder of Woodscan's own is replaced on a second run.
    assert _run("tile", maps_dir, "-o", out, "--overlap", "8", "-q") == (0, [])


def test_tile_follows_the_output_rules(maps_dir, tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    code, lines = _run("tile", maps_dir, "-o", foreign)
    assert code == 1 and len(lines) == 1 and "did not write" in lines[0], lines
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    code, lines = _run("tile", maps_dir, "-o", maps_dir, "--force")      # the input itself: never
    assert code == 1 and len(lines) == 1 and "input" in lines[0], lines
    assert formats.load_maps(maps_dir).width == 40
    code, lines = _run("tile", maps_dir, "-o", foreign, "--force")
    assert code == 0 and not (foreign / "notes.txt").exists()


def test_tile_bad_input_is_one_line(maps_dir, tmp_path):
    code, lines = _run("tile", tmp_path / "nothing", "-o", tmp_path / "out")
    assert code == 1 and len(lines) == 1 and "nothing: maps folder not found" in lines[0], lines
    code, lines = _run("tile", maps_dir, "-o", tmp_path / "out", "--overlap", "30")
    assert code == 1 and len(lines) == 1 and str(maps_dir) in lines[0] and "too small" in lines[0], lines
    assert not (tmp_path / "out").exists()
