"""A whole capture fitted on this machine: in this process, or in worker processes
(:mod:`fitter.pipeline.workers`); the maps kept in memory or streamed to a maps folder.
"""

from __future__ import annotations

import dataclasses
import time

from .. import formats
from ..fitting.options import FitOptions
from ..fitting.rings import prepare_rings
from ..progress import null_progress
from . import gains, sinks, workers as workers_module
from .options import RunOptions
from .rows import check_capture, fit_rows, resolve_backend


def resolved_options(capture, options):
    """``options`` with what depends on the capture filled in: ``selection_channels`` 1 where the
    photographs are JPEG (their channels' errors are tied), else 3."""
    if options.selection_channels is not None:
        return options
    jpeg = any(str(file).lower().endswith((".jpg", ".jpeg")) for light in capture.lights for file, _ in light.sources)
    return dataclasses.replace(options, selection_channels=1 if jpeg else 3)


def fit_capture(capture_dir, maps_dir=None, options=None, progress=null_progress, keep_maps=True, force=False,
                run=None):
    """Fit a capture folder; write the maps folder atomically if ``maps_dir`` is given.

    Returns (WoodMaps, report dict). With a ``maps_dir`` and ``keep_maps=False``
    the maps are streamed to the folder band by band (fitter.pipeline.sinks.StreamSink:
    memory bounded by the band, not the image) and (None, report) is returned.
    ``progress(done, total, label)`` is called once per row band and may raise
    progress.Cancelled. ``maps_dir`` must pass :func:`formats.check_output_folder` (``force``);
    that is checked before any work. ``options``: the method (:class:`FitOptions`); ``run``: how it
    runs (:class:`RunOptions`: bands, threads, processes).
    """
    options = options or FitOptions()
    run_options = run or RunOptions()
    start = time.perf_counter()
    capture = capture_dir if isinstance(capture_dir, formats.Capture) else formats.load_capture(capture_dir)
    if maps_dir is not None:
        formats.check_output_folder(maps_dir, capture.input_paths(), force)
    options = resolved_options(capture, options)
    rings = prepare_rings(capture)
    workers = workers_module.worker_count(capture, run_options)
    requested = run_options.backend
    run_options, backend = resolve_backend(run_options, load=workers == 1)
    if workers > 1 and requested == "auto":
        # Each worker resolves auto itself (Dr.Jit where it loads there, else NumPy); the report
        # names what they used.
        run_options = dataclasses.replace(run_options, backend="auto")
    check_capture(capture, run_options, workers, keep_maps or maps_dir is None)
    options = gains.with_gains(capture, options, rings)

    def run(sink):
        if workers > 1:
            stats = workers_module.fit_rows_in_processes(capture, options, run_options, workers, progress, sink)
        else:
            stats = fit_rows(capture, 0, capture.height, options, progress, rings, sink=sink, run=run_options)[1]
        stats["timings"]["total_s"] = time.perf_counter() - start
        used = stats.pop("backends", None)
        if used:
            backend["name"] = "+".join(sorted(used))
        stats.setdefault("report_extra", {})["backend"] = backend
        return stats

    return sinks.collect(capture, maps_dir, keep_maps, options, len(rings), run, force)
