"""The geometry of an orbit signal: per-pixel light and view directions of a row band (point LEDs,
pinhole cameras), refraction and transmittance into the finish, the column grid that samples
smooth terms every few pixels, and the clear coat's reflection that the fit takes off.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import geometry, model


@dataclasses.dataclass
class OrbitGeometry:
    """Per-pixel light and view directions of one band.

    wi: (P or 1, n, 3) toward each light; wo: (P or 1, 3); both float32.
    """
    wi: np.ndarray
    wo: np.ndarray
    # Precomputed (see smooth_band_inputs): "s_in", "s_out" (refracted wi, wo) and "t_io".
    cache: dict = dataclasses.field(default_factory=dict)

    def refracted(self, ior):
        if "s_in" in self.cache:
            return self.cache["s_in"], self.cache["s_out"]
        return model.refract_in(self.wi, ior), model.refract_in(self.wo, ior)

    def transmittance(self, ior):
        """T(wi) T(wo): (P or 1, n)."""
        if "t_io" in self.cache:
            return self.cache["t_io"]
        t = model.transmittance(self.wi, ior)
        t *= model.transmittance(self.wo, ior)[:, None]
        return t

    def subset(self, index):
        """The geometry of some pixels (a boolean mask or indices over P)."""
        pixels = max(self.wo.shape[0], *(v.shape[0] for v in self.cache.values()),
                     self.wi.shape[0] if self.wi is not None else 1)
        pick = lambda a: None if a is None else (take_pixels(a, index) if a.shape[0] == pixels > 1 else a)  # noqa: E731
        return OrbitGeometry(pick(self.wi), pick(self.wo), {k: pick(v) for k, v in self.cache.items()})


def take_pixels(array, index):
    """array[index] along the pixel axis, keeping vectors (P, ..., 3) as component planes."""
    if array.ndim >= 2 and array.shape[-1] == 3 and array.strides[-1] > array.strides[0]:
        planes = np.moveaxis(array, -1, 0)[:, index]
        return np.moveaxis(np.ascontiguousarray(planes), 0, -1)
    return array[index]


def band_geometry(capture, row_begin, row_end, dtype=np.float32, scale=True):
    """OrbitGeometry of a band and the scale (P or 1, n, 3) with radiance = f_r * scale
    (None unless ``scale``: BRDF captures do not need it).

    Distant lights with an orthographic camera share one geometry for all
    pixels (leading axis 1); point lights and pinhole cameras get the exact
    per-pixel directions and 1/d^2 falloff (docs/spec.md section 2). Per-pixel
    directions are stored as component planes (model.component_planes).
    """
    positions = capture.pixel_positions(row_begin, row_end).reshape(-1, 3).astype(dtype)
    return geometry_at(capture, positions, dtype, scale)


def geometry_at(capture, positions, dtype=np.float32, scale=True):
    """:func:`band_geometry` at sample-frame positions (m, 3) in the plane z = 0."""
    distant = all(not light.is_point for light in capture.lights)
    orthographic = capture.camera["type"] == "orthographic"
    wo = geometry.view_directions(capture.camera, positions[:1] if orthographic else positions).astype(dtype)
    if distant:
        wi = np.stack([light.direction for light in capture.lights]).astype(dtype)[None]
        rgb = np.stack([light.irradiance if light.irradiance is not None else np.ones(3)
                        for light in capture.lights]).astype(dtype)[None]
        return OrbitGeometry(wi, wo), (rgb * wi[..., 2:3] if scale else None)
    if not all(light.is_point for light in capture.lights):
        wi, irradiance = zip(*(geometry.light_directions(light, positions) for light in capture.lights))
        return OrbitGeometry(np.stack(wi, 1).astype(dtype), wo), (np.stack(irradiance, 1).astype(dtype) if scale else None)
    lights = np.stack([light.position_m for light in capture.lights]).astype(dtype)          # (n, 3)
    # Pixels lie in z = 0 (docs/spec.md section 1), so the offset's z is the light's height.
    wi = model.component_planes((len(positions), len(lights)), dtype)
    dx, dy, dz = wi[..., 0], wi[..., 1], wi[..., 2]
    np.subtract(lights[None, :, 0], positions[:, 0:1], out=dx)
    np.subtract(lights[None, :, 1], positions[:, 1:2], out=dy)
    inv = dx * dx
    inv += dy * dy
    inv += lights[None, :, 2] ** 2
    np.sqrt(inv, out=inv)
    np.divide(1.0, inv, out=inv)
    dx *= inv
    dy *= inv
    np.multiply(lights[None, :, 2], inv, out=dz)
    if not scale:
        return OrbitGeometry(wi, wo), None
    intensity = np.stack([light.intensity for light in capture.lights]).astype(dtype)        # (n, 3)
    return OrbitGeometry(wi, wo), intensity[None] * (dz * inv * inv)[..., None]               # I cos / d^2


SMOOTH_TOLERANCE = 1e-7   # bound on the relative error of column interpolation (see smooth_band_inputs)


def smooth_stride(capture, max_stride=8):
    """The column stride of :func:`smooth_band_inputs` for a capture, 1 where it does not apply.

    Linear interpolation over s pixels of pitch h of a direction to a light at
    distance d errs by about (s h / d)^2 / 8 (relative); s is the largest stride
    (at most ``max_stride``) that keeps this under SMOOTH_TOLERANCE.
    """
    if not all(light.is_point for light in capture.lights) or capture.width < 4 * max_stride:
        return 1
    nearest = min(float(np.linalg.norm(light.position_m)) for light in capture.lights)
    stride = int(nearest * math.sqrt(8 * SMOOTH_TOLERANCE) / capture.pixel_pitch_m)
    return min(stride, max_stride) if stride >= 2 else 1


class ColumnGrid:
    """Every ``stride``-th column of ``rows`` image rows (and the last column), and the
    linear interpolation from there back to every column: for quantities that vary
    over centimetres, not pixels (geometry, the coat)."""

    def __init__(self, rows, width, stride):
        self.rows, self.width, self.stride = rows, width, stride
        self.columns = np.unique(np.concatenate([np.arange(0, width, stride), [width - 1]]))
        count = len(self.columns)
        self.blocks = count - 2 if self.columns[-1] - self.columns[-2] < stride else count - 1
        self.steps = (np.arange(stride) / stride).astype(np.float32)[None, None, :, None]
        tail = np.arange(self.blocks * stride, width)                 # columns past the last whole block
        span = max(self.columns[-1] - self.columns[self.blocks], 1)
        self.tail_t = ((tail - self.columns[self.blocks]) / span).astype(np.float32)[None, :, None]

    def pick(self):
        """Pixel indices (rows * C,) of the grid within a band of rows * width pixels."""
        return (np.arange(self.rows)[:, None] * self.width + self.columns[None, :]).reshape(-1)

    def spread(self, values, out=None):
        """(rows * C, m) on the grid -> (rows * W, m) float32 by linear interpolation:
        v_k + (v_k+1 - v_k) j / stride over each whole block of ``stride`` columns."""
        rows, width, stride, blocks = self.rows, self.width, self.stride, self.blocks
        values = values.reshape(rows, len(self.columns), -1)
        out = np.empty((rows, width, values.shape[-1]), np.float32) if out is None else out.reshape(rows, width, -1)
        start, slope = values[:, :blocks], values[:, 1:blocks + 1] - values[:, :blocks]
        body = out[:, :blocks * stride].reshape(rows, blocks, stride, -1)
        np.multiply(slope[:, :, None, :], self.steps, out=body)
        body += start[:, :, None, :]
        last, end = values[:, blocks:blocks + 1], values[:, -1:]
        out[:, blocks * stride:] = last + (end - last) * self.tail_t
        return out.reshape(rows * width, -1)


def coat_reflection(wi, wo, ior, options):
    """The clear coat's GGX term (docs/spec.md section 2) that the fit takes off: (P or 1, n)."""
    return options.coat_weight * model.ggx_coat(wi, wo[:, None, :], ior, options.coat_roughness)


