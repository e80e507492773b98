"""qpbench: the RHC quadratic programs of a Panda arm as a QP-solver benchmark."""

__version__ = "0.1.0"

from .solvers import register_solvers

__all__ = ["__version__", "register_solvers"]
