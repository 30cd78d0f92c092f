"""Thread pools of the numerical libraries: one BLAS and one OpenCV thread per process by default.

tagvio's linear algebra is many small matrices (a marginal prior of 30-150 columns, a corner
factor's 112 x 6 Jacobians, 2 x 2 KLT systems). OpenBLAS (numpy's, and OpenCV's own copy) splits
each call over all cores and its worker threads spin while waiting; beside the other process of a
``tags+vo`` run, or any other load, that costs far more than it gains. Measured on the 2-core CI
machine at load ~4: ``numpy.linalg.eigh`` of a 32 x 32 marginal 12 ms with two BLAS threads, 0.1
ms with one; a tags-only MHE update 39 ms -> 12.6 ms (``docs/estimator.md``, "Speed").

:func:`limit_blas_threads` applies the limit through ``threadpoolctl`` to every BLAS library
loaded in the process, and to OpenCV's own pool (``cv2.setNumThreads``: in the matching process
it competed with the estimator for the two cores, 1.00x -> 1.20x real time on 10 s). An explicit
``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS`` in the environment wins
(nothing is changed); ``TAGVIO_BLAS_THREADS`` sets the number tagvio uses. The pipeline
(``tagvio run``, ``tagvio demo``, the matching process) calls it; library users call it
themselves if they want it.
"""

from __future__ import annotations

import os

from tagvio.errors import ConfigError

__all__ = ["blas_threads_from_env", "limit_blas_threads"]

_USER_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_KEEP: list[object] = []  # the active limiter (a limit stays until the process ends)


def blas_threads_from_env(environ: dict[str, str] | None = None) -> int | None:
    """The thread count tagvio should set: None when the user set a BLAS variable themselves,
    else ``TAGVIO_BLAS_THREADS`` (a positive integer) or 1."""
    env = os.environ if environ is None else environ
    if any(env.get(k) for k in _USER_ENV):
        return None
    raw = env.get("TAGVIO_BLAS_THREADS", "").strip()
    if not raw:
        return 1
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"TAGVIO_BLAS_THREADS must be a positive integer, got {raw!r}")
    return n


def limit_blas_threads(n: int | None = None) -> int | None:
    """Limit the BLAS libraries loaded in this process (numpy's, OpenCV's, scipy's) and OpenCV's
    thread pool to ``n`` threads (default: :func:`blas_threads_from_env`). Returns the limit
    applied, or None when the environment already sets one (then nothing changes)."""
    if n is None:
        n = blas_threads_from_env()
        if n is None:
            return None
    if n < 1:
        raise ConfigError(f"BLAS threads must be a positive integer, got {n}")
    import cv2  # (load the libraries whose pools are limited)
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    _KEEP[:] = [threadpool_limits(limits=n, user_api="blas")]
    cv2.setNumThreads(n)  # OpenCV's own pool (parallel_for in remap, pyramids, KLT), likewise
    return n
