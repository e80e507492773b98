"""Dense one-sided form of a qpsolvers problem, shared by the neural solvers.

Every problem is brought to

    minimize ½ xᵀPx + qᵀx   subject to   Ax = b,   Gx ≤ h,

with the finite entries of the box ``lb ≤ x ≤ ub`` folded into ``G, h`` as
extra rows (``-x_i ≤ -lb_i`` and ``x_i ≤ ub_i``). Rows with ``h_i = +inf`` are
dropped. :func:`split_duals` maps the multipliers back to qpsolvers'
``z`` / ``z_box`` convention (``z_box < 0`` on an active lower bound).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import qpsolvers
from numba import njit

logger = logging.getLogger(__name__)


@dataclass
class DenseQP:
    """A convex QP in dense one-sided form (all arrays C-contiguous float64).

    Attributes
    ----------
    P, q : cost ``½xᵀPx + qᵀx``, ``P`` of shape (n, n).
    A, b : equality rows, shape (me, n) and (me,), possibly with ``me = 0``.
    G, h : inequality rows ``Gx ≤ h`` including the folded box, (mi, n), (mi,).
    n_ineq : number of rows of the problem's own ``G`` that were kept.
    g_rows : indices of the kept rows of the problem's own ``G``.
    lb_idx, ub_idx : variable indices of the folded lower and upper bounds.
    has_box : True if the problem has ``lb`` or ``ub``.
    n_g : number of rows of the problem's own ``G`` (0 if absent).
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    G: np.ndarray
    h: np.ndarray
    g_rows: np.ndarray
    lb_idx: np.ndarray
    ub_idx: np.ndarray
    has_box: bool
    n_g: int

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.q.shape[0]


def _dense(M: object) -> np.ndarray:
    if hasattr(M, "toarray"):
        M = M.toarray()  # type: ignore[union-attr]
    return np.ascontiguousarray(M, dtype=np.float64)


@njit(cache=True)
def _all_below_inf(h: np.ndarray) -> bool:
    """True if every entry of ``h`` is ``< +inf`` (False on NaN)."""
    for i in range(h.shape[0]):  # noqa: SIM110 (explicit loop for numba)
        if not h[i] < np.inf:
            return False
    return True


def _plain(M: object, ndim: int) -> bool:
    """True if ``M`` is a C-contiguous float64 ndarray with ``ndim`` dimensions."""
    return (
        type(M) is np.ndarray and M.ndim == ndim and M.dtype == np.float64 and M.flags.c_contiguous
    )


_EMPTY_IDX = np.zeros(0, dtype=np.int64)
_EMPTY_IDX.flags.writeable = False
_ARANGE: dict[int, np.ndarray] = {}


def _arange(k: int) -> np.ndarray:
    """A read-only ``np.arange(k)``, shared between calls."""
    r = _ARANGE.get(k)
    if r is None:
        r = np.arange(k)
        r.flags.writeable = False
        if len(_ARANGE) < 64:
            _ARANGE[k] = r
    return r


