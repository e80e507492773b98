"""The RNN's equilibrium on tiny QPs: Newton steps with the exact projection.

The converged mode finds the equilibrium of the RNN (14), the KKT point of
the QP, by Newton steps on its smoothed error function (``η > 0``, see
:mod:`._rnn_kernel`), globalized by a line search and a proximal phase. On a
QP of a few variables and rows, the fixed cost of those steps (buffers,
helpers, LAPACK calls, the line search) is most of a solve: a 2×2 QP from a
zero start takes five of them, about 2 µs each.

With the exact projection (``η = 0``) a Newton step on the same equation is
a primal-dual active-set step (Hintermüller, Ito & Kunisch, SIAM J. Optim.
13, 2002): it predicts the active rows ``W = {i : μ_i - s_i > 0}`` (``s = h
- G x``) and solves the KKT system of the equality rows and ``W`` exactly,
``x = -P⁻¹(q + Cᵀν)``, ``C P⁻¹ Cᵀ ν = -(d + C P⁻¹ q)`` with ``C = [A; G_W]``,
``d = [b; h_W]``. On a tiny QP it reaches the equilibrium in one to three
steps. :func:`rnn_tiny` takes at most ``max_steps`` of them, with plain
loops in one scratch buffer, and accepts a state only when it passes the
converged mode's own test (primal and dual residuals and duality gap with
``μ₊`` ≤ ``tol``, the gap with the same round-off margin: the kernel's
:func:`._rnn_kernel._residuals` evaluates them). Otherwise it
leaves the caller's state as it was and returns False, and the caller runs
the general kernel from the same start: a ``P`` that is not positive
definite, dependent active rows, cycling or an infeasible problem all go
there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._borrow import borrowed
from ._rnn_kernel import (
    INFO_ALPHA_SUM,
    INFO_ITERS,
    INFO_SIZE,
    ST_CONVERGED,
    _finish,
    _residuals,
)

#: Largest problem of the tiny path: variables, and rows (equality + inequality).
TINY_N = 48
TINY_M = 160
#: Active-set steps before the tiny path gives the problem to the general kernel.
TINY_STEPS = 6
#: A Cholesky pivot below this times the largest diagonal entry: not positive definite.
_PIVOT = 1e-12


def is_tiny(n: int, m: int) -> bool:
    """True if a QP of ``n`` variables and ``m`` rows takes the tiny path first."""
    return n <= TINY_N and m <= TINY_M


@njit(cache=True)
def _chol_lower(M: np.ndarray, L: np.ndarray, k: int) -> bool:
    """``L[:k, :k]`` = lower Cholesky factor of ``M[:k, :k]``; False if not positive definite."""
    top = 0.0
    for j in range(k):
        top = max(top, M[j, j])
    if not top > 0.0:
        return False
    for j in range(k):
        d = M[j, j]
        for p in range(j):
            d -= L[j, p] * L[j, p]
        if not d > _PIVOT * top:
            return False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, k):
            v = M[i, j]
            for p in range(j):
                v -= L[i, p] * L[j, p]
            L[i, j] = v / d
    return True


@njit(cache=True)
def _forward(L: np.ndarray, k: int, r: np.ndarray, out: np.ndarray) -> None:
    """``out[:k] = L[:k, :k]⁻¹ r[:k]``."""
    for i in range(k):
        v = r[i]
        for p in range(i):
            v -= L[i, p] * out[p]
        out[i] = v / L[i, i]


@njit(cache=True)
def _backward(L: np.ndarray, k: int, r: np.ndarray, out: np.ndarray) -> None:
    """``out[:k] = L[:k, :k]⁻ᵀ r[:k]``."""
    for i in range(k - 1, -1, -1):
        v = r[i]
        for p in range(i + 1, k):
            v -= L[p, i] * out[p]
        out[i] = v / L[i, i]


@njit(cache=True)
def tiny_scratch_size(n: int, me: int, mi: int) -> int:
    """Float64 entries of :func:`rnn_tiny`'s scratch buffer."""
    k = me + min(mi, n)
    # (the live flags: mi bytes, in whole float64 entries)
    return n * n + k * n + 2 * k * k + 8 * n + 3 * k + 4 * me + 8 * mi + (mi + 7) // 8


