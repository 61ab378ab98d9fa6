"""Bird's eye figure and ray tissue of :mod:`fitter.sim.wood` (docs/wood.md).

Both are evaluated at tree points (``s`` tangential arc, ``r`` radius, ``Z``
along the stem, millimetres) from hashed lattices, so a band of rows is the
same as those rows of the whole image.
"""
from __future__ import annotations

import numpy as np

from .noise3 import fbm3, hash_unit


def _normalish(seed, i, j, k):
    """About N(0, 1) per lattice point: a sum of three hashed uniforms, rescaled."""
    return 2.0 * (hash_unit(seed, i, j, k) + hash_unit(seed, i, j, k + 1) + hash_unit(seed, i, j, k + 2) - 1.5)


def eye_candidates(board, i, j):
    """Per eye lattice cell (i, j) (arrays): presence, centre (s, Z) in mm, radius across and along the
    grain (mm), dimple depth (mm), swirl strength. Shared by :func:`birdseye` and the tests."""
    sp = board.species
    seed = board.seed_of("eye")
    cs, cz = sp.figure_period, 1.25 * sp.figure_period
    sc = (i + hash_unit(seed, i, j, 1)) * cs
    zc = (j + hash_unit(seed, i, j, 2)) * cz
    # Eyes come in clusters: a smooth density over the board (about 5 cells across), and a few alone.
    density, _, _, _ = fbm3(seed + 11, sc / (5.0 * cs), np.zeros_like(sc), zc / (5.0 * cz), 2)
    p = np.clip(0.08 + 1.6 * (density + 0.15), 0.04, 0.95)
    present = hash_unit(seed, i, j, 0) < p
    # Sizes: log-normal (many small, a few large), elongated along the grain.
    radius = np.clip(sp.eye_radius * np.exp(0.55 * _normalish(seed, i, j, 3)), 0.12, 0.32 * cs)
    along = radius * (1.2 + 0.5 * hash_unit(seed, i, j, 6))
    depth = sp.figure_deg * (radius / sp.eye_radius) ** 0.7 * (0.6 + 0.8 * hash_unit(seed, i, j, 7))
    swirl = 0.75 + 0.2 * hash_unit(seed, i, j, 8)
    return present, sc, zc, radius, along, depth, swirl


def birdseye(board, s, Z):
    """Bird's eye at tree points (s, Z) (the ring surface; flat-sawn faces lie nearly in it).

    Each eye is a conical dimple of the rings toward the pith (``D``, ``D_s``, ``D_z``: its depth
    and slopes, mm per mm), and the fibers flow around it: the stream function ``psi`` (mm, ``s``
    far from any eye) whose level lines are the fibers, so the fiber's tangential slope is
    ``-psi_z / psi_s``; vessels, rays and streaks are laid out in ``psi`` and follow the swirl.
    Returns (D, D_s, D_z, psi, psi_s, psi_z, core) with core in [0, 1] the eyes' centres."""
    sp = board.species
    cs, cz = sp.figure_period, 1.25 * sp.figure_period
    ci, cj = np.floor(s / cs), np.floor(Z / cz)
    D, D_s, D_z = (np.zeros_like(s) for _ in range(3))
    psi_s, psi_z, core = np.ones_like(s), np.zeros_like(s), np.zeros_like(s)
    psi = s.copy()
    for di in (-2, -1, 0, 1, 2):
        for dj in (-1, 0, 1):
            present, sc, zc, a, b, depth, swirl = eye_candidates(board, ci + di, cj + dj)
            ds, dz = s - sc, Z - zc
            # The dimple: a sharp core and a wide shallow skirt (the rings sag around the eye).
            q = (ds / a) ** 2 + (dz / b) ** 2
            g1, g2 = np.exp(-q), np.exp(-q / 6.0)
            depth = np.where(present, depth, 0.0)
            bump = depth * (0.65 * g1 + 0.35 * g2)
            dq_s, dq_z = 2 * ds / a ** 2, 2 * dz / b ** 2
            slope = -depth * (0.65 * g1 + 0.35 / 6.0 * g2)
            D += bump
            D_s += slope * dq_s
            D_z += slope * dq_z
            # The swirl: psi = s - A (s - sc) G, G a Gaussian twice the eye's size, offset a little
            # downstream so the flow is not symmetric.
            a2, b2 = 2.0 * a, 1.5 * b
            dz2 = dz - 0.4 * b * (hash_unit(board.seed_of("eye"), ci + di, cj + dj, 9) - 0.5)
            G = np.where(present, swirl * np.exp(-(ds / a2) ** 2 - (dz2 / b2) ** 2), 0.0)
            psi -= ds * G
            psi_s -= G * (1 - 2 * ds * ds / a2 ** 2)
            psi_z += ds * G * 2 * dz2 / b2 ** 2
            core = np.maximum(core, np.where(present, np.exp(-q * 4.0), 0.0))
    psi_s = np.maximum(psi_s, 0.15)
    return D, D_s, D_z, psi, psi_s, psi_z, core


