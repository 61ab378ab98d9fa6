"""Relief in the simulator: the sample's height map tilts the shading frame and casts shadows.

The model of docs/spec.md section 2 is evaluated in each pixel's shading frame: ``z`` the
normal ``n`` the height map implies, ``x`` the sample's ``+x`` (image right, +U) projected into
the tangent plane of ``n``, ``y = z x x`` (the UV tangent frame of docs/spec.md section 1 on a
surface with this normal). The maps' fiber axis ``u`` keeps its components in that frame
(``u_x T + u_y B + u_z n`` in the sample frame): the fiber frame follows the tilted normal, as a
shader with a normal map reads the same maps. The light's cosine is ``wi . n``.

Shadows are a horizon test on the height map: a pixel is in shadow from a light when the height
field rises above the ray toward it, i.e. when the light's elevation is below the pixel's horizon
along the light's azimuth (marched in steps of one pixel, nearest pixel, up to where the ray
clears the highest point of the map).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .. import geometry
from ..formats import InputError


@dataclasses.dataclass
class Relief:
    """normals: shade with the height map's normal; shadows: cast the height map's shadows;
    scale: multiply the height map by this first (1: as it is; more: an exaggerated relief)."""
    normals: bool = True
    shadows: bool = False
    scale: float = 1.0

    def check(self, maps):
        """InputError unless ``maps`` carries what this relief needs."""
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"the relief scale must be a positive number, got {self.scale}")
        if (self.shadows or self.scale != 1.0) and "height" not in maps.extra:
            raise InputError(f"{'shadows' if self.shadows else 'a relief scale'} need a height map "
                             f"('height' in the maps)")
        if self.normals and not ({"height", "normal"} & set(maps.extra)):
            raise InputError("relief needs a height map or a normal map ('height' or 'normal' in the maps)")


def scaled(maps, scale):
    """``maps`` with its height map times ``scale`` and the normal map of that height (a copy of both)."""
    if scale == 1.0:
        return maps
    heights = (maps.extra["height"] * np.float32(scale)).astype(np.float32)
    extra = {**{k: v for k, v in maps.extra.items() if k != "normal"}, "height": heights}
    maps = dataclasses.replace(maps, extra=extra)
    return dataclasses.replace(maps, extra={**extra, "normal": geometry.encode_normal(surface_normals(maps, 0, maps.height))})


def surface_normals(maps, row_begin, row_end):
    """Unit normals (rows, W, 3), sample frame, of rows [row_begin, row_end): the maps' ``normal``
    map decoded if it has one, else the normal of its ``height`` map."""
    if "normal" in maps.extra:
        return geometry.decode_normal(maps.extra["normal"][row_begin:row_end])
    lo, hi = max(row_begin - 1, 0), min(row_end + 1, maps.height)
    return geometry.height_normals(maps.extra["height"][lo:hi], maps.pixel_pitch_m, lo, row_begin, row_end,
                                   maps.height)


def subsampled_normals(maps, stride, band_rows=256):
    """surface_normals of every ``stride``-th pixel of every ``stride``-th row, computed band by band."""
    out = []
    for row in range(0, maps.height, band_rows):
        end = min(maps.height, row + band_rows)
        keep = np.arange(row, end) % stride == 0
        if keep.any():
            out.append(surface_normals(maps, row, end)[keep][:, ::stride])
    return np.concatenate(out, axis=0)


def shading_frames(normals):
    """(T, B) tangent and bitangent (..., 3) of unit ``normals`` (..., 3): T = +x projected into the
    tangent plane of n, B = n x T."""
    nx, ny, nz = normals[..., 0], normals[..., 1], normals[..., 2]
    inv = 1.0 / np.sqrt(np.maximum(1.0 - nx * nx, 1e-12))
    t = np.stack([(1.0 - nx * nx) * inv, -nx * ny * inv, -nx * nz * inv], axis=-1)
    b = np.cross(normals, t)
    return t, b


def to_frame(w, t, b, n):
    """Components (..., 3) of directions ``w`` (..., 3) in the frame (t, b, n)."""
    return np.stack([np.sum(w * t, -1), np.sum(w * b, -1), np.sum(w * n, -1)], axis=-1)


def lit_mask(heights, pitch_m, row_begin, wi):
    """(rows, W) float32: 1 where the light of per-pixel direction ``wi`` (rows, W, 3) reaches rows
    row_begin.. of the ``heights`` map (H, W, metres) over the height field, 0 in its shadow.

    A pixel p is shadowed when some pixel q along the light's azimuth, at distance s, has
    h(q) - h(p) > s tan(elevation): the light is below p's horizon in that direction. Outside the
    image the heights of its edge continue."""
    rows, width = wi.shape[:2]
    h_all = np.asarray(heights, np.float32)
    h = h_all[row_begin:row_begin + rows]
    flat = np.hypot(wi[..., 0], wi[..., 1])
    lit = np.ones((rows, width), bool)
    moving = flat > 1e-9
    if not moving.any():
        return lit.astype(np.float32)
    tan_e = np.where(moving, wi[..., 2] / np.maximum(flat, 1e-12), np.inf).astype(np.float32)
    # Beyond this many pixels the ray is above the highest point of the map.
    rise = float(h_all.max()) - float(h.min())
    steps = int(np.ceil(rise / (float(tan_e.min()) * pitch_m))) if rise > 0 else 0
    steps = min(steps, h_all.shape[0] + h_all.shape[1])
    dcol = (wi[..., 0] / np.maximum(flat, 1e-12)).astype(np.float32)
    drow = (-wi[..., 1] / np.maximum(flat, 1e-12)).astype(np.float32)      # image rows grow downward
    r0 = np.arange(row_begin, row_begin + rows, dtype=np.float32)[:, None]
    c0 = np.arange(width, dtype=np.float32)[None, :]
    for k in range(1, steps + 1):
        oc = np.rint(dcol * k)
        orow = np.rint(drow * k)
        cols = np.clip(c0 + oc, 0, width - 1).astype(np.intp)
        rws = np.clip(r0 + orow, 0, h_all.shape[0] - 1).astype(np.intp)
        s = np.sqrt(oc * oc + orow * orow) * pitch_m
        lit &= ~((h_all[rws, cols] - h) > s * tan_e)
    return lit.astype(np.float32)