@njit(cache=True)
def _kkt_step(
    qp: tuple, L: np.ndarray, w: np.ndarray, act: np.ndarray, scratch: tuple, y: tuple
) -> bool:
    """One active-set step: ``y = (x, λ, μ)`` solves the KKT system of ``A`` and ``act``'s rows.

    ``L`` is the Cholesky factor of ``P`` and ``w = L⁻¹q``; ``μ`` is zero off
    the active rows. False (``y`` then partly written) if the active rows
    are dependent (more than ``n``, or a Schur pivot below ``_PIVOT``).
    """
    _, _, A, b, G, h = qp
    V, S, Ls, t, cr, rhs, nu, tmp, rows = scratch
    x, lam, mu = y
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    nw = 0
    for i in range(mi):
        if act[i] == 1.0:
            if me + nw == n:
                return False  # more rows than variables: dependent
            rows[nw] = i
            nw += 1
    k = me + nw
    for r in range(k):
        if r < me:
            for j in range(n):
                cr[j] = A[r, j]
            d = b[r]
        else:
            gi = int(rows[r - me])
            for j in range(n):
                cr[j] = G[gi, j]
            d = h[gi]
        _forward(L, n, cr, V[r])
        v = d
        for j in range(n):
            v += V[r, j] * w[j]
        rhs[r] = -v
    for r in range(k):
        for c in range(r + 1):
            v = 0.0
            for j in range(n):
                v += V[r, j] * V[c, j]
            S[r, c] = v
    if k > 0:
        if not _chol_lower(S, Ls, k):
            return False
        _forward(Ls, k, rhs, tmp)
        _backward(Ls, k, tmp, nu)
    for j in range(n):
        v = w[j]
        for r in range(k):
            v += V[r, j] * nu[r]
        t[j] = -v
    _backward(L, n, t, x)
    for i in range(me):
        lam[i] = nu[i]
    for i in range(mi):
        mu[i] = 0.0
    for r in range(nw):
        mu[int(rows[r])] = nu[me + r]
    return True


@njit(cache=True)
def rnn_tiny(
    qp: tuple,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    info: np.ndarray,
    tol: float,
    eta: float,
    max_steps: int,
) -> bool:
    """Active-set Newton steps on the equilibrium of a tiny QP; True if a state passed the test.

    The start is tested first (0 steps if it passes, as in the general
    kernel), then each step's state.

    Parameters
    ----------
    qp :
        ``(P, q, A, b, G, h)``, C-contiguous float64, ``h < +inf``.
    x, lam, mu :
        The start ``(x, λ, μ)`` (non-finite entries read as 0, negative
        multipliers as 0). On success, the solution, with ``μ`` clipped
        (``μ₊``); unchanged otherwise.
    z :
        On success, ``μ₊``.
    info :
        At least ``INFO_SIZE`` entries: on success, the slots of
        :func:`._rnn_kernel.rnn_converged_call` (status ``ST_CONVERGED``,
        steps, residuals, objective), the others zero; unchanged otherwise.
    tol :
        Tolerance on the primal and dual residuals and the duality gap.
    eta :
        The converged mode's η, for the reported ``‖e‖∞`` only.
    max_steps :
        Active-set steps at most.
    """
    qp, x, lam, mu, z, info = borrowed((qp, x, lam, mu, z, info))
    if lam.shape[0] > x.shape[0]:
        return False
    # the scratch is an argument of the steps' function, so it lives through them
    scratch = np.empty(tiny_scratch_size(x.shape[0], lam.shape[0], mu.shape[0]))
    return _tiny_steps(qp, x, lam, mu, z, info, tol, eta, max_steps, scratch)


