"""The RNN kernel's small dense linear algebra against numpy and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from qpbench.solvers._rnn_kernel import (
    C_CHORD,
    C_HAVE_V,
    C_L,
    C_V,
    CH_ACTIVE,
    CH_LINV,
    _bwd,
    _dot_range,
    _fwd,
    _lower_times_row,
)
from qpbench.solvers.rnn import RNNWorkspace, to_dense

from .test_rnn_chord import _chain, _general_kernel  # noqa: F401  (autouse fixture)


def _lower(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    return np.linalg.cholesky(M @ M.T / n + 0.1 * np.eye(n))


@pytest.mark.parametrize("n", [1, 7, 84, 150])
def test_triangular_solves_match_scipy(n: int) -> None:
    """_fwd (also in place) and _bwd solve L y = r and Lᵀ x = r to round-off."""
    L = _lower(n, n)
    r = np.random.default_rng(1).standard_normal(n)
    tol = 1e-12 * np.linalg.cond(L)
    y = np.empty(n)
    _fwd(L, r, y)
    np.testing.assert_allclose(y, scipy.linalg.solve_triangular(L, r, lower=True), rtol=tol)
    inplace = r.copy()
    _fwd(L, inplace, inplace)
    np.testing.assert_array_equal(inplace, y)
    x = np.empty(n)
    _bwd(np.ascontiguousarray(L.T), r, x)
    np.testing.assert_allclose(x, scipy.linalg.solve_triangular(L.T, r, lower=False), rtol=tol)


def test_dot_range_is_the_partial_dot_product() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.standard_normal(40), rng.standard_normal(40)
    for lo, hi in ((0, 40), (3, 17), (5, 5), (39, 40)):
        assert _dot_range(a, b, lo, hi) == pytest.approx(float(a[lo:hi] @ b[lo:hi]), abs=1e-13)


@pytest.mark.parametrize("nonzeros", [[], [0], [83], [10, 11, 12, 13], [2, 40, 70]])
def test_lower_times_row_is_the_inverse_on_a_sparse_row(nonzeros: list[int]) -> None:
    """L⁻¹ g from the rows of L⁻ᵀ at g's nonzeros equals a triangular solve."""
    n = 84
    L = _lower(n, 3)
    LiT = np.ascontiguousarray(np.linalg.inv(L).T)
    g = np.zeros(n)
    g[nonzeros] = np.linspace(-2.0, 3.0, len(nonzeros))
    out = np.full(n, np.nan)  # every entry must be written
    _lower_times_row(LiT, g, out)
    np.testing.assert_allclose(out, scipy.linalg.solve_triangular(L, g, lower=True), atol=1e-12)


def test_chord_rows_of_the_cache_are_the_factors_rows() -> None:
    """After a chord chain, every kept row of V is L⁻¹ of its row of [A; G].

    The chain's box rows have one nonzero (made from the inverse's rows), its
    equality and random inequality rows are dense (a matrix-vector product).
    """
    workspace = RNNWorkspace({"eps_abs": 1e-10, "reuse_factors": True})
    previous = None
    chords = 0
    for problem in _chain(6, 1e-6):
        if previous is None:
            previous = workspace.solve(problem)
        else:
            warm = (previous.y, previous.z, previous.z_box)
            previous = workspace.solve(problem, previous.x, warm)
        assert previous.found
        cache = workspace._cache
        chords += cache[C_CHORD][CH_ACTIVE] == 1.0
    assert chords > 0 and cache[C_CHORD][CH_LINV] == 1.0
    qp = to_dense(problem)
    rows = np.vstack([qp.A, qp.G])
    have = np.flatnonzero(cache[C_HAVE_V])
    sparse = [i for i in have if np.count_nonzero(rows[i]) == 1]
    assert sparse and len(sparse) < len(have)
    want = scipy.linalg.solve_triangular(cache[C_L], rows[have].T, lower=True).T
    np.testing.assert_allclose(cache[C_V][have], want, rtol=0.0, atol=1e-10)


def test_no_chord_without_kept_cache() -> None:
    """A call without a kept cache never has the inverse at hand (it factors afresh).

    The same chain as above, whose steps take the chord when the cache is kept.
    """
    workspace = RNNWorkspace({"eps_abs": 1e-10, "reuse_factors": False})
    previous = None
    for problem in _chain(6, 1e-6):
        if previous is None:
            previous = workspace.solve(problem)
        else:
            previous = workspace.solve(problem, previous.x, (previous.y, previous.z, None))
        assert previous.found
        assert workspace._cache[C_CHORD][CH_LINV] == 0.0
        assert workspace._cache[C_CHORD][CH_ACTIVE] == 0.0
