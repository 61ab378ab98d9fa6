"""Synthetic wood from its anatomy: a log, a cut, and what the cut plane crosses.

The sample is a plane cut through a tree (docs/wood.md). Everything is
evaluated at the 3D point of the tree where a pixel lies, in millimetres, so
the maps have real size and any crop of a board is the same wood:

- **growth rings**: the tree's cylindrical frame (pith along ``Z``) with a
  distorted radius ``r_eff = r + D(s, r, Z)`` (Liu, Dong, Hasan & Marschner
  2016; Larsson et al. 2022 write the same as a "time of added growth"
  field); ring widths vary from ring to ring (a table per seed); within a
  ring an earlywood-to-latewood density profile;
- **the cut**: the board's normal at an angle to the radius (0 flat-sawn,
  45 rift, 90 quarter-sawn), its length tilted against the stem (runout),
  its distance from the pith;
- **fibers** run along the stem in the ring surface: ``f = Z + a_r r + a_t t``
  with ``a_r = -dD/dZ`` (the fiber follows the rings' distortion and figure)
  and ``a_t`` the spiral or interlocked grain. The fiber elevation in the maps
  is where this 3D field crosses the cut plane, not noise;
- **vessels**: tubes along the fibers on a jittered lattice of the cross
  section, in the earlywood only (ring-porous) or everywhere (diffuse-porous),
  cut open as elongated dark, recessed streaks;
- **rays**: thin wandering radial sheets (lens-shaped in the tangential section): fine
  dashes on a flat-sawn face, broad flakes (oak) on a quarter-sawn one, where
  the fibers inside them run radially;
- **figure**: curly (the fibers wave along the stem, radially), ribbon
  (interlocked grain: the spiral angle alternates with the radius), bird's
  eye (dimples of the rings toward the pith, of varied size and in clusters, the fibers
  flowing round them: :mod:`fitter.sim.wood_figure`);
- **relief**: pores are depressions, latewood stands a few micrometres proud
  of earlywood (raised grain); the height map's normal comes with it.

All randomness is hashed from integer lattice coordinates and the seed, so a
band of rows equals the same rows of the whole image (:func:`generate_rows`),
and an image of any size is generated band by band in bounded memory
(:func:`synthesize`, :func:`write_maps`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import geometry
from ..formats import InputError
from ..model import canonical_axis
from .noise3 import fbm3, hash_unit, value_noise3  # noqa: F401 (wood.hash_unit etc. stay importable)
from .wood_figure import birdseye, rays
from .wood_species import PRESETS, Species  # noqa: F401 (the presets live there)


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


# --------------------------------------------------------------------------- the log and the cut

@dataclasses.dataclass
class Board:
    """A species, a seed and an image grid: the tree-frame geometry shared by every band."""
    species: Species
    seed: int
    width: int
    height: int
    pitch_m: float

    def __post_init__(self):
        sp = self.species
        rng = np.random.default_rng([self.seed, 16])
        # Ring widths: log-normal, correlated from ring to ring (runs of good and poor years).
        count = int(2000.0 / sp.ring_width) + 8
        shocks = rng.standard_normal(count)
        ar = np.empty(count)
        ar[0] = shocks[0]
        for k in range(1, count):
            ar[k] = 0.6 * ar[k - 1] + 0.8 * shocks[k]
        widths = sp.ring_width * np.exp(sp.ring_width_cv * ar - 0.5 * sp.ring_width_cv ** 2)
        self.ring_edges = np.concatenate([[0.0], np.cumsum(widths)])
        self.ring_widths = widths
        # Where on the log this board lies: along the stem, around it, a little off its plan.
        self.z0 = rng.uniform(0, 5000.0)
        self.theta0 = rng.uniform(-0.02, 0.02)
        self.r0 = sp.pith_distance * rng.uniform(0.95, 1.05)
        self.hash_seed = int(rng.integers(0, 2 ** 62))
        phi = math.radians(sp.cut_deg)
        alpha = math.radians(sp.runout_deg)
        n0 = np.array([math.cos(phi), math.sin(phi), 0.0])
        self.e_v = np.array([-math.sin(phi), math.cos(phi), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        self.e_u = math.cos(alpha) * z + math.sin(alpha) * n0
        self.e_n = -math.sin(alpha) * z + math.cos(alpha) * n0
        self.centre = self.r0 * np.array([math.cos(self.theta0), math.sin(self.theta0), 0.0]) + self.z0 * z
        psi = math.radians(sp.grain_azimuth_deg + rng.uniform(-3, 3))
        self.cos_psi, self.sin_psi = math.cos(psi), math.sin(psi)

    def seed_of(self, name):
        return (self.hash_seed + {"distort": 1, "vessel": 2, "ray": 3, "colour": 4, "figure": 5,
                                  "width": 6, "eye": 7}[name] * 1000003) & (2 ** 62 - 1)


def generate_rows(species, seed, width, height, pitch_m, row_begin, row_end, board=None):
    """The maps of rows [row_begin, row_end) of a ``width x height`` sample: a dict of
    diffuse, fiber_color, fiber_direction (H, W, 3), highlight_width, height (metres) (H, W)
    and normal (H, W, 3: the normal map's RGB, :func:`fitter.geometry.encode_normal`). Equal
    to the same rows of a whole-image call."""
    board = board or Board(resolve(species)[1], seed, width, height, pitch_m)
    lo, hi = max(row_begin - 1, 0), min(row_end + 1, height)
    fields = _fields(board, lo, hi)
    heights = fields.pop("height")
    normal = geometry.encode_normal(geometry.height_normals(heights, pitch_m, lo, row_begin, row_end, height))
    keep = slice(row_begin - lo, row_end - lo)
    out = {name: value[keep] for name, value in fields.items()}
    out["height"] = heights[keep].astype(np.float32)
    out["normal"] = normal
    return out


def _fields(board, row_begin, row_end):
    sp, p_mm = board.species, board.pitch_m * 1e3
    w = board.width
    cols = np.arange(w, dtype=np.float64)
    rows = np.arange(row_begin, row_end, dtype=np.float64)
    x = ((cols + 0.5 - w / 2) * p_mm)[None, :] * np.ones((len(rows), 1))
    y = ((board.height / 2 - rows - 0.5) * p_mm)[:, None] * np.ones((1, w))
    # Board coordinates: u along the grain's azimuth in the image.
    u = x * board.cos_psi + y * board.sin_psi
    v = -x * board.sin_psi + y * board.cos_psi
    X = board.centre[0] + u * board.e_u[0] + v * board.e_v[0]
    Y = board.centre[1] + u * board.e_u[1] + v * board.e_v[1]
    Z = board.centre[2] + u * board.e_u[2] + v * board.e_v[2]
    r = np.hypot(X, Y)
    rx, ry = X / r, Y / r                     # radial unit; tangential is (-ry, rx, 0)
    s = board.r0 * np.arctan2(Y, X)          # tangential arc length at the board's radius

    # Distortion of the rings and the figure: D(s, r, Z) and its derivatives along s and Z.
    d, ds, _, dz = fbm3(board.seed_of("distort"), s / 40.0, r / 25.0, Z / 120.0, 3)
    amp = sp.ring_distortion
    D, D_s, D_z = amp * d, amp * ds / 40.0, amp * dz / 120.0
    a_t = np.full_like(r, math.tan(math.radians(sp.spiral_deg)))
    eye = np.zeros_like(r)
    s_f = s                                   # the tangential coordinate the fibers keep (bird's eye: swirled)
    disorder = 0.0
    fig = sp.figure
    if fig == "curly":
        # Fibers wave radially along the stem: the ring surfaces ripple with period figure_period.
        ph, _, _, _ = fbm3(board.seed_of("figure"), s / 60.0, r / 30.0, Z / 200.0, 2)
        mod, _, _, _ = fbm3(board.seed_of("figure") + 1, s / 25.0, r / 15.0, Z / 40.0, 2)
        k = 2 * math.pi / sp.figure_period
        amplitude = math.tan(math.radians(sp.figure_deg)) / k * np.clip(0.75 + 0.6 * mod, 0.2, 1.3)
        phase = k * Z + 2.5 * ph
        D = D + amplitude * np.sin(phase)
        D_z = D_z + amplitude * k * np.cos(phase)
    elif fig == "ribbon":
        # Interlocked grain: the spiral angle alternates with the radius (period figure_period).
        ph, _, _, _ = fbm3(board.seed_of("figure"), s / 80.0, r / 40.0, Z / 150.0, 2)
        band = np.tanh(2.5 * np.sin(2 * math.pi * (r + D) / sp.figure_period + 2.0 * ph))
        a_t = a_t + np.tan(math.radians(sp.figure_deg) * band)
    elif fig == "birdseye":
        # Conical dimples of the rings toward the pith; the fibers flow round them (wood_figure).
        e_D, e_s, e_z, s_f, psi_s, psi_z, eye = birdseye(board, s, Z)
        D, D_s, D_z = D + e_D, D_s + e_s, D_z + e_z
        a_t = a_t - psi_z / psi_s
        # The turned and diving fibers round an eye are less ordered: a wider highlight there.
        disorder = np.clip(np.abs(psi_z / psi_s) / 0.2 + np.hypot(e_s, e_z) / 0.2, 0.0, 1.0)
    r_eff = r + D

    # Ring index and the position in the ring.
    k = np.clip(np.searchsorted(board.ring_edges, r_eff, side="right") - 1, 0, len(board.ring_widths) - 1)
    ring_w = board.ring_widths[k]
    f = np.clip((r_eff - board.ring_edges[k]) / ring_w, 0.0, 1.0)
    # Gradient of r_eff along the board (mm per mm): for antialiased ring edges.
    gx = rx + D_s * (-ry)
    gy = ry + D_s * rx
    gz = D_z
    grad_board = np.sqrt((gx * board.e_u[0] + gy * board.e_u[1] + gz * board.e_u[2]) ** 2
                         + (gx * board.e_v[0] + gy * board.e_v[1] + gz * board.e_v[2]) ** 2)
    edge = np.maximum(p_mm * grad_board / ring_w, 1e-4)      # one pixel, in ring fractions
    if sp.earlywood_width > 0:
        start = np.minimum(sp.earlywood_width / ring_w, 0.7)
    else:
        start = np.full_like(ring_w, sp.latewood_start)
    soft = np.maximum(sp.latewood_softness, edge)
    latewood = _smoothstep(start, start + soft, f)
    # The ring boundary: latewood ends sharply where the next earlywood starts (antialiased).
    latewood = latewood * _smoothstep(0.0, edge, 1.0 - f) + (1.0 - _smoothstep(0.0, edge, f)) * 1.0
    latewood = np.clip(latewood, 0.0, 1.0)

    # Fibers: along the stem in the ring surface, with the spiral / interlocked angle.
    a_r = -D_z - a_t * D_s
    fx = a_r * rx - a_t * ry
    fy = a_r * ry + a_t * rx
    fz = np.ones_like(r)

    # Vessels: a jittered lattice of the cross-section (s, r_eff), finite segments along Z.
    pore, pore_depth = _vessels(board, s_f, r_eff, Z, p_mm)
    # Rays: wandering lens-shaped radial sheets on a lattice of (s, Z) (wood_figure.rays).
    ray, ray_slope = rays(board, s_f, r_eff, Z, p_mm)
    ray_edge = np.zeros_like(ray)
    if sp.ray_contrast > 0 and sp.ray_radial > 0:
        # Ray tissue runs radially, along the sheet's own wander. The axis switches where the ray
        # covers half the pixel: a gradual turn passes every azimuth in between, and one of them
        # catches the light (a bright outline round every flake). The cells at the ray's border
        # scatter a little more broadly (k_f down by up to 30%, beta wider), so its edge is soft.
        norm = np.sqrt(fx * fx + fy * fy + fz * fz)
        m = sp.ray_radial * (ray > 0.5)
        ray_edge = np.exp(-((ray - 0.5) / 0.2) ** 2) * (ray > 0)
        tx, ty = -ry, rx
        gx_, gy_ = rx + ray_slope * tx, ry + ray_slope * ty
        gn = np.sqrt(gx_ * gx_ + gy_ * gy_)
        fx, fy, fz = (1 - m) * fx / norm + m * gx_ / gn, (1 - m) * fy / norm + m * gy_ / gn, (1 - m) * fz / norm

    # Into the image frame: board axes, then the grain azimuth.
    fu = fx * board.e_u[0] + fy * board.e_u[1] + fz * board.e_u[2]
    fv = fx * board.e_v[0] + fy * board.e_v[1] + fz * board.e_v[2]
    fn = fx * board.e_n[0] + fy * board.e_n[1] + fz * board.e_n[2]
    fiber = np.stack([fu * board.cos_psi - fv * board.sin_psi, fu * board.sin_psi + fv * board.cos_psi, fn], -1)
    fiber /= np.linalg.norm(fiber, axis=-1, keepdims=True)
    fiber = canonical_axis(fiber)

    # Colour: ring profile, ring-to-ring and streak variation, then pores and rays.
    seed = board.seed_of("colour")
    per_ring = 1.0 + 0.14 * (2 * hash_unit(seed, k, 0) - 1)
    streak, _, _, _ = fbm3(seed + 1, s_f / 3.0, r_eff / 2.0, Z / 60.0, 3)
    tone = per_ring * (1.0 + 0.1 * streak) * (1.0 - 0.3 * eye)
    if sp.fiber_streak > 0:
        # Fine streaks along the fibers (bundles of fibers of a slightly different tone).
        fine, _, _, _ = fbm3(seed + 3, s_f / 0.5, r_eff / 0.4, Z / 8.0, 2)
        tone = tone * (1.0 + sp.fiber_streak * fine)
    if sp.end_grain_dark > 0:
        # Cut fiber ends (where the fibers dive into the face) take up the finish and look darker.
        tone = tone * (1.0 - sp.end_grain_dark * np.abs(fiber[..., 2]))
    early, late = np.asarray(sp.earlywood), np.asarray(sp.latewood)
    diffuse = (early + (late - early) * latewood[..., None]) * tone[..., None]
    pore_mix = (sp.pore_opacity * pore)[..., None]
    diffuse = diffuse * (1 - pore_mix) + np.asarray(sp.pore_color) * pore_mix
    ray_mix = (sp.ray_contrast * ray)[..., None]
    diffuse = diffuse * (1 - ray_mix) + np.asarray(sp.ray_color) * tone[..., None] * ray_mix

    tint, _, _, _ = fbm3(seed + 2, s_f / 2.0, r_eff / 1.5, Z / 30.0, 2)
    fiber_color = np.asarray(sp.fiber_color) * (1.0 + 0.3 * tint)[..., None] * (1.0 - 0.3 * latewood)[..., None]
    fiber_color = fiber_color * (1.0 - pore)[..., None] * (1.0 + (sp.ray_fiber_gain - 1.0) * ray)[..., None]
    fiber_color = fiber_color * (1.0 - 0.3 * ray_edge)[..., None]

    b_early, b_late = sp.highlight_width
    wn, _, _, _ = fbm3(board.seed_of("width"), s_f / 4.0, r_eff / 2.0, Z / 20.0, 2)
    beta = (b_early + (b_late - b_early) * latewood) * (1.0 + 0.25 * wn) * (1.0 + 1.2 * disorder)
    beta = beta + (0.3 - beta) * np.maximum(pore * 0.7, 0.5 * ray_edge)

    height_mm = sp.raised_grain_um * 1e-3 * latewood - pore_depth
    return {"diffuse": np.clip(diffuse, 0, 1).astype(np.float32),
            "fiber_color": np.maximum(fiber_color, 0).astype(np.float32),
            "fiber_direction": fiber.astype(np.float32),
            "highlight_width": np.clip(beta, 0.02, 0.5).astype(np.float32),
            "height": height_mm * 1e-3,
            "_latewood": latewood.astype(np.float32), "_pore": pore.astype(np.float32),
            "_ray": ray.astype(np.float32), "_eye": eye.astype(np.float32)}


def _ring_fraction(board, r):
    k = np.clip(np.searchsorted(board.ring_edges, r, side="right") - 1, 0, len(board.ring_widths) - 1)
    return np.clip((r - board.ring_edges[k]) / board.ring_widths[k], 0, 1), board.ring_widths[k]


def _vessels(board, s, r, Z, p_mm):
    """(coverage in [0, 1], depth in mm) of open vessels at tree points (s, r, Z)."""
    sp = board.species
    cs, cr = sp.vessel_cell_um[0] * 1e-3, sp.vessel_cell_um[1] * 1e-3
    seed = board.seed_of("vessel")
    i, j = np.floor(s / cs), np.floor(r / cr)
    # Each lattice column of vessels is split along Z into segments of random length and offset.
    length = sp.vessel_length * (0.6 + 0.8 * hash_unit(seed, i, j, 7))
    offset = hash_unit(seed, i, j, 8) * length
    seg = np.floor((Z - offset) / length)
    zeta = (Z - offset) / length - seg
    big = 0.5e-3 * max(sp.earlywood_vessel_um, sp.latewood_vessel_um)
    # Centre jittered inside the cell, far enough from its edges that the vessel stays in it.
    margin_s, margin_r = min(big / cs, 0.45), min(big / cr, 0.45)
    sc = (i + margin_s + (1 - 2 * margin_s) * hash_unit(seed, i, j, seg, 1)) * cs
    rc = (j + margin_r + (1 - 2 * margin_r) * hash_unit(seed, i, j, seg, 2)) * cr
    f, ring_w = _ring_fraction(board, rc)
    if sp.porosity == "ring":
        zone = np.minimum(sp.earlywood_width / ring_w, 0.7)
        t = _smoothstep(zone * 0.8, zone * 1.1, f)
    elif sp.porosity == "semi":
        t = _smoothstep(0.0, 0.8, f)
    else:
        t = _smoothstep(0.0, 1.0, f)
    p_early, p_late = sp.vessel_probability
    probability = p_early + (p_late - p_early) * t
    diameter = (sp.earlywood_vessel_um + (sp.latewood_vessel_um - sp.earlywood_vessel_um) * t) * 1e-3
    radius = 0.5 * diameter * (0.75 + 0.4 * hash_unit(seed, i, j, seg, 3))
    radius = np.minimum(radius, big)
    present = hash_unit(seed, i, j, seg, 4) < probability
    radius = np.where(present, radius * np.sqrt(np.clip(1 - (2 * zeta - 1) ** 4, 0, 1)), 0.0)
    dist = np.sqrt((s - sc) ** 2 + (r - rc) ** 2)
    # Antialiased coverage; a vessel narrower than a pixel covers its share of it.
    cover = np.clip((radius - dist) / p_mm + 0.5, 0.0, 1.0) * np.minimum(1.0, 2 * radius / p_mm)
    bowl = np.sqrt(np.clip(1 - (dist / np.maximum(radius, 1e-9)) ** 2, 0, 1))
    depth_scale = np.minimum(1.0, 2 * radius / (sp.earlywood_vessel_um * 1e-3))
    depth = sp.pore_depth_um * 1e-3 * depth_scale * np.maximum(bowl, cover * 0.5) * (radius > 0)
    return cover, depth * (cover > 0)


# --------------------------------------------------------------------------- entry points

def resolve(preset):
    """(name, Species) of a preset name or a Species."""
    if isinstance(preset, Species):
        return "custom", preset
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return preset, PRESETS[preset]


def bands(species, seed, width, height, pitch_m, band_rows=128):
    """Yield (row_begin, maps of :func:`generate_rows`) band after band: bounded memory at any size."""
    board = Board(resolve(species)[1], seed, width, height, pitch_m)
    for row in range(0, height, band_rows):
        yield row, generate_rows(species, seed, width, height, pitch_m, row, min(height, row + band_rows), board)


def synthesize(preset="oak", seed=0, width=None, height=None, pixel_pitch_m=None, ior=1.55, band_rows=128):
    """formats.WoodMaps of a preset (name or :class:`Species`): the four maps, and ``height``
    (metres) and ``normal`` in ``extra``. Sizes default to the preset's (10 x 10 cm at 50 um)."""
    from ..formats import MAP_NAMES, WoodMaps
    name, sp = resolve(preset)
    if width is None:
        width = height or sp.size_px
    height = int(height or width)
    width = int(width)
    pitch = float(pixel_pitch_m or sp.pitch_m)
    channels = {"diffuse": 3, "fiber_color": 3, "fiber_direction": 3, "highlight_width": 0, "height": 0,
                "normal": 3}
    out = {n: np.empty((height, width, c) if c else (height, width), np.float32) for n, c in channels.items()}
    for row, band in bands(sp, seed, width, height, pitch, band_rows):
        for n in channels:
            out[n][row:row + band[n].shape[0]] = band[n]
    return WoodMaps(**{n: out[n] for n in MAP_NAMES}, pixel_pitch_m=pitch, ior=ior,
                    extra={"height": out["height"], "normal": out["normal"]},
                    info={"synthetic": {"preset": name, "seed": seed, "generator": "wood"}})


def write_maps(preset, seed, width, height, pixel_pitch_m, folder, ior=1.55, band_rows=128, inputs=(), force=False):
    """Write a maps folder (docs/spec.md section 4, with ``height`` and ``normal``) of a preset band
    by band, never holding the whole sample (e.g. 8192 x 8192); returns its path."""
    from .. import formats
    name, sp = resolve(preset)
    formats.check_output_folder(folder, inputs, force)
    with formats.atomic_folder(folder, inputs, force) as staging:
        writer = formats.MapsWriter(staging, width, height, [("height", 1), ("normal", 3)], pixel_pitch_m, ior)
        try:
            for row, band in bands(sp, seed, width, height, pixel_pitch_m, band_rows):
                writer.write_rows(row, band)
        finally:
            writer.close()
        writer.finish({"synthetic": {"preset": name, "seed": seed, "generator": "wood"}})
    return folder
