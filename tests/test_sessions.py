"""Solver sessions: a chain of hot solves matches cold qpsolvers solves.

Each adapter runs through 50 consecutive steps of the fig1 closed loop (only
the terminal equality (9e) is active there) and 50 consecutive steps of the
fig8 loop around its disturbance at t = 2 s (angle, velocity and
acceleration rows become active), with the shifted warm start. Its x must
match an independent cold solve within 1e-7: the same solver through
qpsolvers at the ``high`` level (ε = 1e-9), or, for the DNN, whose cold solves
take about 0.4 s each, quadprog (exact active set). The DNN runs the first
:data:`DNN_FIG8_STEPS` steps of the fig8 window only.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers

from qpbench.loop.simulate import simulate
from qpbench.model.scenario import load_scenario
from qpbench.schemes.layout import condensed_layout
from qpbench.sessions import OPENERS, SessionError, WarmStarter, open_session
from qpbench.solvers import register_solvers
from qpbench.solvers.settings import LEVELS, SOLVERS

TOL_X = 1e-7
STEPS = 50
#: The DNN converges linearly: after the fig8 disturbance a step can take 1.5 s at ε = 1e-9,
#: so it runs the first steps of that window only, to the disturbance (all 50 of fig1).
DNN_FIG8_STEPS = 6


def _window(name: str, first: int, count: int) -> list[qpsolvers.Problem]:
    problems: list[qpsolvers.Problem] = []

    def keep(k, problem, controller, theta, u_prev):
        if first <= k < first + count:
            problems.append(problem)

    scenario = load_scenario(name)
    simulate(scenario, on_step=keep, stop=(first + count) * scenario.tau)
    return problems


@pytest.fixture(scope="module")
def windows() -> dict[str, tuple[list[qpsolvers.Problem], object]]:
    register_solvers()
    out = {}
    for name, first in (("fig1", 100), ("fig8", 195)):
        scenario = load_scenario(name)
        out[name] = (_window(name, first, STEPS), condensed_layout(scenario.N, scenario.Nu))
    return out


#: The adapters of the condensed QP (10); HPIPM's (sparse form only) and qpOASES'
#: (the mpc extra) are tested with the sparse formulation.
CONDENSED_ADAPTERS = sorted(set(OPENERS) - {"hpipm", "qpoases"})


@pytest.mark.parametrize("family", ["fig1", "fig8"])
@pytest.mark.parametrize("solver", CONDENSED_ADAPTERS)
def test_session_matches_cold_solves(windows, solver: str, family: str) -> None:
    problems, layout = windows[family]
    if solver == "dnn" and family == "fig8":
        problems = problems[:DNN_FIG8_STEPS]
    settings = SOLVERS[solver].settings(LEVELS["high"])
    warm = WarmStarter("shifted", layout)
    reference = "quadprog" if solver == "dnn" else solver
    ref_settings = {} if solver == "dnn" else settings
    session = open_session(solver, problems[0], settings)
    previous = None
    try:
        for k, problem in enumerate(problems):
            solution = session.solve(problem, warm(previous, problem))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cold = qpsolvers.solve_problem(problem, reference, **ref_settings)
            assert solution.found, f"{solver} step {k}: {solution.extras}"
            assert cold.found
            err = float(np.max(np.abs(solution.x - cold.x)))
            assert err <= TOL_X, f"{solver} {family} step {k}: |x - x_cold| = {err:.2e}"
            assert solution.z.shape == problem.h.shape
            assert solution.y.shape == problem.b.shape
            assert session.timing.solve > 0.0
            previous = solution
    finally:
        session.close()


def test_active_constraints_in_the_fig8_window(windows) -> None:
    """The fig8 window exercises inequality rows (else the test above proves little)."""
    problems, _ = windows["fig8"]
    active = [int(np.sum(qpsolvers.solve_problem(p, "quadprog").z > 1e-9)) for p in problems[::5]]
    assert max(active) >= 5


@pytest.mark.parametrize("solver", ["osqp", "proxqp", "daqp", "clarabel", "piqp"])
def test_box_bounds_match_qpsolvers(solver: str) -> None:
    """A chain of random QPs with boxes: the native box conventions map right."""
    rng = np.random.default_rng(3)
    n, me, mi = 6, 1, 4
    M = rng.standard_normal((n, n))
    G = rng.standard_normal((mi, n))
    A = rng.standard_normal((me, n))
    settings = SOLVERS[solver].settings(LEVELS["high"])
    session = None
    for step in range(5):
        P = M @ M.T + (1.0 + 0.1 * step) * np.eye(n)
        q = rng.standard_normal(n) * 3.0
        x0 = rng.uniform(-0.5, 0.5, n)
        problem = qpsolvers.Problem(
            P, q, G, G @ x0 + 0.1, A, A @ x0, -0.6 * np.ones(n), 0.6 * np.ones(n)
        )
        if session is None:
            session = open_session(solver, problem, settings)
        solution = session.solve(problem)
        exact = qpsolvers.solve_problem(problem, "quadprog")
        assert solution.found
        assert np.max(np.abs(solution.x - exact.x)) <= 1e-6
        assert np.max(np.abs(solution.z_box - exact.z_box)) <= 1e-5
        assert np.max(np.abs(solution.z - exact.z)) <= 1e-5
    assert np.any(np.abs(exact.z_box) > 1e-3)  # boxes active, both signs tested
    session.close()


def test_a_changed_shape_is_a_session_error(windows) -> None:
    problems, _ = windows["fig1"]
    session = open_session("osqp", problems[0], SOLVERS["osqp"].settings(LEVELS["mid"]))
    relaxed = qpsolvers.Problem(problems[1].P, problems[1].q, problems[1].G, problems[1].h)
    with pytest.raises(SessionError):
        session.solve(relaxed)


def test_native_flags() -> None:
    problem = qpsolvers.Problem(np.eye(2), np.ones(2), np.eye(2), np.ones(2))
    for solver in ("osqp", "proxqp", "piqp", "daqp", "rnn"):
        assert open_session(solver, problem).native
    assert not open_session("quadprog", problem).native
    assert not open_session("dnn", problem).native
    # clarabel is native exactly when the installed version allows data updates
    clarabel = open_session("clarabel", problem)
    assert clarabel.native == bool(clarabel._solver.is_data_update_allowed())
    generic = open_session("scs", problem) if "scs" in qpsolvers.available_solvers else None
    assert generic is None or not generic.native


def test_pattern_change_sets_up_afresh() -> None:
    """A new nonzero outside the setup pattern of G: OSQP re-setup, same answer."""
    G = np.array([[1.0, 0.0], [0.0, 1.0]])
    first = qpsolvers.Problem(np.eye(2), -np.ones(2) * 3, G, np.ones(2))
    G2 = G + np.array([[0.0, 1.0], [0.0, 0.0]])
    second = qpsolvers.Problem(np.eye(2), -np.ones(2) * 3, G2, np.ones(2))
    settings = SOLVERS["osqp"].settings(LEVELS["high"])
    session = open_session("osqp", first, settings)
    session.solve(first)
    solution = session.solve(second)
    exact = qpsolvers.solve_problem(second, "quadprog")
    assert session.resetups == 1
    assert np.max(np.abs(solution.x - exact.x)) <= 1e-7


def test_bench_window_compares_cold_and_hot() -> None:
    """The cold-vs-hot benchmark on the committed fig8 samples (a short window)."""
    from pathlib import Path

    from qpbench.bench.hot_vs_cold import bench_window, load_window, summarize

    samples = Path(__file__).resolve().parents[1] / "problems" / "samples" / "fig8"
    window = load_window(samples, first=198, count=5)
    assert window.steps == [198, 199, 200, 201, 202]
    assert window.layout is not None and window.tau == pytest.approx(0.01)
    frame = bench_window(window, ["daqp", "quadprog"], level="high")
    assert len(frame) == 2 * 3 * 5  # solvers x (cold, shifted, unshifted) x steps
    assert frame["found"].all() and (frame["x_error"] <= 1e-7).all()
    table = summarize(frame, window.tau).set_index(["solver", "mode"])
    assert table.loc[("daqp", "cold"), "ratio"] == pytest.approx(1.0)
    assert (
        table.loc[("daqp", "shifted"), "native"]
        and not table.loc[("quadprog", "shifted"), "native"]
    )
    assert set(table["miss"].dropna()) <= {v / 5 for v in range(6)}


def test_is_native_agrees_with_the_session_classes() -> None:
    from qpbench.sessions import is_native
    from qpbench.sessions._conic import ConicSession

    assert ConicSession.native and is_native("hpipm") and is_native("qpoases")
    assert is_native("osqp") and not is_native("dnn") and not is_native("unknown")
