"""Rows of a capture fitted band by band: the band partition, the reading thread and the fitting
threads, the radiance scaling and the coat subtraction, and the plan of memory checked before.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import os
import threading
import time

import numpy as np

from .. import formats, kernels, model
from ..fitting.band import _fit_masked, band_maps
from ..fitting.options import FitOptions
from ..fitting.orbit import (OrbitGeometry, _subtract_coat, band_geometry, exact_band_inputs, smooth_band_inputs,
                             smooth_stride)
from ..fitting.rings import prepare_rings
from ..acquire.calibrate import BandSource
from ..progress import null_progress
from . import sinks
from .options import RunOptions


# Peak memory of a band being fitted, per pixel and light: measured 226 bytes (refined fit,
# 100 lights, one band of 65536 pixels: 1.48 GB) and about half that with --fast.
BAND_BYTES_PER_SAMPLE = 256


MAP_BYTES_PER_PIXEL = 64        # whole maps in memory (keep_maps): six float32 maps and the finish


def planned_memory(capture, run, workers=1, keep_maps=True):
    """Bytes a fit of ``capture`` will hold at its peak (an estimate, see BAND_BYTES_PER_SAMPLE)."""
    band = band_rows(capture, run) * capture.width
    live = band * (workers if workers > 1 else max(1, run.threads or min(2, os.cpu_count() or 1)) + 1)
    total = live * len(capture.lights) * BAND_BYTES_PER_SAMPLE
    if keep_maps:
        total += MAP_BYTES_PER_PIXEL * capture.width * capture.height
    return total


def check_capture(capture, run, workers=1, keep_maps=True):
    """Before planning tiles or buffers: the first image must have the header's size (the
    header alone is not trusted), and the planned memory must be under the cap
    (formats.memory_cap_bytes). Raises FormatError / InputError naming the file."""
    first = capture.lights[0].sources[0][0]
    with formats.ImageReader(capture.folder / first, size=(capture.width, capture.height)):
        pass
    formats.check_memory(planned_memory(capture, run, workers, keep_maps),
                         f"{capture.json_path}: fitting {capture.width} x {capture.height} pixels under "
                         f"{len(capture.lights)} lights in bands of {band_rows(capture, run) * capture.width} pixels")


def band_rows(capture, run):
    """Rows per band (``run``: :class:`RunOptions`): the band partition (from row 0) that every fit
    of this capture uses."""
    return max(1, min(capture.height, run.chunk_pixels // capture.width))


def resolve_backend(run, load=True):
    """(``run`` with its backend resolved to the one that will run, the report's "backend" entry).
    Raises InputError (one line, exit 1 from the command line) for a named backend that cannot run.
    ``load=False``: where worker processes fit, only probe (fitter.kernels.probe), not load Dr.Jit here."""
    try:
        if load:
            backend = kernels.load(run.backend)
            name, description = backend.name, backend.description
        else:
            name, description = kernels.probe(run.backend)
    except kernels.BackendUnavailable as exc:
        raise formats.InputError(f"--backend {run.backend}: {exc}") from None
    return dataclasses.replace(run, backend=name), {"name": name, "requested": run.backend, "kernels": description}


def fit_rows(capture, row_begin, row_end, options=None, progress=null_progress, rings=None, overlap=True, sink=None,
             bands=None, run=None):
    """:func:`_fit_rows` on the kernels of ``run.backend`` (fitter.kernels), with one Dr.Jit thread per
    fitting thread of this process; the stats name the backend ("backend")."""
    run = run or RunOptions()
    threads = 1 if not overlap else max(1, run.threads or min(2, os.cpu_count() or 1))
    with kernels.using(run.backend, threads=threads) as backend, _one_blas_thread():
        maps, stats = _fit_rows(capture, row_begin, row_end, options, progress, rings, overlap, sink, bands, run)
    stats["backend"] = backend.name
    return maps, stats


_blas_lock = threading.Lock()
_blas_users = 0
_blas_limit = None


@contextlib.contextmanager
def _one_blas_thread():
    """One BLAS thread while the fit runs, as in its worker processes (OPENBLAS_NUM_THREADS=1): the
    bands are the parallel work, and a threaded BLAS rounds its matrix-vector sums by its thread
    count, so the maps would depend on where the fit ran. The limit is process-wide, so fits in
    several threads (dask's in-process workers) share it: the first in sets it, the last out puts the
    count back (one fit's exit must not lift the limit under another). Without threadpoolctl
    (Blender), as is."""
    global _blas_users, _blas_limit
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with _blas_lock:
        if _blas_users == 0:
            _blas_limit = threadpool_limits(1, user_api="blas")
        _blas_users += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_users -= 1
            if _blas_users == 0:
                _blas_limit.restore_original_limits()
                _blas_limit = None


def _fit_rows(capture, row_begin, row_end, options=None, progress=null_progress, rings=None, overlap=True, sink=None,
              bands=None, run=None):
    """Fit rows [row_begin, row_end) of a capture (bands of :func:`band_rows` from ``row_begin``).

    Each band's maps go to ``sink.store(band_begin, maps)`` (fitter.pipeline.sinks);
    without a sink they are kept whole. Returns (maps: name -> (rows, width[,
    3]) float32, or None with a sink; stats: per-pixel step sums and counts,
    timings, saturated samples). The tile-parallel fits
    (fitter.pipeline.workers, fitter.pipeline.distributed) call it per tile, in one thread
    (``overlap=False``: read a band, fit it, read the next); otherwise the
    main thread reads while ``run.threads`` threads fit (``run``: :class:`RunOptions`). ``bands``: an
    open :class:`fitter.acquire.calibrate.BandSource` to read from (left open), else one is opened.
    """
    options = options or FitOptions()
    run = run or RunOptions()
    capture = capture if isinstance(capture, formats.Capture) else formats.load_capture(capture)
    rings = rings or prepare_rings(capture)
    timings = {"read_s": 0.0, "fit_s": 0.0}
    width, n = capture.width, len(capture.lights)
    rows_per_band = band_rows(capture, run)
    height = row_end - row_begin
    keep = sink is None
    sink = sinks.MemorySink(height, width, row_begin) if keep else sink
    steps = {"pixels": 0, "irls_steps_sum": 0.0, "refine_steps_sum": 0.0,   # running sums, not per pixel
             "fitted_pixels": 0, "no_signal_pixels": 0, "lobe_rejected_pixels": 0, "dropped_samples": 0,
             "pixels_with_dropped": 0, "noise_relative_sum": 0.0, "noise_read_sum": 0.0,
             "dropped_per_light": np.zeros(n, np.int64)}
    stride = smooth_stride(capture)

    def fit_one(stack, mask, band_begin, band_end):
        t0 = time.perf_counter()
        signal = stack.reshape(-1, n, 3)
        backend = kernels.active()
        if backend.name == "numpy":
            smooth = smooth_band_inputs(capture, band_begin, band_end, options, bands.values == "radiance", stride)
        else:                          # compiled kernels: exact per-pixel geometry costs less than interpolating
            smooth = exact_band_inputs(capture, band_begin, band_end, options, backend, bands.values == "radiance")
        if smooth is not None:
            geom, scale, coat = smooth
        else:
            geom, scale = band_geometry(capture, band_begin, band_end, scale=bands.values == "radiance")
        if scale is not None:
            np.divide(signal, np.maximum(scale, 1e-30), out=signal)       # this band's own buffer
        if options.light_gains is not None:                                # pipeline/gains.py
            gain = np.asarray(options.light_gains, np.float32)
            signal /= gain[None] if gain.ndim == 2 else gain[None, :, None]
        if options.subtract_coat and smooth is not None:
            for c in range(3):
                signal[..., c] -= coat
        elif options.subtract_coat:
            signal = _subtract_coat(signal, geom, capture.ior, options, width)
        # Photographs (radiance, also under a white reference) are over the flat cosine: a normal shows.
        band = _fit_masked(signal, geom, capture.ior, rings, options, mask, width, capture.values == "radiance")
        # No signal: nothing positive to fit in any photograph, so both colours are zero.
        dark = (band.diffuse.max(axis=1) <= 0) & (band.fiber_color.max(axis=1) <= 0)
        fitted = band.diffuse.shape[0] if mask is None else int(mask.sum())
        dark_count = int(dark.sum() if mask is None else (dark & mask).sum())
        return band, time.perf_counter() - t0, fitted, dark_count

    def store(band_begin, band_end, band, seconds, fitted, dark_count):
        sink.store(band_begin, band_maps(band, (band_end - band_begin, width)))
        steps["pixels"] += int(band.irls_steps.size)
        steps["irls_steps_sum"] += float(band.irls_steps.sum())
        steps["refine_steps_sum"] += float(band.refine_steps.sum())
        steps["fitted_pixels"] += fitted
        steps["no_signal_pixels"] += dark_count
        steps["lobe_rejected_pixels"] += int(band.lobe_rejected.sum())
        steps["dropped_samples"] += int(band.dropped.sum())
        steps["pixels_with_dropped"] += int((band.dropped > 0).sum())
        steps["noise_relative_sum"] += float(band.noise[:, 0].sum())
        steps["noise_read_sum"] += float(band.noise[:, 1].sum())
        steps["dropped_per_light"] = steps["dropped_per_light"] + band.dropped_mask.sum(0)
        timings["fit_s"] += seconds
        progress(band_end - row_begin, height, "fit")

    # HDR merge, colour and flat field happen inside (fitter.acquire.calibrate); a plain EXR capture is read as is.
    own = bands is None
    bands = BandSource(capture) if own else bands
    saturated = bands.saturated_pixels
    try:
        mask_reader = capture.open_mask()
    except BaseException:
        if own:
            bands.close()
        raise
    workers = max(1, run.threads or min(2, os.cpu_count() or 1))

    def read_bands():
        for band_begin in range(row_begin, row_end, rows_per_band):
            band_end = min(row_end, band_begin + rows_per_band)
            t0 = time.perf_counter()
            stack = bands.read(band_begin, band_end)
            mask = mask_reader.read_rows(band_begin, band_end)[..., 0].reshape(-1) != 0 if mask_reader else None
            timings["read_s"] += time.perf_counter() - t0
            yield band_begin, band_end, stack, mask

    pending = collections.deque()
    try:
        if not overlap:
            for band_begin, band_end, stack, mask in read_bands():
                store(band_begin, band_end, *fit_one(stack, mask, band_begin, band_end))
        else:
            # The main thread decodes band k + 1 while worker threads fit earlier bands
            # (NumPy releases the GIL in its kernels); at most ``workers`` + 1 bands live.
            with concurrent.futures.ThreadPoolExecutor(workers) as pool:
                try:
                    for band_begin, band_end, stack, mask in read_bands():
                        pending.append((band_begin, band_end, pool.submit(fit_one, stack, mask, band_begin, band_end)))
                        while len(pending) > workers:
                            row_b, row_e, future = pending.popleft()
                            store(row_b, row_e, *future.result())
                    while pending:
                        row_b, row_e, future = pending.popleft()
                        store(row_b, row_e, *future.result())
                except BaseException:
                    for _, _, future in pending:
                        future.cancel()
                    raise
    finally:
        if own:
            bands.close()
        if mask_reader:
            mask_reader.close()
    return (sink.maps if keep else None), {"timings": timings, **steps,
                                           "saturated_samples": bands.saturated_pixels - saturated}


def read_orbit(capture, pixels=None):
    """The orbit signals (BRDF units) and geometry of a capture folder (or formats.Capture).

    pixels: optional flat pixel indices (row * width + col). Returns signal (P, n, 3)
    float32 and fitting.OrbitGeometry with per-pixel wi (P or 1, n, 3) and wo (P or 1, 3).
    Reads the whole image stack (for report- and benchmark-sized captures).
    """
    capture = capture if isinstance(capture, formats.Capture) else formats.load_capture(capture)
    # The fitter's own reader: HDR merge, colour and flat field where the capture has them.
    with BandSource(capture) as bands:
        stack = bands.read(0, capture.height)
    stack = stack.reshape(-1, len(capture.lights), 3)
    geom, scale = band_geometry(capture, 0, capture.height)
    if getattr(capture, "fit_values", capture.values) == "radiance":
        stack = stack / np.maximum(scale, 1e-30)
    if pixels is not None:
        pixels = np.asarray(pixels)
        stack = stack[pixels]
        pick = lambda a: a[pixels] if a.shape[0] > 1 else a  # noqa: E731
        geom = OrbitGeometry(pick(geom.wi), pick(geom.wo))
    return stack.astype(np.float32), geom
