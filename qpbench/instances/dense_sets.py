"""Dense QP test sets beyond RHC: the dense subset of Maros-Meszaros, random dense QPs.

The Maros-Meszaros problems are ``.mat`` files as in
https://github.com/qpsolvers/maros_meszaros_qpbenchmark (``data/``): each holds
``P, q, A, l, u, n, m`` with ``l ≤ Ax ≤ u``, ``A = [C; I]`` (the last ``n`` rows
are the box) and ±1e20 for infinity. The dense subset (``problems/
maros_meszaros_dense/``, 62 problems, committed) is the one of that
benchmark's ``maros_meszaros_dense.py``: at most 1000 variables and at most
1000 constraints, counted as its ``count_constraints`` does (rows of ``G`` and
``A`` of the converted problem plus one per variable for the box). The
conversion is that benchmark's too: rows with ``u - l < 1e-10`` become
equalities ``Cx = u``, the others ``Cx ≤ u`` and ``-Cx ≤ -l`` (infinite sides
dropped); the box stays ``lb ≤ x ≤ ub``. Matrices are dense float64 (its
``Problem.to_dense()``).

This module is the one loader of the set: ``qpbench beyond``
(:mod:`qpbench.bench.beyond`), the qpbenchmark test set
``problems/maros_meszaros_dense.py`` and ``problems/dense_testset.py`` read it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import qpsolvers
import scipy.io as spio

from qpbench.errors import InstanceError, QPBenchError

logger = logging.getLogger(__name__)

INFINITY = 9e19  # entries beyond ±INFINITY are ±1e20, the set's infinity
EQUALITY_GAP = 1e-10  # rows with u - l below this are equalities
MAX_VARIABLES = 1000  # dense subset: n ≤ 1000
MAX_CONSTRAINTS = 1000  # dense subset: count_constraints ≤ 1000
#: Folder of the committed dense subset (a source checkout's ``problems/``).
DENSE_DIR = Path(__file__).resolve().parents[2] / "problems" / "maros_meszaros_dense"


def _dense(M: object) -> np.ndarray:
    if hasattr(M, "toarray"):
        M = M.toarray()  # type: ignore[union-attr]
    return np.asarray(M, dtype=np.float64)


def _scalar(mat: dict, key: str) -> int:
    return int(np.asarray(mat[key]).reshape(-1)[0])


def _read_mat(path: Path, keys: list[str] | None = None) -> dict:
    """``scipy.io.loadmat`` with its failures (missing, truncated, not MATLAB) as InstanceError."""
    try:
        mat = spio.loadmat(str(path), variable_names=keys)
    except FileNotFoundError:
        raise InstanceError(path, "file not found") from None
    except Exception as exc:  # scipy raises anything on a corrupt file (IndexError, zlib.error...)
        raise InstanceError(path, f"unreadable .mat file: {type(exc).__name__}: {exc}") from None
    missing = [k for k in keys or ("P", "q", "A", "l", "u", "n", "m") if k not in mat]
    if missing:
        raise InstanceError(path, f"missing variables {', '.join(missing)}")
    return mat


def read_mat_problem(path: str | Path) -> qpsolvers.Problem:
    """Read one ``.mat`` file of the set into a dense qpsolvers problem.

    Parameters
    ----------
    path
        A file with ``P, q, A, l, u, n, m`` (``l ≤ Ax ≤ u``, ``A = [C; I]``).

    Returns
    -------
    :
        ``min ½xᵀPx + qᵀx`` s.t. ``Gx ≤ h, Ax = b, lb ≤ x ≤ ub`` (``P``
        symmetrized, infinite bounds as ±inf).

    Raises
    ------
    InstanceError
        If the file is missing, unreadable or inconsistent.
    """
    path = Path(path)
    mat = _read_mat(path)
    try:
        n, m = _scalar(mat, "n"), _scalar(mat, "m")
        P = _dense(mat["P"])
        q = np.asarray(mat["q"], dtype=np.float64).reshape(-1)
        A = _dense(mat["A"])
        lo = np.asarray(mat["l"], dtype=np.float64).reshape(-1).copy()
        up = np.asarray(mat["u"], dtype=np.float64).reshape(-1).copy()
    except (TypeError, ValueError, IndexError) as exc:
        raise InstanceError(path, f"bad variable: {exc}") from None
    if A.shape != (m, n) or P.shape != (n, n) or q.shape != (n,) or {lo.shape, up.shape} != {(m,)}:
        raise InstanceError(
            path, f"inconsistent shapes: P {P.shape}, q {q.shape}, A {A.shape}, n={n}, m={m}"
        )
    if m < n:
        raise InstanceError(path, f"A has {m} rows, fewer than the {n} box rows")
    P = 0.5 * (P + P.T)
    lo[lo < -INFINITY] = -np.inf
    up[up > INFINITY] = np.inf
    lb, ub = lo[m - n :], up[m - n :]
    C, lc, uc = A[: m - n], lo[: m - n], up[: m - n]
    eq = uc - lc < EQUALITY_GAP
    G = np.vstack([C[~eq], -C[~eq]])
    h = np.concatenate([uc[~eq], -lc[~eq]])
    finite = h < np.inf
    G, h = G[finite], h[finite]
    Aeq, beq = C[eq], uc[eq]
    return qpsolvers.Problem(
        P,
        q,
        G if h.size else None,
        h if h.size else None,
        Aeq if beq.size else None,
        beq if beq.size else None,
        lb,
        ub,
    )


def count_constraints(problem: qpsolvers.Problem) -> int:
    """Constraint count of the dense filter: rows of G and A, plus n if there is a box."""
    m = 0
    if problem.G is not None:
        m += problem.G.shape[0]
    if problem.A is not None:
        m += problem.A.shape[0]
    if problem.lb is not None:
        m += problem.lb.shape[0]
    return m


def mat_files(directory: str | Path) -> list[Path]:
    """The ``.mat`` files of ``directory``, sorted by name.

    Raises
    ------
    QPBenchError
        If ``directory`` is not a directory or holds no ``.mat`` file.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise QPBenchError(f"{directory}: not a directory")
    files = sorted(directory.glob("*.mat"))
    if not files:
        raise QPBenchError(f"{directory}: no .mat file")
    return files


