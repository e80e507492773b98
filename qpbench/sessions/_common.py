"""Shared machinery of the session adapters: timing, shape checks, CSC patterns.

Every adapter derives from :class:`BaseSession`, which times the data update and
the solve separately, checks that each problem has the sizes of the first one,
and turns a solver exception into a failed :class:`qpsolvers.Solution` (the next
call then sets the solver up afresh).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as spa
from qpsolvers import Problem, Solution

from qpbench.sessions.base import SessionError, SessionTiming, WarmStart
from qpbench.sessions.warm_start import all_finite

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Shape:
    """Sizes of a QP: ``n`` variables, ``n_eq`` equalities, ``n_ineq`` rows of G, boxes."""

    n: int
    n_eq: int
    n_ineq: int
    box: bool

    @classmethod
    def of(cls, problem: Problem) -> Shape:
        """The shape of ``problem``."""
        n = int(np.shape(problem.q)[0])
        n_eq = 0 if problem.A is None else int(problem.A.shape[0])
        n_ineq = 0 if problem.G is None else int(problem.G.shape[0])
        return cls(n, n_eq, n_ineq, problem.lb is not None or problem.ub is not None)


def as_dense(matrix: Any) -> np.ndarray | None:
    """A dense float array of a dense or scipy-sparse matrix (None stays None)."""
    if matrix is None:
        return None
    if spa.issparse(matrix):
        return np.asarray(matrix.toarray(), dtype=float)
    return np.asarray(matrix, dtype=float)


def box_bounds(problem: Problem) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(lb, ub)`` of a problem with boxes, each completed by ±inf; ``(None, None)``."""
    if problem.lb is None and problem.ub is None:
        return None, None
    n = np.shape(problem.q)[0]
    lb = np.full(n, -np.inf) if problem.lb is None else np.asarray(problem.lb, dtype=float)
    ub = np.full(n, np.inf) if problem.ub is None else np.asarray(problem.ub, dtype=float)
    return lb, ub


class PatternChangedError(SessionError):
    """A matrix has nonzeros outside the sparsity pattern of the session's setup."""


class Pattern:
    """A fixed CSC sparsity pattern and the gather of values in its order.

    Parameters
    ----------
    rows, cols
        Entry coordinates, sorted column-major (CSC order).
    shape
        Matrix shape.
    """

    def __init__(
        self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], complete: bool = False
    ) -> None:
        #: Every entry (or every upper-triangle entry) is in the pattern: no check needed.
        self.complete = complete
        order = np.lexsort((rows, cols))
        self.rows = np.asarray(rows, dtype=np.int64)[order]
        self.cols = np.asarray(cols, dtype=np.int64)[order]
        self.shape = shape
        self.indptr = np.searchsorted(self.cols, np.arange(shape[1] + 1)).astype(np.int64)

    @property
    def nnz(self) -> int:
        """Number of entries in the pattern."""
        return int(self.rows.size)

    @classmethod
    def of(cls, matrix: Any, full: bool = False, upper: bool = False) -> Pattern:
        """The pattern of a matrix.

        Parameters
        ----------
        matrix
            Dense array or scipy sparse matrix.
        full
            Every entry (of a dense matrix), zero or not: a value that is zero
            at the first step may not be at the next.
        upper
            Only the upper triangle (OSQP's and Clarabel's P).
        """
        if spa.issparse(matrix):
            coo = spa.coo_matrix(matrix)
            rows, cols = coo.row, coo.col
            keep = np.ones(rows.size, dtype=bool)
        else:
            dense = np.asarray(matrix, dtype=float)
            if full:
                rows, cols = np.indices(dense.shape)
                rows, cols = rows.ravel(), cols.ravel()
            else:
                rows, cols = np.nonzero(dense)
            keep = np.ones(rows.size, dtype=bool)
        if upper:
            keep &= rows <= cols
        complete = full and not spa.issparse(matrix)
        return cls(rows[keep], cols[keep], tuple(np.shape(matrix)), complete)

    def values(self, matrix: Any, upper: bool = False) -> np.ndarray:
        """Entries of ``matrix`` at the pattern, in CSC order.

        Raises
        ------
        PatternChangedError
            If ``matrix`` has a nonzero outside the pattern.
        """
        if tuple(np.shape(matrix)) != self.shape:
            raise PatternChangedError(f"matrix shape {np.shape(matrix)} is not {self.shape}")
        if spa.issparse(matrix):
            matrix = matrix.toarray()
        dense = np.asarray(matrix, dtype=float)
        vals = dense[self.rows, self.cols]
        if self.complete:
            return vals
        part = np.triu(dense) if upper else dense
        if np.count_nonzero(part) != np.count_nonzero(vals):
            raise PatternChangedError("a nonzero appeared outside the sparsity pattern")
        return vals

    def csc(self, values: np.ndarray) -> spa.csc_matrix:
        """The CSC matrix with ``values`` at the pattern (explicit zeros kept)."""
        return spa.csc_matrix((values, self.rows.copy(), self.indptr.copy()), shape=self.shape)


