"""Per-pixel light and view geometry of a capture (docs/spec.md sections 1-3).

Everything here is exact per pixel: point lights give each pixel its own
direction and 1/d^2 falloff, pinhole cameras their own view direction.
"""
from __future__ import annotations

import numpy as np


def view_directions(camera, positions):
    """wo (..., 3) for pixel positions (..., 3) under a capture's ``camera`` dict."""
    if camera["type"] == "pinhole":
        offset = np.asarray(camera["position_m"], dtype=np.float64) - positions
        return offset / np.linalg.norm(offset, axis=-1, keepdims=True)
    wo = np.zeros_like(positions)
    wo[..., 2] = 1.0
    return wo


def light_directions(light, positions):
    """(wi, irradiance_per_brdf): wi (..., 3) unit; irradiance (..., 3) such that
    radiance = f_r(wi, wo) * irradiance (docs/spec.md section 2)."""
    if light.is_point:
        offset = np.asarray(light.position_m, dtype=np.float64) - positions
        dist2 = np.sum(offset * offset, axis=-1, keepdims=True)
        wi = offset / np.sqrt(dist2)
        irradiance = np.asarray(light.intensity) * wi[..., 2:3] / dist2
        return wi, irradiance
    wi = np.broadcast_to(np.asarray(light.direction, dtype=np.float64), positions.shape)
    rgb = light.irradiance if light.irradiance is not None else np.ones(3)
    return wi, np.asarray(rgb) * wi[..., 2:3] * np.ones(positions.shape[:-1] + (1,))


def height_normals(heights, pitch_m, lo=0, row_begin=None, row_end=None, height=None):
    """Unit normals (rows, W, 3), sample frame, of a height map (metres) by central differences,
    one-sided at the image's edges.

    ``heights`` holds image rows ``lo ..`` of an image ``height`` rows tall (default: all of it);
    the normals of rows [row_begin, row_end) need one row of halo each side where the image has one.
    """
    h = np.asarray(heights, dtype=np.float64)
    height = h.shape[0] + lo if height is None else height
    row_begin = lo if row_begin is None else row_begin
    row_end = h.shape[0] + lo if row_end is None else row_end
    rows = np.arange(row_begin, row_end)
    up = np.maximum(rows - 1, 0) - lo
    down = np.minimum(rows + 1, height - 1) - lo
    dh_drow = (h[down] - h[up]) / (np.maximum(down - up, 1)[:, None] * pitch_m)
    band = h[rows - lo]
    w = band.shape[1]
    cols = np.arange(w)
    left, right = np.maximum(cols - 1, 0), np.minimum(cols + 1, w - 1)
    dh_dx = (band[:, right] - band[:, left]) / (np.maximum(right - left, 1) * pitch_m)
    dh_dy = -dh_drow                        # image row grows downward, y upward (docs/spec.md section 1)
    n = np.stack([-dh_dx, -dh_dy, np.ones_like(dh_dx)], -1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def encode_normal(n):
    """A normal map's RGB of unit normals ``n`` (..., 3): (n + 1) / 2 (docs/spec.md section 4)."""
    return (0.5 * (np.asarray(n, np.float32) + 1.0)).astype(np.float32)


def decode_normal(rgb):
    """Unit normals (..., 3) of a normal map's RGB (..., 3): normalize(2 rgb - 1)."""
    n = 2.0 * np.asarray(rgb, np.float32) - 1.0
    return (n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)).astype(np.float32)