_NO_ROWS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _no_rows(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``A`` and ``b`` of no equality rows for ``n`` variables, shared between calls.

    Empty, so nothing can write to them; they stay writeable so that the
    kernels see the same array types as with the problem's own arrays (a
    read-only array would be another compiled signature).
    """
    r = _NO_ROWS.get(n)
    if r is None:
        r = (np.zeros((0, n)), np.zeros(0))
        if len(_NO_ROWS) < 64:
            _NO_ROWS[n] = r
    return r


_PLAIN_SIGNATURE = "b1(f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1])"


def _plain_shapes_py(
    P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, A: np.ndarray, b: np.ndarray
) -> bool:
    """True if the shapes agree, ``G`` has rows and every ``h`` is ``< +inf`` (False on NaN)."""
    n = q.shape[0]
    mi = h.shape[0]
    if P.shape[0] != n or P.shape[1] != n or G.shape[0] != mi or G.shape[1] != n or mi == 0:
        return False
    if A.shape[0] != b.shape[0] or A.shape[1] != n:
        return False
    for i in range(mi):  # noqa: SIM110 (explicit loop for numba)
        if not h[i] < np.inf:
            return False
    return True


def _build_plain_shapes(*arrays: np.ndarray) -> bool:
    """First call of :func:`_plain_shapes`: compile (or load) it, then call it."""
    global _plain_shapes
    _plain_shapes = njit([_PLAIN_SIGNATURE], cache=True)(_plain_shapes_py)
    return _plain_shapes(*arrays)


#: :func:`_plain_shapes_py` compiled for C-contiguous, writeable float64 arrays
#: only: any other array raises TypeError at the call (no compilation), which
#: is the type check. Built on the first call: a dispatcher with an explicit
#: signature compiles when it is made, and importing qpbench should not.
_plain_shapes = _build_plain_shapes


def _to_dense_plain(problem: qpsolvers.Problem) -> DenseQP | None:
    """Fast path of :func:`to_dense`: dense float64 arrays, ``G``, no box.

    Returns None when the problem is not of that form (the general path then
    gives the same result). Writeable C-contiguous arrays are checked by one
    compiled call (``_plain_shapes``), others (read-only ones, say) by
    :func:`_to_dense_plain_python`: this runs once per solve, where each
    attribute test shows.
    """
    P, q, G, h, A, b = problem.P, problem.q, problem.G, problem.h, problem.A, problem.b
    nd = np.ndarray
    if (
        problem.lb is not None
        or problem.ub is not None
        or type(P) is not nd
        or type(q) is not nd
        or type(G) is not nd
        or type(h) is not nd
    ):
        return None
    if A is None and b is None:
        A, b = _no_rows(q.shape[0]) if q.ndim == 1 else (None, None)
    elif type(A) is not nd or type(b) is not nd:
        return None
    try:
        plain = _plain_shapes(P, q, G, h, A, b)
    except TypeError:  # not all writeable C-contiguous float64 arrays of the right ranks
        return _to_dense_plain_python(problem)
    if not plain:
        return None  # (also NaN in h: the general path drops those rows)
    mi = h.shape[0]
    # positional: P, q, A, b, G, h, g_rows, lb_idx, ub_idx, has_box, n_g
    return DenseQP(P, q, A, b, G, h, _arange(mi), _EMPTY_IDX, _EMPTY_IDX, False, mi)


def _to_dense_plain_python(problem: qpsolvers.Problem) -> DenseQP | None:
    """:func:`_to_dense_plain` for arrays the compiled check does not take (read-only ones)."""
    P, q, G, h, A, b = problem.P, problem.q, problem.G, problem.h, problem.A, problem.b
    if not (_plain(P, 2) and _plain(q, 1) and _plain(G, 2) and _plain(h, 1)):
        return None
    n = q.shape[0]
    mi = h.shape[0]
    if P.shape != (n, n) or G.shape != (mi, n) or mi == 0 or not _all_below_inf(h):
        return None
    if A is None or b is None:
        A, b = _no_rows(n)
    elif not (_plain(A, 2) and _plain(b, 1) and A.shape == (b.shape[0], n)):
        return None
    return DenseQP(P, q, A, b, G, h, _arange(mi), _EMPTY_IDX, _EMPTY_IDX, False, mi)


def to_dense(problem: qpsolvers.Problem) -> DenseQP:
    """Convert a qpsolvers problem to :class:`DenseQP`.

    The arrays of the problem are used without a copy where they already have
    the right form (the solvers only read them).

    Parameters
    ----------
    problem :
        Any qpsolvers problem; sparse matrices are densified.

    Returns
    -------
    :
        The dense one-sided form.
    """
    fast = _to_dense_plain(problem)
    if fast is not None:
        return fast
    P = _dense(problem.P)
    q = _dense(problem.q).reshape(-1)
    n = q.shape[0]
    P = P.reshape(n, n)
    if problem.A is not None and problem.b is not None:
        A = _dense(problem.A).reshape(-1, n)
        b = _dense(problem.b).reshape(-1)
    else:
        A = np.zeros((0, n))
        b = np.zeros(0)
    empty = np.zeros(0, dtype=np.int64)
    rows_G: list[np.ndarray] = []
    rows_h: list[np.ndarray] = []
    n_g = 0
    g_rows = empty
    if problem.G is not None and problem.h is not None:
        G0 = _dense(problem.G).reshape(-1, n)
        h0 = _dense(problem.h).reshape(-1)
        n_g = h0.shape[0]
        keep = h0 < np.inf
        if keep.all():
            g_rows = np.arange(n_g)
            rows_G.append(G0)
            rows_h.append(h0)
        else:
            g_rows = np.flatnonzero(keep)
            rows_G.append(G0[g_rows])
            rows_h.append(h0[g_rows])
    lb_idx = ub_idx = empty
    eye = np.eye(n) if (problem.lb is not None or problem.ub is not None) else None
    if problem.lb is not None:
        lb = _dense(problem.lb).reshape(-1)
        lb_idx = np.flatnonzero(lb > -np.inf)
        rows_G.append(-eye[lb_idx])  # type: ignore[index]
        rows_h.append(-lb[lb_idx])
    if problem.ub is not None:
        ub = _dense(problem.ub).reshape(-1)
        ub_idx = np.flatnonzero(ub < np.inf)
        rows_G.append(eye[ub_idx])  # type: ignore[index]
        rows_h.append(ub[ub_idx])
    if not rows_G:
        G = np.zeros((0, n))
        h = np.zeros(0)
    elif len(rows_G) == 1:
        G = np.ascontiguousarray(rows_G[0])
        h = np.ascontiguousarray(rows_h[0])
    else:
        G = np.ascontiguousarray(np.vstack(rows_G))
        h = np.ascontiguousarray(np.concatenate(rows_h))
    return DenseQP(
        P=P,
        q=q,
        A=A,
        b=b,
        G=G,
        h=h,
        g_rows=g_rows,
        lb_idx=lb_idx,
        ub_idx=ub_idx,
        has_box=problem.lb is not None or problem.ub is not None,
        n_g=n_g,
    )


def split_duals(
    qp: DenseQP, mu: np.ndarray, copy: bool = True
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Map the folded multipliers back to qpsolvers' ``z`` and ``z_box``.

    Parameters
    ----------
    qp :
        The dense form the multipliers belong to.
    mu :
        Multipliers of ``qp.G x ≤ qp.h``, shape (mi,).
    copy :
        False: when every row is one of the problem's own ``G`` (no box, no
        dropped row), ``z`` is ``mu`` itself rather than a copy (for a caller
        whose ``mu`` is a new array of its own).

    Returns
    -------
    z, z_box :
        ``z`` for the problem's own ``G`` (zero on dropped ``+inf`` rows, None
        if the problem has no ``G``) and ``z_box = z_ub - z_lb`` (None if no box).
    """
    k = qp.g_rows.shape[0]
    if not qp.has_box and k == qp.n_g == mu.shape[0]:
        if k == 0:
            return None, None
        return (mu.copy() if copy else mu), None  # every row is one of G's
    z = None
    if qp.n_g > 0:
        z = np.zeros(qp.n_g)
        z[qp.g_rows] = mu[:k]
    z_box = None
    if qp.has_box:
        z_box = np.zeros(qp.n)
        nl = qp.lb_idx.shape[0]
        z_box[qp.lb_idx] -= mu[k : k + nl]
        z_box[qp.ub_idx] += mu[k + nl :]
    return z, z_box


