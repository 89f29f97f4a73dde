"""Thread counts of the numerical libraries while the pipeline (or the ``register`` command) runs:
the same bytes wherever it runs.

CHOLMOD's supernodal factorisation (scikit-sparse, through the system OpenBLAS) splits its
dense blocks over the BLAS threads, and the partial sums add up in another order: one
registration of the demo fish with 2 BLAS threads and with 1 differs by 1e-12 after one
solve and by 2.4e-4 (of a unit-sized fish) once the closest-point iterations amplify it.
Measured (every combination of the four thread pools loaded in a registration, 1 or 2
threads each): only that BLAS changes the result; numpy's OpenBLAS, SciPy's and libgomp
do not.  At the demo's size the second thread saves nothing measurable (0.5-0.7 s per pose
either way on this 2-core machine).  A batch worker must not use every core either (N
workers x all cores oversubscribes the machine).  So, while a stage runs:

- every BLAS pool runs at :data:`BLAS_THREADS` = 1, serial or on any worker, and a BLAS
  first loaded meanwhile starts at 1 too (``OPENBLAS_NUM_THREADS`` and friends, read when
  the library loads): results are byte-identical whatever the core count or the workers;
- with ``share`` given (a worker's part of the cores), the OpenMP pools are capped at it.

From any thread: an OpenBLAS with its own pthreads pool has one process-wide thread count,
and threadpoolctl (3.5+) lets only one "controlling" thread change it, silently ignoring
the others until that thread calls ``clear_controlling_thread``.  :func:`pipeline_threads`
used to set the counts without ever clearing, so once the main thread had run a stage, a
stage run in another thread (a batch driver's task thread) left every OpenBLAS at its
default, 2 threads here: when the system OpenBLAS under CHOLMOD had been loaded outside the
pipeline (an ``estopmotion.register`` call in the same process), that thread's
registrations differed in their last bits (docs/benchmarks.md, "Batch, fifth round").  It
now takes control for the stage and hands it back, as ``threadpool_limits`` does.

The ``register`` command runs its registration inside :func:`pipeline_threads` as well
(issue 16): with the default 2 BLAS threads its pcow-5.8k result had a surface Hausdorff of
0.0264 against the 0.0240 that ``bench/register.py`` and ``reconstruct`` give at 1, and the
idle BLAS thread's spinning cost system time (docs/benchmarks.md, "Issue 16, registration speed").
"""
from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

BLAS_THREADS = 1
_ENV = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


@contextlib.contextmanager
def pipeline_threads(share: int | None = None) -> Iterator[None]:
    """Every BLAS at :data:`BLAS_THREADS` and, when ``share`` is given, every OpenMP pool at ``share``."""
    from threadpoolctl import ThreadpoolController

    saved_env = {k: os.environ.get(k) for k in _ENV}
    saved = []
    try:
        os.environ.update({k: str(BLAS_THREADS) for k in _ENV})
        libs = ThreadpoolController().lib_controllers
        _control(libs, take=True)
        for lib in libs:
            want = BLAS_THREADS if lib.user_api == "blas" else share
            if want is not None and lib.num_threads != want:
                saved.append((lib, lib.num_threads))
                lib.set_num_threads(max(1, int(want)))
        yield
    finally:
        for lib, n in reversed(saved):
            lib.set_num_threads(n)
        _control([lib for lib, _ in saved], take=False)
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _control(libs, *, take: bool) -> None:
    """Make this thread the one allowed to set the pthreads OpenBLAS counts (``take``), or give that back.

    threadpoolctl's ``clear_controlling_thread`` (OpenBLAS controllers only; absent before
    3.5, when any thread could set them): ``force`` when taking, since the count is
    process-wide and a stage must run at :data:`BLAS_THREADS` whichever thread last set it.
    """
    for lib in libs:
        clear = getattr(lib, "clear_controlling_thread", None)
        if clear is not None:
            clear(force=take)