def load_dense_set(
    directory: str | Path = DENSE_DIR,
    max_n: int = MAX_VARIABLES,
    max_m: int = MAX_CONSTRAINTS,
) -> list[tuple[str, qpsolvers.Problem]]:
    """The problems of ``directory/*.mat`` with ``n ≤ max_n`` and at most ``max_m`` constraints.

    Parameters
    ----------
    directory
        Folder of the set's ``.mat`` files (default: the committed dense subset).
    max_n, max_m
        Size limits of the dense subset (variables, :func:`count_constraints`).

    Returns
    -------
    :
        ``(name, problem)`` pairs sorted by name (the name is the file's stem).

    Raises
    ------
    QPBenchError
        If ``directory`` is missing or empty, or a file is unreadable (InstanceError).
    """
    out = []
    for path in mat_files(directory):
        # the sizes are in the file: skip large problems without densifying them
        n = _scalar(_read_mat(path, ["n", "m"]), "n")
        if n > max_n:
            continue
        problem = read_mat_problem(path)
        if count_constraints(problem) <= max_m:
            out.append((path.stem, problem))
    return out


def random_dense_set(sizes: list[int], seed: int = 0) -> list[tuple[str, qpsolvers.Problem]]:
    """Random dense strictly convex QPs with ``n`` variables, ``n`` inequalities
    and ``n/10`` equalities (feasible by construction), one per size.

    ``P = MMᵀ/n + 0.1 I`` with ``M`` standard normal; ``G, A`` standard normal;
    ``h = G x₀ + U(0, 1)``, ``b = A x₀``. About half of the inequalities are
    active at the solution.
    """
    out = []
    for n in sizes:
        rng = np.random.default_rng(seed + n)
        M = rng.standard_normal((n, n))
        x0 = rng.standard_normal(n)
        A = rng.standard_normal((n // 10, n))
        G = rng.standard_normal((n, n))
        problem = qpsolvers.Problem(
            M @ M.T / n + 0.1 * np.eye(n),
            rng.standard_normal(n),
            G,
            G @ x0 + rng.uniform(0.0, 1.0, n),
            A,
            A @ x0,
        )
        out.append((f"RANDOM{n}", problem))
    return out


def load_source(source: str | Path) -> list[tuple[str, qpsolvers.Problem]]:
    """``random:200,500`` for :func:`random_dense_set`, else a folder for :func:`load_dense_set`."""
    text = str(source)
    if text.startswith("random:"):
        return random_dense_set([int(v) for v in text[len("random:") :].split(",")])
    return load_dense_set(text)
