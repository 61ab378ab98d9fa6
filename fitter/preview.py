"""Preview PNGs of a maps folder: colours tone-mapped to sRGB, fiber direction as a
colour wheel, highlight width in false colour."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import formats


_SRGB_STEPS = 4096


def _srgb_table():
    x = np.linspace(0.0, 1.0, _SRGB_STEPS)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.uint8)


_SRGB_TABLE = _srgb_table()


def linear_to_srgb8(rgb, exposure=1.0):
    """Linear RGB -> 8-bit sRGB with a soft shoulder (values above 0.8 roll off).

    The sRGB curve is looked up in a 4096-step table (finer than 8-bit output needs).
    """
    x = np.maximum(np.asarray(rgb, dtype=np.float32) * np.float32(exposure), 0.0)
    x = x / (1.0 + 0.15 * np.maximum(x - 0.8, 0.0))   # gentle shoulder above 0.8
    index = (np.clip(x, 0.0, 1.0) * (_SRGB_STEPS - 1) + 0.5).astype(np.int32)
    return _SRGB_TABLE[index]


def auto_exposure(rgb, key=0.8, percentile=99.5):
    """The exposure that maps the ``percentile`` of an image's values to ``key``."""
    return key / max(float(np.percentile(rgb, percentile)), 1e-12)


def hsv_to_rgb(h, s, v):
    """h, s, v in [0, 1], arrays of one shape -> (..., 3)."""
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [np.stack(c, -1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))]
    return np.choose(i[..., None], choices)


_WHEEL_STEPS = 1024
_WHEEL = None


def fiber_wheel(fiber_direction):
    """Axis azimuth (mod 180 degrees) as hue, elevation as darkening: (..., 3) in [0, 1]."""
    global _WHEEL
    if _WHEEL is None:
        hue = np.arange(_WHEEL_STEPS) / _WHEEL_STEPS
        _WHEEL = hsv_to_rgb(hue, np.full_like(hue, 0.85), np.ones_like(hue)).astype(np.float32)
    u = np.asarray(fiber_direction, dtype=np.float32)
    hue = (np.arctan2(u[..., 1], u[..., 0]) % np.pi) / np.pi
    elevation = np.arcsin(np.clip(np.abs(u[..., 2]), 0, 1))
    value = 1.0 - 0.7 * np.clip(elevation / np.radians(45), 0, 1)
    return _WHEEL[(hue * _WHEEL_STEPS).astype(np.int32) % _WHEEL_STEPS] * value[..., None]


def false_colour(values, lo, hi):
    """A perceptually ordered blue-green-yellow ramp (viridis-like) of values in [lo, hi]."""
    stops = np.array([[0.267, 0.005, 0.329], [0.229, 0.322, 0.546], [0.128, 0.567, 0.551],
                      [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]])
    t = np.clip((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-12), 0, 1) * (len(stops) - 1)
    i = np.minimum(np.floor(t).astype(int), len(stops) - 2)
    f = (t - i)[..., None]
    return stops[i] * (1 - f) + stops[i + 1] * f


def fiber_peak(fiber_color):
    """The fiber colour that the preview maps near white: its 99th percentile (or 1)."""
    return float(np.quantile(fiber_color, 0.99)) or 1.0


class PreviewWriter:
    """diffuse.png, fiber_color.png, fiber_direction.png, highlight_width.png in
    ``folder``, written in row bands (``peak``: :func:`fiber_peak` of the whole map)."""

    NAMES = ("diffuse", "fiber_color", "fiber_direction", "highlight_width")

    def __init__(self, folder, width, height, peak):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.peak = peak
        self.writers = {}
        try:
            for name in self.NAMES:
                self.writers[name] = formats.ImageWriter(self.folder / f"{name}.png", width, height, 3)
        except BaseException:
            self.close()
            raise

    def write_rows(self, row_begin, maps):
        """maps: name -> (rows, width[, 3]) bands of the four maps."""
        bands = {"diffuse": linear_to_srgb8(maps["diffuse"]),
                 "fiber_color": linear_to_srgb8(maps["fiber_color"], 0.9 / self.peak),
                 "fiber_direction": np.round(fiber_wheel(maps["fiber_direction"]) * 255).astype(np.uint8),
                 "highlight_width": np.round(false_colour(maps["highlight_width"], 0.0, 0.35) * 255).astype(np.uint8)}
        for name, band in bands.items():
            self.writers[name].write_rows(row_begin, band)

    def close(self):
        for writer in self.writers.values():
            writer.close()


def write_previews(maps, folder, peak=None):
    """Write diffuse.png, fiber_color.png, fiber_direction.png, highlight_width.png into ``folder``."""
    writer = PreviewWriter(folder, maps.width, maps.height, fiber_peak(maps.fiber_color) if peak is None else peak)
    try:
        writer.write_rows(0, {name: getattr(maps, name) for name in PreviewWriter.NAMES})
    finally:
        writer.close()
    return Path(folder)
