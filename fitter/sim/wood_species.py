"""The wood presets of :mod:`fitter.sim.wood`: anatomy, cut and colour per species (docs/wood.md)."""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Species:
    """A wood preset: anatomy, cut and colour. Lengths in mm unless named otherwise.

    docs/wood.md lists each preset's values and where they come from.
    """
    # Colour under the finish (linear RGB): earlywood, latewood, open pore, ray.
    earlywood: tuple
    latewood: tuple
    pore_color: tuple
    ray_color: tuple
    fiber_color: tuple                 # k_f (mean)
    # Growth rings.
    ring_width: float                  # mean ring width
    ring_width_cv: float = 0.3         # ring-to-ring variation (log-normal std)
    earlywood_width: float = 0.0       # ring-porous: absolute earlywood width (0: use latewood_start)
    latewood_start: float = 0.6        # fraction of the ring where latewood begins (diffuse-porous)
    latewood_softness: float = 0.25    # width of the earlywood-latewood transition, fraction of the ring
    ring_distortion: float = 1.0       # amplitude of the rings' distortion D
    # Vessels (pores).
    porosity: str = "diffuse"          # ring | semi | diffuse
    earlywood_vessel_um: float = 100.0  # diameter
    latewood_vessel_um: float = 60.0
    vessel_cell_um: tuple = (300.0, 300.0)  # lattice (tangential, radial) of vessel candidates
    vessel_probability: tuple = (0.6, 0.3)  # (earlywood, latewood)
    vessel_length: float = 8.0         # mean visible length of a vessel segment
    pore_depth_um: float = 25.0        # depth of an open pore under the finish (its widest part)
    pore_opacity: float = 0.8          # how much an open pore shows pore_color
    # Rays.
    ray_width_um: float = 60.0         # tangential width
    ray_height: float = 0.8            # along the stem
    ray_spacing: float = 0.5           # tangential spacing
    ray_contrast: float = 0.3          # how much a ray shows ray_color
    ray_fiber_gain: float = 1.0        # k_f of ray tissue relative to the fibers'
    ray_radial: float = 0.0            # how far the fibers turn radial inside a ray (1: all the way)
    # The cut.
    cut_deg: float = 0.0               # board normal vs the radius: 0 flat-sawn, 45 rift, 90 quarter-sawn
    runout_deg: float = 2.0            # board length vs the stem
    pith_distance: float = 150.0       # from the pith to the board's centre
    grain_azimuth_deg: float = 0.0     # the grain's direction in the image
    # Figure.
    figure: str = "none"               # none | curly | ribbon | birdseye
    figure_deg: float = 0.0            # fiber angle amplitude of the figure
    figure_period: float = 10.0        # curly: along the stem; ribbon: radial; bird's eye: lattice spacing
    spiral_deg: float = 0.0            # constant spiral grain
    eye_radius: float = 0.5            # bird's eye: median radius of an eye across the grain
    fiber_streak: float = 0.0          # fine streaks along the fibers in the colour (amplitude)
    end_grain_dark: float = 0.0        # darkening where the fibers dive into the face (times sin elevation)
    # Fiber highlight and relief.
    highlight_width: tuple = (0.16, 0.08)   # beta (earlywood, latewood), radians
    raised_grain_um: float = 3.0       # latewood above earlywood
    # Physical defaults of a sample: 10 x 10 cm at 50 um.
    size_px: int = 2048
    pitch_m: float = 5e-5


def _srgb(*rgb):
    """Linear RGB of 8-bit sRGB codes (the colours in docs/wood.md are given as sRGB)."""
    c = np.asarray(rgb, float) / 255.0
    return tuple(float(v) for v in np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4))


_OAK = dict(
    earlywood=_srgb(200, 152, 100), latewood=_srgb(172, 122, 76), pore_color=_srgb(92, 60, 34),
    ray_color=_srgb(222, 178, 124), fiber_color=(0.20, 0.14, 0.08),
    ring_width=3.0, ring_width_cv=0.3, earlywood_width=0.9, latewood_softness=0.2, ring_distortion=1.2,
    porosity="ring", earlywood_vessel_um=280.0, latewood_vessel_um=60.0, vessel_cell_um=(380.0, 330.0),
    vessel_probability=(0.85, 0.12), vessel_length=9.0, pore_depth_um=40.0, pore_opacity=0.85,
    ray_width_um=300.0, ray_height=14.0, ray_spacing=3.0, ray_contrast=0.5, ray_fiber_gain=1.6, ray_radial=1.0,
    highlight_width=(0.20, 0.09), raised_grain_um=4.0)

