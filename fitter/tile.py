"""Seamless maps (docs/spec.md section 5, ``tile``): a maps folder whose right edge continues into
its left edge and its bottom into its top, so a renderer can REPEAT it without a seam.

The method is a wrap-around minimum-error cut (image quilting, Efros & Freeman 2001, applied to
the image's own borders). For the columns: the output is ``W - overlap`` wide; its first
``overlap`` columns are a mix of the input's first ``overlap`` columns (L, which continue into
the interior) and its last ``overlap`` columns (R, which continue from the interior's right
end across the wrap). Each row switches from R to L at one column, the cut, chosen by dynamic
programming where L and R agree, with the path closed over the wrap. Then the same for the
rows of that result. Every output pixel is an input pixel, except a narrow feather of
``feather`` pixels either side of the cut; so colours and widths keep their histograms (a
cross-fade of the whole overlap would average two unrelated textures and flatten them).

Inside the feather each map blends in its own space: colours linearly, widths in log space,
and the fiber axis as the tensor ``u u^T`` (u and -u are one axis, docs/spec.md section 4),
whose principal eigenvector is the blended axis, stored with ``u_z >= 0``; never component by
component, where u and -u would cancel.

Pure NumPy; :func:`tile_maps` works in memory, :func:`tile_folder` reads and writes folders.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from . import formats
from .model import canonical_axis

DEFAULT_FEATHER = 2
SMALLEST = 8          # pixels: the narrowest map that can be tiled


def default_overlap(size, feather=DEFAULT_FEATHER):
    """Overlap in pixels for a side of ``size``: an eighth of it, at least what the feather needs."""
    return max(2 * feather + 3, size // 8)


# --------------------------------------------------------------------------- per-map spaces

def _axis_distance(a, b):
    """1 - (a.b)^2 of two axis fields: 0 for u and -u, 1 across."""
    return 1.0 - np.clip(np.sum(a * b, axis=-1), -1.0, 1.0) ** 2


def _difference(name, a, b):
    """Per-pixel squared difference of two samples of the map ``name``, in its own space."""
    if name == "fiber_direction":
        return _axis_distance(a, b)
    if name == "highlight_width":
        return (np.log(a) - np.log(b)) ** 2
    d = (a - b) ** 2
    return d.sum(axis=-1) if d.ndim == 3 else d


def blend_axes(a, b, weight):
    """Axes ``a`` and ``b`` (..., 3) blended as ``(1-w) a a^T + w b b^T``: the principal eigenvector,
    unit, with the sign of docs/spec.md section 4. ``weight`` (...) is b's share."""
    w = np.asarray(weight, dtype=np.float64)[..., None, None]
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    tensor = (1.0 - w) * a64[..., :, None] * a64[..., None, :] + w * b64[..., :, None] * b64[..., None, :]
    axis = np.linalg.eigh(tensor)[1][..., -1]
    return canonical_axis(axis).astype(a.dtype)


def _blend(name, a, b, weight):
    """Map ``name`` blended from ``a`` (weight 0) to ``b`` (weight 1), in the map's own space."""
    if name == "fiber_direction":
        out = a.copy()
        mixed = (weight > 0) & (weight < 1)
        out[weight >= 1] = b[weight >= 1]
        if mixed.any():
            out[mixed] = blend_axes(a[mixed], b[mixed], weight[mixed])
        return out
    w = weight if a.ndim == weight.ndim else weight[..., None]
    if name == "highlight_width":
        return np.exp((1.0 - w) * np.log(a) + w * np.log(b)).astype(a.dtype)
    return ((1.0 - w) * a + w * b).astype(a.dtype)


def _neighbour_energy(name, array):
    """Mean squared difference of horizontal neighbours: the scale each map's cut cost is divided by."""
    return float(np.mean(_difference(name, array[:, 1:], array[:, :-1]))) + 1e-12


# --------------------------------------------------------------------------- the trend

