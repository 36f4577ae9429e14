"""Run the engine's numerics on one thread.

The engine's linear algebra is small (hundreds of points), where extra threads only add
overhead; worse, OpenBLAS worker threads spinning beside torch's made every L-BFGS-B step of
a hyperparameter fit about four times slower on a 2-core machine (measured: 11.8 s against
2.7 s for one NARGP fit; a bare scipy L-BFGS-B solve 55 ms against 2.5 ms). One thread also
fixes the order of floating-point reductions, so proposals do not depend on how many threads
the calling process happens to use.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from functools import lru_cache

import torch
from threadpoolctl import ThreadpoolController


@lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def single_threaded_blas() -> AbstractContextManager:
    """Context manager limiting the BLAS libraries loaded in this process to one thread."""
    return _controller().limit(limits=1, user_api="blas")


@contextmanager
def single_threaded() -> Iterator[None]:
    """BLAS and torch's intra-op pool on one thread for the duration; restored afterwards."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with single_threaded_blas():
            yield
    finally:
        torch.set_num_threads(previous)
