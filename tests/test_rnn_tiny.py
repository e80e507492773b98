"""The tiny path: active-set Newton steps on the RNN's equilibrium, checked against quadprog.

:func:`qpbench.solvers._rnn_tiny.rnn_tiny` accepts a state only when it passes
the converged mode's test, and otherwise leaves the start untouched for the
general kernel. The reference is quadprog (Goldfarb-Idnani, an exact dual
active-set method), with a stated tolerance of 1e-7 on x.
"""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem
from qpbench.solvers._rnn_kernel import INFO_ITERS, INFO_SIZE
from qpbench.solvers._rnn_tiny import TINY_STEPS, is_tiny, rnn_tiny
from qpbench.solvers.rnn import to_dense
from tests.solver_fixtures import degenerate_qp, random_qp


def _call(problem: qpsolvers.Problem, tol: float = 1e-9, start: tuple | None = None):
    """``rnn_tiny`` on the problem's dense form: (accepted, x, λ, μ, z, info, start copies)."""
    qp = to_dense(problem)
    n, me, mi = qp.n, qp.b.shape[0], qp.h.shape[0]
    x, lam, mu = start if start is not None else (np.zeros(n), np.zeros(me), np.zeros(mi))
    x, lam, mu = x.copy(), lam.copy(), mu.copy()
    before = (x.copy(), lam.copy(), mu.copy())
    z = np.full(mi, np.nan)
    info = np.full(INFO_SIZE, -7.0)
    data = (qp.P, qp.q, qp.A, qp.b, qp.G, qp.h)
    ok = rnn_tiny(data, x, lam, mu, z, info, tol, 0.5, TINY_STEPS)
    return ok, x, lam, mu, z, info, before