PRESETS = {
    # Red oak, flat-sawn: cathedrals, open earlywood pores, ray dashes.
    "oak": Species(**_OAK, cut_deg=4.0, runout_deg=3.5, pith_distance=140.0, grain_azimuth_deg=8.0),
    # The same oak quarter-sawn: straight ring stripes, ray flake.
    "oak_quartered": Species(**_OAK, cut_deg=87.0, runout_deg=1.0, pith_distance=180.0, grain_azimuth_deg=2.0),
    # White ash, flat-sawn: ring-porous, pale, no broad rays.
    "ash": Species(
        earlywood=_srgb(220, 194, 150), latewood=_srgb(196, 164, 118), pore_color=_srgb(120, 96, 62),
        ray_color=_srgb(224, 200, 158), fiber_color=(0.22, 0.19, 0.13),
        ring_width=3.5, earlywood_width=0.8, latewood_softness=0.25, ring_distortion=1.5,
        porosity="ring", earlywood_vessel_um=220.0, latewood_vessel_um=50.0, vessel_cell_um=(320.0, 280.0),
        vessel_probability=(0.8, 0.08), vessel_length=8.0, pore_depth_um=35.0, pore_opacity=0.7,
        ray_width_um=40.0, ray_height=0.6, ray_spacing=0.4, ray_contrast=0.1,
        cut_deg=0.0, runout_deg=3.0, pith_distance=130.0, grain_azimuth_deg=-5.0,
        highlight_width=(0.18, 0.09), raised_grain_um=4.0),
    # Black walnut, flat-sawn: dark, semi-ring-porous.
    "walnut": Species(
        earlywood=_srgb(112, 76, 52), latewood=_srgb(84, 56, 38), pore_color=_srgb(40, 26, 18),
        ray_color=_srgb(118, 82, 56), fiber_color=(0.14, 0.09, 0.05),
        ring_width=4.0, ring_width_cv=0.35, latewood_start=0.45, latewood_softness=0.5, ring_distortion=2.0,
        porosity="semi", earlywood_vessel_um=170.0, latewood_vessel_um=90.0, vessel_cell_um=(400.0, 400.0),
        vessel_probability=(0.7, 0.4), vessel_length=5.0, pore_depth_um=25.0, pore_opacity=0.9,
        ray_width_um=40.0, ray_height=0.5, ray_spacing=0.4, ray_contrast=0.05,
        cut_deg=10.0, runout_deg=2.5, pith_distance=120.0, grain_azimuth_deg=-12.0,
        highlight_width=(0.15, 0.08), raised_grain_um=2.0),
    # Hard maple, flat-sawn, curly: diffuse-porous (pores below the eye), tiger stripes in the highlight.
    "maple": Species(
        earlywood=_srgb(232, 204, 164), latewood=_srgb(224, 192, 148), pore_color=_srgb(170, 136, 96),
        ray_color=_srgb(214, 170, 118), fiber_color=(0.26, 0.21, 0.14),
        ring_width=3.0, latewood_start=0.8, latewood_softness=0.2, ring_distortion=1.0,
        porosity="diffuse", earlywood_vessel_um=70.0, latewood_vessel_um=50.0, vessel_cell_um=(200.0, 200.0),
        vessel_probability=(0.45, 0.3), vessel_length=3.0, pore_depth_um=8.0, pore_opacity=0.3,
        ray_width_um=90.0, ray_height=0.7, ray_spacing=0.35, ray_contrast=0.25, ray_fiber_gain=1.2,
        cut_deg=0.0, runout_deg=1.0, pith_distance=150.0, grain_azimuth_deg=3.0,
        figure="curly", figure_deg=16.0, figure_period=9.0,
        highlight_width=(0.12, 0.07), raised_grain_um=1.0),
    # Bird's eye maple, flat-sawn.
    "birdseye": Species(
        earlywood=_srgb(234, 208, 170), latewood=_srgb(222, 190, 146), pore_color=_srgb(170, 136, 96),
        ray_color=_srgb(214, 170, 118), fiber_color=(0.26, 0.21, 0.14),
        ring_width=1.6, latewood_start=0.85, latewood_softness=0.12, ring_distortion=0.8,
        porosity="diffuse", earlywood_vessel_um=70.0, latewood_vessel_um=50.0, vessel_cell_um=(200.0, 200.0),
        vessel_probability=(0.45, 0.3), vessel_length=3.0, pore_depth_um=8.0, pore_opacity=0.3,
        ray_width_um=90.0, ray_height=0.7, ray_spacing=0.35, ray_contrast=0.25, ray_fiber_gain=1.2,
        cut_deg=0.0, runout_deg=1.0, pith_distance=160.0, grain_azimuth_deg=0.0,
        figure="birdseye", figure_deg=0.35, figure_period=4.0, eye_radius=0.6, fiber_streak=0.06, end_grain_dark=0.6,
        highlight_width=(0.12, 0.07), raised_grain_um=1.0),
    # Honduras mahogany, quarter-sawn ribbon: interlocked grain, diffuse-porous.
    "mahogany": Species(
        earlywood=_srgb(132, 60, 38), latewood=_srgb(112, 48, 30), pore_color=_srgb(44, 20, 12),
        ray_color=_srgb(140, 68, 44), fiber_color=(0.24, 0.10, 0.05),
        ring_width=6.0, ring_width_cv=0.4, latewood_start=0.9, latewood_softness=0.08, ring_distortion=2.0,
        porosity="diffuse", earlywood_vessel_um=190.0, latewood_vessel_um=170.0, vessel_cell_um=(650.0, 600.0),
        vessel_probability=(0.5, 0.45), vessel_length=6.0, pore_depth_um=25.0, pore_opacity=0.8,
        ray_width_um=80.0, ray_height=0.6, ray_spacing=0.45, ray_contrast=0.08, ray_fiber_gain=1.1,
        cut_deg=88.0, runout_deg=1.5, pith_distance=250.0, grain_azimuth_deg=-4.0,
        figure="ribbon", figure_deg=16.0, figure_period=14.0,
        highlight_width=(0.14, 0.09), raised_grain_um=1.0),
    # Steep slope of grain (the hard case of the thesis: truncated lobes): oak cut at 18 degrees to the stem.
    "tilted": Species(**_OAK, cut_deg=20.0, runout_deg=18.0, pith_distance=140.0, grain_azimuth_deg=20.0),
}
