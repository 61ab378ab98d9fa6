"""Rings of lights: grouping the lights by incidence, resampling a ring with gaps onto an even
azimuth grid, and the DFT machinery (:class:`RingTransform`) the fold symmetry runs on.
"""

from __future__ import annotations

import math

import numpy as np

from .. import formats


AZIMUTH_TOLERANCE = 1e-6          # radians: lights closer in azimuth than this share one


def ring_groups(capture, tolerance_deg=2.0):
    """Split the lights into rings by incidence angle at the sample centre.

    Returns a list of (light indices, azimuths at the centre in radians).
    """
    incidence, azimuth = [], []
    for light in capture.lights:
        vec = light.position_m if light.is_point else light.direction
        incidence.append(math.degrees(math.atan2(math.hypot(vec[0], vec[1]), vec[2])))
        azimuth.append(math.atan2(vec[1], vec[0]))
    incidence = np.asarray(incidence)
    order = np.argsort(incidence)
    groups, current = [], [order[0]]
    for a, b in zip(order[:-1], order[1:]):
        if incidence[b] - incidence[a] > tolerance_deg:
            groups.append(current)
            current = []
        current.append(b)
    groups.append(current)
    azimuth = np.asarray(azimuth)
    return [(np.asarray(g), azimuth[g]) for g in groups]


def resample_ring(azimuths):
    """A circular linear-interpolation operator from a ring's lights to an even grid.

    azimuths: (m,) radians, any order, gaps allowed. Returns (matrix (N, m),
    mask (N,) of grid points with a light near on both sides, grid start g0).
    For an evenly spaced ring the matrix is a permutation of the identity.
    """
    order = np.argsort(azimuths % (2 * np.pi))
    az = azimuths[order] % (2 * np.pi)
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
    # Lights at one azimuth (other radii at the same incidence) add no spacing.
    distinct = gaps[gaps > AZIMUTH_TOLERANCE]
    if distinct.size < 2:
        raise ValueError(f"resample_ring: the ring's {len(az)} lights have fewer than 2 distinct azimuths")
    spacing = float(np.median(distinct))
    count = max(int(round(2 * np.pi / spacing)), distinct.size)
    g0 = float(az[0])
    grid = g0 + 2 * np.pi * np.arange(count) / count
    matrix = np.zeros((count, len(az)))
    mask = np.zeros(count)
    rel = (az - g0) % (2 * np.pi)
    rel_ext = np.concatenate([rel, [2 * np.pi]])
    for k, theta in enumerate((grid - g0) % (2 * np.pi)):
        j = min(np.searchsorted(rel_ext, theta + 1e-9, side="right") - 1, len(az) - 1)
        j1 = (j + 1) % len(az)
        span = rel_ext[j + 1] - rel_ext[j]
        t = 0.0 if span <= 0 else (theta - rel_ext[j]) / span
        on_light = t < 1e-6 or t > 1 - 1e-6
        if on_light:
            t = float(round(t))           # exactly on a light: a pure gather (see _gather_or_resample)
        matrix[k, order[j]] += 1 - t
        matrix[k, order[j1]] += t
        mask[k] = 1.0 if span <= 1.6 * spacing or on_light else 0.0
    return matrix, mask, g0


