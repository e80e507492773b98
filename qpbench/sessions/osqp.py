"""OSQP session: one ``setup``, then ``update`` of the data and ``warm_start``.

Uses the osqp >= 1.0 Python API (https://osqp.org/docs/interfaces/python.html):
``OSQP().setup(P, q, A, l, u, **settings)`` once, then per step
``update(Px=..., Ax=..., q=..., l=..., u=...)`` and ``warm_start(x=..., y=...)``
before ``solve()``.

The constraints are stacked as ``l ≤ [A; G; I] x ≤ u``: the equality rows
(``l = u = b``), the rows of G (``l = -∞``, ``u = h``), then the box rows if
the problem has bounds. OSQP's multiplier of that stack is ``[y; z; z_box]``
in qpsolvers' conventions (positive at an upper bound, negative at a lower
one), so a warm start maps to it by concatenation.

OSQP's rule for a matrix update is that the sparsity pattern of the setup is
kept: ``Px`` are the values of P's upper triangle at the setup pattern. The
pattern of a dense P is its whole upper triangle and that of a dense A (the
few equality rows, whose entries move with the Jacobian) is every entry, so a
value that is zero at one step is still in the pattern at the next; G's
pattern is its nonzeros at the first step. A new nonzero outside the pattern
makes the session set up afresh (counted in ``resetups``).

As OSQP's documentation recommends for a sequence of QPs, an update sends
only what changed: the gather indices of P and of A's rows in the stack are
computed once per session; ``Px`` (with ``Px_idx`` when only some moved) and
``Ax`` with ``Ax_idx`` hold just the changed values. In an RHC chain G is
constant (the same object in a loop, equal values from files): the only
constraint values sent are the 3 equality rows of (9e) (a new G sends the
whole stack).

Without a warm start, OSQP starts from its previous iterate (its own
``warm_starting`` setting, on by default), which is what a hot loop gets.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace
from typing import Any

import numpy as np
import scipy.sparse as spa
from qpsolvers import Problem, Solution

from qpbench.sessions._common import (
    BaseSession,
    Gather,
    Pattern,
    box_bounds,
    changed_indices,
    constraint_patterns,
    copy_or_none,
    stack_patterns,
    unchanged,
    warm_parts,
)
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)


class OSQPSession(BaseSession):
    """A native OSQP workspace over a chain of QPs of one structure."""

    name = "osqp"
    native = True

    def _setup(self, problem: Problem) -> None:
        import osqp

        self._status_solved = osqp.SolverStatus.OSQP_SOLVED
        P, q, G, _, A, _, _, _ = problem.unpack()
        n = self.shape.n
        self._P_pattern = Pattern.of(P, full=not spa.issparse(P), upper=True)
        self._A_pattern, self._G_pattern, blocks, offset = constraint_patterns(A, G)
        if self.shape.box:
            blocks.append((Pattern.of(spa.eye(n, format="csc")), offset))
        self._C_pattern, self._perm = stack_patterns(blocks, n)
        # gathers and update indices, computed once per session
        self._P_gather = Gather(self._P_pattern, P, upper=True)
        self._A_gather = None if A is None else Gather(self._A_pattern, A)
        where = np.empty_like(self._perm)
        where[self._perm] = np.arange(self._perm.size)
        n_A = 0 if self._A_pattern is None else self._A_pattern.nnz
        self._A_idx = where[:n_A]  # positions of A's entries in the stacked values
        Px = self._P_gather(P)
        Cx = self._C_values(problem)
        lower, upper = self._bounds(problem)
        settings = {"verbose": False, **self.settings}
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self._P_pattern.csc(Px),
            q=np.asarray(q, dtype=float),
            A=self._C_pattern.csc(Cx),
            l=lower,
            u=upper,
            **settings,
        )
        self._Px = Px
        self._Ax = None if A is None else Cx[self._A_idx]
        self._G = G
        self._rho = float(self._solver.settings.rho)  # the configured ρ, before adaptation

    def _C_values(self, problem: Problem) -> np.ndarray:
        parts = []
        if self._A_pattern is not None:
            parts.append(self._A_pattern.values(problem.A))
        if self._G_pattern is not None:
            parts.append(self._G_pattern.values(problem.G))
        if self.shape.box:
            parts.append(np.ones(self.shape.n))
        if not parts:
            return np.zeros(0)
        return np.concatenate(parts)[self._perm]

    def _bounds(self, problem: Problem) -> tuple[np.ndarray, np.ndarray]:
        lows, ups = [], []
        if problem.A is not None:
            b = np.asarray(problem.b, dtype=float)
            lows.append(b)
            ups.append(b)
        if problem.G is not None:
            h = np.asarray(problem.h, dtype=float)
            lows.append(np.full(h.shape, -np.inf))
            ups.append(h)
        lb, ub = box_bounds(problem)
        if lb is not None and ub is not None:
            lows.append(lb)
            ups.append(ub)
        if not lows:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lows), np.concatenate(ups)

    def _update(self, problem: Problem) -> None:
        lower, upper = self._bounds(problem)
        kwargs: dict[str, Any] = {"q": np.asarray(problem.q, dtype=float), "l": lower, "u": upper}
        Px = self._P_gather(problem.P)
        changed = changed_indices(Px, self._Px)
        if changed is not None:
            kwargs["Px"] = Px if changed.size == Px.size else Px[changed]
            if changed.size != Px.size:
                kwargs["Px_idx"] = changed
            self._Px = Px
        if not unchanged(problem.G, self._G):
            # a new G (not in an RHC chain): send every value of the stack
            kwargs["Ax"] = self._C_values(problem)
            self._G = problem.G
            self._Ax = None if problem.A is None else kwargs["Ax"][self._A_idx]
        elif self._A_gather is not None:
            Ax = self._A_gather(problem.A)
            changed = changed_indices(Ax, self._Ax)
            if changed is not None:  # only the rows of A that moved (the Jacobian's)
                kwargs["Ax"] = Ax[changed]
                kwargs["Ax_idx"] = self._A_idx[changed]
                self._Ax = Ax
        self._solver.update(**kwargs)
        # each step starts from the configured ρ, as a cold call does: OSQP otherwise
        # keeps the last step's adapted ρ, which on the sparse form (9) of the
        # experiment takes 825 iterations per step instead of 275 (cold: 325); on
        # the condensed QP (10) both take 250
        self._solver.update_settings(rho=self._rho)

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        x0, y0, z0, zb0 = warm_parts(warm, self.shape)
        if x0 is not None or y0 is not None or z0 is not None:
            dual = None
            if (y0 is not None or self.shape.n_eq == 0) and (
                z0 is not None or self.shape.n_ineq == 0
            ):
                parts = [v for v in (y0, z0) if v is not None]
                if self.shape.box:
                    parts.append(zb0 if zb0 is not None else np.zeros(self.shape.n))
                dual = np.concatenate(parts) if parts else None
            self._solver.warm_start(x=x0, y=dual)
        res = self._solver.solve(raise_error=False)
        info = res.info
        solution = Solution(problem)
        solution.found = info.status_val == self._status_solved
        solution.x = copy_or_none(res.x)
        y = copy_or_none(res.y)
        m_eq, m_in = self.shape.n_eq, self.shape.n_ineq
        if y is not None:
            solution.y = y[:m_eq]
            solution.z = y[m_eq : m_eq + m_in]
            solution.z_box = y[m_eq + m_in :] if self.shape.box else np.empty(0)
        solution.extras = {"info": SimpleNamespace(**vars(info)), "status": str(info.status)}
        return solution

    def _close(self) -> None:
        self._solver = None
