"""The shifted warm start and the horizon layout of the condensed QP (10)."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.model.robot import PANDA, THETA0
from qpbench.schemes.layout import CONDENSED_ROW_BLOCKS, condensed_layout, condensed_rows
from qpbench.schemes.rhc import RHCBuilder, RHCSettings, prediction_matrix
from qpbench.sessions import Block, HorizonLayout, WarmStart, WarmStarter, shift
from qpbench.sessions.warm_start import shift_vector


def test_shift_vector_by_hand() -> None:
    v = np.array([1.0, 2.0, 3.0, 10.0, 20.0, 30.0, 99.0])
    blocks = (Block(0, 3), Block(3, 3))  # entry 6 is in no block
    assert shift_vector(v, blocks, "repeat").tolist() == [2, 3, 3, 20, 30, 30, 99]
    assert shift_vector(v, blocks, "zero").tolist() == [2, 3, 0, 20, 30, 0, 99]
    assert v.tolist() == [1, 2, 3, 10, 20, 30, 99]  # input untouched


def test_layout_rejects_overlaps_and_bad_tails() -> None:
    with pytest.raises(ValueError):
        HorizonLayout(n=4, n_eq=0, n_ineq=0, x=(Block(0, 3), Block(2, 2)))
    with pytest.raises(ValueError):
        HorizonLayout(n=4, n_eq=0, n_ineq=0, x=(Block(2, 3),))
    with pytest.raises(ValueError):
        HorizonLayout(n=4, n_eq=0, n_ineq=0, x_tail="mean")


@pytest.fixture(scope="module")
def builder() -> RHCBuilder:
    settings = RHCSettings.from_weights(0.01, 4, 3, 100.0, 0.1, 0.1, PANDA.limits)
    return RHCBuilder(settings)


def test_rows_are_what_rhcbuilder_puts_there(builder: RHCBuilder) -> None:
    """Each named row block has the coefficients and right-hand side of its meaning."""
    s = builder.settings
    N, Nu, tau, lim = s.N, s.Nu, s.tau, s.limits
    rng = np.random.default_rng(0)
    theta = THETA0 + 0.1 * rng.standard_normal(7)
    u_prev = 0.2 * rng.standard_normal(7)
    r_d = np.tile(PANDA.fk(theta), (N, 1))
    problem = builder.build(theta, u_prev, r_d)
    rows = condensed_rows(N, Nu)
    A = prediction_matrix(N, Nu, tau)
    for j in range(7):
        cols = slice(j * Nu, (j + 1) * Nu)
        others = np.ones(7 * Nu, dtype=bool)
        others[cols] = False
        for name in CONDENSED_ROW_BLOCKS:
            block = rows[(name, j)]
            for i in range(block.length):
                r = block.offset + i
                g, h = problem.G[r], problem.h[r]
                assert not np.any(g[others]), f"{name} joint {j} step {i} touches other joints"
                coeff = g[cols]
                if name.startswith("angle"):
                    # θ_j(k+i+1) = θ_j + (i+1)τ u_j(k-1) + A[i]·Δu_j
                    pred = theta[j] + (i + 1) * tau * u_prev[j]
                    sign, bound = (
                        (1, lim.theta_max[j])
                        if name.endswith("upper")
                        else (
                            -1,
                            -lim.theta_min[j],
                        )
                    )
                    np.testing.assert_allclose(coeff, sign * A[i], atol=0)
                    np.testing.assert_allclose(h, bound - sign * pred, rtol=1e-12)
                elif name.startswith("velocity"):
                    # u_j(k+i) = u_j(k-1) + Σ_{l<=i} Δu_j(k+l)
                    sign, bound = (
                        (1, lim.dtheta_max[j])
                        if name.endswith("upper")
                        else (
                            -1,
                            -lim.dtheta_min[j],
                        )
                    )
                    expected = sign * (np.arange(Nu) <= i)
                    np.testing.assert_array_equal(coeff, expected)
                    np.testing.assert_allclose(h, bound - sign * u_prev[j], rtol=1e-12)
                else:
                    # Δu_j(k+i) / τ within the acceleration limits
                    sign, bound = (
                        (1, lim.ddtheta_max[j])
                        if name.endswith("upper")
                        else (
                            -1,
                            -lim.ddtheta_min[j],
                        )
                    )
                    np.testing.assert_array_equal(coeff, sign * np.eye(Nu)[i])
                    np.testing.assert_allclose(h, tau * bound, rtol=1e-12)


def test_condensed_layout_covers_every_row_once(builder: RHCBuilder) -> None:
    s = builder.settings
    layout = condensed_layout(s.N, s.Nu)
    assert layout.n == builder.n
    assert sum(b.length for b in layout.z) == builder.M.shape[0]
    assert sum(b.length for b in layout.x) == builder.n
    assert layout.y == ()


def test_shifted_warm_start_moves_each_joint_block(builder: RHCBuilder) -> None:
    """x[j*Nu + i] = Δu_j(k+i|k): after the shift, entry i of joint j is old entry i+1."""
    s = builder.settings
    N, Nu = s.N, s.Nu
    layout = condensed_layout(N, Nu)
    x = np.arange(7 * Nu, dtype=float)  # x[j*Nu + i] = j*Nu + i
    z = np.arange(layout.n_ineq, dtype=float)
    y = np.array([7.0, 8.0, 9.0])
    warm = shift(WarmStart(x=x, y=y, z=z), layout)
    for j in range(7):
        for i in range(Nu - 1):
            assert warm.x[j * Nu + i] == j * Nu + i + 1
        assert warm.x[j * Nu + Nu - 1] == 0.0  # Δu = 0 after the horizon
    rows = condensed_rows(N, Nu)
    for (name, j), block in rows.items():
        seg = warm.z[block.offset : block.offset + block.length]
        expected = np.arange(block.offset + 1, block.offset + block.length + 1, dtype=float)
        expected[-1] = block.offset + block.length - 1  # last multiplier repeated
        np.testing.assert_array_equal(seg, expected, err_msg=f"{name} joint {j}")
    np.testing.assert_array_equal(warm.y, y)  # (9e) rows are not horizon-indexed


def test_warm_starter_modes_and_size_checks(builder: RHCBuilder) -> None:
    s = builder.settings
    theta, u_prev = THETA0.copy(), np.zeros(7)
    problem = builder.build(theta, u_prev, np.tile(PANDA.fk(theta), (s.N, 1)))
    solution = qpsolvers.solve_problem(problem, "quadprog")
    layout = condensed_layout(s.N, s.Nu)
    unshifted = WarmStarter("unshifted", layout)(solution, problem)
    np.testing.assert_array_equal(unshifted.x, solution.x)
    shifted = WarmStarter("shifted", layout)(solution, problem)
    np.testing.assert_array_equal(shifted.x[: s.Nu - 1], solution.x[1 : s.Nu])
    # the relaxed QP (no (9e)): y is left out, x and z still shift
    relaxed = qpsolvers.Problem(problem.P, problem.q, problem.G, problem.h)
    warm = WarmStarter("shifted", condensed_layout(s.N, s.Nu, n_eq=0))(solution, relaxed)
    assert warm.y is None and warm.z is not None
    assert WarmStarter("shifted", layout)(None, problem) is None
    with pytest.raises(ValueError):
        WarmStarter("sideways", layout)


def _small_qp() -> qpsolvers.Problem:
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    G = np.array([[1.0, 1.0], [-1.0, 0.0]])
    return qpsolvers.Problem(P, np.array([1.0, -1.0]), G, np.array([0.5, 1.0]),
                             np.array([[1.0, -1.0]]), np.array([0.1]))  # fmt: skip


def test_unshifted_warm_start_names_its_solution_only_when_complete() -> None:
    from qpbench.sessions.warm_start import warm_from_solution

    problem = _small_qp()
    solution = qpsolvers.solve_problem(problem, "quadprog")
    warm = warm_from_solution(solution, problem)
    assert warm.checked and warm.origin is solution
    assert warm.x is not solution.x and np.array_equal(warm.x, solution.x)  # a copy
    solution.y = np.array([np.nan])  # a part dropped: the values are not all there
    partial = warm_from_solution(solution, problem)
    assert partial.y is None and partial.origin is None and partial.checked


def test_sessions_skip_checks_only_for_checked_warm_starts() -> None:
    from qpbench.sessions import open_session
    from qpbench.sessions._common import Shape, from_last_result, warm_parts

    problem = _small_qp()
    shape = Shape.of(problem)
    bad = WarmStart(x=np.array([np.nan, 0.0]), z=np.zeros(5))
    assert warm_parts(bad, shape) == (None, None, None, None)  # unchecked: checked here
    for solver in ("proxqp", "daqp"):
        session = open_session(solver, problem, {})
        first = session.solve(problem)
        warm = WarmStarter("unshifted")(first, problem)
        assert from_last_result(warm, first)
        again = session.solve(problem, warm)  # keeps its own state: the same answer
        assert np.allclose(again.x, first.x, atol=1e-8)
        # the same values in a warm start that does not name its origin: compared
        plain = WarmStart(x=warm.x.copy(), y=warm.y.copy(), z=warm.z.copy())
        assert not from_last_result(plain, again)
        assert np.allclose(session.solve(problem, plain).x, first.x, atol=1e-8)
        session.close()