def smooth_component(image):
    """Moisan's smooth component (2011, "Periodic plus smooth image decomposition"): the smooth
    field ``s`` whose removal makes ``image - s`` periodic at its borders. (H, W[, c]) -> same shape,
    mean zero. It carries the low frequencies that differ across the wrap (a scan lighter at its top
    than at its bottom), which no cut could hide."""
    u = image.astype(np.float64)
    v = np.zeros_like(u)
    v[0] += u[-1] - u[0]
    v[-1] += u[0] - u[-1]
    v[:, 0] += u[:, -1] - u[:, 0]
    v[:, -1] += u[:, 0] - u[:, -1]
    height, width = u.shape[:2]
    q = np.cos(2 * np.pi * np.arange(height) / height)[:, None]
    r = np.cos(2 * np.pi * np.arange(width) / width)[None, :]
    denominator = 2 * q + 2 * r - 4
    denominator[0, 0] = 1.0
    if u.ndim == 3:
        denominator = denominator[..., None]
    spectrum = np.fft.fft2(v, axes=(0, 1)) / denominator
    spectrum[0, 0] = 0.0
    return np.real(np.fft.ifft2(spectrum, axes=(0, 1)))


def _detrended(name, array):
    """The map with its smooth component taken off in the map's own space: colours and widths as
    factors (log space: a zero colour stays zero, a width stays positive); axes as they are."""
    if name == "fiber_direction":
        return array
    offset = 0.0 if name == "highlight_width" else 1e-3 * float(array.mean()) + 1e-6
    log = np.log(np.maximum(array.astype(np.float64), 0.0) + offset)
    out = np.exp(log - smooth_component(log)) - offset
    return np.maximum(out, 0.0).astype(array.dtype) if offset else out.astype(array.dtype)


# --------------------------------------------------------------------------- the cut

def _cut_path(cost, low, high):
    """Per row, the cut column c in [low, high] minimising sum cost[y, c] with |c(y+1) - c(y)| <= 1
    and |c(last) - c(first)| <= 1 (the path closes over the wrap). cost: (rows, columns)."""
    rows = cost.shape[0]
    positions = np.arange(low, high + 1)
    local = cost[:, positions]                               # (rows, P)
    count = len(positions)
    # One dynamic programme per start position at once: total[s, p] is the best path from (0, s) to p.
    total = np.full((count, count), np.inf)
    total[np.arange(count), np.arange(count)] = local[0]
    back = np.zeros((rows, count, count), np.int8)
    for y in range(1, rows):
        options = np.stack([np.pad(total, ((0, 0), (1, 0)), constant_values=np.inf)[:, :-1], total,
                            np.pad(total, ((0, 0), (0, 1)), constant_values=np.inf)[:, 1:]])
        step = np.argmin(options, axis=0)
        back[y] = step - 1
        total = np.take_along_axis(options, step[None], 0)[0] + local[y]
    # The cut closes on itself (wraps round): it ends within one column of where it started.
    starts = np.arange(count)
    padded = np.pad(total, ((0, 0), (1, 1)), constant_values=np.inf)
    near = np.stack([padded[starts, starts + k] for k in range(3)])     # ends start - 1, start, start + 1
    pick = np.argmin(near, axis=0)
    closing, ends = near[pick, starts], starts + pick - 1
    start = int(np.argmin(closing))
    path = np.zeros(rows, int)
    path[-1] = ends[start]
    for y in range(rows - 1, 0, -1):
        path[y - 1] = path[y] + back[y, start, path[y]]
    return positions[path]


def _weights(cut, overlap, feather):
    """L's share (rows, overlap) of each band column: 0 left of the cut, 1 right of it, a ramp of
    2 * feather pixels across it."""
    x = np.arange(overlap)[None, :] + 0.5
    if feather == 0:
        return (x >= cut[:, None]).astype(np.float64)
    return np.clip((x - cut[:, None]) / (2.0 * feather) + 0.5, 0.0, 1.0)


