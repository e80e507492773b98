"""The uncondensed scheme (9) in the closed loop: the same loop as the condensed QP (10).

The sparse controller hands the solver (9) (angles, inputs and increments all
variables, the dynamics as equalities); the reference run hands the reference
chain (10). With both solved to high accuracy the arm must follow the same
joint trajectory, and at one state the two QPs must give the same Δu(k|k).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers

from qpbench.errors import QPBenchError
from qpbench.loop.compare import CONFIGS, installed_configs, read_summary
from qpbench.loop.simulate import simulate
from qpbench.loop.solver import LoopSolver
from qpbench.model.robot import PANDA, THETA0
from qpbench.model.scenario import load_scenario
from qpbench.schemes.controllers import RHCController, SparseRHCController, make_controller
from qpbench.schemes.layout import controller_layout
from qpbench.schemes.sparse import SparseProblem
from qpbench.solvers import register_mpc_solvers
from qpbench.solvers.reference import solve_reference
from qpbench.solvers.settings import LEVELS, SOLVERS, runs_on
from tests.test_rhc_vs_cvxpy import active_groups

JOINTS = [f"theta_{j}" for j in range(7)]
#: Joint-trajectory agreement of a (9) run with the (10) reference run [rad].
THETA_TOL = 1e-6
#: Agreement of the two QPs' Δu(k|k) at one state [rad/s].
DU_TOL = 1e-6
#: Length of the closed-loop runs [s] (30 steps of fig1).
STOP = 0.3


@pytest.fixture(scope="module")
def fig1_reference():
    """The condensed reference run of fig1's first 0.3 s."""
    return simulate(load_scenario("fig1"), LoopSolver(), stop=STOP)


def _installed(name: str) -> bool:
    register_mpc_solvers()
    return name in qpsolvers.available_solvers


@pytest.mark.parametrize("solver", ["osqp", "piqp", "clarabel", "hpipm"])
def test_sparse_loop_follows_the_condensed_reference(solver, fig1_reference):
    if not _installed(solver):
        pytest.skip(f"{solver} not installed (the mpc extra)")
    settings = SOLVERS[solver].settings(LEVELS["high"])
    run = simulate(
        load_scenario("fig1"), LoopSolver(solver, settings), stop=STOP, formulation="sparse"
    )
    ref = fig1_reference.record
    assert len(run.record) == len(ref) == round(STOP / 0.01)
    assert (run.record.fallback == "").all() and run.record.accepted.all()
    gap = np.max(np.abs(run.record[JOINTS].to_numpy() - ref[JOINTS].to_numpy()))
    assert gap <= THETA_TOL
    assert run.record.setup_time.iloc[0] > 0.0  # its session opened at step 0 ...
    assert (run.record.setup_time.iloc[1:] == 0.0).all()  # ... and was kept


class _Pull:
    """A desired path that pulls the flange along one joint's direction at ``speed`` [m/s]."""

    def __init__(self, theta: np.ndarray, joint: int, speed: float) -> None:
        direction = PANDA.jacobian(theta)[:, joint]
        self.start = PANDA.fk(theta)
        self.velocity = speed * direction / np.linalg.norm(direction)

    def position(self, t):
        return self.start + np.outer(np.atleast_1d(t), self.velocity)


#: Joint 4 just below its upper angle limit, moving up at 0.3 rad/s.
NEAR_J4_LIMIT = THETA0 + np.array([0, 0, 0, 2.35425 - 0.0698 - 0.004, 0, 0, 0])
U_J4 = 0.3 * np.eye(7)[3]


def _limited_state(speed: float = 0.2):
    """fig1's two controllers, pulled up past joint 4's angle limit at ``speed`` [m/s].

    At 0.2 m/s the QP with (9e) is feasible with the angle limit (9b) and
    acceleration limits (9d) active; at 0.4 m/s (9e) cannot be met and the
    relaxed QP is what the loop falls back on.
    """
    scenario = load_scenario("fig1")
    path = _Pull(NEAR_J4_LIMIT, 3, speed)
    dense = make_controller(scenario, path, PANDA)
    sparse = make_controller(scenario, path, PANDA, formulation="sparse")
    return scenario, dense, sparse, NEAR_J4_LIMIT, U_J4


