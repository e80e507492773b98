"""Tests of the RNN model (14) as a QP solver (converged and real-time modes)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as spa

from qpbench.solvers import register_solvers, rnn_solve_problem
from qpbench.solvers.reference import solve_reference
from qpbench.solvers.rnn import DEFAULT_MAX_ITER, RNNSettings, RNNWorkspace, check_settings

from .solver_fixtures import (
    degenerate_qp,
    infeasible_qp,
    random_qp,
    rhc_sequence,
    sample_problems,
)

# one tolerance table: (‖x - x*‖∞, each residual of qpsolvers' Solution)
TOL = {
    "converged": (1e-7, 1e-8),
    "eps_mid": (1e-3, 1e-6),
    "realtime_final": (1e-6, 1e-6),
}

RANDOM_SHAPES = [
    # n, me, mi, box
    (5, 0, 0, True),
    (10, 2, 0, False),
    (10, 0, 15, False),
    (20, 3, 30, True),
    (35, 3, 60, True),
    (40, 0, 80, False),
]


def reference(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    """High-accuracy reference (its own residuals ≤ 1e-9): quadprog, Clarabel, ProxQP."""
    attempts = [
        ("quadprog", {}),
        ("clarabel", {"tol_gap_abs": 1e-12, "tol_gap_rel": 0.0, "tol_feas": 1e-12}),
        ("proxqp", {"eps_abs": 1e-10, "eps_rel": 0.0}),
    ]
    for solver, settings in attempts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = qpsolvers.solve_problem(problem, solver, **settings)
        if ref.found and ref.is_optimal(1e-9):
            return ref
    raise AssertionError("no reference solver reached residuals <= 1e-9")


def assert_matches(sol: qpsolvers.Solution, ref: qpsolvers.Solution, key: str) -> None:
    x_tol, r_tol = TOL[key]
    assert sol.found, sol.extras
    assert np.all(np.isfinite(sol.x))
    assert np.max(np.abs(sol.x - ref.x)) <= x_tol
    assert sol.primal_residual() <= r_tol
    assert sol.dual_residual() <= r_tol
    assert sol.duality_gap() <= r_tol


@pytest.fixture(scope="module")
def fig1_seq() -> list[qpsolvers.Problem]:
    return rhc_sequence(0.01, 5, 5, steps=40, acc_scale=0.003, stride=4)


@pytest.fixture(scope="module")
def experiment_seq() -> list[qpsolvers.Problem]:
    return rhc_sequence(0.001, 18, 12, steps=40, acc_scale=0.01, stride=5)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("n", "me", "mi", "box"), RANDOM_SHAPES)
def test_random_converged(n: int, me: int, mi: int, box: bool, seed: int) -> None:
    problem = random_qp(n, me, mi, box=box, seed=seed)
    sol = rnn_solve_problem(problem)
    assert_matches(sol, reference(problem), "converged")
    assert sol.extras["status"] == "solved"
    assert sol.extras["e_inf"] <= 1e-6
    if box:
        assert sol.z_box is not None and sol.z_box.shape == (n,)


@pytest.mark.parametrize("kind", ["weak", "duplicate", "both"])
def test_degenerate(kind: str) -> None:
    problem = degenerate_qp(kind)
    assert_matches(rnn_solve_problem(problem), reference(problem), "converged")


def test_warm_start_from_solution_is_immediate() -> None:
    problem = random_qp(20, 3, 30, seed=4)
    sol = rnn_solve_problem(problem)
    again = rnn_solve_problem(
        problem, initvals=sol.x, init_y=sol.y, init_z=sol.z, init_z_box=sol.z_box
    )
    assert again.found and again.extras["iterations"] <= 1


@pytest.mark.parametrize("eps", [1e-3, 1e-6])
def test_eps_abs(eps: float) -> None:
    problem = random_qp(20, 3, 30, seed=5)
    sol = rnn_solve_problem(problem, eps_abs=eps, eps_rel=0.0)
    assert sol.found
    assert max(sol.primal_residual(), sol.dual_residual(), sol.duality_gap()) <= eps


def test_sparse_input_and_limits() -> None:
    dense = random_qp(10, 2, 12, seed=6)
    problem = qpsolvers.Problem(
        spa.csc_matrix(dense.P), dense.q, spa.csc_matrix(dense.G), dense.h,
        spa.csc_matrix(dense.A), dense.b, dense.lb, dense.ub,
    )  # fmt: skip
    assert_matches(rnn_solve_problem(problem), reference(dense), "converged")
    short = rnn_solve_problem(dense, max_iter=1)
    assert not short.found and short.extras["status"] == "max_iter"
    timed = rnn_solve_problem(dense, time_limit=10.0)
    assert timed.found


def test_time_limit_binds_instead_of_the_default_cap() -> None:
    assert RNNSettings.from_kwargs({}).max_iter == DEFAULT_MAX_ITER
    timed = RNNSettings.from_kwargs({"time_limit": 1.0})
    assert timed.max_iter is not None and timed.max_iter > 10**9
    assert RNNSettings.from_kwargs({"time_limit": 1.0, "max_iter": 7}).max_iter == 7
    realtime = RNNSettings.from_kwargs({"time_limit": 1.0, "mode": "realtime"})
    assert realtime.max_iter == DEFAULT_MAX_ITER


def test_infeasible() -> None:
    for mode in ("converged", "realtime"):
        sol = rnn_solve_problem(infeasible_qp(), mode=mode)
        assert sol.found is False
        assert sol.extras["status"] == "primal_infeasible"
        assert sol.x is None or np.all(np.isfinite(sol.x))


def _unbounded_ray_qp(seed: int) -> qpsolvers.Problem:
    """``P ⪰ 0`` of rank 4 in R⁸ with a ray ``d``: ``Pd = 0``, ``Gd < 0``, ``qᵀd = -1``."""
    rng = np.random.default_rng(seed)
    n = 8
    M = rng.standard_normal((n, 4))
    d = np.linalg.svd(M.T)[2][-1]  # in the null space of Mᵀ, so Pd = 0
    q = rng.standard_normal(n)
    q -= (q @ d + 1.0) * d  # ‖d‖ = 1
    G = rng.standard_normal((6, n))
    G -= np.outer(np.maximum(G @ d, 0.0) + 0.1, d)
    return qpsolvers.Problem(M @ M.T, q, G, np.ones(6))


@pytest.mark.parametrize("case", ["axis", "ray0", "ray1"])
def test_unbounded(case: str) -> None:
    """Unboundedness is detected with a certificate, not left to the iteration limit."""
    if case == "axis":
        P = np.diag([1.0, 0.0])
        q = np.array([0.0, -1.0])
        problem = qpsolvers.Problem(P, q, np.array([[1.0, 0.0]]), np.array([1.0]))
    else:
        problem = _unbounded_ray_qp(int(case[-1]))
    sol = rnn_solve_problem(problem)
    assert sol.found is False
    assert sol.extras["status"] == "dual_infeasible", sol.extras
    assert sol.x is None or np.all(np.isfinite(sol.x))


def test_registered_with_qpsolvers() -> None:
    register_solvers()
    assert "rnn" in qpsolvers.available_solvers
    assert "rnn" in qpsolvers.dense_solvers
    problem = random_qp(8, 1, 6, seed=8)
    sol = qpsolvers.solve_problem(problem, solver="rnn")
    assert_matches(sol, reference(problem), "converged")
    x = qpsolvers.solve_qp(
        problem.P, problem.q, problem.G, problem.h, problem.A, problem.b, solver="rnn"
    )
    assert x is not None


@pytest.mark.parametrize("family", ["fig1", "experiment"])
def test_rhc_converged_cold_and_warm(family: str, request: pytest.FixtureRequest) -> None:
    seq = request.getfixturevalue(f"{family}_seq")
    prev = None
    for problem in seq:
        ref = reference(problem)
        assert_matches(rnn_solve_problem(problem), ref, "converged")
        if prev is not None:
            warm = rnn_solve_problem(problem, initvals=prev.x, init_y=prev.y, init_z=prev.z)
            assert_matches(warm, ref, "converged")
        prev = ref


def test_rhc_realtime_window(fig1_seq: list[qpsolvers.Problem]) -> None:
    """Real-time mode: e decays like the exact flow, exp(-2κγτ) = e⁻⁶ per window."""
    problem = fig1_seq[-1]
    ref = reference(problem)
    state: dict = {}
    e_prev = None
    for _ in range(4):
        sol = rnn_solve_problem(problem, mode="realtime", **state)
        assert sol.found and sol.extras["status"] == "realtime"
        assert sol.extras["pseudo_time"] == pytest.approx(0.01)
        if e_prev is not None and e_prev > 1e-8:
            assert sol.extras["e_inf"] <= 1.2 * np.exp(-6.0) * e_prev
        e_prev = sol.extras["e_inf"]
        state = {"initvals": sol.x, "init_y": sol.y, "init_z": sol.z}
    assert np.max(np.abs(sol.x - ref.x)) <= TOL["realtime_final"][0]


def test_realtime_exact_flow_on_small_error() -> None:
    """Starting near the solution, one window scales e by exp(-2κγ·window)."""
    problem = random_qp(10, 2, 10, seed=9)
    sol = rnn_solve_problem(problem)
    x0 = sol.x + 1e-6
    kw = {"init_y": sol.y, "init_z": sol.z, "init_z_box": sol.z_box}
    a = rnn_solve_problem(problem, initvals=x0, mode="realtime", window=0.0, **kw)
    b = rnn_solve_problem(problem, initvals=x0, mode="realtime", window=0.002, **kw)
    ratio = b.extras["e_inf"] / a.extras["e_inf"]
    assert ratio == pytest.approx(np.exp(-2 * 3 * 100 * 0.002), rel=1e-3)


@pytest.mark.parametrize(
    ("name", "problem"),
    sample_problems() or [pytest.param("none", None, marks=pytest.mark.skip("no samples"))],
)
def test_samples(name: str, problem: qpsolvers.Problem) -> None:
    ref = solve_reference(problem)
    sol = rnn_solve_problem(problem)
    if not ref.accepted:  # fig8-n5 right after the disturbance: (9e) is infeasible
        assert not sol.found, f"{name}: infeasible per {ref.attempts}, rnn says found"
        assert sol.x is None or np.all(np.isfinite(sol.x))
        return
    assert_matches(sol, ref.solution, "converged")


def _fresh(problem: qpsolvers.Problem, **kw: object) -> qpsolvers.Solution:
    from qpbench.solvers.rnn import clear_cache

    clear_cache()
    return rnn_solve_problem(problem, **kw)


def _same_solution(a: qpsolvers.Solution, b: qpsolvers.Solution) -> None:
    assert a.extras["status"] == b.extras["status"]
    assert a.extras["iterations"] == b.extras["iterations"]
    for u, v in ((a.x, b.x), (a.y, b.y), (a.z, b.z), (a.z_box, b.z_box)):
        assert (u is None) == (v is None)
        if u is not None:
            np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("box", [False, True])
def test_factor_cache_never_stale(box: bool) -> None:
    """Reused factors give bitwise the cache-free result, also after in-place edits."""

    def solve(problem: qpsolvers.Problem) -> qpsolvers.Solution:
        return rnn_solve_problem(problem, reuse_factors=True)

    pb = random_qp(20, 3, 30, box=box, seed=7)
    other = random_qp(20, 3, 30, box=box, seed=8)  # same sizes: same cache slot
    for _ in range(2):
        _same_solution(solve(pb), _fresh(pb))
        _same_solution(solve(other), _fresh(other))
    # in-place edits of P, of a row of A and of a row of G must not reuse stale factors
    solve(pb)
    pb.P[0, 0] += 0.5
    _same_solution(solve(pb), _fresh(pb))
    solve(pb)
    pb.A[1, 2] += 0.25
    pb.b[:] = pb.A @ np.linalg.lstsq(pb.A, pb.b, rcond=None)[0]
    _same_solution(solve(pb), _fresh(pb))
    for row in (0, 29):
        solve(pb)
        pb.G[row] *= -1.0
        pb.h[row] = abs(pb.h[row]) + 1.0
        _same_solution(solve(pb), _fresh(pb))
    # a sign-of-zero change is a content change too (bitwise comparison)
    pb.P[0, 1] = pb.P[1, 0] = 0.0
    solve(pb)
    pb.P[0, 1] = pb.P[1, 0] = -0.0
    _same_solution(solve(pb), _fresh(pb))


def test_workspace_matches_plain_calls_across_sizes() -> None:
    """A workspace (a session's) gives the plain call's result, also when the sizes change."""
    workspace = RNNWorkspace({"eps_abs": 1e-9, "reuse_factors": True})
    for problem in (random_qp(12, 2, 15, seed=1), random_qp(12, 2, 15, seed=2),
                    random_qp(8, 1, 9, box=False, seed=3)):  # fmt: skip
        plain = rnn_solve_problem(problem, eps_abs=1e-9)
        kept = workspace.solve(problem)
        assert kept.found and kept.extras["iterations"] == plain.extras["iterations"]
        np.testing.assert_array_equal(kept.x, plain.x)
        again = workspace.solve(problem, kept.x, (kept.y, kept.z, kept.z_box))
        assert again.found and again.extras["iterations"] == 0


def test_checked_settings_are_shared_and_warm_arrays_kept_apart() -> None:
    z = np.ones(3)
    st, warm = check_settings({"eps_abs": 1e-6, "init_z": z})
    assert warm[1] is z and warm[0] is None and st.eps_abs == 1e-6
    assert check_settings({"eps_abs": 1e-6})[0] is st


@pytest.mark.parametrize("box", [False, True])
def test_one_compiled_call_is_rnn_prox_bitwise(box: bool) -> None:
    """rnn_converged_call (the solver's path) takes rnn_prox's steps, bitwise, and z = max(μ, 0)."""
    from qpbench.solvers._dense import to_dense
    from qpbench.solvers._rnn_kernel import (
        INFO_SIZE,
        new_cache,
        rnn_converged_call,
        rnn_prox,
        work_size,
        zero_nonfinite,
    )
    from qpbench.solvers.rnn import _unit_scale

    qp = to_dense(random_qp(10, 2, 12, box=box, seed=4))
    n, me, mi = qp.n, qp.b.shape[0], qp.h.shape[0]
    data = (qp.P, qp.q, qp.A, qp.b, qp.G, qp.h)
    start = np.full(n, np.nan), np.zeros(me), np.full(mi, -0.0)
    unscale = _unit_scale(n, me, mi)
    x, lam, mu = (v.copy() for v in start)
    zero_nonfinite(x, lam, mu)
    info, direction = np.zeros(INFO_SIZE), np.zeros(n + me + mi)
    ybar = (x.copy(), lam.copy(), mu.copy())
    rnn_prox(data, (x, lam, mu), ybar, 1e-8, 3e-6, 0.95, (1e-9,) * 3, 200, info, direction,
             new_cache(n, me, mi), unscale)  # fmt: skip
    x2, lam2, mu2 = (v.copy() for v in start)
    z, work = np.empty(mi), np.full(work_size(n, me, mi), np.nan)
    rnn_converged_call(data, x2, lam2, mu2, z, work, 1e-8, 3e-6, 0.95, 1e-9, 200, True,
                       new_cache(n, me, mi), unscale)  # fmt: skip
    for a, b in ((x, x2), (lam, lam2), (mu, mu2), (info, work[:INFO_SIZE])):
        assert a.tobytes() == b.tobytes()
    assert z.tobytes() == np.maximum(mu, 0.0).tobytes()


def test_solution_arrays_are_the_calls_own() -> None:
    """No copies of the dense inputs, but the returned x, y, z are new arrays each call."""
    problem = random_qp(6, 1, 7, box=False, seed=5)
    first = rnn_solve_problem(problem)
    second = rnn_solve_problem(problem, first.x, init_y=first.y, init_z=first.z)
    assert second.x is not first.x and second.z is not first.z and second.y is not first.y
    np.testing.assert_array_equal(second.x, first.x)
    workspace = RNNWorkspace({})
    a = workspace.solve(problem)
    b = workspace.solve(problem)
    assert a.x is not b.x and a.z is not b.z
    np.testing.assert_array_equal(a.x, first.x)
    np.testing.assert_array_equal(b.z, first.z)
