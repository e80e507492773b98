"""Clarabel session: a data update of one ``DefaultSolver`` when allowed, else a new one.

Clarabel (>= 0.7, https://clarabel.org/stable/api_jl_data_updating/ and the
Python example ``examples/python/example_qp_update.py`` of
https://github.com/oxfordcontrol/Clarabel.rs) can update ``P``, ``q``, ``A``,
``b`` of a solver in place, keeping its KKT structure and symbolic
factorization, when the presolve is off and structural zeros are not dropped
(``is_data_update_allowed()``). The session sets ``presolve_enable = False``
(Clarabel's presolve only removes rows with infinite bounds, which the session
does not create) and ``input_sparse_dropzeros = False``. If the installed
version refuses the update, every step builds a new solver and ``native`` is
False.

As Clarabel's update example does, only changed values are sent, as
``(indices, values)``: the gather indices of P and of A's entries in the
stacked constraint matrix are computed once per session, and an RHC chain's
constant G is never sent again (a new G sends the whole stack).

Clarabel is an interior-point method and takes no initial point: a warm start
is accepted and not used; what a session saves is the setup.

Constraints are ``[A; G; -I_l; I_u] x + s = [b; h; -lb; ub]`` with ``s`` in
the zero cone (equalities) then the nonnegative cone; only finite bounds get a
row. Multipliers: ``y`` (zero cone), ``z`` (rows of G) and
``z_box = z_u - z_l`` (qpsolvers' sign).
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as spa
from qpsolvers import Problem, Solution

from qpbench.sessions._common import (
    BaseSession,
    Gather,
    Pattern,
    PatternChangedError,
    box_bounds,
    changed_indices,
    constraint_patterns,
    copy_or_none,
    stack_patterns,
    unchanged,
)
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)


def _signed_rows(n: int, index: np.ndarray, sign: float) -> np.ndarray:
    out = np.zeros((index.size, n))
    out[np.arange(index.size), index] = sign
    return out


class ClarabelSession(BaseSession):
    """Clarabel with in-place data updates (``native``) or a fresh solver per step."""

    name = "clarabel"
    native = True

    def _setup(self, problem: Problem) -> None:
        import clarabel

        self._clarabel = clarabel
        n = self.shape.n
        P, q, G, _, A, _, _, _ = problem.unpack()
        lb, ub = box_bounds(problem)
        self._lower = np.flatnonzero(np.isfinite(lb)) if lb is not None else np.zeros(0, int)
        self._upper = np.flatnonzero(np.isfinite(ub)) if ub is not None else np.zeros(0, int)
        self._P_pattern = Pattern.of(P, full=not spa.issparse(P), upper=True)
        self._A_pattern, self._G_pattern, blocks, offset = constraint_patterns(A, G)
        self._box_rows = np.concatenate(
            [_signed_rows(n, self._lower, -1.0), _signed_rows(n, self._upper, 1.0)]
        )
        self._box_pattern = Pattern.of(self._box_rows)
        if self._box_rows.shape[0]:
            blocks.append((self._box_pattern, offset))
        self._C_pattern, self._perm = stack_patterns(blocks, n)
        # gathers and update indices, computed once per session
        self._P_gather = Gather(self._P_pattern, P, upper=True)
        self._A_gather = None if A is None else Gather(self._A_pattern, A)
        where = np.empty_like(self._perm)
        where[self._perm] = np.arange(self._perm.size)
        self._A_idx = where[: 0 if self._A_pattern is None else self._A_pattern.nnz]
        Px = self._P_gather(P)
        Cx = self._C_values(problem)
        cones = []
        if self.shape.n_eq:
            cones.append(clarabel.ZeroConeT(self.shape.n_eq))
        n_nonneg = self._C_pattern.shape[0] - self.shape.n_eq
        if n_nonneg:
            cones.append(clarabel.NonnegativeConeT(n_nonneg))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        settings.input_sparse_dropzeros = False
        for key, value in self.settings.items():
            setattr(settings, key, value)
        self._solver = clarabel.DefaultSolver(
            self._P_pattern.csc(Px),
            np.asarray(q, dtype=float),
            self._C_pattern.csc(Cx),
            self._rhs(problem),
            cones,
            settings,
        )
        self.native = bool(self._solver.is_data_update_allowed())
        self._Px = Px
        self._Ax = None if A is None else Cx[self._A_idx]
        self._G = G

    def _C_values(self, problem: Problem) -> np.ndarray:
        parts = []
        if self._A_pattern is not None:
            parts.append(self._A_pattern.values(problem.A))
        if self._G_pattern is not None:
            parts.append(self._G_pattern.values(problem.G))
        if self._box_rows.shape[0]:
            parts.append(self._box_pattern.values(self._box_rows))
        return np.concatenate(parts)[self._perm] if parts else np.zeros(0)

    def _rhs(self, problem: Problem) -> np.ndarray:
        parts = []
        if problem.b is not None:
            parts.append(np.asarray(problem.b, dtype=float))
        if problem.h is not None:
            parts.append(np.asarray(problem.h, dtype=float))
        lb, ub = box_bounds(problem)
        if lb is not None and ub is not None:
            if not (
                np.array_equal(np.flatnonzero(np.isfinite(lb)), self._lower)
                and np.array_equal(np.flatnonzero(np.isfinite(ub)), self._upper)
            ):
                raise PatternChangedError("the set of finite bounds changed")
            parts += [-lb[self._lower], ub[self._upper]]
        return np.concatenate(parts) if parts else np.zeros(0)

    def _update(self, problem: Problem) -> None:
        if not self.native:
            self._setup(problem)
            return
        kwargs: dict[str, object] = {"q": np.asarray(problem.q, dtype=float)}
        kwargs["b"] = self._rhs(problem)
        Px = self._P_gather(problem.P)
        changed = changed_indices(Px, self._Px)
        if changed is not None:
            kwargs["P"] = Px if changed.size == Px.size else (changed, Px[changed])
            self._Px = Px
        if not unchanged(problem.G, self._G):
            # a new G (not in an RHC chain): every value of the stack
            Cx = self._C_values(problem)
            kwargs["A"] = Cx
            self._G = problem.G
            self._Ax = None if problem.A is None else Cx[self._A_idx]
        elif self._A_gather is not None:
            Ax = self._A_gather(problem.A)
            changed = changed_indices(Ax, self._Ax)
            if changed is not None:  # only the entries of A that moved
                kwargs["A"] = (self._A_idx[changed], Ax[changed])
                self._Ax = Ax
        self._solver.update(**kwargs)

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        result = self._solver.solve()
        solution = Solution(problem)
        solution.found = result.status == self._clarabel.SolverStatus.Solved
        solution.x = copy_or_none(result.x)
        z = copy_or_none(result.z)
        m_eq, m_in = self.shape.n_eq, self.shape.n_ineq
        if z is not None:
            solution.y = z[:m_eq]
            solution.z = z[m_eq : m_eq + m_in]
            if self.shape.box:
                z_box = np.zeros(self.shape.n)
                rest = z[m_eq + m_in :]
                n_l = self._lower.size
                z_box[self._lower] -= rest[:n_l]
                z_box[self._upper] += rest[n_l:]
                solution.z_box = z_box
            else:
                solution.z_box = np.empty(0)
        solution.obj = result.obj_val
        solution.extras = {
            "status": str(result.status),
            "solve_time": result.solve_time,
            "iterations": result.iterations,
        }
        return solution

    def _close(self) -> None:
        self._solver = None
