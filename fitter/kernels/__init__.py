"""The fit's hot stages as kernels with one interface and two implementations (issue 18).

``numpy_backend`` is the reference: it composes the array code of :mod:`fitter.fitting` and runs
wherever NumPy does (Blender included). ``drjit_backend`` fuses each stage into one Dr.Jit kernel,
on the CPU (``llvm``, needs libLLVM 19) or on an NVIDIA GPU (``cuda``). The stages and their
arguments (shapes: ``P`` pixels, ``n`` lights; ``(P or 1, ...)`` arrays may be shared by all pixels):

- ``lobe(s_in, s_out, azimuth, elevation, log_beta)`` -> lobe, psi_h (P, n) float32;
- ``colour_sums(s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None)`` -> the sums of
  the colour solve with f = T lobe, d = T / pi: ff, df (P,), fy (P, 3) float64;
- ``width_sums(..., elevation, betas, weights=None)``: the same for several widths at one axis;
- ``lm_system(s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None)`` -> gram (P, 5, 5)
  and moments (P, 5, 3) float64 of the basis (T dlobe/d(az, el, log beta), d, f);
- ``signal_stats(signal, t_io, weights=None)`` -> grey (P, n) float32, energy (P, 3), dd (P,), dy (P, 3);
- ``irls_sums(x, weight, log_y)`` -> the IRLS's moments s (5, P) and t (3, P);
- ``point_geometry(lights, positions, camera, ior, coat_roughness, coat_weight, normal=None)`` ->
  s_in (P, n, 3), s_out (P, 3), t_io (P, n), coat (P, n) for point LEDs.

``weights`` (P, n): per-sample weights of every sum (None: 1); ``normal`` (P, 3): the surface normal of
each pixel (None: +z); both give today's results exactly when left out.

A backend is chosen per process by :func:`using` (the fit does it from ``RunOptions.backend``):
``auto`` takes Dr.Jit LLVM when drjit imports and libLLVM 19 loads, NumPy otherwise.
"""
from __future__ import annotations

import contextlib
import threading

from .base import BackendUnavailable

NAMES = ("auto", "numpy", "llvm", "cuda")


_lock = threading.Lock()
_loaded = {}
_active = None
_threads = 1
_pool_users = 0           # fits inside using() on a Dr.Jit LLVM backend now (their pool size is restored after)
_pool_before = None


def load(name):
    """The backend ``name`` (numpy, llvm, cuda or auto), loaded once per process. Raises
    :class:`BackendUnavailable` with the reason for a named one that cannot run here."""
    if name not in NAMES:
        raise BackendUnavailable(f"unknown backend {name!r} (choose from {', '.join(NAMES)})")
    if name == "auto":
        try:
            return load("llvm")
        except BackendUnavailable:
            return load("numpy")
    with _lock:
        if name not in _loaded:
            if name == "numpy":
                from . import numpy_backend
                _loaded[name] = numpy_backend.NumpyBackend()
            else:
                from . import drjit_backend
                try:
                    _loaded[name] = drjit_backend.DrJitBackend(name)
                except BackendUnavailable as exc:
                    _loaded[name] = exc
        found = _loaded[name]
    if isinstance(found, Exception):
        raise found
    return found


def probe(name):
    """The backend ``name`` would resolve to, without loading Dr.Jit where that can be helped: for
    ``llvm`` and ``auto`` the check is that drjit is installed and a libLLVM 19 is found (a parent
    process whose workers do the fitting need not hold libLLVM's ~60 MB itself). Returns
    (name, description); raises :class:`BackendUnavailable` as :func:`load` does."""
    if name in _loaded or name in ("numpy", "cuda") or name not in NAMES:
        backend = load(name)
        return backend.name, backend.description
    import importlib.util
    from ..mitsuba.variants import configure_llvm
    path = configure_llvm()
    if importlib.util.find_spec("drjit") is not None and path is not None:
        return "llvm", f"drjit llvm ({path})"
    if name == "auto":
        return "numpy", load("numpy").description
    return load("llvm").name, ""            # raises with the reason


def available(name):
    """(True, '') if backend ``name`` runs here, else (False, why)."""
    try:
        load(name)
    except BackendUnavailable as exc:
        return False, str(exc)
    return True, ""


def active():
    """The backend in use in this process (NumPy unless :func:`using` says otherwise)."""
    return _active or load("numpy")


def set_threads(count):
    """Threads of the Dr.Jit backends in this process: one per worker process (the default)."""
    global _threads
    _threads = max(1, int(count))
    for backend in _loaded.values():
        if hasattr(backend, "set_threads"):
            backend.set_threads(_threads)


@contextlib.contextmanager
def using(name, threads=None):
    """Run the enclosed code on backend ``name`` (or a backend object); yields the backend. Dr.Jit's
    thread pool is Mitsuba's too: its size is put back on the way out (a Mitsuba render in a process
    whose pool was left at one thread deadlocks in drjit 1.5)."""
    global _active, _pool_users, _pool_before, _threads
    backend = load(name) if isinstance(name, str) else name
    pooled = hasattr(backend, "thread_count") and backend.thread_count() is not None
    if pooled:
        with _lock:            # several fitting threads: the first in saves the size, the last out restores it
            if _pool_users == 0:
                _pool_before = backend.thread_count()
            _pool_users += 1
    if threads is not None:
        _threads = max(1, int(threads))
    if hasattr(backend, "set_threads"):                 # this backend only: a NumPy fit leaves the pool alone
        backend.set_threads(_threads)
    saved, _active = _active, backend
    try:
        yield backend
    finally:
        _active = saved
        if pooled:
            with _lock:
                _pool_users -= 1
                if _pool_users == 0:
                    backend.set_threads(_pool_before)