def smooth_band_inputs(capture, row_begin, row_end, options, scale=False, stride=None):
    """Point-light geometry of a band from every ``stride``-th column, interpolated.

    Light directions, their refraction, T(wi), the radiance scale and the GGX
    coat vary over centimetres, not pixels: they are evaluated exactly on every
    :func:`smooth_stride`-th column (and the last) of each row and linearly
    interpolated between (relative error under SMOOTH_TOLERANCE; the view
    direction and T(wo) stay exact per pixel). Returns (OrbitGeometry with
    ``wi`` None and its refraction and transmittance cached, scale or None,
    coat (P, n)), or None where the stride is 1 (use :func:`band_geometry`).
    ``stride``: :func:`smooth_stride` of the capture, if known.
    """
    stride = smooth_stride(capture) if stride is None else stride
    if stride == 1:
        return None
    width, rows = capture.width, row_end - row_begin
    grid = ColumnGrid(rows, width, stride)
    positions = capture.pixel_positions(row_begin, row_end).astype(np.float32)        # (rows, W, 3)
    coarse, coarse_scale = geometry_at(capture, positions[:, grid.columns].reshape(-1, 3), scale=scale)
    wo = geometry.view_directions(capture.camera, positions.reshape(-1, 3)[:1] if capture.camera["type"] ==
                                  "orthographic" else positions.reshape(-1, 3)).astype(np.float32)
    ior = capture.ior
    s_in_coarse = model.refract_in(coarse.wi, ior)
    s_in = model.component_planes((rows * width, len(capture.lights)), np.float32)
    for k in range(3):
        grid.spread(s_in_coarse[..., k], s_in[..., k])
    t_io = grid.spread(model.transmittance(coarse.wi, ior))
    t_io *= model.transmittance(wo, ior)[:, None]
    coat = grid.spread(coat_reflection(coarse.wi, coarse.wo, ior, options))
    radiance_scale = None
    if coarse_scale is not None:
        radiance_scale = np.stack([grid.spread(coarse_scale[..., c]) for c in range(3)], -1)
    geom = OrbitGeometry(None, wo, {"s_in": s_in, "s_out": model.refract_in(wo, ior), "t_io": t_io})
    return geom, radiance_scale, coat


