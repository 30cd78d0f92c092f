"""One BLAS thread per process unless the environment sets it (tagvio.threads)."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_info

from tagvio.errors import ConfigError
from tagvio.threads import blas_threads_from_env, limit_blas_threads


def test_environment_decides_the_thread_count() -> None:
    assert blas_threads_from_env({}) == 1
    assert blas_threads_from_env({"TAGVIO_BLAS_THREADS": "3"}) == 3
    assert blas_threads_from_env({"OPENBLAS_NUM_THREADS": "4", "TAGVIO_BLAS_THREADS": "3"}) is None
    assert blas_threads_from_env({"OMP_NUM_THREADS": "2"}) is None
    with pytest.raises(ConfigError, match=r"TAGVIO_BLAS_THREADS must be a positive integer, got 'two'"):
        blas_threads_from_env({"TAGVIO_BLAS_THREADS": "two"})
    with pytest.raises(ConfigError, match=r"got '0'"):
        blas_threads_from_env({"TAGVIO_BLAS_THREADS": "0"})


def test_limit_applies_to_every_blas_library() -> None:
    import os

    try:
        n = max(2, os.cpu_count() or 2)
        assert limit_blas_threads(n) == n
        blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
        assert len(blas) >= 2  # numpy's and OpenCV's OpenBLAS at least
        assert limit_blas_threads(1) == 1
        assert all(i["num_threads"] == 1 for i in threadpool_info() if i["user_api"] == "blas")
    finally:
        limit_blas_threads()
