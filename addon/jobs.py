"""Long work outside the operator: a worker thread for core calls, progress reporting.

The core (``fitter``) never touches bpy, so it can run in a thread; the
operator's modal() drains the worker's progress on the main thread and is the
only place that writes Blender data. ESC sets ``cancel``; the next progress
call inside the core raises ``fitter.progress.Cancelled`` and nothing is written.
"""
from __future__ import annotations

import sys
import threading
import time

from .core import progress as core_progress


class Worker:
    """Run ``function(**kwargs, progress=callback)`` in a daemon thread."""

    def __init__(self, function, **kwargs):
        self.function = function
        self.kwargs = kwargs
        self.cancel = threading.Event()
        self.result = None
        self.error = None
        self.state = (0, 1, "start")
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="woodscan-worker", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def progress(self, done, total, label=None):
        if self.cancel.is_set():
            raise core_progress.Cancelled()
        with self._lock:
            self.state = (done, total, label or "")

    def latest(self):
        with self._lock:
            return self.state

    @property
    def running(self):
        return self._thread.is_alive()

    def join(self, timeout=None):
        self._thread.join(timeout)

    def _run(self):
        try:
            self.result = self.function(progress=self.progress, **self.kwargs)
        except BaseException as exc:  # handed to the main thread, which reports it
            self.error = exc


class StderrProgress:
    """Progress lines on stderr for background runs: ``woodscan fit: 12/32 fit``, every 10%."""

    def __init__(self, name, stream=None):
        self.name = name
        self.stream = stream or sys.stderr
        self._last_tenth = -1
        self._start = time.perf_counter()

    def __call__(self, done, total, label=None):
        tenth = int(10 * done / total) if total else 10
        if tenth == self._last_tenth and done < total:
            return
        self._last_tenth = tenth
        elapsed = time.perf_counter() - self._start
        self.stream.write(f"woodscan {self.name}: {done}/{total} {label or ''} ({elapsed:.1f}s)\n")
        self.stream.flush()
