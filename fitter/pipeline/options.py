"""How a fit runs, apart from what it computes (:class:`fitter.fitting.FitOptions`): the band size,
the threads of one process, the worker processes and the kernels' backend. None of them changes the maps
but the backend, whose maps agree with NumPy's to float32 rounding (see docs/kernels.md)."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class RunOptions:
    chunk_pixels: int = 8192          # pixels per row band (memory bound; small bands stay in cache)
    threads: int = 0                  # threads fitting bands in one process (0: up to 2, one per core)
    processes: int = 0                # worker processes (0: one per core for large captures, see pipeline.workers)
    backend: str = "numpy"            # the kernels (fitter.kernels): auto, numpy, llvm or cuda; fit and the add-on: auto
