"""PIQP session: a ``piqp.DenseSolver``, ``setup`` once, then ``update``.

API: https://predict-epfl.github.io/piqp/interfaces/python/ (piqp >= 0.6:
``setup(P, c, A, b, G, h_l, h_u, x_l, x_u)``). Here ``h_l`` is left out
(``-∞``), ``h_u = h`` and the bounds are PIQP's native ``x_l``, ``x_u``.
Multipliers: ``y``, ``z_u`` (rows of G) and ``z_bu - z_bl`` (boxes), as in
qpsolvers' PIQP interface.

PIQP is an interior-point method without an initial-guess option: the session
saves the setup (allocation, symbolic work) but every solve starts from PIQP's
own initial point; a warm start is accepted and not used. As PIQP's
documentation recommends for a sequence of QPs, an update keeps the
preconditioner of the setup (``preconditioner_reuse_on_update``, where the
installed PIQP has it) unless the settings say otherwise.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.sessions._common import BaseSession, as_dense, box_bounds, copy_or_none
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)

_INFO = ("iter", "run_time", "setup_time", "update_time", "solve_time", "status")


class PIQPSession(BaseSession):
    """A native dense PIQP workspace."""

    name = "piqp"
    native = True

    def _data(self, problem: Problem) -> dict[str, np.ndarray | None]:
        n = self.shape.n
        lb, ub = box_bounds(problem)
        return {
            "P": as_dense(problem.P),
            "c": np.asarray(problem.q, dtype=float),
            "A": as_dense(problem.A) if problem.A is not None else np.zeros((0, n)),
            "b": np.asarray(problem.b, dtype=float) if problem.b is not None else np.zeros(0),
            "G": as_dense(problem.G) if problem.G is not None else np.zeros((0, n)),
            "h_u": np.asarray(problem.h, dtype=float) if problem.h is not None else np.zeros(0),
            "x_l": lb,
            "x_u": ub,
        }

    def _setup(self, problem: Problem) -> None:
        import piqp

        self._piqp = piqp
        self._solver = piqp.DenseSolver()
        defaults: dict[str, object] = {"verbose": False}
        if hasattr(self._solver.settings, "preconditioner_reuse_on_update"):
            defaults["preconditioner_reuse_on_update"] = True
        for key, value in {**defaults, **self.settings}.items():
            setattr(self._solver.settings, key, value)
        d = self._data(problem)
        self._solver.setup(
            d["P"], d["c"], d["A"], d["b"], d["G"], None, d["h_u"], d["x_l"], d["x_u"]
        )
        self._G = d["G"]

    def _update(self, problem: Problem) -> None:
        d = self._data(problem)
        if np.array_equal(d["G"], self._G):
            d["G"] = None
        else:
            self._G = d["G"]
        if self.shape.n_eq == 0:
            d["A"] = d["b"] = None
        self._solver.update(**d)

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        status = self._solver.solve()
        res = self._solver.result
        solution = Solution(problem)
        solution.found = status == self._piqp.PIQP_SOLVED
        solution.x = copy_or_none(res.x)
        solution.y = copy_or_none(res.y) if self.shape.n_eq else np.empty(0)
        solution.z = copy_or_none(res.z_u) if self.shape.n_ineq else np.empty(0)
        if self.shape.box:
            solution.z_box = copy_or_none(res.z_bu) - copy_or_none(res.z_bl)
        else:
            solution.z_box = np.empty(0)
        info = SimpleNamespace(**{k: getattr(res.info, k, None) for k in _INFO})
        solution.extras = {"info": info, "status": str(status)}
        return solution

    def _close(self) -> None:
        self._solver = None
