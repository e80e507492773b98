"""The QP solver inside the closed loop: any qpsolvers solver, or the reference.

The name ``"reference"`` means :func:`qpbench.solvers.reference.solve_reference`: the
first solver of its chain whose KKT residuals are all at most 1e-9.

Every other solver runs as an MPC loop runs it: through a persistent session
(:func:`qpbench.sessions.open_session`, one per QP shape, so the relaxed QP
without (9e) has its own), warm-started from the previous step's primal-dual
solution, as it is by default (:class:`~qpbench.sessions.WarmStarter`, whose
``shifted`` mode uses the controller's layout, set by :meth:`LoopSolver.reset`). With
``warm_start=False`` every step is a cold ``qpsolvers`` call.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from qpsolvers import Problem, Solution, solve_problem

from qpbench.schemes.layout import with_equalities
from qpbench.sessions import (
    HorizonLayout,
    Session,
    SessionError,
    Shape,
    WarmStarter,
    open_session,
)
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
from qpbench.solvers.reference import solve_reference

logger = logging.getLogger(__name__)

REFERENCE = "reference"


@dataclass
class LoopOutcome:
    """One solve in the loop.

    Attributes
    ----------
    solution
        What the solver returned.
    accepted
        Whether the solution is used (found, finite, right size).
    status
        A short word: the solver's status if it gives one.
    runtime
        Wall time of the solve call [s]; for a session, its data update + solve.
    solver
        Which solver produced it (for ``reference``, the one accepted).
    setup
        Time spent opening a session at this step [s] (0 if none was opened).
    """

    solution: Solution
    accepted: bool
    status: str
    runtime: float
    solver: str
    setup: float = 0.0


@dataclass
class LoopSolver:
    """A solver with its settings, warm-started from the previous step.

    Parameters
    ----------
    name
        A qpsolvers solver name, or ``"reference"``.
    settings
        Keyword settings passed to the solver.
    warm_start
        Run through a session, warm-started from the previous step's solution
        (for ``reference``: its x as initial values).
    warm_mode
        ``"unshifted"`` (default, :data:`~qpbench.sessions.warm_start.DEFAULT_WARM_MODE`)
        or ``"shifted"``.
    layout
        Horizon layout of the controller's QPs (set by :meth:`reset`).
    """

    name: str = REFERENCE
    settings: dict[str, Any] = field(default_factory=dict)
    warm_start: bool = True
    warm_mode: str = DEFAULT_WARM_MODE
    layout: HorizonLayout | None = None
    _sessions: dict[Shape, Session] = field(default_factory=dict, repr=False, compare=False)

    def reset(self, layout: HorizonLayout | None = None) -> None:
        """Close the sessions of a previous run and set the layout of the next one."""
        for session in self._sessions.values():
            session.close()
        self._sessions.clear()
        self.layout = layout

    def _session_solve(
        self, problem: Problem, previous: Solution | None
    ) -> tuple[Solution, float, float]:
        """Solve through the session of the problem's shape: (solution, step time, setup)."""
        shape = Shape.of(problem)
        setup = 0.0
        session = self._sessions.get(shape)
        if session is None:
            session = open_session(self.name, problem, self.settings)
            self._sessions[shape] = session
            setup = session.timing.setup
        layout = None
        if self.layout is not None:
            layout = with_equalities(self.layout, shape.n_eq)
        warm = WarmStarter(self.warm_mode, layout)(previous, problem)
        try:
            solution = session.solve(problem, warm)
        except SessionError:  # a structure the session cannot take: reopen on it
            session.close()
            session = open_session(self.name, problem, self.settings)
            self._sessions[shape] = session
            setup += session.timing.setup
            solution = session.solve(problem, warm)
        return solution, session.timing.step, setup

    @property
    def label(self) -> str:
        """Name with settings, for records and reports."""
        if not self.settings:
            return self.name
        inner = ",".join(f"{k}={v}" for k, v in sorted(self.settings.items()))
        return f"{self.name}[{inner}]"

    def solve(self, problem: Problem, previous: Solution | None) -> LoopOutcome:
        """Solve one QP; never raises for a solver failure."""
        init = previous if (self.warm_start and previous is not None) else None
        initvals = None
        if init is not None and init.x is not None and init.x.shape == problem.q.shape:
            initvals = init.x
        start = time.perf_counter()
        solver = self.name
        session_time: float | None = None
        setup = 0.0
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if self.name == REFERENCE:
                    ref = solve_reference(problem, initvals=initvals)
                    solution, solver = ref.solution, ref.solver
                    status = "solved" if ref.accepted else "failed"
                    found = ref.accepted
                elif self.warm_start:
                    solution, session_time, setup = self._session_solve(problem, init)
                    found = bool(solution.found)
                    extras = solution.extras or {}
                    status = str(extras.get("status", "found" if found else "failed"))
                else:
                    solution = solve_problem(problem, solver=self.name, **self.settings)
                    found = bool(solution.found)
                    status = str(solution.extras.get("status", "found" if found else "failed"))
        except Exception as exc:  # a crashing solver is a failed step, not a crash
            logger.warning("solver %s raised %s: %s", self.name, type(exc).__name__, exc)
            solution = Solution(problem)
            found = False
            status = "error"
        runtime = time.perf_counter() - start if session_time is None else session_time
        x = solution.x
        accepted = (
            found and x is not None and x.shape == problem.q.shape and bool(np.all(np.isfinite(x)))
        )
        if found and not accepted:
            status = "invalid"
        return LoopOutcome(solution, accepted, status, runtime, solver, setup)
