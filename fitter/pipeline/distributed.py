"""Tile-parallel fits on Dask (``dask.distributed``): ``fit --scheduler ADDRESS`` or ``--workers N``.

The image is cut into tiles of whole row bands of the single-process band
partition (:func:`fitter.pipeline.band_rows`, from row 0), each tile is fitted by
:func:`fitter.pipeline.fit_rows` on a worker that opens the capture folder itself
(workers must see the same files: a shared disk), and the tiles are put
together in the client, which then runs the same whole-image finish as
:func:`fitter.pipeline.fit_capture`. Every band sees the same pixels as in a
single-process fit, so the maps are identical. Dask is imported lazily.
"""
from __future__ import annotations

import time
from pathlib import Path

from .. import fitting, formats
from . import sinks
from .options import RunOptions
from .rows import check_capture, fit_rows
from .workers import tiles
from ..progress import null_progress


def _fit_tile(capture_folder, row_begin, row_end, options, run):
    maps, stats = fit_rows(formats.load_capture(capture_folder), row_begin, row_end, options, overlap=False, run=run)
    return row_begin, row_end, maps, stats


def fit_capture_distributed(capture_dir, maps_dir=None, options=None, scheduler=None, workers=None,
                            tile_bands=None, progress=null_progress, processes=True, keep_maps=True, force=False,
                            run=None):
    """Like :func:`fitter.pipeline.fit_capture` (same maps, same report keys, the same
    ``keep_maps``), on a Dask cluster.

    scheduler: address of a running scheduler ("tcp://host:8786"), or a
    ``distributed.Client``; else a LocalCluster of ``workers`` workers
    (``processes=False``: threads in this process) is started and stopped here.
    """
    try:
        from dask import distributed
    except ImportError as exc:   # pragma: no cover - dask is in requirements.txt
        raise RuntimeError(f"tile-parallel fits need dask.distributed ({exc})") from None
    options = options or fitting.FitOptions()
    run_options = run or RunOptions()
    start = time.perf_counter()
    capture = formats.load_capture(capture_dir)
    if maps_dir is not None:
        formats.check_output_folder(maps_dir, capture.input_paths(), force)
    rings = fitting.prepare_rings(capture)   # the same checks before any work is sent
    check_capture(capture, run_options, workers or 1, keep_maps or maps_dir is None)

    def run(sink):
        cluster = None
        if isinstance(scheduler, distributed.Client):
            client, own_client = scheduler, False
        else:
            address = scheduler
            if address is None:
                cluster = distributed.LocalCluster(n_workers=workers or 2, threads_per_worker=1, processes=processes,
                                                   dashboard_address=None)
                address = cluster
            try:
                client, own_client = distributed.Client(address), True
            except OSError as exc:      # a wrong or unreachable scheduler address: the user's to fix
                if cluster is not None:
                    cluster.close()
                raise formats.InputError(f"{scheduler or 'local cluster'}: cannot reach the Dask scheduler "
                                         f"({' '.join(str(exc).split())})") from None
        try:
            count = len(client.scheduler_info().get("workers", {})) or (workers or 1)
            parts = tiles(capture, run_options, tile_bands, count)
            folder = str(Path(capture.folder).resolve())
            # Each worker resolves the backend itself (``auto``: its own libLLVM or NumPy).
            one_thread = RunOptions(chunk_pixels=run_options.chunk_pixels, threads=1, processes=1,
                                    backend=run_options.backend)
            futures = [client.submit(_fit_tile, folder, r0, r1, options, one_thread, pure=False) for r0, r1 in parts]
            stats = sinks.empty_stats()
            backends = set()
            done = 0
            for future in distributed.as_completed(futures):
                r0, r1, maps, part = future.result()
                sink.store(r0, maps)
                sinks.add_stats(stats, part)
                backends.add(part.get("backend", "numpy"))
                done += r1 - r0
                progress(done, capture.height, "fit")
        finally:
            if own_client:
                client.close()
            if cluster is not None:
                cluster.close()
        stats["timings"]["total_s"] = time.perf_counter() - start
        stats["report_extra"] = {"distributed": {"tiles": len(parts), "workers": count},
                                 "backend": {"name": "+".join(sorted(backends)), "requested": run_options.backend}}
        return stats

    return sinks.collect(capture, maps_dir, keep_maps, options, len(rings), run, force)