def _tile_columns(arrays, overlap, feather, scales):
    """Make the columns of every map in ``arrays`` (name -> (H, W[, c])) wrap; returns (arrays, cut)."""
    width = next(iter(arrays.values())).shape[1]
    cost = 0.0
    for name, array in arrays.items():
        if name in scales:
            cost = cost + _difference(name, array[:, :overlap], array[:, width - overlap:]) / scales[name]
    # A cut at c makes pixels c-feather-1 .. c+feather the seam: their summed cost.
    kernel = np.ones(2 * feather + 2)
    seam = np.stack([np.convolve(row, kernel, mode="full")[feather + 1: feather + 1 + overlap] for row in cost])
    cut = _cut_path(seam, feather + 1, overlap - feather - 1)
    weight = _weights(cut, overlap, feather)
    out = {}
    for name, array in arrays.items():
        # Extra maps (fit_case is a category) take the cut itself, without the feather.
        share = weight if name in formats.MAP_NAMES else (weight >= 0.5).astype(np.float64)
        band = _blend(name, array[:, width - overlap:], array[:, :overlap], share)
        out[name] = np.concatenate([band, array[:, overlap: width - overlap]], axis=1)
    return out, cut


@dataclasses.dataclass
class TileResult:
    maps: formats.WoodMaps
    overlap: tuple          # (columns, rows) taken off
    before: dict            # seam_ratios of the input
    after: dict             # seam_ratios of the output


def _map_arrays(maps):
    return {**{name: getattr(maps, name) for name in formats.MAP_NAMES}, **maps.extra}


def tile_maps(maps, overlap=None, feather=DEFAULT_FEATHER):
    """Seamless copy of ``maps`` (:class:`fitter.formats.WoodMaps`), ``overlap`` pixels narrower and
    lower (None: :func:`default_overlap` of each side; an int, or (columns, rows)). Extra maps follow
    the same cut (blended linearly)."""
    if feather < 0:
        raise formats.FormatError(f"the feather must be 0 or more pixels, got {feather}")
    if overlap is None:
        overlap = (default_overlap(maps.width, feather), default_overlap(maps.height, feather))
    elif np.ndim(overlap) == 0:
        overlap = (int(overlap), int(overlap))
    overlap = tuple(int(v) for v in overlap)
    for side, size, lap in (("width", maps.width, overlap[0]), ("height", maps.height, overlap[1])):
        if lap < 2 * feather + 3:
            raise formats.FormatError(f"an overlap of {lap} pixels is too small for a feather of "
                                      f"{feather} (at least {2 * feather + 3})")
        if size - 2 * lap < 1 or size < SMALLEST:
            raise formats.FormatError(f"the maps' {side} of {size} pixels is too small for an overlap of "
                                      f"{lap} (at least {max(SMALLEST, 2 * lap + 1)})")
    arrays = {name: _detrended(name, array) if name in formats.MAP_NAMES else array
              for name, array in _map_arrays(maps).items()}
    scales = {name: _neighbour_energy(name, arrays[name]) for name in formats.MAP_NAMES}
    arrays, _ = _tile_columns(arrays, overlap[0], feather, scales)
    # The rows: the same on the transposed maps (the fiber axis is a value, the layout does not touch it).
    swapped = {name: np.swapaxes(array, 0, 1) for name, array in arrays.items()}
    swapped, _ = _tile_columns(swapped, overlap[1], feather, scales)
    arrays = {name: np.ascontiguousarray(np.swapaxes(array, 0, 1)) for name, array in swapped.items()}
    info = dict(maps.info)
    tiled = formats.WoodMaps(pixel_pitch_m=maps.pixel_pitch_m, ior=maps.ior, info=info,
                             extra={name: arrays[name] for name in maps.extra},
                             **{name: arrays[name] for name in formats.MAP_NAMES})
    result = TileResult(tiled, overlap, seam_ratios(maps), seam_ratios(tiled))
    info["tiled"] = {"overlap_px": list(overlap), "feather_px": feather, "source_size": [maps.width, maps.height],
                     "seam_gradient_ratio_before": result.before, "seam_gradient_ratio_after": result.after}
    info.pop("fit_report", None)    # the fit's report.json describes the input folder, not this one
    return result


