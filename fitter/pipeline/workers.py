"""Fits in worker processes on one machine: each worker reads and fits whole tiles of row bands.

Threads in one process share the GIL: with the main thread decoding images
and two threads fitting on 2 cores, every thread waits on the others and a
1024 x 1024 x 100 ``fit --fast`` ran about 1.4x slower than with two worker
processes, each decoding and fitting its own tiles one band after the other
(``tests/bench/fit_speed.py``). Workers read the capture folder from disk. The tiles are whole bands of the single-process
band partition (:func:`fitter.pipeline.band_rows`, from row 0), so every band sees
the same pixels as in a one-process fit and the maps are identical; the
parent puts the tiles together and runs the same whole-image finish.

Workers are started with ``spawn`` (safe beside OpenBLAS and OpenImageIO
threads) and use one BLAS thread each. Each has a pipe of its own: tiles go
out one at a time, progress (per band) and the tile's maps come back. An
error, Ctrl-C or a cancelling progress callback ends every worker at once
(SIGTERM, then SIGKILL, each join bounded) before the error is raised here.
Workers ignore Ctrl-C (a terminal sends it to them too; the parent handles
it) and die with the parent, even one killed by SIGKILL (see
:func:`_die_with_parent`). Inside Blender the fitter keeps to threads (see
:func:`worker_count`).
"""
from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import sys
import threading
import time
import traceback
import types
from pathlib import Path

from .. import formats
from . import sinks
from .options import RunOptions
from .rows import band_rows, fit_rows
from ..acquire.calibrate import BandSource
MIN_PIXELS = 1 << 18          # smaller captures fit in one process (starting workers costs ~0.5 s)
_worker = {}


