"""Converged mode of the RNN on QPs where plain semismooth Newton is ill-posed.

Semidefinite ``P`` (down to an LP), dependent or zero constraint rows and
non-unique multipliers go through the proximal-point phase; infeasible
problems end with a certificate. Each result is checked against DAQP or
Clarabel at high accuracy.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem

# residuals (each of primal, dual, gap) and objective / x agreement
RES_TOL = 1e-8
OBJ_TOL = 1e-7
X_TOL = 1e-7


def _clarabel(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = qpsolvers.solve_problem(
            problem, "clarabel", tol_gap_abs=1e-12, tol_gap_rel=0.0, tol_feas=1e-12
        )
        if ref.x is None or not ref.is_optimal(1e-8):  # clarabel 0.11 fails some at 1e-12
            ref = qpsolvers.solve_problem(problem, "piqp", eps_abs=1e-12, eps_rel=0.0)
    assert ref.x is not None and ref.is_optimal(1e-8)
    return ref


def _daqp(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    ref = qpsolvers.solve_problem(problem, "daqp")
    assert ref.found and ref.is_optimal(1e-9)
    return ref


def _check(sol: qpsolvers.Solution, ref: qpsolvers.Solution, unique_x: bool) -> None:
    assert sol.found, sol.extras
    assert sol.extras["status"] == "solved"
    for value in (sol.primal_residual(), sol.dual_residual(), sol.duality_gap()):
        assert value <= RES_TOL, sol.extras
    obj = 0.5 * sol.x @ sol.problem.P @ sol.x + sol.problem.q @ sol.x
    obj_ref = 0.5 * ref.x @ ref.problem.P @ ref.x + ref.problem.q @ ref.x
    assert abs(obj - obj_ref) <= OBJ_TOL * max(1.0, abs(obj_ref))
    if unique_x:
        assert np.max(np.abs(sol.x - ref.x)) <= X_TOL


def _strictly_convex(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    M = rng.standard_normal((n, n))
    return M @ M.T / n + 0.1 * np.eye(n), rng.standard_normal(n)


def zero_row_qp(h_zero: float, seed: int = 0) -> qpsolvers.Problem:
    """16 variables, 32 inequalities, one of them ``0·x ≤ h_zero``."""
    rng = np.random.default_rng(seed)
    n, mi = 16, 32
    P, q = _strictly_convex(rng, n)
    x0 = rng.standard_normal(n)
    G = rng.standard_normal((mi, n))
    h = G @ x0 + rng.uniform(0.0, 1.0, mi)
    G[7] = 0.0
    h[7] = h_zero
    return qpsolvers.Problem(P, q, G, h)


@pytest.mark.parametrize("seed", [0, 1])
def test_zero_row_with_roundoff_rhs(seed: int) -> None:
    """``0·x ≤ -2.8e-17`` (a round-off right-hand side): solved like DAQP solves it."""
    problem = zero_row_qp(-2.8e-17, seed)
    ref = _daqp(problem)
    sol = rnn_solve_problem(problem)
    _check(sol, ref, unique_x=True)
    assert np.all(np.isfinite(sol.z)) and np.max(np.abs(sol.z - ref.z)) <= 1e-6
    assert sol.extras["iterations"] <= 50


def test_zero_row_infeasible() -> None:
    """``0·x ≤ -1e-3`` is a real contradiction: a primal infeasibility certificate."""
    sol = rnn_solve_problem(zero_row_qp(-1e-3))
    assert sol.found is False
    assert sol.extras["status"] == "primal_infeasible", sol.extras


@pytest.mark.parametrize(("seed", "rank"), [(0, 5), (1, 1), (2, 12)])
def test_semidefinite_cost(seed: int, rank: int) -> None:
    """Rank-deficient ``P`` with equalities, inequalities and a box."""
    rng = np.random.default_rng(seed)
    n, me, mi = 20, 3, 30
    M = rng.standard_normal((n, rank))
    q = rng.standard_normal(n)
    x0 = rng.standard_normal(n)
    G = rng.standard_normal((mi, n))
    A = rng.standard_normal((me, n))
    lb = x0 - 1.0 - rng.uniform(0.0, 1.0, n)
    ub = x0 + 1.0 + rng.uniform(0.0, 1.0, n)
    problem = qpsolvers.Problem(
        M @ M.T, q, G, G @ x0 + rng.uniform(0.0, 1.0, mi), A, A @ x0, lb, ub
    )
    sol = rnn_solve_problem(problem)
    _check(sol, _clarabel(problem), unique_x=False)
    assert sol.extras["prox_iterations"] >= 1  # P is singular: the proximal phase ran


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linear_program(seed: int) -> None:
    """``P = 0``: an LP with a box (its vertex solution is unique for random data)."""
    rng = np.random.default_rng(seed)
    n, mi = 10, 25
    x0 = rng.standard_normal(n)
    G = rng.standard_normal((mi, n))
    problem = qpsolvers.Problem(
        np.zeros((n, n)),
        rng.standard_normal(n),
        G,
        G @ x0 + rng.uniform(0.0, 1.0, mi),
        lb=x0 - 3.0,
        ub=x0 + 3.0,
    )
    _check(rnn_solve_problem(problem), _clarabel(problem), unique_x=True)


@pytest.mark.parametrize("zero_eq", [False, True])
def test_dependent_rows(zero_eq: bool) -> None:
    """Linearly dependent equalities, duplicated inequalities (non-unique
    multipliers) and, optionally, an equality ``0·x = 1e-17``."""
    rng = np.random.default_rng(3)
    n = 12
    P, q = _strictly_convex(rng, n)
    x0 = rng.standard_normal(n)
    A0 = rng.standard_normal((3, n))
    A = np.vstack([A0, A0[0] + A0[1], 2.0 * A0[2]])
    b = A @ x0
    if zero_eq:
        A = np.vstack([A, np.zeros(n)])
        b = np.concatenate([b, [1e-17]])
    G = rng.standard_normal((15, n))
    h = G @ x0 + rng.uniform(0.0, 1.0, 15)
    # duplicates of rows that are active at the solution
    ref0 = _clarabel(qpsolvers.Problem(P, q, G, h, A0, A0 @ x0))
    active = np.flatnonzero(ref0.z > 1e-6)[:3]
    assert active.size > 0
    problem = qpsolvers.Problem(
        P, q, np.vstack([G, G[active]]), np.concatenate([h, h[active]]), A, b
    )
    _check(rnn_solve_problem(problem), _clarabel(problem), unique_x=True)


def test_primal_infeasible_certificate() -> None:
    """``gᵀx ≤ -1`` and ``-gᵀx ≤ -1``: detected, not run to the iteration limit."""
    rng = np.random.default_rng(4)
    n = 10
    g = rng.standard_normal(n)
    G = np.vstack([g, -g, rng.standard_normal((5, n))])
    h = np.array([-1.0, -1.0] + [1.0] * 5)
    sol = rnn_solve_problem(qpsolvers.Problem(np.eye(n), rng.standard_normal(n), G, h))
    assert sol.found is False
    assert sol.extras["status"] == "primal_infeasible", sol.extras
    assert sol.extras["iterations"] < 200


def test_time_limit_resumes_the_proximal_phase() -> None:
    """Cut into chunks by ``time_limit``, the solve reaches the same point."""
    rng = np.random.default_rng(5)
    n, mi = 10, 25
    x0 = rng.standard_normal(n)
    G = rng.standard_normal((mi, n))
    problem = qpsolvers.Problem(
        np.zeros((n, n)), rng.standard_normal(n), G, G @ x0 + 0.5, lb=x0 - 3.0, ub=x0 + 3.0
    )
    a = rnn_solve_problem(problem)
    b = rnn_solve_problem(problem, time_limit=60.0)
    assert a.found and b.found
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
