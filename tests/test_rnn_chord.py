"""The chord reuse of the RNN kernel: an earlier factor of P kept across calls."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem
from qpbench.solvers._rnn_kernel import C_CHORD, CH_ACTIVE, CH_LAMBDA
from qpbench.solvers.rnn import RNNWorkspace, clear_cache

from .solver_fixtures import random_qp


@pytest.fixture(autouse=True)
def _general_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    """These QPs are small enough for the tiny path; the chord is the general kernel's."""
    monkeypatch.setattr("qpbench.solvers.rnn.is_tiny", lambda n, m: False)


def _chain(steps: int, drift: float, seed: int = 3) -> list[qpsolvers.Problem]:
    """QPs of one size whose P drifts by ``drift`` (relative) a step, as an MPC's does."""
    base = random_qp(30, 2, 40, seed=seed)
    rng = np.random.default_rng(seed + 100)
    B = rng.standard_normal((30, 30))
    E = B @ B.T / np.linalg.norm(B @ B.T, 2)  # semidefinite: every P stays definite
    out = []
    for k in range(steps):
        p = random_qp(30, 2, 40, seed=seed)
        p.P = base.P + (k * drift * np.linalg.norm(base.P, 2)) * E
        p.q = base.q + 0.01 * k * np.sin(np.arange(30.0))
        out.append(p)
    return out


def _fresh(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    clear_cache()
    return rnn_solve_problem(problem, eps_abs=1e-10)


def _run_chain(problems: list[qpsolvers.Problem], workspace: RNNWorkspace) -> list[bool]:
    """Solve the chain warm-started in one workspace; per step: whether a chord was kept."""
    used = []
    previous = None
    for problem in problems:
        if previous is None:
            sol = workspace.solve(problem)
        else:
            sol = workspace.solve(problem, previous.x, (previous.y, previous.z, previous.z_box))
        used.append(bool(workspace._cache[C_CHORD][CH_ACTIVE] == 1.0))
        ref = _fresh(problem)
        assert sol.found and ref.found
        np.testing.assert_allclose(sol.x, ref.x, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(sol.z, ref.z, rtol=0.0, atol=1e-7)
        previous = sol
    return used


def test_chord_chain_matches_fresh_solves() -> None:
    """A chain with a slowly drifting P keeps the first factor as a chord, same solutions."""
    workspace = RNNWorkspace({"eps_abs": 1e-10, "reuse_factors": True})
    used = _run_chain(_chain(8, 1e-6), workspace)
    assert not used[0] and all(used[1:])


def test_large_change_is_no_chord() -> None:
    """A P far from the factored one is refactored (no chord), as without a cache."""
    workspace = RNNWorkspace({"eps_abs": 1e-10, "reuse_factors": True})
    used = _run_chain(_chain(3, 0.3), workspace)
    assert not any(used)


def test_chord_that_does_not_contract_falls_back() -> None:
    """An admitted chord whose refinement diverges is refactored exactly, same solutions."""
    problems = _chain(4, 0.2)
    workspace = RNNWorkspace({"eps_abs": 1e-10, "reuse_factors": True})
    previous = None
    for problem in problems:
        if previous is not None:
            # pretend P_ref is far better conditioned than it is: every P is admitted
            workspace._cache[C_CHORD][CH_LAMBDA] = 1e12
        if previous is None:
            sol = workspace.solve(problem)
        else:
            sol = workspace.solve(problem, previous.x, (previous.y, previous.z, previous.z_box))
        # the fallback refactored: the factor is exact again
        assert workspace._cache[C_CHORD][CH_ACTIVE] == 0.0
        ref = _fresh(problem)
        np.testing.assert_allclose(sol.x, ref.x, rtol=0.0, atol=1e-9)
        previous = sol
