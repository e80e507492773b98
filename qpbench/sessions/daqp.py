"""DAQP session: a ``daqp.Model`` workspace, ``setup`` once, then ``update``.

API (daqp >= 0.7, https://darnstrom.github.io/daqp/): ``Model.setup(H, f, A,
bupper, blower, sense)``, ``Model.update(H=..., f=..., A=..., bupper=...,
blower=..., sense=...)`` and ``Model.solve()``. The constraint vector is
``[box; G rows; A rows]``, the box rows first (DAQP's simple bounds), the
equalities flagged ``sense = 5``, as in qpsolvers' DAQP interface.

What the API allows for a warm start: DAQP is an active-set method, and an
``update`` without ``sense`` keeps the working set of the previous solve
(the "hot" start of an MPC loop); ``sense`` can also set a working set
explicitly (bit 1: active, bit 2: at the lower bound). There is no primal
or dual iterate to pass on ``update``. So:

- without a warm start, the previous working set is kept;
- with one that is the previous solve's own result (the unshifted warm start),
  the working set DAQP kept is that warm start, and nothing is passed (as
  DAQP's documentation does for a sequence of QPs);
- with another one, the working set is the rows whose (shifted) multiplier is
  nonzero: ``z > 0`` and ``z_box > 0`` active at the upper bound, ``z_box < 0``
  at the lower one.

The constraint matrix and bound vectors are buffers of the session: the
block of G is written at the setup (and again only if a problem brings a
different G), and each step writes just the equality rows, ``b`` and ``h``
into them before ``update``.
"""

from __future__ import annotations

import logging
from ctypes import c_int

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.sessions._common import (
    BaseSession,
    as_dense,
    box_bounds,
    copy_or_none,
    from_last_result,
    same_bits,
    unchanged,
    warm_parts,
)
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)

_BIG = 1e30
_ACTIVE, _LOWER, _EQUALITY = 1, 2, 5


class DAQPSession(BaseSession):
    """A native DAQP workspace; the working set carries over from step to step."""

    name = "daqp"
    native = True

    def _fill(self, problem: Problem, constant: bool) -> None:
        """Write ``problem``'s data into the session's buffers (the G block unless ``constant``)."""
        s = self.shape
        ms = s.n if s.box else 0
        if not constant and s.n_ineq:
            self._Atot[: s.n_ineq] = problem.G
            self._G = problem.G
        if s.n_eq:
            self._Atot[s.n_ineq :] = problem.A
            self._upper[ms + s.n_ineq :] = problem.b
            self._lower[ms + s.n_ineq :] = problem.b
        if s.n_ineq:
            self._upper[ms : ms + s.n_ineq] = problem.h
        lb, ub = box_bounds(problem)
        if lb is not None and ub is not None:
            self._upper[:ms] = np.minimum(ub, _BIG)
            self._lower[:ms] = np.maximum(lb, -_BIG)

    def _base_sense(self) -> np.ndarray:
        s = self.shape
        ms = s.n if s.box else 0
        sense = np.zeros(ms + s.n_ineq + s.n_eq, dtype=c_int)
        sense[ms + s.n_ineq :] = _EQUALITY
        return sense

    def _setup(self, problem: Problem) -> None:
        import daqp

        s = self.shape
        ms = s.n if s.box else 0
        # buffers written in place at every step: the constant block of G once
        self._Atot = np.zeros((s.n_ineq + s.n_eq, s.n))
        self._upper = np.full(ms + s.n_ineq + s.n_eq, _BIG)
        self._lower = np.full(ms + s.n_ineq + s.n_eq, -_BIG)
        self._G = None
        self._fill(problem, constant=False)
        self._last_duals: tuple | None = None
        self._last_solution: Solution | None = None
        self._model = daqp.Model()
        H = as_dense(problem.P)
        f = np.asarray(problem.q, dtype=float)
        code = self._model.setup(H, f, self._Atot, self._upper, self._lower, self._base_sense())
        code = code[0] if isinstance(code, tuple) else code
        if code < 0:
            raise RuntimeError(f"daqp setup failed with exit flag {code}")
        settings = dict(self._model.settings)
        settings.update(self.settings)
        self._model.settings = settings
        # DAQP may keep pointers into the arrays it was given: keep them alive
        self._keep: tuple = (H, f)

    def _update(self, problem: Problem) -> None:
        constant = unchanged(problem.G, self._G)
        self._fill(problem, constant)
        H = as_dense(problem.P)
        f = np.asarray(problem.q, dtype=float)
        # A is the buffer whose G block stays; an RHC chain only moves its (9e) rows
        A = self._Atot if (self.shape.n_eq or not constant) else None
        self._model.update(H=H, f=f, A=A, bupper=self._upper, blower=self._lower)
        self._keep = (H, f)

    def _working_set(self, warm: WarmStart) -> np.ndarray | None:
        s = self.shape
        _, _, z0, zb0 = warm_parts(warm, s)
        if z0 is None and s.n_ineq:
            return None
        sense = self._base_sense()
        ms = s.n if s.box else 0
        if s.box and zb0 is not None:
            sense[:ms][zb0 > 0] = _ACTIVE
            sense[:ms][zb0 < 0] = _ACTIVE | _LOWER
        if z0 is not None:
            sense[ms : ms + s.n_ineq][z0 > 0] = _ACTIVE
        return sense

    def _is_last_result(self, warm: WarmStart) -> bool:
        """Whether ``warm``'s multipliers are the last solve's (its working set is kept)."""
        last = self._last_duals
        if last is None:
            return False
        if from_last_result(warm, self._last_solution):
            return True
        _, _, z0, zb0 = warm_parts(warm, self.shape)
        return all(
            (a is None and (b is None or not b.size)) or (a is not None and same_bits(a, b))
            for a, b in zip((z0, zb0), last, strict=True)
        )

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        # the last result's working set is the one DAQP kept: nothing to pass
        if warm is not None and not self._is_last_result(warm):
            sense = self._working_set(warm)
            if sense is not None:
                self._model.update(sense=sense)
        x, obj, exitflag, info = self._model.solve()
        s = self.shape
        ms = s.n if s.box else 0
        solution = Solution(problem)
        solution.found = exitflag > 0
        if solution.found:
            lam = copy_or_none(info["lam"])
            solution.x = copy_or_none(x)
            solution.obj = obj
            solution.z_box = lam[:ms]
            solution.z = lam[ms : ms + s.n_ineq]
            solution.y = lam[ms + s.n_ineq :]
        self._last_duals = (solution.z, solution.z_box) if solution.found else None
        self._last_solution = solution
        solution.extras = {
            "status": int(exitflag),
            "iterations": info.get("iterations"),
            "solve_time": info.get("solve_time"),
        }
        return solution

    def _close(self) -> None:
        self._model = None