def tiles(capture, run, tile_bands=None, workers=1, per_worker=4, max_pixels=1 << 18):
    """[(row_begin, row_end)] of whole bands; by default about ``per_worker`` tiles per
    worker, each of at most ``max_pixels`` (a tile's maps travel back whole)."""
    rows = band_rows(capture, run)
    bands = math.ceil(capture.height / rows)
    per_tile = tile_bands or max(1, min(math.ceil(bands / max(per_worker * workers, 1)),
                                        max_pixels // (rows * capture.width)))
    return [(b * rows, min(capture.height, (b + per_tile) * rows)) for b in range(0, bands, per_tile)]


def worker_count(capture, run):
    """Worker processes for a fit: ``run.processes`` if set, else one per core for
    captures of a quarter megapixel or more, but none (threads only) inside Blender,
    whose executable is not a plain Python interpreter."""
    if run.processes:
        return max(1, run.processes)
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


def _die_with_parent(parent_pid):
    """End this worker when the parent process dies, even by SIGKILL: on Linux the
    kernel sends SIGKILL (``PR_SET_PDEATHSIG``); elsewhere, and as a second line, a
    thread watches the parent's end of the start-up pipe and exits when it closes."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)          # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:                         # the parent died before that
        os._exit(1)
    parent = multiprocessing.parent_process()
    if parent is not None:
        def watch():
            parent.join()                                  # returns once the parent is gone
            os._exit(1)
        threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker_main(conn, parent_pid):
    """A worker: fit the tiles ``conn`` sends until it sends None or closes.

    Ctrl-C is the parent's to handle (it stops every worker), so workers ignore
    SIGINT: they start with it blocked (see :func:`_starting_workers`) and here
    ignore it, which also drops one that came in meanwhile."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _die_with_parent(parent_pid)
    keep_freed_memory()
    try:
        while True:
            task = conn.recv()
            if task is None:
                return
            conn.send(_run_tile(conn, *task))
    except (EOFError, OSError):                            # the parent has gone or closed the pipe
        os._exit(1)


def _run_tile(conn, folder, row_begin, row_end, options):
    """("done", row_begin, row_end, maps, stats), or ("error", exception, traceback text)."""
    try:
        return ("done",) + _fit_tile(conn, folder, row_begin, row_end, options)
    except Exception as exc:                               # noqa: BLE001 - every error goes back to the parent
        text = traceback.format_exc()
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:                                  # noqa: BLE001 - an exception that does not travel
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        return "error", exc, text


def _fit_tile(conn, folder, row_begin, row_end, options):
    options, run = options                                  # (FitOptions, RunOptions)
    def progress(done, total, label=None):
        conn.send(("progress", row_begin, done))           # rows of this tile fitted so far

    # One open capture per worker, its tiles in increasing rows: opening 100 images costs
    # ~70 ms, and PNG or JPEG rows decode only onwards from the last row read (reopened
    # per tile, a bracketed 1 MP capture took 128 s; kept open, 24 s against 29 s in one process).
    if _worker.get("folder") != folder:
        if "bands" in _worker:
            _worker["bands"].close()
        capture = formats.load_capture(folder)
        _worker.update(folder=folder, capture=capture, bands=BandSource(capture))
    maps, stats = fit_rows(_worker["capture"], row_begin, row_end, options, progress, overlap=False,
                           bands=_worker["bands"], run=run)
    stats["peak_rss_mb"] = peak_rss_mb()
    return row_begin, row_end, maps, stats


class _RemoteTraceback(Exception):
    """The traceback of an error in a worker (the ``__cause__`` of the error raised here)."""

    def __str__(self):
        return self.args[0]


class _Worker:
    """A worker process and this process's end of its pipe (tiles out; progress and results back)."""

    def __init__(self, context):
        self.conn, self._child_conn = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(self._child_conn, os.getpid()),
                                       name="woodscan-fit-worker", daemon=True)
        self.started = False
        self.tile = None

    def start(self):
        self.process.start()
        self.started = True
        self._child_conn.close()                           # a worker's death now reads as end of file here

    def give(self, todo, folder, options):
        """Send the next tile of ``todo``, if any, to this idle worker."""
        if todo and self.tile is None:
            self.tile = todo.pop(0)
            try:
                self.conn.send((folder,) + self.tile + (options,))
            except OSError:
                self._died()

    def receive(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self._died()

    def _died(self):
        self.process.join(1.0)
        code = self.process.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        raise RuntimeError(f"a fit worker process (pid {self.process.pid}) stopped unexpectedly ({how})") from None


@contextlib.contextmanager
def _starting_workers():
    """Around starting workers: one BLAS thread each; no caller's main module (``spawn``
    would re-run a script in each worker, and one without ``if __name__ == "__main__"``
    would fit again there; the workers need only fitter, which they import by name); and
    Ctrl-C held back. A worker starts with SIGINT blocked (the mask goes through fork and
    exec), so that Ctrl-C cannot break its imports; a KeyboardInterrupt here, half-way
    through starting one, would leave it to fail reading its start-up data (a traceback):
    one that comes meanwhile is raised once the workers have started."""
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()      # it unblocks SIGINT when it starts: start it before the block
    saved = os.environ.get("OPENBLAS_NUM_THREADS")
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    held = []
    handler = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or handler is None:
        handler = None          # Ctrl-C raises only in the main thread; None: a handler not set from Python
    else:
        signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    blocked = hasattr(signal, "pthread_sigmask")
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        if blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        if handler is not None:
            signal.signal(signal.SIGINT, handler)
        if main is not None:
            sys.modules["__main__"] = main
        if saved is None:
            os.environ.pop("OPENBLAS_NUM_THREADS", None)
        else:
            os.environ["OPENBLAS_NUM_THREADS"] = saved
    if held:
        signal.raise_signal(signal.SIGINT)                     # as it would have been handled


def _stop(pool, wait=True):
    """End every worker of ``pool``: asked to (``wait``), else at once; in every case
    within a few seconds (SIGTERM, then SIGKILL), and joined, so none is left behind."""
    started = [worker for worker in pool if worker.started]
    if wait:
        for worker in started:
            with contextlib.suppress(OSError):
                worker.conn.send(None)
        deadline = time.monotonic() + 5.0
        for worker in started:
            worker.process.join(max(0.0, deadline - time.monotonic()))
    for end in ("terminate", "kill"):
        alive = [worker.process for worker in started if worker.process.is_alive()]
        for process in alive:
            with contextlib.suppress(OSError):
                getattr(process, end)()
        deadline = time.monotonic() + 2.0
        for process in alive:
            process.join(max(0.0, deadline - time.monotonic()))
    for worker in pool:
        worker.conn.close()
        if worker.started and not worker.process.is_alive():
            worker.process.close()
        elif not worker.started:
            worker._child_conn.close()


def fit_rows_in_processes(capture, options, run, workers, progress, sink):
    """Like :func:`fitter.pipeline.fit_rows` over the whole capture, in ``workers`` processes;
    each finished tile goes to ``sink.store`` (fitter.pipeline.sinks).

    Returns the stats as fit_rows does; stats["timings"] read_s and fit_s are
    summed over workers (CPU seconds, not wall time) and
    stats["report_extra"]["parallel"] tells the processes, tiles and the
    largest peak memory of a worker. On any error, Ctrl-C or a cancelling
    ``progress`` every worker is stopped at once before the error is raised.
    """
    parts = tiles(capture, run, workers=workers, per_worker=32)   # small tiles: the workers end together
    todo = list(parts)                                                  # in increasing rows
    folder = str(Path(capture.folder).resolve())
    options = (options, RunOptions(chunk_pixels=run.chunk_pixels, threads=1, processes=1,   # one thread a worker
                                   backend=run.backend))
    context = multiprocessing.get_context("spawn")
    stats = sinks.empty_stats()
    worker_peaks = []
    rows_done = {}                 # tile start -> rows of it fitted so far
    pool = []
    try:
        with _starting_workers():
            for _ in range(min(workers, len(parts))):
                pool.append(_Worker(context))
                pool[-1].start()
        for worker in pool:
            worker.give(todo, folder, options)
        while any(worker.tile is not None for worker in pool):
            busy = [worker for worker in pool if worker.tile is not None]
            ready = multiprocessing.connection.wait([worker.conn for worker in busy], timeout=0.1)
            for worker in busy:
                while worker.conn in ready and worker.tile is not None and worker.conn.poll():
                    message = worker.receive()
                    if message[0] == "progress":
                        rows_done[message[1]] = max(rows_done.get(message[1], 0), message[2])
                    elif message[0] == "error":
                        error = message[1]
                        error.__cause__ = _RemoteTraceback(message[2])
                        raise error
                    else:
                        _, r0, r1, maps, part = message
                        worker.tile = None
                        worker.give(todo, folder, options)      # it fits the next tile while this one is stored
                        sink.store(r0, maps)
                        sinks.add_stats(stats, part)
                        stats.setdefault("backends", set()).add(part.get("backend", "numpy"))
                        worker_peaks.append(part["peak_rss_mb"])
                        rows_done[r0] = r1 - r0
            progress(min(capture.height, sum(rows_done.values())), capture.height, "fit")
    except BaseException:
        _stop(pool, wait=False)
        raise
    _stop(pool)
    stats["report_extra"] = {"parallel": {"processes": len(pool), "tiles": len(parts),
                                          "worker_peak_rss_mb_max": round(max(worker_peaks), 1)}}
    return stats
