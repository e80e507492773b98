"""One reading call for an instance file of either formulation.

A dense file holds the condensed QP (10) under qpsolvers' keys; a sparse file
holds the uncondensed scheme (9) as CSC components
(:mod:`qpbench.instances.sparse_file`). :func:`load_problem` tells them apart by
their content (the sparse format's ``format`` and ``P_data`` members), not by
their name, and validates either.
"""

from __future__ import annotations

import logging
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
from qpsolvers import Problem

from qpbench.errors import InstanceError
from qpbench.instances.format import read_instance
from qpbench.instances.metadata import check_metadata
from qpbench.instances.sparse_file import read_sparse_instance

logger = logging.getLogger(__name__)

CONDENSED = "condensed"
SPARSE = "sparse"
FORMULATIONS = (CONDENSED, SPARSE)


def formulation_of(path: Path | str) -> str:
    """``"sparse"`` for a file of the sparse format, else ``"condensed"``.

    Raises
    ------
    InstanceError
        If the file is missing or not a ZIP (``.npz``) archive.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except FileNotFoundError:
        raise InstanceError(path, "file not found") from None
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise InstanceError(path, f"unreadable .npz (truncated or corrupt): {exc}") from exc
    return SPARSE if {"format.npy", "P_data.npy"} <= names else CONDENSED


def load_instance(path: Path | str) -> tuple[Problem, dict[str, np.ndarray], str]:
    """The validated QP, its metadata and its formulation.

    Raises
    ------
    InstanceError
        If the file is missing, truncated, corrupt or inconsistent.
    """
    if Path(path).suffix == ".mat":  # the exports' Maros-Meszaros layout: no metadata
        from qpbench.instances.dense_sets import read_mat_problem

        return read_mat_problem(path), {}, CONDENSED
    if formulation_of(path) == SPARSE:
        sparse = read_sparse_instance(path)
        check_metadata(path, sparse.meta)
        return sparse.problem, sparse.meta, SPARSE
    dense = read_instance(path)
    check_metadata(path, dense.meta)
    return dense.problem, dense.meta, CONDENSED


def load_problem(path: Path | str) -> Problem:
    """The validated QP of an instance file, dense (10) or sparse (9).

    A sparse file gives a :class:`qpbench.schemes.sparse.SparseProblem`
    (``scipy.sparse`` CSC matrices, box bounds, plus its ``stages`` and
    ``du_index``); a dense file a plain :class:`qpsolvers.Problem`.

    Raises
    ------
    InstanceError
        If the file is missing, truncated, corrupt or inconsistent.
    """
    return load_instance(path)[0]


def csc_problem(problem: Problem) -> Problem:
    """``problem`` with P, G and A as CSC matrices, for the solvers that take sparse ones."""
    import scipy.sparse as spa

    def csc(m: object) -> object:
        return None if m is None else spa.csc_matrix(m)

    return Problem(
        csc(problem.P),
        problem.q,
        csc(problem.G),
        problem.h,
        csc(problem.A),
        problem.b,
        problem.lb,
        problem.ub,
    )


def _nbytes(problem: Problem, meta: dict[str, np.ndarray]) -> int:
    """Approximate memory of a loaded instance [bytes]."""
    total = sum(np.asarray(v).nbytes for v in meta.values())
    for key in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
        value = getattr(problem, key, None)
        if value is None:
            continue
        data = getattr(value, "data", None)  # scipy.sparse: data + indices + indptr
        if data is not None and hasattr(value, "indices"):
            total += value.data.nbytes + value.indices.nbytes + value.indptr.nbytes
        else:
            total += np.asarray(value).nbytes
    return total


class SharedBlocks:
    """One array per distinct constant matrix (G) across the steps of a chain.

    A closed loop hands its solver the same G object at every step (the RHC
    builder builds it once); files read back give a new, equal array per step.
    Handing back the first equal array restores what the loop does: sessions
    tell an unchanged G by identity, at no cost in the timed update, and the
    cache keeps one copy (G is 588×84 of the 84×84 experiment QP).
    Matches are found by a fingerprint and confirmed with ``np.array_equal``.
    """

    KEYS = ("G",)
    #: Distinct arrays remembered at most (a scheme whose G moves at every step
    #: shares nothing and must not keep every step's G alive).
    LIMIT = 16

    def __init__(self) -> None:
        self._seen: dict[tuple, list[np.ndarray]] = {}
        self._count = 0

    def share(self, problem: Problem) -> None:
        """Replace ``problem``'s G by an equal array seen before (in place)."""
        for key in self.KEYS:
            value = getattr(problem, key, None)
            if not isinstance(value, np.ndarray) or value.size == 0:
                continue
            flat = value.ravel()
            tag = (
                key,
                value.shape,
                float(flat.sum()),
                float(flat[:: max(1, flat.size // 64)].sum()),
            )
            same = self._seen.setdefault(tag, [])
            for old in same:
                if np.array_equal(old, value):
                    setattr(problem, key, old)
                    break
            else:
                if self._count < self.LIMIT:
                    same.append(value)
                    self._count += 1


class InstanceCache:
    """Validated instances kept in memory, least recently used out first.

    A hot chain reads every step of a scenario once per (solver, level); reading
    and validating a file costs a few ms, more than many solves. The problems are
    treated as read-only by every caller.

    Parameters
    ----------
    budget
        Memory kept at most [bytes].
    """

    def __init__(self, budget: int = 3 << 30) -> None:
        self.budget = budget
        self._entries: OrderedDict[Path, tuple[tuple[Problem, dict, str], int]] = OrderedDict()
        self._used = 0
        self._shared = SharedBlocks()

    def get(self, path: Path | str) -> tuple[Problem, dict[str, np.ndarray], str]:
        """:func:`load_instance` of ``path``, from memory when it was read before."""
        key = Path(path)
        hit = self._entries.get(key)
        if hit is not None:
            self._entries.move_to_end(key)
            return hit[0]
        loaded = load_instance(key)
        self._shared.share(loaded[0])
        size = _nbytes(loaded[0], loaded[1])
        if size <= self.budget:
            self._entries[key] = (loaded, size)
            self._used += size
            while self._used > self.budget:
                _, (_, old) = self._entries.popitem(last=False)
                self._used -= old
        return loaded
