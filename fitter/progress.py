"""Progress on stderr for long work: a bar on a terminal, nothing otherwise.

Callers that want the progress themselves (the Blender add-on draws it in
the panel) pass a callback ``report(done, total, label)`` instead; a callback
may raise :class:`Cancelled` to stop the work cleanly.
"""
from __future__ import annotations

import sys
import time


class Cancelled(Exception):
    """Raised by a progress callback to stop long work; outputs are not written."""


class Bar:
    def __init__(self, label="", quiet=False, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label = label
        self.start = time.perf_counter()
        self._last = 0.0

    def __call__(self, done, total, label=None):
        if not self.enabled:
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        label = label or self.label
        frac = done / total if total else 1.0
        filled = int(30 * frac)
        elapsed = now - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        self.stream.write(f"\r{label:<10} [{'#' * filled}{'.' * (30 - filled)}] {100 * frac:5.1f}%  {elapsed:6.1f}s  eta {eta:5.1f}s")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


def null_progress(done, total, label=None):
    return None
