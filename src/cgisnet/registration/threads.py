"""One BLAS thread while registering: the matrices are small (hundreds of rows), and OpenBLAS's
threads spin on a busy core — a registration took 58 ms with numpy's default threads and 8.8 ms
with one, beside other work on 2 cores (docs/benchmarks.md)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

_CONTROLLER = None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Numpy's BLAS limited to one thread inside the block (threadpoolctl)."""
    global _CONTROLLER
    from threadpoolctl import ThreadpoolController

    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        yield