def _kkt(problem: qpsolvers.Problem, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> float:
    """Largest KKT residual (primal, dual, complementarity), evaluated here with numpy."""
    P, q, G, h = problem.P, problem.q, problem.G, problem.h
    dual = P @ x + q + G.T @ z
    prim = np.maximum(G @ x - h, 0.0).max()
    if problem.A is not None:
        dual = dual + problem.A.T @ y
        prim = max(prim, np.abs(problem.A @ x - problem.b).max())
    comp = np.abs(z * (h - G @ x)).max()
    return float(max(prim, np.abs(dual).max(), comp, -z.min()))


@pytest.mark.parametrize("seed", range(12))
def test_accepted_states_are_quadprogs_solution(seed: int) -> None:
    """Every accepted state is the KKT point (1e-7 on x against quadprog)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    me, mi = int(rng.integers(0, 3)), int(rng.integers(1, 3 * n))
    problem = random_qp(n, me, mi, box=False, seed=seed)
    ok, x, lam, mu, z, info, _ = _call(problem)
    ref = qpsolvers.solve_problem(problem, "quadprog")
    assert ref.found
    if ok:
        np.testing.assert_allclose(x, ref.x, atol=1e-7)
        assert _kkt(problem, x, lam, z) <= 1e-8
        assert np.array_equal(z, np.maximum(mu, 0.0))
        assert info[INFO_ITERS] <= TINY_STEPS
    sol = rnn_solve_problem(problem, eps_abs=1e-9)  # tiny path or the general kernel
    assert sol.found
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-7)


def test_most_small_random_qps_take_the_tiny_path() -> None:
    """The path is used, not only declined: most of 40 small QPs pass within its steps."""
    accepted = sum(_call(random_qp(6, 1, 8, box=False, seed=s))[0] for s in range(40))
    assert accepted >= 30


def test_the_2x2_qp_in_two_steps() -> None:
    """Unconstrained step, then the row it violates: the solution by hand."""
    problem = qpsolvers.Problem(
        np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([1.0, -1.0]),
        np.array([[1.0, 1.0]]), np.array([0.5]),
    )  # fmt: skip
    ok, x, _, mu, _, info, _ = _call(problem)
    assert ok and info[INFO_ITERS] == 2
    np.testing.assert_allclose(x, [-0.875, 1.375], atol=1e-14)
    np.testing.assert_allclose(mu, [0.0625], atol=1e-14)


def test_a_start_at_the_solution_takes_no_step() -> None:
    problem = random_qp(8, 1, 9, box=False, seed=3)
    sol = rnn_solve_problem(problem, eps_abs=1e-9)
    qp = to_dense(problem)
    start = (sol.x, sol.y, sol.z)
    ok, x, _, _, _, info, _ = _call(problem, start=start)
    assert ok and info[INFO_ITERS] == 0
    assert np.array_equal(x, sol.x)
    assert is_tiny(qp.n, qp.b.shape[0] + qp.h.shape[0])


@pytest.mark.parametrize(
    "case", ["singular_P", "infeasible", "dependent", "weak", "duplicate", "both"]
)
def test_declined_problems_keep_the_start(case: str) -> None:
    """A problem the path cannot finish leaves the start as it was; the general kernel solves it."""
    if case == "singular_P":  # an LP: no Cholesky factor of P
        problem = qpsolvers.Problem(
            np.zeros((2, 2)), np.array([-1.0, -1.0]), np.array([[1.0, 0.0], [0.0, 1.0]]),
            np.array([1.0, 1.0]),
        )  # fmt: skip
    elif case == "infeasible":
        problem = qpsolvers.Problem(
            np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
        )
    elif case == "dependent":  # three violated rows on two variables
        problem = qpsolvers.Problem(
            np.eye(2), np.array([5.0, 5.0]), -np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]),
            np.array([-1.0, -1.0, -1.0]),
        )  # fmt: skip
    else:
        problem = degenerate_qp(case)
    qp = to_dense(problem)
    rng = np.random.default_rng(1)
    sizes = (qp.n, qp.b.shape[0], qp.h.shape[0])
    start = (rng.standard_normal(sizes[0]), rng.standard_normal(sizes[1]), rng.random(sizes[2]))
    ok, x, lam, mu, _, _, before = _call(problem, start=start)
    if not ok:
        for got, was in zip((x, lam, mu), before, strict=True):
            assert np.array_equal(got, was)
    else:  # degenerate but solvable: then it must be the solution
        ref = qpsolvers.solve_problem(problem, "quadprog")
        np.testing.assert_allclose(x, ref.x, atol=1e-7)
    if case in ("singular_P", "infeasible"):
        assert not ok
    sol = rnn_solve_problem(problem, eps_abs=1e-9)
    if case == "infeasible":
        assert sol.extras["status"] == "primal_infeasible"
    else:
        assert sol.found


def test_plain_form_check_and_its_fallbacks() -> None:
    """to_dense's compiled check keeps the problem's arrays; other inputs still convert."""
    problem = random_qp(5, 1, 4, box=False, seed=2)
    qp = to_dense(problem)
    assert qp.P is problem.P and qp.G is problem.G and qp.A is problem.A  # no copies
    for name in ("P", "G", "h"):  # read-only: the Python checks, still no copy
        ro = random_qp(5, 1, 4, box=False, seed=2)
        getattr(ro, name).flags.writeable = False
        assert getattr(to_dense(ro), name) is getattr(ro, name)
    fortran = random_qp(5, 1, 4, box=False, seed=2)
    fortran.G = np.asfortranarray(np.vstack([fortran.G, fortran.G]))[:4]  # not C-contiguous
    assert to_dense(fortran).G.flags.c_contiguous
    np.testing.assert_array_equal(to_dense(fortran).G, problem.G)
    nan_h = random_qp(5, 1, 4, box=False, seed=2)
    nan_h.h = nan_h.h.copy()
    nan_h.h[1] = np.inf  # an absent row: dropped
    assert to_dense(nan_h).h.shape == (3,)
    f32 = random_qp(5, 1, 4, box=False, seed=2)
    f32.q = f32.q.astype(np.float32)
    assert to_dense(f32).q.dtype == np.float64
    sol = rnn_solve_problem(f32, eps_abs=1e-9)
    assert sol.found


def test_warm_up_compiles_what_a_dumped_step_needs() -> None:
    """After warm_up, solving a stored RHC step compiles nothing more (a fresh process).

    The warm-up QPs are tiny: without its QPs of many rows, the general kernel
    was left for the first timed solve of every worker, which then timed out.
    """
    import json
    import subprocess
    import sys
    from pathlib import Path

    sample = Path(__file__).parents[1] / "problems" / "samples" / "fig1" / "step_00000.npz"
    code = f"""
import json, qpbench, qpsolvers
from qpbench.solvers import register_solvers, warm_up
from qpbench.solvers import _rnn_kernel, _rnn_tiny
register_solvers()
warm_up()
kernels = (_rnn_kernel.rnn_converged_call, _rnn_kernel.rnn_newton, _rnn_tiny.rnn_tiny)
before = [len(k.signatures) for k in kernels]
problem = qpsolvers.Problem.load({str(sample)!r})
for solver in ("rnn", "dnn"):
    for settings in ({{}}, {{"time_limit": 1.0}}, {{"mode": "realtime"}}):
        qpsolvers.solve_problem(problem, solver, **settings)
print(json.dumps([before, [len(k.signatures) for k in kernels]]))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert min(before) >= 1  # every kernel compiled (or loaded) by the warm-up
    assert after == before  # and nothing compiled by the solves
