"""A toy solver added the way a permanent one is: one module, one registry entry.

The solve function wraps quadprog; the entry gives its tolerance options, colour and
marker, and the generic session (no ``session``). In the package the entry would be a
line of ``SOLVERS`` in ``qpbench/solvers/settings.py``; here the test loads this module
through ``QPBENCH_SOLVER_MODULES``, so that the worker processes see it too.
"""

from __future__ import annotations

from typing import Any

import qpsolvers
from qpsolvers import Problem, Solution

from qpbench.solvers.settings import SolverInfo, add_solver


def toy_solve_problem(
    problem: Problem, initvals: Any = None, verbose: bool = False, **settings: Any
) -> Solution:
    """quadprog under another name (tolerances ignored: an active-set method)."""
    return qpsolvers.solve_problem(problem, "quadprog")


add_solver(
    SolverInfo(
        "toy",
        lambda eps: {},
        warm_start=False,
        solve="tests.toy.toy_solver:toy_solve_problem",
        color="#117733",
        marker="X",
    )
)
