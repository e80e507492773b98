"""ProxQP session: a ``proxsuite.proxqp`` dense or sparse ``QP``, ``init`` once, then ``update``.

API: https://simple-robotics.github.io/proxsuite/ (Python ``proxqp.dense.QP``,
``proxqp.sparse.QP``). A problem with CSC matrices (the sparse form (9)) gets
the sparse backend, as a cold qpsolvers call does, with the box as rows of C
(``C = [G; I]``, ``l = [-∞; lb]``, ``u = [h; ub]``); a dense one gets the dense
backend :data:`DENSE_BACKEND` (chosen by measurement, below).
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
import scipy.sparse as spa
from qpsolvers import Problem, Solution

from qpbench.sessions._common import (
    BaseSession,
    as_dense,
    box_bounds,
    from_last_result,
    same_bits,
    unchanged,
    warm_parts,
)
from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)

#: What is read from proxsuite's info after each solve (each read is a call).
_INFO = ("iter", "run_time", "status")


#: The session's dense backend unless the settings name one (``dense_backend``).
#: Measured on the experiment's QP (10) (n = 84, 3 equalities, 588 rows of G),
#: steps 5001-5199 at ``high``, update + solve warm from the previous result,
#: one process, best of 3 passes: PrimalDualLDLT 0.85-0.96 ms (4 iterations),
#: PrimalLDLT 1.55-1.58 ms (6), Automatic (which picks PrimalLDLT here)
#: 1.33-1.65 ms (6). PrimalDualLDLT factorizes the KKT system with the active
#: rows and updates it by rank one as the active set changes; PrimalLDLT forms
#: ``H + ρI + Cᵀ diag(1/μ) C`` and is meant for many more variables than
#: active constraints, which is not the shape of an RHC QP.
DENSE_BACKEND = "PrimalDualLDLT"
#: Options as ``proxqp.dense.solve`` (a cold qpsolvers call) names them -> settings fields.
_SOLVE_NAMES = {"rho": "default_rho", "mu_eq": "default_mu_eq", "mu_in": "default_mu_in"}


class ProxQPSession(BaseSession):
    """A native ProxQP workspace: dense for a dense problem, sparse for a CSC one."""

    name = "proxqp"
    native = True

    def _rows(self, problem: Problem) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(l, u)`` of the inequality rows (the sparse form: then the box rows)."""
        h = None if problem.h is None else np.asarray(problem.h, dtype=float)
        if not self._sparse or not self.shape.box:
            return (None if h is None else np.full(h.shape, -np.inf)), h
        lb, ub = box_bounds(problem)
        if h is None:
            return lb, ub
        return np.concatenate([np.full(h.shape, -np.inf), lb]), np.concatenate([h, ub])

    def _dense_data(self, problem: Problem) -> dict[str, np.ndarray | None]:
        l_rows, u_rows = self._rows(problem)
        data = {
            "H": as_dense(problem.P),
            "g": np.asarray(problem.q, dtype=float),
            "A": as_dense(problem.A),
            "b": None if problem.b is None else np.asarray(problem.b, dtype=float),
            "C": as_dense(problem.G),
            "l": l_rows,
            "u": u_rows,
        }
        if self.shape.box:
            data["l_box"], data["u_box"] = box_bounds(problem)
        return data

    def _sparse_data(self, problem: Problem) -> dict[str, object]:
        l_rows, u_rows = self._rows(problem)
        n = self.shape.n
        return {
            "H": spa.csc_matrix(problem.P),
            "g": np.asarray(problem.q, dtype=float),
            "A": None if problem.A is None else spa.csc_matrix(problem.A),
            "b": None if problem.b is None else np.asarray(problem.b, dtype=float),
            "C": self._sparse_C(problem.G, n),
            "l": l_rows,
            "u": u_rows,
        }

    def _sparse_C(self, G: object, n: int) -> spa.csc_matrix | None:
        """``[G; I]`` (the box as rows, as qpsolvers' cold call builds it), CSC."""
        blocks = [] if G is None else [spa.csc_matrix(G)]
        if self.shape.box:
            blocks.append(spa.eye(n, format="csc"))
        return spa.vstack(blocks, format="csc") if blocks else None

    def _setup(self, problem: Problem) -> None:
        from proxsuite import proxqp

        self._proxqp = proxqp
        s = self.shape
        settings = {"verbose": False, **self.settings}
        backend = settings.pop("dense_backend", DENSE_BACKEND)
        for name, attribute in _SOLVE_NAMES.items():  # the names proxqp's solve() takes
            if name in settings:
                settings[attribute] = settings.pop(name)
        self._sparse = spa.issparse(problem.P)
        if self._sparse:
            n_rows = s.n_ineq + (s.n if s.box else 0)
            self._qp = proxqp.sparse.QP(s.n, s.n_eq, n_rows)
            data = self._sparse_data(problem)
        else:
            self._qp = proxqp.dense.QP(
                s.n,
                s.n_eq,
                s.n_ineq,
                s.box,
                proxqp.dense.HessianType.Dense,
                getattr(proxqp.dense.DenseBackend, str(backend)),
            )
            data = self._dense_data(problem)
        for key, value in settings.items():
            setattr(self._qp.settings, key, value)
        self._qp.init(**data)
        self._G = problem.G
        self._solved_once = False
        self._last: tuple | None = None
        self._last_solution: Solution | None = None

    def _update(self, problem: Problem) -> None:
        # proxsuite's update() acts on the initial guess set at that moment: with
        # WARM_START_WITH_PREVIOUS_RESULT it keeps the last result and the proximal
        # parameters (4 iterations per mid-path experiment step at `high`); with
        # any other guess it resets them, whatever is set before solve().
        if self._solved_once:
            self._qp.settings.initial_guess = (
                self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            )
        constant = unchanged(problem.G, self._G)
        self._G = problem.G
        if self._sparse:
            l_rows, u_rows = self._rows(problem)
            self._qp.update(
                H=problem.P,
                g=np.asarray(problem.q, dtype=float),
                A=problem.A,
                b=None if problem.b is None else np.asarray(problem.b, dtype=float),
                C=None if constant else self._sparse_C(problem.G, self.shape.n),
                l=l_rows,
                u=u_rows,
            )
            return
        # the rows of G have l = -∞ at every step: not sent again; an RHC chain's
        # constant G is not sent either (only what is given is updated)
        kwargs = {"H": as_dense(problem.P), "g": np.asarray(problem.q, dtype=float)}
        if problem.A is not None:
            kwargs["A"] = as_dense(problem.A)
            kwargs["b"] = np.asarray(problem.b, dtype=float)
        if not constant:
            kwargs["C"] = as_dense(problem.G)
        if problem.h is not None:
            kwargs["u"] = np.asarray(problem.h, dtype=float)
        if self.shape.box:
            kwargs["l_box"], kwargs["u_box"] = box_bounds(problem)
        self._qp.update(**kwargs)

    def _is_last_result(
        self, warm: WarmStart, x0: np.ndarray, y0: object, z0: object, zb0: object
    ) -> bool:
        """Whether the warm start is exactly the workspace's last result."""
        last = self._last
        if not self._solved_once or last is None:
            return False
        if from_last_result(warm, self._last_solution):
            return True
        return all(
            a is None or same_bits(a, b) for a, b in zip((x0, y0, z0, zb0), last, strict=True)
        )

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        guess = self._proxqp.InitialGuess
        x0, y0, z0, zb0 = warm_parts(warm, self.shape)
        if x0 is not None and self._is_last_result(warm, x0, y0, z0, zb0):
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
        solution.x = np.array(res.x)  # views of the workspace: copied
        solution.y = np.array(res.y) if self.shape.n_eq else np.empty(0)
        z = np.array(res.z)
        m = self.shape.n_ineq
        if z is not None:
            solution.z = z[:m]
            solution.z_box = z[m:] if self.shape.box else np.empty(0)
        self._last = (solution.x, solution.y, solution.z, solution.z_box)
        self._last_solution = solution
        res_info = res.info  # each read of res.info makes a new wrapper
        info = SimpleNamespace(**{k: getattr(res_info, k, None) for k in _INFO})
        solution.extras = {"info": info, "status": str(info.status)}
        return solution

    def _close(self) -> None:
        self._qp = None
