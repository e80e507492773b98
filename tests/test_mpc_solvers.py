"""The MPC solvers (HiGHS, QPALM, HPIPM, qpOASES, and the sparse-capable others) on both forms.

Each runs at the ``high`` settings level on committed sample steps, on each
formulation it supports (:data:`qpbench.solvers.settings.SOLVERS`), and its
``vec(ΔŨ)`` (through the index map on (9)) must match the reference solution
of (10) (quadprog, KKT residuals <= 1e-9) within :data:`DU_TOL`. A solver that
is not installed is skipped, not failed.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import qpsolvers

from qpbench.instances.format import read_instance
from qpbench.schemes.sparse import sparse_from_metadata
from qpbench.solvers import register_mpc_solvers
from qpbench.solvers.kkt import kkt_metrics
from qpbench.solvers.reference import solve_reference
from qpbench.solvers.settings import LEVELS, SOLVERS

SAMPLES = Path(__file__).resolve().parents[1] / "problems" / "samples"
STEPS = ("experiment/step_00100.npz", "experiment/step_00500.npz", "fig8/step_00205.npz")
#: On ΔŨ [rad/s]. At the experiment's τ = 1 ms the increments are ~1e-3 and
#: (9) is ill-conditioned: residuals of 1e-9 leave up to ~1e-6 in ΔŨ (HPIPM).
DU_TOL = 5e-6
#: On the KKT residuals of each solution, in its own formulation's terms.
KKT_TOL = 1e-6
SOLVER_NAMES = ("osqp", "clarabel", "piqp", "proxqp", "highs", "qpalm", "hpipm", "qpoases")
#: HiGHS' QP solver on (9) ends some steps (experiment step 100 here; 1 of the 20
#: steps 5000-5019) with "QP solver claims optimality, but with primal
#: infeasibilities" of ~1e-4 and status "Solve error"; on (10) it passes. Not
#: strict: highspy 1.16.1 solves this step, earlier releases did not.
HIGHS_ON_9 = pytest.mark.xfail(
    reason="HiGHS' QP solver: solve error on this step of (9)", strict=False
)
CASES = [
    pytest.param(
        name,
        formulation,
        step,
        marks=[HIGHS_ON_9]
        if (name, formulation, step) == ("highs", "sparse", "experiment/step_00100.npz")
        else [],
    )
    for name in SOLVER_NAMES
    for formulation in SOLVERS[name].formulations
    for step in STEPS
]

register_mpc_solvers()


@pytest.fixture(scope="module")
def references() -> dict[str, tuple]:
    out = {}
    for step in STEPS:
        stored = read_instance(SAMPLES / step)
        ref = solve_reference(stored.problem)
        assert ref.accepted and ref.solver == "quadprog"
        out[step] = (stored.problem, sparse_from_metadata(stored.meta), ref.solution.x)
    return out


@pytest.mark.parametrize(("name", "formulation", "step"), CASES)
def test_solver_matches_reference(name, formulation, step, references) -> None:
    if name not in qpsolvers.available_solvers:
        pytest.skip(f"{name} is not installed")
    dense, sparse, x_ref = references[step]
    problem = dense if formulation == "condensed" else sparse
    options = SOLVERS[name].settings(LEVELS["high"], time_limit=10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solution = qpsolvers.solve_problem(problem, solver=name, **options)
    assert solution.found
    m = kkt_metrics(problem, solution.x, solution.y, solution.z, z_box=solution.z_box)
    assert max(m.primal_residual, m.dual_residual, m.duality_gap) <= KKT_TOL
    x10 = solution.x if formulation == "condensed" else sparse.condensed_x(solution.x)
    np.testing.assert_allclose(x10, x_ref, atol=DU_TOL)


def test_formulations_of_the_table() -> None:
    for name in ("daqp", "quadprog", "rnn", "dnn", "qpoases"):
        assert SOLVERS[name].formulations == ("condensed",)
    assert SOLVERS["hpipm"].formulations == ("sparse",)
    for name in ("osqp", "clarabel", "piqp", "proxqp", "highs", "qpalm"):
        assert set(SOLVERS[name].formulations) == {"condensed", "sparse"}


def test_sessions_follow_a_chain(references) -> None:
    pytest.importorskip("casadi")
    from qpbench.sessions.hpipm import HpipmSession
    from qpbench.sessions.qpoases import QpoasesSession

    steps = [references[s] for s in STEPS[:2]]
    hpipm = HpipmSession(steps[0][1], SOLVERS["hpipm"].settings(LEVELS["high"]))
    qpoases = QpoasesSession(steps[0][0])
    iterations = []
    for dense, sparse, x_ref in steps:
        for _ in range(2):  # the second call hot-starts qpOASES from its own solution
            a = hpipm.solve(sparse)
            b = qpoases.solve(dense)
            assert a.found and b.found
            np.testing.assert_allclose(sparse.condensed_x(a.x), x_ref, atol=DU_TOL)
            np.testing.assert_allclose(b.x, x_ref, atol=DU_TOL)
            iterations.append(b.extras["iterations"])
            assert hpipm.timing.solve > 0 and qpoases.timing.solve > 0
    assert iterations[0] > 0  # cold init
    assert iterations[1] == iterations[3] == 0  # hot start: no working-set change
    hpipm.close()
    qpoases.close()


def test_qpsolvers_style_option_names(references) -> None:
    """qpbenchmark sets hpipm_python's names (tol_stat, ...) and qpOASES' time_limit."""
    pytest.importorskip("casadi")
    from qpbench.solvers.casadi_conic import hpipm_options, qpoases_options

    _, sparse, _ = references[STEPS[0]]
    names = {"tol_stat": 1e-8, "tol_eq": 1e-8, "tol_ineq": 1e-8, "tol_dual_gap": 1e-8}
    options = hpipm_options(sparse, {**names, "res_b_max": 1e-9}, verbose=False)
    assert options["hpipm"] == {
        "res_g_max": 5e-9,
        "res_b_max": 1e-9,  # an explicit name wins over its alias
        "res_d_max": 1e-8,
        "res_m_max": 1e-8,
    }
    assert options["N"] == sparse.stages.N
    assert qpoases_options({"time_limit": 2.0}, verbose=False)["CPUtime"] == 2.0
    assert qpsolvers.solve_problem(sparse, solver="hpipm", **names).found