def same_bits(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Whether two vectors are bit for bit the same (the same object, or a copy).

    A byte comparison: about 1 µs on the 588 multipliers of an experiment step,
    against 6 for ``np.array_equal``; it is what "the warm start is the last
    result" means.
    """
    if a is b:
        return True
    if a is None or b is None:
        return False
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def from_last_result(warm: WarmStart | None, last: object) -> bool:
    """Whether ``warm`` holds, unchanged and complete, the solution object ``last``.

    ``last`` is what the session's previous solve returned; the warm start names
    its ``origin``. True means the session may keep its own state (its working
    set, its last iterate) instead of loading the values. False also when the
    warm start does not say (then compare the values).
    """
    return warm is not None and warm.origin is not None and warm.origin is last


def unchanged(new: Any, old: Any) -> bool:
    """Whether ``new`` holds the same values as ``old``: the same object, or equal arrays.

    A loop that builds its constant blocks once hands the same object at every
    step (the identity test is free); instances read from files are compared
    once per step (a constraint block of the experiment's QP: about 20 µs).
    """
    if new is old:
        return True
    if new is None or old is None:
        return False
    if spa.issparse(new) or spa.issparse(old):
        if not (spa.issparse(new) and spa.issparse(old)) or new.shape != old.shape:
            return False
        return (new != old).nnz == 0
    return bool(np.shape(new) == np.shape(old) and np.array_equal(new, old))


def changed_indices(new: np.ndarray, old: np.ndarray | None) -> np.ndarray | None:
    """Indices where ``new`` differs from ``old`` (all of them without ``old``); None: none."""
    if old is None or old.shape != new.shape:
        return np.arange(new.size)
    idx = np.flatnonzero(new != old)
    return idx if idx.size else None


class Gather:
    """The values of a matrix at a :class:`Pattern`, by indices precomputed once.

    A dense matrix is gathered by flat indices (``ravel()[flat]``); a CSC matrix
    with the sparsity structure of the template (same ``indptr`` and
    ``indices``) by positions in its ``data``. Anything else, or a pattern that
    does not hold every entry of the matrix, goes through the checked
    :meth:`Pattern.values`.

    Parameters
    ----------
    pattern
        The pattern to gather at.
    template
        A matrix of the chain (the first problem's), dense or sparse.
    upper
        Only the upper triangle counts (OSQP's and Clarabel's P).
    """

    def __init__(self, pattern: Pattern, template: Any, upper: bool = False) -> None:
        self.pattern = pattern
        self.upper = upper
        self._flat: np.ndarray | None = None
        self._data_pos: np.ndarray | None = None
        self._indptr: np.ndarray | None = None
        self._indices: np.ndarray | None = None
        if spa.issparse(template):
            csc = spa.csc_matrix(template)
            if csc.has_canonical_format:
                self._indptr, self._indices = csc.indptr.copy(), csc.indices.copy()
                # position of each pattern entry in csc.data
                cols = np.repeat(np.arange(csc.shape[1]), np.diff(csc.indptr))
                keys = cols.astype(np.int64) * csc.shape[0] + csc.indices
                want = pattern.cols * csc.shape[0] + pattern.rows
                pos = np.searchsorted(keys, want)
                ok = pos < keys.size
                ok[ok] = keys[pos[ok]] == want[ok]
                outside = keys.size - int(np.count_nonzero(ok))
                if bool(np.all(ok)) and (upper or outside == 0):
                    self._data_pos = pos
        elif pattern.complete:
            self._flat = pattern.rows * pattern.shape[1] + pattern.cols

    def __call__(self, matrix: Any) -> np.ndarray:
        """Entries of ``matrix`` at the pattern, in CSC order."""
        if (
            self._flat is not None
            and isinstance(matrix, np.ndarray)
            and matrix.shape == self.pattern.shape
            and matrix.dtype == np.float64
        ):
            return np.ravel(matrix).take(self._flat)
        if (
            self._data_pos is not None
            and spa.issparse(matrix)
            and matrix.format == "csc"
            and np.array_equal(matrix.indptr, self._indptr)
            and np.array_equal(matrix.indices, self._indices)
        ):
            # same structure: every stored entry is in the pattern (with ``upper``,
            # those below the diagonal are not read)
            return matrix.data.take(self._data_pos)
        return self.pattern.values(matrix, upper=self.upper)


def constraint_patterns(
    A: Any, G: Any
) -> tuple[Pattern | None, Pattern | None, list[tuple[Pattern, int]], int]:
    """Patterns of ``A`` and ``G``, stacked in that order: ``(A, G, blocks, rows)``.

    ``blocks`` lists each present pattern with its first row in the stack, and
    ``rows`` is the number of stacked rows (where a box block would start).
    """
    blocks: list[tuple[Pattern, int]] = []
    offset = 0
    A_pattern = G_pattern = None
    if A is not None:
        A_pattern = Pattern.of(A, full=not spa.issparse(A))
        blocks.append((A_pattern, offset))
        offset += A.shape[0]
    if G is not None:
        G_pattern = Pattern.of(G)
        blocks.append((G_pattern, offset))
        offset += G.shape[0]
    return A_pattern, G_pattern, blocks, offset


def stack_patterns(blocks: list[tuple[Pattern, int]], n: int) -> tuple[Pattern, np.ndarray]:
    """Stack row blocks ``(pattern, row offset)`` into one pattern.

    Returns
    -------
    :
        The stacked pattern and the permutation ``perm`` such that
        ``concatenate(block values)[perm]`` is in the stacked CSC order.
    """
    rows = np.concatenate([p.rows + off for p, off in blocks]) if blocks else np.zeros(0, int)
    cols = np.concatenate([p.cols for p, _ in blocks]) if blocks else np.zeros(0, int)
    m = max((off + p.shape[0] for p, off in blocks), default=0)
    perm = np.lexsort((rows, cols))
    return Pattern(rows, cols, (m, n)), perm


def warm_parts(
    warm: WarmStart | None, shape: Shape
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """``(x, y, z, z_box)`` of a warm start, each dropped if its size does not fit.

    A ``checked`` warm start (sized for the problem and finite by construction)
    is taken as it is: its parts are not checked again in the timed call.
    """
    if warm is None:
        return None, None, None, None
    if warm.checked:
        return warm.x, warm.y, warm.z, (warm.z_box if shape.box else None)

    def fit(v: np.ndarray | None, size: int) -> np.ndarray | None:
        if v is None:
            return None
        v = np.asarray(v, dtype=float)
        if v.ndim != 1:
            v = v.reshape(-1)  # a 1-D array stays the same object (sessions test identity)
        return v if v.size == size and all_finite(v) else None

    return (
        fit(warm.x, shape.n),
        fit(warm.y, shape.n_eq),
        fit(warm.z, shape.n_ineq),
        fit(warm.z_box, shape.n) if shape.box else None,
    )


def failed_solution(problem: Problem, status: str, error: str | None = None) -> Solution:
    """A Solution that says not found, with ``extras["status"]``."""
    solution = Solution(problem)
    solution.found = False
    solution.extras = {"status": status}
    if error is not None:
        solution.extras["error"] = error
    return solution


def copy_or_none(value: Any) -> np.ndarray | None:
    """A float copy of an array-like solver output (None if absent)."""
    if value is None:
        return None
    return np.array(value, dtype=float).reshape(-1)


class BaseSession:
    """Timing, shape checks and error handling shared by the adapters.

    Subclasses implement ``_setup(problem)``, ``_update(problem)`` (load the data
    of a new problem into the workspace) and ``_solve(problem, warm)``.

    Parameters
    ----------
    problem
        The first problem of the chain (the session is set up on it).
    settings
        The solver's own keyword options, applied to every solve.

    Attributes
    ----------
    resetups
        Fresh setups after the first one (after a solver error, or a sparsity
        pattern that changed).
    """

    name = ""
    native = True

    def __init__(self, problem: Problem, settings: dict[str, Any] | None = None) -> None:
        self.settings = dict(settings or {})
        self.timing = SessionTiming()
        self.shape = Shape.of(problem)
        self.resetups = 0
        self._stale = False
        start = time.perf_counter()
        self._setup(problem)
        self.timing.setup = time.perf_counter() - start
        self._loaded: Problem | None = problem

    # ------------------------------------------------------------- subclass API

    def _setup(self, problem: Problem) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _update(self, problem: Problem) -> None:
        """Load ``problem``'s data; the default sets up afresh."""
        self._setup(problem)

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:  # pragma: no cover
        raise NotImplementedError

    def _close(self) -> None:
        """Release the native workspace."""

    # ------------------------------------------------------------------ public

    def solve(self, problem: Problem, warm: WarmStart | None = None) -> Solution:
        """Update the workspace to ``problem`` and solve from ``warm``.

        Raises
        ------
        SessionError
            If the problem's sizes differ from the first problem's.
        """
        shape = Shape.of(problem)
        if shape != self.shape:
            raise SessionError(f"{self.name}: problem shape {shape} differs from {self.shape}")
        start = time.perf_counter()
        try:
            if self._stale:
                self._setup(problem)
                self.resetups += 1
                self._stale = False
            elif problem is not self._loaded:
                try:
                    self._update(problem)
                except PatternChangedError as exc:
                    logger.info("%s: %s; setting up afresh", self.name, exc)
                    self._setup(problem)
                    self.resetups += 1
        except Exception as exc:  # a solver error is a failed step
            self.timing.update = time.perf_counter() - start
            self.timing.solve = 0.0
            self._stale = True
            self._loaded = None
            logger.info("%s: update raised %s: %s", self.name, type(exc).__name__, exc)
            return failed_solution(problem, "error", f"{type(exc).__name__}: {exc}")
        self._loaded = problem
        middle = time.perf_counter()
        self.timing.update = middle - start
        try:
            solution = self._solve(problem, warm)
        except Exception as exc:
            self._stale = True
            self._loaded = None
            logger.info("%s: solve raised %s: %s", self.name, type(exc).__name__, exc)
            solution = failed_solution(problem, "error", f"{type(exc).__name__}: {exc}")
        self.timing.solve = time.perf_counter() - middle
        return solution

    def close(self) -> None:
        """Release the native workspace (idempotent)."""
        self._close()

    def __enter__(self) -> BaseSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
