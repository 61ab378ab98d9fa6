"""Fits in worker processes on one machine: each worker reads and fits whole tiles of row bands.

Threads in one process share the GIL: with the main thread decoding images
and two threads fitting on 2 cores, every thread waits on the others and a
1024 x 1024 x 100 ``fit --fast`` ran about 1.4x slower than with two worker
processes, each decoding and fitting its own tiles one band after the other
(``tests/bench/fit_speed.py``). Workers read the capture folder from disk. The tiles are whole bands of the single-process
band partition (:func:`fitter.fit.band_rows`, from row 0), so every band sees
the same pixels as in a one-process fit and the maps are identical; the
parent puts the tiles together and runs the same whole-image finish.

Workers are started with ``spawn`` (safe beside OpenBLAS and OpenImageIO
threads) and use one BLAS thread each. Progress comes back per band through a
queue; a cancelling progress callback stops every worker at its next band.
Inside Blender the fitter keeps to threads (see :func:`worker_count`).
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import dataclasses
import math
import multiprocessing
import os
import queue as queue_module
import sys
import types
from pathlib import Path

from . import fit, formats, output
from .progress import Cancelled

MIN_PIXELS = 1 << 18          # smaller captures fit in one process (starting workers costs ~0.5 s)
_worker = {}


def tiles(capture, options, tile_bands=None, workers=1, per_worker=4, max_pixels=1 << 18):
    """[(row_begin, row_end)] of whole bands; by default about ``per_worker`` tiles per
    worker, each of at most ``max_pixels`` (a tile's maps travel back whole)."""
    rows = fit.band_rows(capture, options)
    bands = math.ceil(capture.height / rows)
    per_tile = tile_bands or max(1, min(math.ceil(bands / max(per_worker * workers, 1)),
                                        max_pixels // (rows * capture.width)))
    return [(b * rows, min(capture.height, (b + per_tile) * rows)) for b in range(0, bands, per_tile)]


def worker_count(capture, options):
    """Worker processes for a fit: ``options.processes`` if set, else one per core for
    captures of a quarter megapixel or more, but none (threads only) inside Blender,
    whose executable is not a plain Python interpreter."""
    if options.processes:
        return max(1, options.processes)
    cores = os.cpu_count() or 1
    if cores < 2 or capture.width * capture.height < MIN_PIXELS or "bpy" in sys.modules:
        return 1
    return min(cores, 8)


def peak_rss_mb():
    """This process's peak resident memory (VmHWM) in MB, or 0 where /proc is missing."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def keep_freed_memory():
    """Ask glibc to keep freed blocks of up to 32 MB for reuse rather than give them back
    to the system: a band's temporaries are then not page-faulted in afresh for every
    NumPy operation (about 9% less CPU per band here). Only in processes the fitter
    owns (its workers, the benchmarks); a no-op where glibc is missing."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_mmap_threshold, 32 << 20)) and bool(libc.mallopt(m_trim_threshold, 256 << 20))


def _start_worker(messages, cancel):
    keep_freed_memory()
    _worker.update(messages=messages, cancel=cancel)


def _fit_tile(folder, row_begin, row_end, options):
    messages, cancel = _worker["messages"], _worker["cancel"]

    def progress(done, total, label=None):
        if cancel.is_set():
            raise Cancelled("fit cancelled")
        messages.put((row_begin, done))             # rows of this tile fitted so far

    # One open capture per worker, its tiles in increasing rows: opening 100 images costs
    # ~70 ms, and PNG or JPEG rows decode only onwards from the last row read (reopened
    # per tile, a bracketed 1 MP capture took 128 s; kept open, 24 s against 29 s in one process).
    if _worker.get("folder") != folder:
        if "bands" in _worker:
            _worker["bands"].close()
        capture = formats.load_capture(folder)
        _worker.update(folder=folder, capture=capture, bands=capture.open_bands())
    maps, stats = fit.fit_rows(_worker["capture"], row_begin, row_end, options, progress, overlap=False,
                               bands=_worker["bands"])
    stats["peak_rss_mb"] = peak_rss_mb()
    return row_begin, row_end, maps, stats


def fit_rows_in_processes(capture, options, workers, progress, sink):
    """Like :func:`fitter.fit.fit_rows` over the whole capture, in ``workers`` processes;
    each finished tile goes to ``sink.store`` (fitter.output).

    Returns the stats as fit_rows does; stats["timings"] read_s and fit_s are
    summed over workers (CPU seconds, not wall time) and
    stats["report_extra"]["parallel"] tells the processes, tiles and the
    largest peak memory of a worker.
    """
    parts = tiles(capture, options, workers=workers, per_worker=32)   # small tiles: the workers end together
    folder = str(Path(capture.folder).resolve())
    options = dataclasses.replace(options, threads=1, processes=1)
    context = multiprocessing.get_context("spawn")
    messages, cancel = context.Queue(), context.Event()
    stats = output.empty_stats()
    worker_peaks = []
    rows_done = {}                 # tile start -> rows of it fitted so far
    saved = os.environ.get("OPENBLAS_NUM_THREADS")
    os.environ["OPENBLAS_NUM_THREADS"] = "1"      # inherited by the spawned workers only
    try:
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker,
                                                      initargs=(messages, cancel))
    finally:
        if saved is None:
            os.environ.pop("OPENBLAS_NUM_THREADS", None)
        else:
            os.environ["OPENBLAS_NUM_THREADS"] = saved
    try:
        with _bare_main():
            pending = {pool.submit(_fit_tile, folder, r0, r1, options) for r0, r1 in parts}
        while pending:
            finished, pending = concurrent.futures.wait(pending, timeout=0.1,
                                                        return_when=concurrent.futures.FIRST_COMPLETED)
            _drain(messages, rows_done)
            for future in finished:
                r0, r1, maps, part = future.result()        # a worker's error is raised here
                sink.store(r0, maps)
                output.add_stats(stats, part)
                worker_peaks.append(part["peak_rss_mb"])
                rows_done[r0] = r1 - r0
            progress(min(capture.height, sum(rows_done.values())), capture.height, "fit")
    except BaseException:
        cancel.set()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    stats["report_extra"] = {"parallel": {"processes": workers, "tiles": len(parts),
                                          "worker_peak_rss_mb_max": round(max(worker_peaks), 1)}}
    return stats


@contextlib.contextmanager
def _bare_main():
    """Hide the caller's main module while workers start: ``spawn`` would re-run a
    script in each worker (and one without ``if __name__ == "__main__"`` would fit
    again there). The workers need only fitter, which they import by name."""
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is not None:
            sys.modules["__main__"] = main


def _drain(messages, rows_done):
    """Per-band progress messages (tile start, rows of it done) into rows_done."""
    while True:
        try:
            tile, done = messages.get_nowait()
        except queue_module.Empty:
            return
        rows_done[tile] = max(rows_done.get(tile, 0), done)
