"""qpbench: the RHC quadratic programs of a Panda arm as a QP-solver benchmark."""

import os as _os

# The QPs here are small (n <= 84): multi-threaded BLAS only adds overhead, and on
# a loaded 2-core machine its spinning threads made a 210x210 eigvalsh 40x slower
# (456 ms vs 10 ms). Every solver is timed single-threaded; a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

from .solvers import register_solvers  # noqa: E402

__all__ = ["__version__", "register_solvers"]
