"""ProxQP session: a dense ``proxsuite.proxqp.dense.QP``, ``init`` once, then ``update``.

API: https://simple-robotics.github.io/proxsuite/ (Python ``proxqp.dense.QP``).
The model is ``min ½xᵀHx + gᵀx`` s.t. ``Ax = b``, ``l ≤ Cx ≤ u`` and, with
``box_constraints=True``, ``l_box ≤ x ≤ u_box``. Here ``H = P``, ``g = q``,
``C = G`` with ``l = -∞``, ``u = h``, and qpsolvers' bounds go to proxsuite's
native box (not folded into C as qpsolvers does).

Box convention of proxsuite: with ``box_constraints=True`` the multiplier
vector ``z`` has ``n_in + n`` entries, the rows of C first, then the box; each
is ``z_upper - z_lower`` (positive at an upper bound, negative at a lower one),
which is qpsolvers' sign for ``z`` and ``z_box``.

Initial guess, as proxsuite recommends for a sequence of QPs:
``WARM_START_WITH_PREVIOUS_RESULT`` when the warm start is the workspace's own
last result (the unshifted warm start, or none after the first solve): the
workspace then also keeps its proximal parameters, and a mid-path experiment
step takes about 4 iterations instead of 12 with the same point passed in;
``InitialGuess.WARM_START`` and ``solve(x, y, z)`` for any other warm start
(the shifted one); proxsuite's default (``EQUALITY_CONSTRAINED_INITIAL_GUESS``,
as in a cold qpsolvers call) at the first solve without one.

``update`` keeps the preconditioner of the first problem
(``update_preconditioner=False``, proxsuite's default): computing it is part
of the setup cost a session saves.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.sessions._common import BaseSession, as_dense, box_bounds, copy_or_none, warm_parts
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)

_INFO = ("iter", "iter_ext", "run_time", "setup_time", "solve_time", "status", "mu_updates")


class ProxQPSession(BaseSession):
    """A native dense ProxQP workspace."""

    name = "proxqp"
    native = True

    def _data(self, problem: Problem) -> dict[str, np.ndarray | None]:
        lb, ub = box_bounds(problem)
        h = None if problem.h is None else np.asarray(problem.h, dtype=float)
        return {
            "H": as_dense(problem.P),
            "g": np.asarray(problem.q, dtype=float),
            "A": as_dense(problem.A),
            "b": None if problem.b is None else np.asarray(problem.b, dtype=float),
            "C": as_dense(problem.G),
            "l": None if h is None else np.full(h.shape, -np.inf),
            "u": h,
            "l_box": lb,
            "u_box": ub,
        }

    def _setup(self, problem: Problem) -> None:
        from proxsuite import proxqp

        self._proxqp = proxqp
        s = self.shape
        self._qp = proxqp.dense.QP(s.n, s.n_eq, s.n_ineq, s.box)
        for key, value in {"verbose": False, **self.settings}.items():
            setattr(self._qp.settings, key, value)
        data = self._data(problem)
        if not s.box:
            data.pop("l_box")
            data.pop("u_box")
        self._qp.init(**data)
        self._C = data["C"]
        self._solved_once = False
        self._last: tuple | None = None

    def _update(self, problem: Problem) -> None:
        # proxsuite's update() acts on the initial guess set at that moment: with
        # WARM_START_WITH_PREVIOUS_RESULT it keeps the last result and the proximal
        # parameters (6-8 iterations per mid-path experiment step at `high`); with
        # any other guess it resets them (10), whatever is set before solve().
        if self._solved_once:
            self._qp.settings.initial_guess = (
                self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            )
        data = self._data(problem)
        if not self.shape.box:
            data.pop("l_box")
            data.pop("u_box")
        if self._C is not None and np.array_equal(data["C"], self._C):
            data["C"] = None  # unchanged: no copy
        else:
            self._C = data["C"]
        self._qp.update(**data)

    def _is_last_result(self, x0: np.ndarray, y0: object, z0: object, zb0: object) -> bool:
        """Whether the warm start is exactly the workspace's last result."""
        last = self._last
        if not self._solved_once or last is None:
            return False
        return all(
            a is None or (b is not None and np.array_equal(a, b))
            for a, b in zip((x0, y0, z0, zb0), last, strict=True)
        )

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        guess = self._proxqp.InitialGuess
        x0, y0, z0, zb0 = warm_parts(warm, self.shape)
        if x0 is not None and self._is_last_result(x0, y0, z0, zb0):
            self._qp.settings.initial_guess = guess.WARM_START_WITH_PREVIOUS_RESULT
            self._qp.solve()
        elif x0 is not None:
            z = z0
            if self.shape.box and z0 is not None:
                z = np.concatenate([z0, zb0 if zb0 is not None else np.zeros(self.shape.n)])
            self._qp.settings.initial_guess = guess.WARM_START
            self._qp.solve(x0, y0, z)
        else:
            if self._solved_once:
                self._qp.settings.initial_guess = guess.WARM_START_WITH_PREVIOUS_RESULT
            else:
                self._qp.settings.initial_guess = guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            self._qp.solve()
        self._solved_once = True
        res = self._qp.results
        solution = Solution(problem)
        solution.found = res.info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED
        solution.x = copy_or_none(res.x)
        solution.y = copy_or_none(res.y) if self.shape.n_eq else np.empty(0)
        z = copy_or_none(res.z)
        m = self.shape.n_ineq
        if z is not None:
            solution.z = z[:m]
            solution.z_box = z[m:] if self.shape.box else np.empty(0)
        self._last = (solution.x, solution.y, solution.z, solution.z_box)
        info = SimpleNamespace(**{k: getattr(res.info, k, None) for k in _INFO})
        solution.extras = {"info": info, "status": str(info.status)}
        return solution

    def _close(self) -> None:
        self._qp = None
