"""Long work outside the operator: a worker thread for core calls, progress reporting,
the step-able jobs and the invoke()/modal() operator around them.

The core (``fitter``) never touches bpy, so it can run in a thread; the
operator's modal() drains the worker's progress on the main thread and is the
only place that writes Blender data. ESC sets ``cancel``; the next progress
call inside the core raises ``fitter.progress.Cancelled`` and nothing is written.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

import bpy

from .core import progress as core_progress
from .properties import run_state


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

@contextlib.contextmanager
def quiet_stdout():
    """In background runs, silence Blender's own stdout lines ("render | Saved: ...", one per frame)
    while inside; our progress lines go to stderr. Interactive sessions: no change."""
    if not bpy.app.background:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            try:
                yield
            finally:
                sys.stdout.flush()
                os.dup2(saved, 1)
    finally:
        os.close(saved)


def redraw(context):
    """Redraw the 3D Views and property editors (the panel's progress bar)."""
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type in ("VIEW_3D", "PROPERTIES"):
            area.tag_redraw()


class Job:
    """A step-able unit of work: ``step()`` advances it, ``state`` is (done, total, label)."""
    finished = False
    cancelled = False
    error = None
    result = None
    state = (0, 1, "")

    def step(self):
        raise NotImplementedError

    def cancel(self):
        raise NotImplementedError


class ThreadJob(Job):
    """Core work (no bpy) in a worker thread."""

    def __init__(self, function, **kwargs):
        self.worker = Worker(function, **kwargs).start()

    def step(self):
        self.state = self.worker.latest()
        if self.worker.running:
            return
        self.finished = True
        error = self.worker.error
        if isinstance(error, core_progress.Cancelled):
            self.cancelled = True
        elif error is not None:
            self.error = error
        else:
            self.result = self.worker.result

    def cancel(self):
        self.worker.cancel.set()


class GeneratorJob(Job):
    """Main-thread work (it touches bpy) cut into steps by ``yield (done, total, label)``."""

    def __init__(self, generator):
        self.generator = generator

    def step(self):
        try:
            self.state = next(self.generator)
        except StopIteration as stop:
            self.finished = True
            self.result = stop.value
        except Exception as exc:  # reported by the operator
            self.finished = True
            self.error = exc

    def cancel(self):
        self.generator.close()  # GeneratorExit inside: its finally blocks clean up
        self.finished = True
        self.cancelled = True


class LongOperator:
    """invoke()+modal() around ``start(context, params) -> Job``; execute() runs ``run()``.

    A mixin for an operator class that also has ``fail(context, exc)`` (operators._Settings).
    """
    _timer = None
    _job = None
    _params = None

    # Subclasses: prepare(context) -> params (main thread), start(context, params) -> Job,
    # run(context, params, progress) -> result (blocking), finish(context, params, result) -> message.

    def execute(self, context):
        try:
            params = self.prepare(context)
            reporter = StderrProgress(self.bl_label.lower()) if bpy.app.background else core_progress.null_progress
            result = self.run(context, params, reporter)
            message = self.finish(context, params, result)
        except core_progress.Cancelled:
            self.report({"WARNING"}, "cancelled")
            return {"CANCELLED"}
        except Exception as exc:
            return self.fail(context, exc)
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def invoke(self, context, event):
        settings = run_state(context)
        try:
            self._params = self.prepare(context)
            self._job = self.start(context, self._params)
        except Exception as exc:
            return self.fail(context, exc)
        settings.running = self.bl_idname
        settings.progress = 0.0
        settings.progress_label = "starting"
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel()
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not self._job.finished:
            self._job.step()
        done, total, label = self._job.state
        settings = run_state(context)
        settings.progress = 100.0 * done / total if total else 0.0
        settings.progress_label = f"{label} {done}/{total}"
        context.window_manager.progress_update(int(settings.progress))
        if context.workspace is not None:
            context.workspace.status_text_set(f"Woodscan {self.bl_label}: {settings.progress_label} "
                                              f"({settings.progress:.0f}%), ESC to cancel")
        redraw(context)
        if not self._job.finished:
            return {"RUNNING_MODAL"}
        return self._end(context)

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        settings = run_state(context)
        settings.running = ""
        settings.progress_label = ""
        redraw(context)
        job = self._job
        if job.cancelled:
            self.report({"WARNING"}, f"{self.bl_label} cancelled, nothing written")
            return {"CANCELLED"}
        if job.error is not None:
            return self.fail(context, job.error)
        try:
            message = self.finish(context, self._params, job.result)
        except Exception as exc:
            return self.fail(context, exc)
        settings.progress = 100.0
        self.report({"INFO"}, message)
        return {"FINISHED"}
