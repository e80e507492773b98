"""RNN converged mode on problems shaped like the dense Maros-Meszaros subset.

Badly scaled rows and columns, degenerate LP-like QPs (a cost that is zero on
most variables, redundant equalities, boxes), large multipliers. Each result
is checked against a reference solver at high accuracy
(:func:`qpbench.solvers.reference.solve_reference`); the BLAS thread helper is
checked to restore the caller's thread count.
"""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem
from qpbench.solvers._blas import _setters, single_threaded_blas
from qpbench.solvers.reference import solve_reference

EPS = 1e-7  # residual tolerance asked of the RNN
OBJ_TOL = 1e-5  # relative objective agreement with the reference


def _reference(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    ref = solve_reference(problem, tol=1e-8)
    assert ref.accepted, ref.attempts
    return ref.solution


def _objective(problem: qpsolvers.Problem, x: np.ndarray) -> float:
    return float(0.5 * x @ problem.P @ x + problem.q @ x)


def _check(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    ref = _reference(problem)
    sol = rnn_solve_problem(problem, eps_abs=EPS, max_iter=20_000)
    assert sol.found, sol.extras
    assert sol.extras["status"] == "solved"
    for value in (sol.primal_residual(), sol.dual_residual(), sol.duality_gap()):
        assert value <= 10 * EPS, sol.extras
    obj, obj_ref = _objective(problem, sol.x), _objective(problem, ref.x)
    assert abs(obj - obj_ref) <= OBJ_TOL * max(1.0, abs(obj_ref))
    return sol


def _with_box(G: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Gx ≤ h`` and ``-1 ≤ x ≤ 1`` as one set of inequality rows."""
    n = G.shape[1]
    eye = np.eye(n)
    return np.vstack([G, eye, -eye]), np.concatenate([h, np.ones(2 * n)])


def degenerate_lp_qp(seed: int, n: int = 40) -> qpsolvers.Problem:
    """A QP whose cost is quadratic in a few variables only, with boxes,
    inequalities and a redundant equality (the sum of two others)."""
    rng = np.random.default_rng(seed)
    k = n // 8
    M = rng.standard_normal((k, k))
    P = np.zeros((n, n))
    P[:k, :k] = M @ M.T
    q = rng.standard_normal(n)
    x0 = rng.uniform(-0.5, 0.5, n)
    A = rng.standard_normal((3, n))
    A = np.vstack([A, A[0] + A[1]])
    G = rng.standard_normal((2 * n, n))
    h = G @ x0 + rng.uniform(0.0, 0.5, 2 * n)
    return qpsolvers.Problem(P, q, *_with_box(G, h), A, A @ x0)


def badly_scaled_qp(seed: int, n: int = 30, spread: float = 4.0) -> qpsolvers.Problem:
    """A strictly convex QP whose rows and columns are scaled by
    ``10^U(-spread/2, spread/2)`` (condition numbers up to ``10^(2·spread)``)."""
    rng = np.random.default_rng(seed)
    dc = 10.0 ** rng.uniform(-spread / 2, spread / 2, n)
    M = rng.standard_normal((n, n))
    P = dc[:, None] * (M @ M.T / n + 0.1 * np.eye(n)) * dc[None, :]
    q = dc * rng.standard_normal(n)
    x0 = rng.standard_normal(n) / dc
    G = rng.standard_normal((2 * n, n)) * dc[None, :]
    dr = 10.0 ** rng.uniform(-spread / 2, spread / 2, 2 * n)
    G *= dr[:, None]
    h = G @ x0 + dr * rng.uniform(0.0, 1.0, 2 * n)
    A = rng.standard_normal((2, n)) * dc[None, :]
    return qpsolvers.Problem(P, q, G, h, A, A @ x0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_degenerate_lp_like_qp(seed: int) -> None:
    """Semidefinite cost, redundant equality, boxes: solved to the tolerance."""
    _check(degenerate_lp_qp(seed))


@pytest.mark.parametrize("seed", [0, 1])
def test_badly_scaled_qp(seed: int) -> None:
    """Rows and columns over four orders of magnitude: solved to the tolerance."""
    sol = _check(badly_scaled_qp(seed))
    ref = _reference(badly_scaled_qp(seed))
    scale = max(1.0, float(np.max(np.abs(ref.x))))
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-4 * scale


def test_pure_lp_with_redundant_rows() -> None:
    """P = 0: an LP with a duplicated inequality and a bounded feasible set."""
    rng = np.random.default_rng(5)
    n = 25
    G = rng.standard_normal((50, n))
    G = np.vstack([G, G[:5]])
    x0 = rng.uniform(-0.5, 0.5, n)
    h = G @ x0 + rng.uniform(0.0, 0.2, G.shape[0])
    problem = qpsolvers.Problem(np.zeros((n, n)), rng.standard_normal(n), *_with_box(G, h))
    _check(problem)


def test_single_threaded_blas_restores_the_thread_count() -> None:
    """The thread-local count of every OpenBLAS found is restored on exit."""
    setters = _setters()
    before = [fn(3) for fn in setters]
    try:
        with single_threaded_blas():
            pass
        assert [fn(3) for fn in setters] == [3] * len(setters)
    finally:
        for fn, k in zip(setters, before, strict=True):
            fn(k)


def test_solution_unchanged_by_the_blas_threads() -> None:
    """Same result whether or not the caller already runs one BLAS thread."""
    problem = degenerate_lp_qp(3)
    a = rnn_solve_problem(problem, eps_abs=EPS)
    with single_threaded_blas():
        b = rnn_solve_problem(problem, eps_abs=EPS)
    assert a.extras["status"] == b.extras["status"] == "solved"
    assert np.max(np.abs(a.x - b.x)) <= 1e-9 * max(1.0, float(np.max(np.abs(a.x))))


def test_primal_weight_keeps_a_far_travelling_lp_like_qp_short() -> None:
    """QISRAEL (LP-like, x and z in the hundreds and thousands) within 1500 Newton steps.

    With one proximal weight for x and the multipliers (1e-8) the steps on
    it are cut to tiny lengths and it takes over 3000; with the primal weight
    ``sigma_primal`` (3e-6) about 500. Counted in steps, not timed.
    """
    from qpbench.instances.dense_sets import DENSE_DIR, read_mat_problem

    problem = read_mat_problem(DENSE_DIR / "QISRAEL.mat")
    sol = rnn_solve_problem(problem, eps_abs=1e-6, max_iter=1500)
    assert sol.extras["status"] == "solved", sol.extras
    assert sol.extras["iterations"] <= 1500
    for value in (sol.primal_residual(), sol.dual_residual(), sol.duality_gap()):
        assert value <= 1e-6, sol.extras
    ref = qpsolvers.solve_problem(problem, "piqp", eps_abs=1e-9, eps_rel=0.0)
    assert ref.found
    obj, ref_obj = _objective(problem, sol.x), _objective(problem, ref.x)
    assert abs(obj - ref_obj) <= OBJ_TOL * max(1.0, abs(ref_obj))


@pytest.mark.parametrize("key", ["sigma", "sigma_primal"])
def test_non_positive_proximal_weight_is_a_param_error(key: str) -> None:
    with pytest.raises(qpsolvers.ParamError, match=key):
        rnn_solve_problem(degenerate_lp_qp(0), **{key: 0.0})


def test_a_solve_split_by_the_time_limit_takes_the_steps_of_one_call() -> None:
    """With a time limit the solve runs in chunks of steps; the path is the same.

    QISRAEL takes some hundred Newton steps in several proximal subproblems,
    so the chunks (the first is 5 steps) cut Newton loops in the middle. A cut
    loop used to restart its line-search history and regularization hint,
    which changed the path (414 steps in one call, 299 in chunks). The kernel
    now resumes it where it stopped; the solutions agree to round-off (BLAS
    on buffers at other addresses may round differently) and the step counts
    to a few percent (here they are equal).
    """
    from qpbench.instances.dense_sets import DENSE_DIR, read_mat_problem

    problem = read_mat_problem(DENSE_DIR / "QISRAEL.mat")
    whole = rnn_solve_problem(problem, eps_abs=1e-6, max_iter=5000)
    split = rnn_solve_problem(problem, eps_abs=1e-6, max_iter=5000, time_limit=60.0)
    assert whole.extras["status"] == split.extras["status"] == "solved"
    assert whole.extras["prox_iterations"] > 1
    steps = whole.extras["iterations"]
    assert abs(split.extras["iterations"] - steps) <= 0.05 * steps
    np.testing.assert_allclose(split.x, whole.x, rtol=1e-6, atol=1e-6)