def rays(board, s, r, Z, p_mm):
    """(coverage in [0, 1], the ray cells' tangential slope ds/dr) of ray tissue at tree points.

    Rays are lens-shaped sheets in the radial-longitudinal plane on a lattice of (s, Z). A sheet is
    not flat: its tangential position wanders with the radius and along the stem by about a ray's
    width, its height changes along its radial run, and it ends after some centimetres. A flat-sawn
    face crosses the sheets: dashes; a quarter-sawn face (nearly in their plane) meets a sheet where
    its wander brings it to the face: ragged flakes of every length, longest where the sheet's
    slope matches the face's, across the ring stripes."""
    sp = board.species
    if sp.ray_contrast <= 0:
        return np.zeros_like(s), np.zeros_like(s)
    seed = board.seed_of("ray")
    cs, cz = sp.ray_spacing, sp.ray_height * 1.4
    w_mm = sp.ray_width_um * 1e-3
    # The wander of the sheets (shared by all) along the radius and the stem: the local grain's
    # angle changes by a few degrees, so a sheet moves by a few of its widths over its height.
    wob, _, w_r, _ = fbm3(seed + 9, s / 5.0, r / 15.0, Z / 10.0, 3)
    amp = 2.0 * w_mm
    s_w = s + amp * wob
    slope_r = amp * w_r / 15.0
    i = np.floor(s_w / cs)
    out, out_slope = np.zeros_like(s), np.zeros_like(s)
    rag, _, _, _ = fbm3(seed + 10, s / 2.0, r / 2.5, Z / 3.0, 3)          # ragged edges
    run, _, _, _ = fbm3(seed + 12, s / 3.0, r / 12.0, Z / 10.0, 2)        # the height along the run
    for dj in (0, 1):
        # Two staggered lattices along Z, so rays overlap in height as they do.
        zz = Z / cz + 0.5 * dj
        j = np.floor(zz)
        rseg = np.floor(r / (8.0 * sp.ray_height + 10.0))
        sc = (i + 0.3 + 0.4 * hash_unit(seed, i, j, dj, 1)) * cs
        zc = j + 0.5 + 0.1 * (2 * hash_unit(seed, i, j, dj, 2) - 1)
        half_h = 0.5 * sp.ray_height * (0.5 + 0.8 * hash_unit(seed, i, j, dj, 3)) / cz * (1 + 0.35 * run)
        half_w = 0.5 * w_mm * (0.5 + 0.8 * hash_unit(seed, i, j, dj, 4)) * (1 + 0.6 * rag)
        present = hash_unit(seed, i, j, dj, rseg) < 0.75
        lens = np.clip(1 - ((zz - zc) / half_h) ** 2 + 0.25 * rag, 0, 1)
        w_here = half_w * np.sqrt(lens)
        cover = np.clip((w_here - np.abs(s_w - sc)) / p_mm + 0.5, 0, 1) * np.minimum(1.0, 2 * w_here / p_mm)
        cover = np.where(present & (lens > 0), cover, 0.0)
        out_slope = np.where(cover > out, slope_r, out_slope)
        out = np.maximum(out, cover)
    return out, out_slope
