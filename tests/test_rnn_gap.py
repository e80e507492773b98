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
def test_in_place_cholesky_factors_the_shifted_matrix(kind: str) -> None:
    """``_chol_shifted(base, shift)`` factors ``base + diag(shift)`` (regularized if singular).

    A definite matrix gets numpy's factor and no regularization; a singular
    one (dependent rows, as a Schur complement of dependent active
    constraints) gets the factor of ``M + reg·diag(M)`` with ``reg > 0``;
    ``_chol`` returns the same factor with a zero upper triangle.
    """
    from qpbench.solvers._rnn_kernel import _chol, _chol_shifted

    rng = np.random.default_rng(3)
    k = {"definite": 40, "singular": 40, "empty": 0}[kind]
    V = rng.standard_normal((k, 25 if kind == "singular" else 60))
    base = np.ascontiguousarray(V @ V.T)
    shift = np.zeros(k) if kind == "singular" else rng.uniform(0.1, 1.0, k)
    M = base + np.diag(shift)
    work = np.full((k, k), np.nan)
    reg = _chol_shifted(base, shift, work, 1e-13, False)
    L = np.tril(work)
    if kind == "singular":
        assert reg > 0.0
        d = np.diag(M)
        M = M + np.diag(reg * np.maximum(np.abs(d), 1e-12 * np.abs(d).max()))
    else:
        assert reg == 0.0
    if k:
        np.testing.assert_allclose(L @ L.T, M, rtol=0, atol=1e-10 * np.abs(M).max())
    if kind == "definite":
        np.testing.assert_allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)
    L2, reg2 = _chol(M if kind != "singular" else base, 1e-13)
    assert reg2 == reg
    np.testing.assert_array_equal(L2, L)
