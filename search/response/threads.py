"""One BLAS thread inside the fits, whatever the machine's load (`threadpoolctl`, docs/method.md section 11).

The fits are many small dense factorisations (SVDs, QRs of a few hundred
columns); BLAS threads there compete with the batched engine's simulation
threads for the same cores and, under load, slow a fit 10-20x. `one_blas_thread`
limits every BLAS library loaded in the process to one thread for a `with`
block and restores the previous limits after it.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any


def one_blas_thread() -> AbstractContextManager[Any]:
    """A context manager: BLAS at one thread inside, the previous limits restored on exit."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")
