"""Thread settings for the numerical kernels.

The analysis runs many small dense factorisations (blocks of 40-100 states). On these, threaded BLAS spends
more time synchronising than computing, and on a shared 2-core machine it was 10-30x slower than one thread
(measured; see docs/speed.md). The command-line tools therefore pin BLAS to one thread
themselves, through threadpoolctl, so a user gets the fast path without setting environment variables.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from threadpoolctl import threadpool_limits


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Limit BLAS/LAPACK (OpenBLAS, MKL, BLIS) to one thread inside the block."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield
