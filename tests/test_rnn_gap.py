"""The RNN's duality gap test, triangular solves and Cholesky factors (kernel internals)."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from qpbench.solvers import rnn_solve_problem
from qpbench.solvers._rnn_kernel import _bwd_lower


def test_bwd_lower_solves_transposed_system() -> None:
    """``_bwd_lower(L, r)`` leaves ``L⁻ᵀ r`` in ``r``."""
    rng = np.random.default_rng(0)
    M = rng.standard_normal((7, 7))
    L = np.linalg.cholesky(M @ M.T + 7.0 * np.eye(7))
    r = rng.standard_normal(7)
    out = r.copy()
    _bwd_lower(L, out)
    np.testing.assert_allclose(L.T @ out, r, rtol=0, atol=1e-12)


def test_gap_below_tolerance_with_large_terms() -> None:
    """A solve whose gap terms are about 1e8 passes qpsolvers' gap test too.

    ``min ½‖x‖² + qᵀx`` with ``q`` of size 1e4 and a few active bounds: the
    terms of ``xᵀPx + qᵀx + hᵀz`` are about 1e8, so a gap computed as their
    plain sum has a round-off near 1e-8 relative to the tolerance 1e-6.
    """
    rng = np.random.default_rng(1)
    n = 30
    P = np.eye(n)
    q = 1e4 * rng.standard_normal(n)
    G = np.vstack([np.eye(n), -np.eye(n)])
    h = np.full(2 * n, 5e3)
    problem = qpsolvers.Problem(P, q, G, h)
    sol = rnn_solve_problem(problem, eps_abs=1e-6)
    assert sol.extras["status"] == "solved"
    assert sol.duality_gap() <= 1e-6
    assert sol.primal_residual() <= 1e-6
    assert sol.dual_residual() <= 1e-6
    assert abs(sol.extras["duality_gap"] - sol.duality_gap()) <= 1e-6


@pytest.mark.parametrize("kind", ["definite", "singular", "empty"])
def test_in_place_cholesky_matches_the_allocating_one(kind: str) -> None:
    """``_chol_shifted(base, shift)`` gives ``_chol(base + diag(shift))``'s factor.

    Same regularization schedule: a singular matrix (dependent rows, as a
    Schur complement of dependent active constraints) needs the same
    regularization from both, and the lower triangles agree.
    """
    from qpbench.solvers._rnn_kernel import _chol, _chol_shifted

    rng = np.random.default_rng(3)
    k = {"definite": 40, "singular": 40, "empty": 0}[kind]
    V = rng.standard_normal((k, 25 if kind == "singular" else 60))
    base = np.ascontiguousarray(V @ V.T)
    shift = np.zeros(k) if kind == "singular" else rng.uniform(0.1, 1.0, k)
    L_ref, reg_ref = _chol(base + np.diag(shift), 1e-13)
    work = np.full((k, k), np.nan)
    reg = _chol_shifted(base, shift, work, 1e-13, False)
    assert reg == reg_ref
    if kind == "singular":
        assert reg > 0.0
    np.testing.assert_array_equal(np.tril(work), L_ref)