@njit(cache=True)
def _tiny_steps(
    qp: tuple,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    info: np.ndarray,
    tol: float,
    eta: float,
    max_steps: int,
    owner: np.ndarray,
) -> bool:
    """:func:`rnn_tiny` in the scratch buffer ``owner`` (borrowed views of it)."""
    P, q = qp[0], qp[1]
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    kmax = me + min(mi, n)
    buf = borrowed(owner)
    L = buf[: n * n].reshape((n, n))
    o = n * n
    V = buf[o : o + kmax * n].reshape((kmax, n))  # rows L⁻¹cᵣ of C's rows cᵣ
    o += kmax * n
    S = buf[o : o + kmax * kmax].reshape((kmax, kmax))
    o += kmax * kmax
    Ls = buf[o : o + kmax * kmax].reshape((kmax, kmax))
    o += kmax * kmax
    w, o = buf[o : o + n], o + n  # L⁻¹q
    xs, o = buf[o : o + n], o + n
    t, o = buf[o : o + n], o + n
    r1, o = buf[o : o + n], o + n
    Px, o = buf[o : o + n], o + n
    cr, o = buf[o : o + n], o + n
    rhs, o = buf[o : o + kmax], o + kmax
    nu, o = buf[o : o + kmax], o + kmax
    tmp, o = buf[o : o + kmax], o + kmax
    ls, o = buf[o : o + me], o + me
    r2, o = buf[o : o + me], o + me
    ms, o = buf[o : o + mi], o + mi
    s, o = buf[o : o + mi], o + mi
    r3, o = buf[o : o + mi], o + mi
    act, o = buf[o : o + mi], o + mi  # 1.0 on the rows predicted active
    nxt, o = buf[o : o + mi], o + mi
    rows, o = buf[o : o + mi], o + mi  # indices of the active rows, as floats
    # the general kernel's residuals, without target, proximal term or scaling
    zeros, o = buf[o : o + n + me + mi], o + n + me + mi
    ones, o = buf[o : o + n + me + mi], o + n + me + mi
    live = buf[o : o + (mi + 7) // 8].view(np.bool_)[:mi]
    live[:] = True
    zeros[:] = 0.0
    ones[:] = 1.0
    target = (zeros[:n], zeros[n : n + me], zeros[n + me :])
    unscale = (ones[:n], ones[n : n + me], ones[n + me :], 1.0)
    # the start, cleaned as the general kernel cleans it
    for j in range(n):
        v = x[j]
        xs[j] = v if math.isfinite(v) else 0.0
    for i in range(me):
        v = lam[i]
        ls[i] = v if math.isfinite(v) else 0.0
    for i in range(mi):
        v = mu[i]
        ms[i] = v if (math.isfinite(v) and v > 0.0) else 0.0
    y = (xs, ls, ms)
    res = (r1, r2, r3, s, Px)
    scratch = (V, S, Ls, t, cr, rhs, nu, tmp, rows)
    for step in range(max_steps + 1):
        if step == 1:
            if not _chol_lower(P, L, n):  # reads P's lower triangle
                return False
            _forward(L, n, q, w)
        if step > 0 and not _kkt_step(qp, L, w, act, scratch, y):
            return False
        # the converged mode's test (primal, dual and gap with μ₊, the gap's margin)
        _, e_inf, prim, dual, gap, _, margin = _residuals(
            qp, y, y, 0.0, 0.0, target, live, eta, res, unscale
        )
        if prim <= tol and dual <= tol and gap <= max(0.5 * tol, tol - margin):
            info[:INFO_SIZE] = 0.0
            info[INFO_ITERS] = step
            info[INFO_ALPHA_SUM] = step
            _finish(qp, y, Px, info, ST_CONVERGED, (e_inf, prim, dual, gap))
            x[:] = xs
            lam[:] = ls
            for i in range(mi):
                c = ms[i] if ms[i] > 0.0 else 0.0
                mu[i] = c
                z[i] = c
            return True
        if step == max_steps:
            break
        same = step > 0
        for i in range(mi):
            a = 1.0 if ms[i] - s[i] > 0.0 else 0.0
            nxt[i] = a
            if a != act[i]:
                same = False
        if same:
            return False  # a fixed point that fails the test (round-off): the general kernel
        act[:] = nxt
    return False