def _solve(problem: qpsolvers.Problem) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solution = qpsolvers.solve_problem(problem, solver="piqp", **_tight("piqp"))
    assert solution.found
    return solution.x


def _tight(solver: str) -> dict:
    return SOLVERS[solver].settings(LEVELS["high"])


def test_sparse_and_condensed_qps_give_the_same_increment_at_active_limits():
    _, dense, sparse, theta, u_prev = _limited_state()
    assert isinstance(dense, RHCController) and isinstance(sparse, SparseRHCController)
    k = 0
    qp10 = dense.problem(k, theta, u_prev)
    ref = solve_reference(qp10)
    assert ref.accepted
    # the angle limit (9b) and acceleration limits (9d) are active at the optimum
    assert {"theta+", "du-"} <= active_groups(qp10, ref.solution.x, dense.builder.settings)
    qp9 = sparse.problem(k, theta, u_prev)
    assert isinstance(qp9, SparseProblem) and qp9.G is None
    z = _solve(qp9)
    du10 = dense.increment(ref.solution.x, u_prev)
    du9 = sparse.increment(z, u_prev)
    assert du9.shape == du10.shape == (7,)
    assert np.max(np.abs(du9 - du10)) <= DU_TOL
    # the whole plan agrees too, through the index map
    assert np.max(np.abs(qp9.condensed_x(z) - ref.solution.x)) <= DU_TOL
    # same metadata as the condensed form's: an instance file of either form rebuilds
    meta10, meta9 = dense.metadata(k, theta, u_prev), sparse.metadata(k, theta, u_prev)
    assert meta10.keys() == meta9.keys()
    assert all(np.array_equal(meta10[key], meta9[key]) for key in meta10)


def test_relaxed_sparse_qp_drops_only_the_terminal_rows():
    scenario, dense, sparse, theta, u_prev = _limited_state(speed=0.4)
    qp10 = dense.problem(0, theta, u_prev)
    assert not solve_reference(qp10).accepted  # (9e) cannot be met: the loop falls back
    qp9 = sparse.problem(0, theta, u_prev)
    relaxed = sparse.relaxed(qp9)
    p, N = 7, scenario.N
    n_dyn = 2 * p * N
    assert qp9.A.shape[0] == n_dyn + 3
    assert relaxed.A.shape == (n_dyn, qp9.A.shape[1])  # every dynamics row kept
    assert (qp9.A[:n_dyn] != relaxed.A).nnz == 0
    assert np.array_equal(relaxed.b, qp9.b[:n_dyn])
    assert np.array_equal(relaxed.lb, qp9.lb) and np.array_equal(relaxed.ub, qp9.ub)
    assert relaxed.stages.ng == (0,) * (N + 1)  # HPIPM's stage sizes follow
    assert relaxed.stages.nx == qp9.stages.nx and relaxed.stages.nu == qp9.stages.nu
    # same optimum as the condensed QP without (9e), with limits active
    relaxed10 = dense.relaxed(qp10)
    ref = solve_reference(relaxed10)
    assert ref.accepted
    assert {"theta+", "du-"} <= active_groups(relaxed10, ref.solution.x, dense.builder.settings)
    z = _solve(relaxed)
    du_gap = dense.increment(ref.solution.x, u_prev) - sparse.increment(z, u_prev)
    assert np.max(np.abs(du_gap)) <= DU_TOL
    # a prediction that obeys the dynamics: θ(k+1|k) = θ(k) + τ (u(k-1) + Δu(k|k))
    theta1 = z[sparse.builder.theta_idx[1]]
    expected = theta + scenario.tau * (u_prev + sparse.increment(z, u_prev))
    assert np.max(np.abs(theta1 - expected)) <= 1e-8


