"""Keep scipy's BLAS single-threaded while the engine works.

The engine's linear algebra is small (hundreds of points), where BLAS threads only add
overhead; worse, OpenBLAS worker threads spinning beside torch's made every L-BFGS-B step of
a hyperparameter fit about four times slower on a 2-core machine (measured: 11.8 s against
2.7 s for one NARGP fit). torch's own pool is left as the caller set it.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from functools import lru_cache

from threadpoolctl import ThreadpoolController


@lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def single_threaded_blas() -> AbstractContextManager:
    """Context manager limiting the BLAS libraries loaded in this process to one thread."""
    return _controller().limit(limits=1, user_api="blas")
