"""The session interface shared by every solver adapter.

An MPC loop keeps each solver's workspace from one step to the next, updates
only the data (P's values, q, the bounds) and warm-starts from the previous
step's primal-dual solution (as it is, or shifted by one step along the horizon:
:mod:`qpbench.sessions.warm_start`). A
:class:`Session` is that, for one solver::

    session = open_session("osqp", first_problem, settings)
    for problem, warm in steps:
        solution = session.solve(problem, warm)   # data update + solve, timed
    session.close()

Conventions (those of qpsolvers): ``x`` the primal, ``y`` the multipliers of
``Ax = b``, ``z`` those of ``Gx <= h`` (``z >= 0``), ``z_box`` those of
``lb <= x <= ub`` (positive at the upper bound, negative at the lower one).
The problems of one chain share their sparsity pattern and sizes; a session may
assume it and must raise :class:`SessionError` if they change.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.errors import QPBenchError

logger = logging.getLogger(__name__)


class SessionError(QPBenchError):
    """A session cannot take this problem (sizes or pattern changed, bad warm start)."""


@dataclass(frozen=True)
class WarmStart:
    """Initial primal and dual values for one solve; any part may be missing.

    Attributes
    ----------
    x
        Primal guess, shape ``(n,)``.
    y
        Multipliers of ``Ax = b``, shape ``(n_eq,)``.
    z
        Multipliers of ``Gx <= h``, shape ``(n_ineq,)``.
    z_box
        Multipliers of ``lb <= x <= ub``, shape ``(n,)``.
    checked
        True when every part is known to fit the problem it is given for and to be
        finite (as :func:`~qpbench.sessions.warm_start.warm_from_solution` and
        ``shift`` make them): the session then takes the parts as they are, without
        checking them again inside its timed call.
    origin
        The solution whose values every part holds, unchanged and complete (an
        unshifted warm start from it); None otherwise. A session whose last result
        is that very object keeps its own state instead of loading the values (the
        same test as comparing them bit for bit, at no cost).
    """

    x: np.ndarray | None = None
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None
    checked: bool = False
    origin: object | None = field(default=None, repr=False)


@dataclass
class SessionTiming:
    """Where a session's time went [s], from ``time.perf_counter``.

    Attributes
    ----------
    setup
        Opening the session (factorizations, workspace), once per chain.
    update
        The last data update (what the loop pays before the solve).
    solve
        The last solve call.
    """

    setup: float = 0.0
    update: float = 0.0
    solve: float = 0.0

    @property
    def step(self) -> float:
        """What the loop pays per step: update + solve [s]."""
        return self.update + self.solve


class Session(Protocol):
    """A solver's persistent workspace over a chain of QPs with the same structure."""

    #: Solver name, as in the results table.
    name: str
    #: True when the adapter keeps the solver's native workspace; False when it
    #: calls the solver afresh per step (through qpsolvers or a fresh setup).
    native: bool
    #: Timing of the last call and of the setup.
    timing: SessionTiming

    def solve(self, problem: Problem, warm: WarmStart | None = None) -> Solution:
        """Update the workspace to ``problem`` and solve from ``warm``.

        A failed solve is data (``found=False``), not an exception.
        """
        ...

    def close(self) -> None:
        """Release the native workspace."""
        ...


@dataclass
class SessionSpec:
    """What :func:`qpbench.sessions.open_session` needs to open one.

    Attributes
    ----------
    solver
        Solver name (``osqp``, ``proxqp``, ...).
    settings
        The solver's own options (tolerances, time limit) for every solve.
    extras
        Adapter-specific data, e.g. the stage structure of a sparse problem.
    """

    solver: str
    settings: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)