def join_duals(
    qp: DenseQP, z: np.ndarray | None, z_box: np.ndarray | None, clip: bool = True
) -> np.ndarray:
    """Inverse of :func:`split_duals`: folded multipliers from ``z``, ``z_box``, a new array.

    Missing parts are zero; negative parts are clipped to zero (``np.maximum(·,
    0)``), unless ``clip`` is False (for a caller that clips them itself).
    """
    if z is None and z_box is None:
        return np.zeros(qp.h.shape[0])  # a cold start (np.maximum of zeros is zeros)
    k = qp.g_rows.shape[0]
    if (
        not qp.has_box
        and k == qp.n_g == qp.h.shape[0]
        and type(z) is np.ndarray
        and z.dtype == np.float64
        and z.shape == (k,)
    ):
        # every row is one of G's (the copy: ~0.2 µs at 588 rows, the ufunc ~1.2)
        return np.maximum(z, 0.0) if clip else z.copy()
    mu = np.zeros(qp.h.shape[0])
    if z is not None and qp.n_g > 0:
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        if z.shape[0] == qp.n_g:
            mu[:k] = z[qp.g_rows]
        elif z.shape[0] == mu.shape[0]:
            mu[:] = z
    if z_box is not None and qp.has_box:
        zb = np.asarray(z_box, dtype=np.float64).reshape(-1)
        nl = qp.lb_idx.shape[0]
        mu[k : k + nl] = -zb[qp.lb_idx]
        mu[k + nl :] = zb[qp.ub_idx]
    return np.maximum(mu, 0.0) if clip else mu