# --------------------------------------------------------------------------- the measure

def _step(name, a, b):
    """The size of the step between neighbouring samples a and b (a gradient magnitude)."""
    return np.sqrt(_difference(name, a, b))


def seam_ratios(maps):
    """{map: {"mean": ..., "max": ...}}: the wrap-around step over the interior's steps, the
    larger of columns and rows.

    The wrap step is the mean difference between the last and the first column (row); the
    interior steps are the mean differences between each pair of neighbouring columns (rows).
    "mean" divides by their mean, "max" by their largest: a map that tiles without a seam has a
    "max" of at most about 1 (its wrap is no bigger a step than one inside it), while its "mean"
    may be above 1 where the wrap falls on strong structure (a ring boundary). A scan's own
    edges are many times both."""
    ratios = {}
    for name, array in _map_arrays(maps).items():
        if name not in formats.MAP_NAMES:
            continue
        worst = {"mean": 0.0, "max": 0.0}
        for view in (array, np.swapaxes(array, 0, 1)):
            profile = np.mean(_step(name, view[:, 1:], view[:, :-1]), axis=0)     # one step per column pair
            wrap = float(np.mean(_step(name, view[:, :1], view[:, -1:])))
            worst["mean"] = max(worst["mean"], wrap / (float(profile.mean()) + 1e-12))
            worst["max"] = max(worst["max"], wrap / (float(profile.max()) + 1e-12))
        ratios[name] = {key: round(value, 4) for key, value in worst.items()}
    return ratios


def tile_folder(maps_dir, output, overlap=None, feather=DEFAULT_FEATHER, force=False, previews=None):
    """Read the maps folder ``maps_dir``, write its seamless copy to ``output`` (the -o rules of
    docs/spec.md section 6, checked before any work). Returns the :class:`TileResult`."""
    formats.check_output_folder(output, [maps_dir], force=force)
    maps = formats.load_maps(maps_dir)
    try:
        result = tile_maps(maps, overlap, feather)
    except formats.FormatError as exc:
        raise formats.FormatError(f"{maps_dir}: {exc}") from None
    result.maps.info["tiled"]["source"] = str(Path(maps_dir).resolve())
    formats.write_maps(result.maps, output, previews=previews, inputs=[maps_dir], force=force)
    return result


def summary(result):
    """One line on a TileResult: the size and each map's seam, before -> after."""
    seams = ", ".join(f"{name} {result.before[name]['max']:.3g} -> {result.after[name]['max']:.3g}"
                      for name in formats.MAP_NAMES)
    return (f"{result.maps.width} x {result.maps.height} (overlap {result.overlap[0]} x {result.overlap[1]} px); "
            f"seam step over the largest interior step: {seams}")


def _pixels(text):
    import argparse
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 pixel, got {value}")
    return value


def add_command(sub, say):
    """``python -m fitter tile MAPS -o TILED`` (docs/spec.md section 5) on the CLI's subparsers;
    ``say(args, text)`` prints its result line."""
    parser = sub.add_parser("tile", help="maps -> seamless maps that repeat without a seam (docs/spec.md section 5)")
    parser.add_argument("maps", help="a maps folder")
    parser.add_argument("-o", "--output", required=True, help="maps folder to write")
    parser.add_argument("--overlap", type=_pixels, default=None,
                        help="pixels of each border cut into the other side (default: an eighth of the side)")
    parser.add_argument("--feather", type=int, default=DEFAULT_FEATHER,
                        help=f"pixels blended either side of the cut (default {DEFAULT_FEATHER})")

    def run(args):
        from . import preview
        result = tile_folder(args.maps, args.output, overlap=args.overlap, feather=args.feather, force=args.force,
                             previews=preview.write_previews)
        say(args, f"wrote {args.output}: {summary(result)}")
    parser.set_defaults(func=run)
