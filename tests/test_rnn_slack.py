"""The slack update along a Newton step (s - α G dx) keeps the reported residuals true."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem


def _random_qp(seed: int, n: int = 30, m: int = 60) -> qpsolvers.Problem:
    """A strictly convex QP with many active rows: 10-14 Newton steps from zero."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    P = M @ M.T + 0.1 * np.eye(n)
    q = 10.0 * rng.standard_normal(n)
    G = rng.standard_normal((m, n))
    h = rng.uniform(0.0, 1.0, m)
    A = rng.standard_normal((2, n))
    b = rng.standard_normal(2)
    return qpsolvers.Problem(P, q, G, h, A, b)


def _primal_residual(problem: qpsolvers.Problem, x: np.ndarray) -> float:
    """``max(‖Ax - b‖∞, ‖(Gx - h)₊‖∞)``, evaluated here (qpsolvers' is inf when not found)."""
    eq = np.abs(problem.A @ x - problem.b).max()
    ineq = np.maximum(problem.G @ x - problem.h, 0.0).max()
    return float(max(eq, ineq))


@pytest.mark.parametrize("seed", range(3))
def test_reported_residuals_are_those_of_the_returned_state(seed: int) -> None:
    """Cut after k steps, the kernel's residuals are a fresh evaluation's at the returned x.

    The last evaluation of a cut solve uses the slack updated along the steps
    since the last exact one (up to 4), while the iterates are still far from
    the solution and the steps large: a wrong update shows here.
    """
    problem = _random_qp(seed)
    assert rnn_solve_problem(problem, eps_abs=1e-9).extras["iterations"] >= 6
    for k in range(1, 7):
        sol = rnn_solve_problem(problem, eps_abs=1e-9, max_iter=k)
        assert sol.extras["status"] == "max_iter" and sol.extras["prox_iterations"] == 0
        fresh = _primal_residual(problem, sol.x)
        assert fresh > 1e-6  # far from the solution: the test has something to see
        assert abs(sol.extras["primal_residual"] - fresh) <= 1e-12 * (1.0 + fresh), (k, fresh)


@pytest.mark.parametrize("seed", range(3))
def test_converged_state_meets_the_tolerance_by_a_fresh_evaluation(seed: int) -> None:
    problem = _random_qp(seed)
    sol = rnn_solve_problem(problem, eps_abs=1e-9)
    assert sol.found
    assert max(sol.primal_residual(), sol.dual_residual()) <= 1e-9
    assert abs(sol.extras["primal_residual"] - _primal_residual(problem, sol.x)) <= 1e-12
