"""A capture fitted as a whole: row bands read and fitted (``rows``), in this process or in worker
processes (``workers``) or on a Dask cluster (``tiles``), the maps kept in memory or streamed to a maps
folder (``sinks``); ``local.fit_capture`` is the entry point. :class:`RunOptions` says how a fit runs
(bands, threads, processes), :class:`fitter.fitting.FitOptions` what it computes. Everything public is
re-exported here; the modules import each other directly, never this package.
"""
from __future__ import annotations

from .options import (
    RunOptions
)
from .rows import (
    BAND_BYTES_PER_SAMPLE, MAP_BYTES_PER_PIXEL, planned_memory, check_capture, band_rows, resolve_backend, fit_rows, read_orbit
)
from .sinks import (
    CHANNELS, EXTRA, SAMPLE_PIXELS, empty_maps, ReportStats, NO_SIGNAL_WARN_SHARE, signal_warnings, build_report,
    empty_stats, add_stats, collect, MemorySink, StreamSink
)
from .workers import (
    MIN_PIXELS, tiles, worker_count, peak_rss_mb, keep_freed_memory, fit_rows_in_processes
)
from .local import (
    fit_capture
)
