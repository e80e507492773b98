"""DNN session: qpbench's simplified dual network, its state carried over.

The DNN's state is its dual vector (``x`` and ``y`` are functions of it). With
``equality="closed_form"`` that is ``z`` (and ``z_box``), which the warm start
passes as ``init_z`` / ``init_z_box``. With ``equality="rows"`` the state also
holds the two rows ``(z₊, z₋)`` of each equality, of which ``y = z₊ - z₋``
keeps only the difference: so when the warm start is this session's own
previous output (the unshifted warm start of the loop), the session passes the
network's full state ``extras["state"]`` back as ``init_state``, and the
network resumes exactly where it stopped; otherwise (a shifted warm start, or
a previous step solved by another session) it starts from ``init_y``,
``init_z`` and ``init_z_box``. The network keeps no factorization from one call
to the next (its matrices depend on P, which changes at every RHC step):
``native = False``.
"""

from __future__ import annotations

import logging

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.sessions._common import BaseSession, warm_parts
from qpbench.sessions.base import WarmStart
from qpbench.solvers import dnn_solve_problem

logger = logging.getLogger(__name__)


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Both None, or equal arrays."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b))


class DNNSession(BaseSession):
    """The DNN, warm-started with its previous state (or y, z, z_box)."""

    name = "dnn"
    native = False

    def _setup(self, problem: Problem) -> None:
        self._last: tuple[Solution, np.ndarray] | None = None

    def _update(self, problem: Problem) -> None:
        pass

    def _own_output(
        self, y: np.ndarray | None, z: np.ndarray | None, zb: np.ndarray | None
    ) -> bool:
        """Whether the warm start's duals are this session's last output."""
        if self._last is None:
            return False
        sol = self._last[0]
        return _same(y, sol.y) and _same(z, sol.z) and _same(zb, sol.z_box)

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        options = dict(self.settings)
        _, y0, z0, zb0 = warm_parts(warm, self.shape)
        if warm is not None and self._own_output(y0, z0, zb0):
            assert self._last is not None
            options["init_state"] = self._last[1]
        for key, value in (("init_y", y0), ("init_z", z0), ("init_z_box", zb0)):
            if value is not None:
                options[key] = value
        solution = dnn_solve_problem(problem, **options)
        state = (solution.extras or {}).get("state")
        self._last = None if state is None else (solution, state)
        return solution
