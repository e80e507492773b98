"""PIQP session: a ``piqp.DenseSolver`` or ``SparseSolver``, ``setup`` once, then ``update``.

A problem with CSC matrices (the sparse form (9)) gets ``piqp.SparseSolver``
(as a cold qpsolvers call does), a dense one ``piqp.DenseSolver`` with
column-major arrays, the order of the binding's Eigen matrices.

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
import scipy.sparse as spa
from qpsolvers import Problem, Solution

from qpbench.sessions._common import BaseSession, as_dense, box_bounds, copy_or_none, unchanged
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)


def _csc(matrix: object) -> spa.csc_matrix:
    """``matrix`` as CSC (itself when it is one: no copy, no format check per step)."""
    return matrix if spa.isspmatrix_csc(matrix) else spa.csc_matrix(matrix)  # type: ignore[return-value]


def _fortran(matrix: object) -> np.ndarray:
    """A column-major float copy (a view if it already is one)."""
    return np.asfortranarray(as_dense(matrix))


_INFO = ("iter", "run_time", "setup_time", "update_time", "solve_time", "status")


class PIQPSession(BaseSession):
    """A native PIQP workspace: dense for a dense problem, sparse for a CSC one."""

    name = "piqp"
    native = True

    def _data(self, problem: Problem, with_G: bool = True) -> dict[str, object]:
        n = self.shape.n
        lb, ub = box_bounds(problem)
        if self._sparse:
            P = _csc(problem.P)
            A = self._empty if problem.A is None else _csc(problem.A)
            G = self._empty if problem.G is None or not with_G else _csc(problem.G)
        else:
            # the binding's Eigen matrices are column-major: a C-ordered array is
            # copied on every call (measured: 4.8 against 5.0-5.4 ms per step)
            P = np.asfortranarray(as_dense(problem.P))
            A = np.zeros((0, n), order="F") if problem.A is None else _fortran(problem.A)
            G = None if problem.G is None or not with_G else _fortran(problem.G)
            G = np.zeros((0, n), order="F") if G is None else G
        return {
            "P": P,
            "c": np.asarray(problem.q, dtype=float),
            "A": A,
            "b": np.asarray(problem.b, dtype=float) if problem.b is not None else np.zeros(0),
            "G": G,
            "h_u": np.asarray(problem.h, dtype=float) if problem.h is not None else np.zeros(0),
            "x_l": lb,
            "x_u": ub,
        }

    def _setup(self, problem: Problem) -> None:
        import piqp

        self._piqp = piqp
        self._sparse = spa.issparse(problem.P)
        self._empty = spa.csc_matrix((0, self.shape.n))
        self._solver = piqp.SparseSolver() if self._sparse else piqp.DenseSolver()
        defaults: dict[str, object] = {"verbose": False}
        if hasattr(self._solver.settings, "preconditioner_reuse_on_update"):
            defaults["preconditioner_reuse_on_update"] = True
        for key, value in {**defaults, **self.settings}.items():
            setattr(self._solver.settings, key, value)
        d = self._data(problem)
        self._solver.setup(
            d["P"], d["c"], d["A"], d["b"], d["G"], None, d["h_u"], d["x_l"], d["x_u"]
        )
        self._G = problem.G

    def _update(self, problem: Problem) -> None:
        constant = unchanged(problem.G, self._G)
        self._G = problem.G
        d = self._data(problem, with_G=not constant)
        if constant:
            d["G"] = None  # an RHC chain's constant G: not converted nor sent again
        if self.shape.n_eq == 0:
            d["A"] = d["b"] = None
        if self.shape.n_ineq == 0:
            d["G"] = d["h_u"] = None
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
