"""The RNN's duality gap test and triangular solves (kernel internals)."""

from __future__ import annotations

import numpy as np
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