def _subtract_coat(signal, geom, ior, options, width, stride=8):
    """Remove the clear coat's GGX reflection (docs/spec.md section 2), which is not fitted.

    At the thesis geometry its lobe is far from every sample, but its GGX tail
    is about 0.2% of the diffuse term, so it is taken off. With per-pixel
    geometry it is evaluated on every ``stride``-th column of each row and
    interpolated linearly between them: it varies over centimetres, not pixels.
    ``signal`` (P, n, 3) is modified in place and returned.
    """
    per_pixel = max(geom.wi.shape[0], geom.wo.shape[0])
    if per_pixel == 1 or width < 4 * stride or per_pixel % width:
        coat = coat_reflection(geom.wi, geom.wo, ior, options)
    else:
        grid = ColumnGrid(per_pixel // width, width, stride)
        pick = grid.pick()
        take = lambda a: a[pick] if a.shape[0] == per_pixel else a  # noqa: E731
        coat = grid.spread(coat_reflection(take(geom.wi), take(geom.wo), ior, options))
    for c in range(3):
        signal[..., c] -= coat
    return signal


def exact_band_inputs(capture, row_begin, row_end, options, backend, scale=False):
    """:func:`smooth_band_inputs`'s result from the exact per-pixel geometry of ``backend``'s
    ``point_geometry`` kernel (fitter.kernels), without interpolation; point LEDs only (else None)."""
    if not all(light.is_point for light in capture.lights):
        return None
    positions = capture.pixel_positions(row_begin, row_end).reshape(-1, 3).astype(np.float32)
    lights = np.stack([light.position_m for light in capture.lights])
    intensity = np.stack([light.intensity for light in capture.lights]) if scale else None
    s_in, s_out, t_io, coat, radiance_scale = backend.point_geometry(
        lights, positions, capture.camera, capture.ior, options.coat_roughness, options.coat_weight,
        intensity=intensity)
    wo = geometry.view_directions(capture.camera, positions).astype(np.float32)
    return OrbitGeometry(None, wo, {"s_in": s_in, "s_out": s_out, "t_io": t_io}), radiance_scale, coat