def residuals(
    qp: DenseQP, x: np.ndarray, lam: np.ndarray, z: np.ndarray
) -> tuple[float, float, float]:
    """Primal residual, dual residual and duality gap (∞-norms, as in qpsolvers)."""
    prim = float(np.max(np.abs(qp.A @ x - qp.b), initial=0.0))
    prim = max(prim, float(np.max(qp.G @ x - qp.h, initial=0.0)))
    Px = qp.P @ x
    dual = float(np.max(np.abs(Px + qp.q + qp.A.T @ lam + qp.G.T @ z), initial=0.0))
    gap = abs(float(x @ Px + qp.q @ x + qp.b @ lam + qp.h @ z))
    return prim, dual, gap


def equilibrate(
    qp: DenseQP, iterations: int
) -> tuple[DenseQP, np.ndarray, np.ndarray, np.ndarray, float]:
    """Ruiz equilibration of the KKT matrix, with a cost scaling, as in OSQP.

    Each iteration divides the columns of ``[P; A; G]`` and the rows of
    ``[A; G]`` by the square roots of their ∞-norms (zero norms left alone),
    so that all of them approach 1. The cost is then scaled by
    ``c = 1 / max(mean of the column norms of P, ‖q‖∞)`` (clipped to
    [1e-4, 1e4]). See https://osqp.org/docs/solver/index.html#data-scaling.

    Parameters
    ----------
    qp :
        The problem (not modified).
    iterations :
        Number of Ruiz iterations.

    Returns
    -------
    scaled, d, e_a, e_g, c :
        The problem in the variable ``x̃ = x / d``: ``c·D P D``, ``c·D q``,
        ``E_a A D``, ``E_a b``, ``E_g G D``, ``E_g h``. Its multipliers are
        ``λ̃ = c λ / e_a`` and ``μ̃ = c μ / e_g``.
    """
    n, me = qp.n, qp.b.shape[0]
    P, A, G = qp.P.copy(), qp.A.copy(), qp.G.copy()
    d = np.ones(n)
    e = np.ones(me + qp.h.shape[0])
    for _ in range(iterations):
        col = np.abs(P).max(axis=0, initial=0.0)
        if me:
            col = np.maximum(col, np.abs(A).max(axis=0))
        if G.shape[0]:
            col = np.maximum(col, np.abs(G).max(axis=0))
        row = np.concatenate(
            [np.abs(A).max(axis=1, initial=0.0), np.abs(G).max(axis=1, initial=0.0)]
        )
        dk = 1.0 / np.sqrt(np.where(col > 0.0, col, 1.0))
        ek = 1.0 / np.sqrt(np.where(row > 0.0, row, 1.0))
        P *= dk[:, None] * dk[None, :]
        A *= ek[:me, None] * dk[None, :]
        G *= ek[me:, None] * dk[None, :]
        d *= dk
        e *= ek
    q = d * qp.q
    mean_col = float(np.mean(np.abs(P).max(axis=0, initial=0.0))) if n else 0.0
    c = 1.0 / max(mean_col, float(np.max(np.abs(q), initial=0.0)), 1e-12)
    c = min(max(c, 1e-4), 1e4)
    scaled = DenseQP(
        np.ascontiguousarray(c * P),
        np.ascontiguousarray(c * q),
        np.ascontiguousarray(A),
        np.ascontiguousarray(e[:me] * qp.b),
        np.ascontiguousarray(G),
        np.ascontiguousarray(e[me:] * qp.h),
        qp.g_rows,
        qp.lb_idx,
        qp.ub_idx,
        qp.has_box,
        qp.n_g,
    )
    return scaled, d, e[:me].copy(), e[me:].copy(), c