class RingTransform:
    """DFT matrices of one ring's even grid, so that the per-pixel transforms of a
    band are float32 matrix products (much faster than many short FFTs).

    Spectra are (P, 2F) float32 with each frequency's real and imaginary parts
    side by side, so that ``.view(np.complex64)`` is the complex (P, F)
    spectrum: z @ forward = Z, and complex arithmetic on it is one pass.
    ``evaluate(x, positions)`` gives the period-N sequence with spectrum x at
    fractional grid positions (band-limited interpolation).
    """

    def __init__(self, n):
        self.n = n
        self.freq = np.arange(n // 2 + 1)
        angle = 2 * np.pi * np.outer(np.arange(n), self.freq) / n
        self.forward = _interleave(np.cos(angle), -np.sin(angle), axis=1).astype(np.float32)
        self.weight = np.full(len(self.freq), 2.0)
        self.weight[0] = 1.0
        if n % 2 == 0:
            self.weight[-1] = 1.0
        self.omega = (2 * np.pi * self.freq / n).astype(np.float32)
        self._inverse = {}

    def inverse(self, positions):
        key = (len(positions), float(positions[0]), float(positions[-1]))
        if key not in self._inverse:
            angle = 2 * np.pi * np.outer(self.freq, positions) / self.n
            w = (self.weight / self.n)[:, None]
            self._inverse[key] = _interleave(w * np.cos(angle), -w * np.sin(angle), axis=0).astype(np.float32)
        return self._inverse[key]

    def spectrum(self, z):
        """The complex spectrum (P, 2F) of real rows z (P, N), interleaved."""
        return z @ self.forward

    def evaluate(self, spectrum, positions):
        return spectrum @ self.inverse(positions)

    def evaluate_even(self, spectrum, positions):
        """:meth:`evaluate` of a spectrum whose odd frequencies are zero, given only its
        even ones (P, 2 F_even) as ``spectrum[:, even_columns]``: half the product."""
        key = ("even", len(positions), float(positions[0]), float(positions[-1]))
        if key not in self._inverse:
            self._inverse[key] = np.ascontiguousarray(self.inverse(positions)[self.even_columns])
        return spectrum @ self._inverse[key]

    @property
    def even_columns(self):
        even = np.flatnonzero(self.freq % 2 == 0)
        return np.stack([2 * even, 2 * even + 1], -1).reshape(-1)

    def slope_terms(self, spectrum, scale=1.0):
        """Per-pixel complex coefficients (P, F) for :meth:`derivatives` of ``scale`` times a spectrum."""
        factor = (scale * self.weight / self.n * self.omega).astype(np.float32)
        return spectrum.view(np.complex64) * factor

    def derivatives(self, terms, s):
        """d/ds and d^2/ds^2 of the sequence at per-pixel positions s (P,), given its
        :meth:`slope_terms` T. The sequence is Re sum x e^(i w s), so with T = x w
        (and the weights): d/ds = -Im sum T e^(i w s), d^2/ds^2 = -Re sum T w e^(i w s)."""
        angle = self.omega[None, :] * s.astype(np.float32)[:, None]
        turn = np.empty(angle.shape, np.complex64)
        np.cos(angle, out=turn.real)
        np.sin(angle, out=turn.imag)
        turn *= terms
        first = -turn.imag.sum(axis=-1)
        second = -(turn.real @ self.omega)
        return first.astype(np.float64), second.astype(np.float64)


def _interleave(re, im, axis):
    """Arrays re, im of one shape -> their columns (axis 1) or rows (axis 0) alternating."""
    out = np.stack([re, im], axis=axis + 1)
    shape = list(re.shape)
    shape[axis] *= 2
    return out.reshape(shape)


def _complex_square(x):
    """Interleaved complex values (P, 2F) -> the square of each, same layout."""
    c = x.view(np.complex64)
    return np.square(c).view(np.float32)


def _complex_product(x, y):
    """Interleaved complex x and y (..., 2F) -> their product, same layout."""
    return (x.view(np.complex64) * y.view(np.complex64)).view(np.float32)


def _gather_or_resample(grey, indices, matrix):
    """The ring's grey signal on its even grid: (P, N). A permutation is a gather."""
    if np.all((matrix == 0) | (matrix == 1)) and np.all(matrix.sum(axis=1) == 1) and matrix.shape[0] == matrix.shape[1]:
        order = indices[np.argmax(matrix, axis=1)]
        if np.array_equal(order, np.arange(grey.shape[1])):
            return grey                      # the usual case: one even ring in capture order
        return grey[:, order]
    return grey[:, indices] @ matrix.T.astype(grey.dtype)


def distinct_azimuths(azimuths):
    """How many of a ring's azimuths (radians) differ by more than AZIMUTH_TOLERANCE."""
    az = np.sort(np.asarray(azimuths) % (2 * np.pi))
    if az.size < 2:
        return az.size
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
    return max(1, int((gaps > AZIMUTH_TOLERANCE).sum()))


RING_TOLERANCES_DEG = (2.0, 5.0, 10.0, 20.0)


def prepare_rings(capture):
    """The rings of the fold symmetry: lights grouped by incidence within 2 degrees, or, where that
    gives no ring of 6 (a dome whose lights sit at scattered elevations, issue 17), within the
    first of RING_TOLERANCES_DEG that does: the band only seeds the axis search; every light
    enters the fits with its own direction."""
    rings = []
    for tolerance in RING_TOLERANCES_DEG:
        for indices, azimuths in ring_groups(capture, tolerance):
            if len(indices) < 6 or distinct_azimuths(azimuths) < 6:
                continue  # too few lights (or azimuths) in this ring to fold; they still count in the fits
            matrix, mask, g0 = resample_ring(azimuths)
            rings.append((indices, matrix, mask, g0, RingTransform(len(mask))))
        if rings:
            break
    if not rings:
        raise formats.FormatError(f"{capture.json_path}: no ring of at least 6 lights at one incidence angle "
                                  f"and 6 different azimuths to find the fiber axis")
    return rings