def test_sparse_loop_takes_the_relaxed_fallback_like_the_condensed_one():
    """fig8-n5: (9e) is infeasible after the disturbance; both forms fall back alike."""
    scenario = load_scenario("fig8-n5")
    settings = _tight("piqp")
    dense = simulate(scenario, LoopSolver("piqp", settings), stop=2.3)
    sparse = simulate(scenario, LoopSolver("piqp", settings), stop=2.3, formulation="sparse")
    assert (dense.record.fallback == "relaxed").any()
    assert (sparse.record.fallback == dense.record.fallback).all()
    gap = np.max(np.abs(sparse.record[JOINTS].to_numpy() - dense.record[JOINTS].to_numpy()))
    assert gap <= THETA_TOL


def test_sparse_form_has_no_horizon_layout_and_shifted_falls_back():
    scenario, dense, sparse, _, _ = _limited_state()
    assert controller_layout(dense) is not None
    assert controller_layout(sparse) is None  # strided horizon: no shift for (9)
    run = simulate(
        scenario,
        LoopSolver("osqp", _tight("osqp"), warm_mode="shifted"),
        stop=0.05,
        formulation="sparse",
    )
    assert run.record.accepted.all()


def test_only_rhc_has_a_sparse_form():
    scenario = load_scenario("fig1-man")
    path = scenario.make_trajectory(PANDA.fk(THETA0))
    with pytest.raises(ValueError, match="no sparse formulation"):
        make_controller(scenario, path, PANDA, formulation="sparse")
    with pytest.raises(ValueError, match="unknown formulation"):
        make_controller(load_scenario("fig1"), path, PANDA, formulation="banded")


def test_configs_follow_the_settings_table():
    for name in SOLVERS:
        if name in ("rnn", "dnn"):
            continue  # neural solvers: their own loop configs (real time, converged)
        for form in ("condensed", "sparse"):
            config = name + ("-sparse" if form == "sparse" else "")
            assert (config in CONFIGS) == runs_on(name, form), config
            if config in CONFIGS:
                assert CONFIGS[config].formulation == form
                assert CONFIGS[config].solver == name
    assert CONFIGS["hpipm-sparse"].settings(load_scenario("fig1")) == {"inf": 1e3}


def test_missing_optional_solver_is_skipped_not_an_error(monkeypatch):
    installed = [s for s in qpsolvers.available_solvers if s not in ("hpipm", "qpalm")]
    monkeypatch.setattr(qpsolvers, "available_solvers", installed)
    monkeypatch.setattr("qpbench.solvers.registry.register_mpc_solvers", lambda: [])
    configs = [CONFIGS[c] for c in ("osqp-sparse", "hpipm-sparse", "qpalm", "quadprog")]
    kept, skipped = installed_configs(configs)
    assert [c.name for c in kept] == ["osqp-sparse", "quadprog"]
    assert skipped == [
        ("hpipm-sparse", "solver hpipm not installed"),
        ("qpalm", "solver qpalm not installed"),
    ]


def test_loop_command_notes_a_missing_solver_and_runs_the_rest(tmp_path, monkeypatch, capsys):
    from qpbench.cli.app import build_parser

    monkeypatch.setattr("qpbench.solvers.registry.is_installed", lambda name: name != "hpipm")
    args = build_parser().parse_args(["loop", "fig1", "--configs", "quadprog-sparse"])
    with pytest.raises(QPBenchError, match="unknown loop config"):  # (10) only in the table
        args.func(args)
    args = build_parser().parse_args(["loop", "fig1-man", "--configs", "osqp-sparse"])
    with pytest.raises(QPBenchError, match="only RHC scenarios"):
        args.func(args)
    argv = ["loop", "fig1", "--configs", "hpipm-sparse", "osqp-sparse", "--stop", "0.05"]
    args = build_parser().parse_args([*argv, "--out", str(tmp_path), "--no-progress"])
    assert args.func(args) == 0
    captured = capsys.readouterr()
    assert "skipping config hpipm-sparse: solver hpipm not installed" in captured.err
    summary = read_summary(tmp_path)
    assert list(summary.config) == ["osqp-sparse"]
    assert list(summary.formulation) == ["sparse"] and (summary.status == "ok").all()
