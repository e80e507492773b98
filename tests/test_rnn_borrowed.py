"""Borrowed views of the RNN kernel: the owner's memory, no reference counts."""

from __future__ import annotations

import numpy as np
from numba import njit

from qpbench.solvers._borrow import borrowed


@njit(cache=False)
def _write_through(arrays: tuple, value: float) -> float:
    """Write ``value`` into every array of ``(a, (b, k))`` through borrowed views."""
    a, (b, k) = borrowed(arrays)
    a[:] = value
    b[0, :] = value * k
    return a.sum() + b.sum() + k


@njit(cache=False)
def _sliced_owner(n: int) -> float:
    """Borrowed slices of a buffer made here, used after other allocations."""
    owner = np.arange(2.0 * n)
    view = borrowed(owner)
    first, second = view[:n], view[n:]
    noise = np.ones(4 * n)  # an allocation while the views are in use
    total = first.sum() - second.sum() + 0.0 * noise[0]
    owner[0] += 0.0  # keeps the owner alive past the views' last use
    return total


def test_borrowed_views_alias_the_owners_memory() -> None:
    a = np.zeros(3)
    b = np.zeros((2, 2))
    got = _write_through((a, (b, 2.0)), 1.5)
    np.testing.assert_array_equal(a, [1.5, 1.5, 1.5])
    np.testing.assert_array_equal(b, [[3.0, 3.0], [0.0, 0.0]])
    assert got == 1.5 * 3 + 3.0 * 2 + 2.0


def test_borrowed_slices_read_the_values_of_their_owner() -> None:
    n = 5
    assert _sliced_owner(n) == float(np.arange(n).sum() - np.arange(n, 2 * n).sum())
