"""Single-threaded BLAS for the duration of a dense solve.

The RNN kernel makes many small and medium BLAS/LAPACK calls per Newton step
(matrix-vector products, Cholesky factors of a few hundred rows). OpenBLAS
threads them by default; on a loaded machine (more runnable processes than
cores) its worker threads wait for each other at every call and a Newton step
can take a hundred times longer than on one thread. Like the other dense
solvers of the benchmark (DAQP, PIQP, quadprog), the RNN therefore runs on one
thread: :func:`single_threaded_blas` sets OpenBLAS' thread-local thread count
(``openblas_set_num_threads_local``, OpenBLAS ≥ 0.3.27) of the calling thread
to 1 and restores it afterwards. Without such an OpenBLAS loaded it does
nothing, and in a process whose OpenBLAS was loaded with
``OPENBLAS_NUM_THREADS=1`` (the default ``import qpbench`` sets) and found at
one thread on first use, it does nothing either: its ctypes calls would cost
a few microseconds per solve for no change (a thread count raised later, e.g.
by threadpoolctl, is then not lowered).
"""

from __future__ import annotations

import ctypes
import logging
import os

logger = logging.getLogger(__name__)

_SETTERS: list | None = None
#: The environment asked for one thread at start-up (BLAS reads it once, on load).
_ENV_SINGLE = os.environ.get("OPENBLAS_NUM_THREADS") == "1"
_SINGLE: bool | None = None  # every OpenBLAS found at one thread on first use


def _find_setters() -> list:
    """``openblas_set_num_threads_local`` of every OpenBLAS mapped into the process."""
    setters = []
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower()}
    except OSError:
        paths = set()
    for path in sorted(paths):
        if not path.startswith("/"):
            continue
        try:
            fn = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        fn.argtypes = [ctypes.c_int]
        fn.restype = ctypes.c_int
        setters.append(fn)
    logger.debug("BLAS thread-count setters found: %d", len(setters))
    return setters


def _setters() -> list:
    global _SETTERS
    if _SETTERS is None:
        import scipy.linalg.cython_blas  # noqa: F401  (the BLAS numba calls)

        _SETTERS = _find_setters()
    return _SETTERS


def blas_known_single() -> bool:
    """True once every OpenBLAS was found at one thread (single_threaded_blas then does nothing)."""
    return _SINGLE is True


class single_threaded_blas:  # noqa: N801 (used like a function, as a context manager)
    """Context manager: one BLAS thread in the calling thread, restored on exit.

    A few microseconds per use (one ctypes call per library on entry and on
    exit).
    """

    __slots__ = ("_old",)

    def __enter__(self) -> None:
        global _SINGLE
        if _SINGLE:
            self._old = None
            return
        self._old = [fn(1) for fn in _setters()]
        if _SINGLE is None:
            _SINGLE = _ENV_SINGLE and all(k == 1 for k in self._old)

    def __exit__(self, *exc: object) -> None:
        if self._old is None:
            return
        for fn, k in zip(_setters(), self._old, strict=True):
            fn(k)
