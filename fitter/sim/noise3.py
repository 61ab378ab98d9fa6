"""Hashed lattice noise in 3D (splitmix64 of integer coordinates): the randomness of
:mod:`fitter.sim.wood`, the same for a band of rows as for the whole image."""
from __future__ import annotations

import numpy as np


# --------------------------------------------------------------------------- hashed noise

_PRIMES = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), np.uint64(0x165667B19E3779F9),
           np.uint64(0xD6E8FEB86659FD93))


def _mix(h):
    """splitmix64's finaliser on a uint64 array."""
    h = h ^ (h >> np.uint64(30))
    h = h * np.uint64(0xBF58476D1CE4E5B9)
    h = h ^ (h >> np.uint64(27))
    h = h * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


def hash_unit(seed, *coords):
    """A uniform number in [0, 1) per element, a hash of integer lattice ``coords`` and ``seed``."""
    shape = np.broadcast_shapes(*(np.shape(c) for c in coords))
    h = np.full(shape, np.uint64(seed & 0xFFFFFFFFFFFFFFFF), np.uint64)
    for k, c in enumerate(coords):
        lattice = np.broadcast_to(np.asarray(c).astype(np.int64), shape).view(np.uint64)
        h = _mix(h ^ (lattice * _PRIMES[k]))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2 ** 53)


def value_noise3(seed, x, y, z):
    """Smooth lattice noise in [-1, 1] at (x, y, z) (lattice units) and its gradient."""
    xi, yi, zi = np.floor(x), np.floor(y), np.floor(z)
    tx, ty, tz = x - xi, y - yi, z - zi
    sx, sy, sz = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty), tz * tz * (3 - 2 * tz)
    dx, dy, dz = 6 * tx * (1 - tx), 6 * ty * (1 - ty), 6 * tz * (1 - tz)
    xi, yi, zi = xi.astype(np.int64), yi.astype(np.int64), zi.astype(np.int64)
    c = {}
    for a in (0, 1):
        for b in (0, 1):
            for e in (0, 1):
                c[a, b, e] = 2.0 * hash_unit(seed, xi + a, yi + b, zi + e) - 1.0
    # Trilinear in the smoothstepped weights.
    x00 = c[0, 0, 0] + sx * (c[1, 0, 0] - c[0, 0, 0])
    x10 = c[0, 1, 0] + sx * (c[1, 1, 0] - c[0, 1, 0])
    x01 = c[0, 0, 1] + sx * (c[1, 0, 1] - c[0, 0, 1])
    x11 = c[0, 1, 1] + sx * (c[1, 1, 1] - c[0, 1, 1])
    y0 = x00 + sy * (x10 - x00)
    y1 = x01 + sy * (x11 - x01)
    value = y0 + sz * (y1 - y0)
    # Gradient.
    gx0 = (c[1, 0, 0] - c[0, 0, 0]) + sy * ((c[1, 1, 0] - c[0, 1, 0]) - (c[1, 0, 0] - c[0, 0, 0]))
    gx1 = (c[1, 0, 1] - c[0, 0, 1]) + sy * ((c[1, 1, 1] - c[0, 1, 1]) - (c[1, 0, 1] - c[0, 0, 1]))
    gx = dx * (gx0 + sz * (gx1 - gx0))
    gy = dy * ((x10 - x00) + sz * ((x11 - x01) - (x10 - x00)))
    gz = dz * (y1 - y0)
    return value, gx, gy, gz


def fbm3(seed, x, y, z, octaves=3):
    """Fractal sum of :func:`value_noise3` (amplitude halves, frequency doubles); value in about
    [-1, 1] and its gradient in the units of (x, y, z)."""
    value, gx, gy, gz = (np.zeros_like(x) for _ in range(4))
    amplitude, norm, freq = 1.0, 0.0, 1.0
    for octave in range(octaves):
        v, a, b, c = value_noise3(seed + 7919 * octave, x * freq, y * freq, z * freq)
        value += amplitude * v
        gx += amplitude * freq * a
        gy += amplitude * freq * b
        gz += amplitude * freq * c
        norm += amplitude
        amplitude *= 0.5
        freq *= 2.0
    return value / norm, gx / norm, gy / norm, gz / norm
