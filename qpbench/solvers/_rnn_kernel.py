"""Compiled kernel of the RNN model (14): semismooth Newton on e(y) = t.

State ``y = (x, λ, μ)`` and error function (paper (12)-(13), with the third
block as corrected in the reading notes of the paper)::

    e1 = P x + q + Aᵀλ + Gᵀμ
    e2 = A x - b
    e3 = φ_η(s, μ),   s = h - G x,
    φ_η(a, c) = η (a + c - √(a² + c²)) + (1 - η) a₊ c₊

Proximal regularization (converged mode, after FBstab,
https://github.com/dliaomcp/fbstab, Liao-McPherson & Kolmanovsky, Automatica
2020). Around a centre ``ȳ = (x̄, λ̄, μ̄)`` and with ``σ > 0`` the subproblem is
``e_σ(y; ȳ) = 0`` with::

    e1 = P x + q + Aᵀλ + Gᵀμ + σ(x - x̄)
    e2 = A x - b - σ(λ - λ̄)
    e3 = φ_η(ŝ, μ),   ŝ = h - G x + σ(μ - μ̄),

the KKT system of the proximal-point step on the (maximal monotone) KKT
operator. It has a unique root for every ``ȳ`` whenever the QP is convex, also
for a semidefinite ``P``, dependent or zero rows and non-unique multipliers.
The outer loop sets ``ȳ ← y`` after each inexact subproblem solve; the
iterates converge to a KKT point if one exists, and their differences
``y_{k+1} - y_k`` converge to an infeasibility certificate if not. With
``σ = 0`` the subproblem is the network's own ``e(y) = t`` (real-time mode).

``S_σ = ∂e_σ/∂y`` has the block ``S31 = -D_s G``, ``S33 = D_μ + σ D_s`` with
the diagonal ``D_s = η(1 - ŝ/w) + (1-η) ∂ŝ₊ μ₊`` and ``D_μ = η(1 - μ/w) +
(1-η) ŝ₊ ∂μ₊``, ``w = √(ŝ² + μ²)``. Generalized-Jacobian choices: at ``w =
0``, ``ŝ/w = μ/w = 1/√2``; ``∂z₊ = 1`` if ``z > 0`` else 0. Then ``D_s + D_μ ≥
η(2 - √2) > 0`` everywhere.

Linear algebra (the μ-block is diagonal). Rows with ``D_s ≤ drop·D̃_μ``
(``D̃_μ = D_μ + σD_s``; inactive, in practice exactly ``D_s = 0`` when
``μ = 0 < ŝ``) are eliminated: ``Δμ_i = (D_s,i g_iΔx - e3_i) / D̃_μ,i``. The
other rows ``S`` stay as multipliers of the quasi-definite system::

    [ P+σI  Aᵀ   G_Sᵀ ] [Δx ]   [ -e1 + Σ_{i∉S} g_i e3_i / D̃_μ,i ]
    [ A    -σI   0    ] [Δλ ] = [ -e2                             ]
    [ G_S   0   -C_S  ] [Δμ_S]  [ e3_S / D_s,S                    ]

with ``C_S = D̃_μ,S / D_s,S``, solved by a Cholesky factor ``P + σI = LLᵀ``
(once per call) and the Schur complement ``Σ = VVᵀ + diag(σ, C_S)`` of size
``me + |S|``, ``V = L⁻¹[Aᵀ G_Sᵀ]``. The rows ``L⁻¹aᵢ``, ``L⁻¹gᵢ`` are computed
when a row first enters ``S`` and the entries of the Gram matrix ``VVᵀ`` are
computed once per pair of rows in a solve (while ``L`` is unchanged); while ``S`` is
unchanged (most steps) its Gram block and the rows ``V_S`` are kept
contiguous in a workspace, so a Newton step costs a Cholesky factorization of
``Σ`` (LAPACK ``potrf`` in place) and a few matrix-vector products. ``P + σI``
and ``Σ`` get a small regularization only if their Cholesky fails (singular
S), which turns the step into an inexact Newton step; in a proximal
subproblem the next steps' ``Σ`` start at that regularization (a plain
factorization is retried every ``_REG_RETRY`` steps), which saves a failing
factorization per step.

Chord reuse across calls (a cache kept with ``reuse_factors``, e.g. a
session's). In a receding-horizon loop ``P`` changes a little at every step
(it depends on the Jacobian), so its factor is never reused bitwise; but the
factor ``L`` of an earlier ``P_ref`` (and with it every ``L⁻¹`` row and Gram
entry computed for it, the rows ``G`` being unchanged) is an excellent
preconditioner. A call whose ``P`` is within ``‖P - P_ref‖_F ≤
_CHORD_ADMIT·λ_min(P_ref + σI)`` (λ_min estimated by inverse iteration once
per factor) keeps ``L`` and the Gram set as a *chord*: each Newton step builds
the reduced system above on ``P_ref`` (with this step's ``S``, ``C_S`` and a
fresh Schur factor, so ``M`` is exact except for ``ΔP = P - P_ref`` in the
leading block) and refines its solution by iterative refinement with ``M``,
``d ← d + M⁻¹[-ΔP δx; 0]`` (Newton's chord method on the linear system;
each step ``O(n² + n|S| + |S|²)``, its triangular solves with ``L``
matrix-vector products with an explicit ``L⁻¹`` made once per chord factor;
contraction factor ``‖(P_ref + σI)^{-1/2} ΔP (P_ref + σI)^{-1/2}‖``, which
grows by about 1e-5 a step of the RHC experiment), until the estimated error
of ``dx`` is below ``_CHORD_TOL`` relative: an inexact Newton step (Dembo,
Eisenstat & Steihaug, SIAM J. Numer. Anal. 19, 1982) whose forcing term is
far below what keeps the local convergence, while the residuals, the line
search and the convergence test use the exact data. A refinement whose
contraction factor exceeds ``_CHORD_MAX_RATIO`` (or that does not reach the
tolerance in ``_CHORD_ITERS`` steps) refactors ``P`` at once and computes
the step again; one slower than ``_CHORD_REFRESH`` makes the next call
refactor. A call without a kept cache factors exactly first, so it never
takes the chord and its iterates are bitwise those without it; neither does
a ``P`` bitwise (or numerically) equal to ``P_ref``. On the RHC
experiment's hot chain (n = 84, 588 rows, one Newton step a call) a chord
call has no Cholesky of ``P``, no ``L⁻¹`` rows but those of the rows new to
the Gram set (the 3 equality rows, whose data change every step) and no Gram
entries but theirs; what is left is the Schur factor, a residual evaluation,
``G dx``, one refinement step and the residual after the step (without ``G
x``: with ``σ = 0`` the slack is updated along the step, ``s - α G dx``, and
evaluated exactly again every few steps). Measured with cycle counters in an
instrumented copy, at a loaded moment of this 2-core host (hot step 0.12 ms):
~90 µs a call in the kernel (median), of which the first residual evaluation
~25 µs (every step's ``G``, 395 kB, and ``P`` arrive from memory: with them
in cache ~9 µs), the Newton direction ~41 µs (the equality rows' ``L⁻¹`` rows
and Gram entries ~7, the Schur factor of ~46 rows, LAPACK ``potrf``, ~9, the
refinement ~5, ``G dx`` ~10) and the residual after the step ~6.

Reference counts: every array passed between compiled functions is normally
incref'd and decref'd (atomic operations, several hundred a Newton step with
the cache's 17 arrays); the entries take *borrowed* views of their
arguments and the Newton loop's scratch (:mod:`._borrow`), for which both
are a null test.

Resumption carries the whole state: a Newton loop cut by ``max_iter`` leaves
its line-search history, stall count and regularization hint in ``info``
(``INFO_RESUME`` ...) and the solve's Gram entries stay in the cache, so a
solve split into several calls (as the time limit of :mod:`.rnn` splits it)
takes the steps of one uninterrupted call, up to the round-off of BLAS calls
on buffers at other addresses (which an ill-conditioned step can amplify).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import overload
from numba.np.linalg import _LAPACK, ensure_lapack, get_blas_kind

from ._borrow import borrowed
from .certificates import data_norms, dual_certificate, primal_certificate

# status codes (info[INFO_STATUS])
ST_CONVERGED = 0
ST_MAX_ITER = 1
ST_STALLED = 2
ST_NONFINITE = 3
ST_PRIMAL_INFEASIBLE = 4
ST_DUAL_INFEASIBLE = 5
ST_SUBPROBLEM_DONE = 6  # internal: a proximal subproblem is solved

# slots of the info array filled by the kernels
INFO_STATUS = 0  # status code above
INFO_ITERS = 1  # Newton (or gradient) steps, cumulative over calls
INFO_ALPHA_SUM = 2  # Σα of the Newton steps (in units of the Euler step 1/(2κγ))
INFO_E_INF = 3  # final ‖e_σ - t‖∞
INFO_PRIM = 4  # primal residual at the final state
INFO_DUAL = 5  # dual residual (with μ₊) at the final state
INFO_GAP = 6  # duality gap (with μ₊) at the final state
INFO_REG_P = 7  # regularization added to P + σI (0 if none)
INFO_REG_S = 8  # largest regularization added to a Schur complement
INFO_GRAD_STEPS = 9  # gradient fallback steps, cumulative
INFO_OBJ = 10  # ½xᵀPx + qᵀx at the final state
INFO_FINITE = 11  # 1.0 if the final (x, λ, μ) is finite
INFO_PROX_ITERS = 12  # proximal centre updates, cumulative
INFO_INNER_TOL = 13  # inner tolerance of the proximal loop (carried over calls)
INFO_OUTER = 14  # ‖e(y)‖₂ of the unregularized error at the final state
INFO_PHASE = 15  # converged mode: 0 plain Newton, 1 proximal loop (see rnn_prox)
INFO_SUB_START = 16  # INFO_ITERS when the current proximal subproblem started
INFO_SUB_OUTER0 = 17  # ‖e(ȳ)‖₂ at its start (-1 until measured)
INFO_SIGMA = 18  # proximal weight σ of the current subproblem (0 until phase 2 starts)
INFO_SUB_GRAD0 = 19  # INFO_GRAD_STEPS when the current proximal subproblem started
# state of a Newton loop cut by max_iter, so that the next call resumes it
# where it stopped (the iterates do not depend on how a solve is split into calls)
INFO_RESUME = 20  # 1.0 if the slots below hold the state of a cut Newton loop
INFO_PREV_E = 21  # ‖e_σ‖₂ of its last step (stall test)
INFO_SLOW = 22  # its count of steps in a row without halving ‖e_σ‖₂
INFO_REG_HINT = 23  # the regularization its next factorization starts at
INFO_K_HIST = 24  # number of merits recorded for the non-monotone line search
INFO_HIST = 25  # the last _NONMONOTONE merits (ring buffer), slots 25..34
INFO_SIZE = 35

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_DROP = 1e-10  # rows with D_s ≤ _DROP·D̃_μ are eliminated (an inexact step)
_ARMIJO = 1e-4
_NONMONOTONE = 10  # merits of the last steps the line search compares against
# matrices of at most this many entries are multiplied by plain loops (a BLAS
# call through numba costs ~0.1 µs, an allocated result as much again)
_SMALL_MV = 128
# slack updates s ← s - α G dx between two exact evaluations h - G x
_SLACK_UPDATES = 4
# the L⁻¹ rows of the rows entering a Schur complement are computed together,
# the right-hand sides contiguous: below _BLOCK_N variables by a column-wise
# forward substitution whose every column takes the operations of _fwd in the
# same order (bitwise the same rows, however many are computed at once; several
# times faster than one row at a time, whose inner products run serially), from
# _BLOCK_N on by a blocked one (blocks of 48 rows, matrix products between them)
_BLOCK_N = 128
# with the explicit inverse at hand, the L⁻¹ row of a row with at most
# n/_SPARSE_ROW nonzeros is made from the inverse's rows at those nonzeros,
# the others by a matrix-vector product
_SPARSE_ROW = 8
# chord reuse of the factors of an earlier P across calls (see the module docstring)
_CHORD_ADMIT = 0.1  # admitted when ‖P - P_ref‖_F ≤ _CHORD_ADMIT·λ_min(P_ref + σI) (estimate)
# refinement ends when the estimated error of dx is below _CHORD_TOL, relative:
# the forcing term of an inexact Newton step, whose iterates converge
# linearly at that rate (the convergence test uses the exact residuals, so it
# sets the accuracy); on the RHC experiment's hot chain (contraction factors
# 5e-6 to 3e-4) one refinement step instead of two, the same Newton steps and
# the same worst x error (9.7e-10 at `high`) as with 1e-10
_CHORD_TOL = 1e-7
_CHORD_MAX_RATIO = 0.1  # a contraction worse than this: refactor P now, exactly
_CHORD_REFRESH = 1e-3  # a contraction worse than this: refactor P at the next call
_CHORD_ITERS = 8  # refinement steps at most (then: refactor P now)
_REG_RETRY = 3  # Newton steps between plain factorization attempts of a singular Schur complement
# proximal loop (FBstab's defaults: delta = 0.2, inner tolerance in [1e-12, 1e-2])
_INNER_DECREASE = 0.2
_INNER_TOL_MIN = 1e-12
_INNER_TOL_MAX = 1e-2
_MAX_INNER_ITERS = 50  # Newton steps per proximal subproblem (FBstab's max_inner_iters)
# a subproblem is also done when its error has stagnated (_STALL_STEPS steps in a
# row without halving) far below the outer error at its start: round-off floor
_STALL_STEPS = 5
_STALL_RATIO = 1e-3
_CERT_TOL = 1e-8
# relative round-off of a sum of float64 terms, per unit of the sum of their
# magnitudes (a few units of 2⁻⁵³, for the gap test's margin)
_GAP_ROUNDOFF = 4.0 * 2.0**-53
PHASE1_ITERS = 50  # Newton steps of phase 1 of rnn_prox before the proximal loop
# adaptive proximal weight: a subproblem whose Newton steps fail the line search
# (gradient fallback steps) is ill-conditioned at this σ; the next one uses a
# larger σ, and σ returns towards the requested value after well-solved ones
_SIGMA_UP = 10.0
_SIGMA_DOWN = 0.1
_SIGMA_MAX = 1e-4  # relative to max(1, max |P_jj|)
_SIGMA_MIN = 1e-2  # relative to the requested σ


@njit(cache=True)
def phi_eta(s: np.ndarray, mu: np.ndarray, eta: float, out: np.ndarray) -> None:
    """Penalized Fischer–Burmeister function, elementwise, cancellation-free."""
    for i in range(s.shape[0]):
        a = s[i]
        c = mu[i]
        w = math.sqrt(a * a + c * c)
        fb = 2.0 * a * c / (a + c + w) if a + c > 0.0 else a + c - w
        out[i] = eta * fb + (1.0 - eta) * max(a, 0.0) * max(c, 0.0)


@njit(cache=True)
def zero_nonfinite(x: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> None:
    """Set the non-finite entries of three vectors to zero, in place."""
    for v in (x, lam, mu):
        for i in range(v.shape[0]):
            if not np.isfinite(v[i]):
                v[i] = 0.0


@njit(cache=True)
def absent_rows(G: np.ndarray, h: np.ndarray, eps_p: float, live: np.ndarray) -> None:
    """Mark the rows of ``Gx ≤ h`` that constrain nothing.

    A row with ``G_i = 0`` and ``-eps_p ≤ h_i ≤ 0`` (``0 ≤ h_i`` up to the
    primal tolerance, e.g. a round-off right-hand side) holds for every ``x``
    within tolerance, but ``φ_η(h_i, μ_i) = 0`` has no finite root when
    ``h_i < 0``: its multiplier is kept at 0 and it takes no part in the
    Newton system, the residuals or the duality gap. ``live[i]`` is set False
    for those rows and True for the others. (A zero row with ``h_i > 0`` is
    harmless: its multiplier goes to 0.)
    """
    for i in range(G.shape[0]):
        live[i] = True
        if -eps_p <= h[i] <= 0.0:
            zero = True
            for j in range(G.shape[1]):
                if G[i, j] != 0.0:
                    zero = False
                    break
            live[i] = not zero


@njit(cache=True)
def _axpy_rows(M: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out += Mᵀv``, skipping the zero entries of ``v`` (often most of them)."""
    for i in range(v.shape[0]):
        c = v[i]
        if c != 0.0:
            for j in range(out.shape[0]):
                out[j] += c * M[i, j]


@njit(cache=True)
def _mv(M: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out = M v`` into ``out`` (``M`` C-contiguous): BLAS, or loops for a small ``M``."""
    k, n = M.shape
    if k * n <= _SMALL_MV:
        for i in range(k):
            t = 0.0
            for j in range(n):
                t += M[i, j] * v[j]
            out[i] = t
    else:
        np.dot(M, v, out)


@njit(cache=True)
def _mtv(M: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out = Mᵀ v`` into ``out`` (``M`` C-contiguous): BLAS, or loops for a small ``M``."""
    k, n = M.shape
    if k * n <= _SMALL_MV:
        out[:] = 0.0
        for i in range(k):
            c = v[i]
            for j in range(n):
                out[j] += c * M[i, j]
    else:
        np.dot(M.T, v, out)


@njit(cache=True)
def _mtv_sub(M: np.ndarray, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """``out -= Mᵀ v`` (``tmp``: scratch of ``out``'s size, for the BLAS case)."""
    k, n = M.shape
    if k * n <= _SMALL_MV:
        for i in range(k):
            c = v[i]
            for j in range(n):
                out[j] -= c * M[i, j]
    else:
        np.dot(M.T, v, tmp)
        for j in range(n):
            out[j] -= tmp[j]


@njit(cache=True)
def _jac_diag(
    s: np.ndarray, mu: np.ndarray, eta: float, sigma: float, ds: np.ndarray, dm: np.ndarray
) -> None:
    """Diagonals ``D_s`` and ``D̃_μ = D_μ + σD_s`` of the Jacobian of ``e3``.

    At ``μ_i = +0`` and ``1e-150 < s_i < 1e150`` (a row with slack and no
    multiplier: most rows of an RHC QP) the formula gives ``D_s = +0`` and
    ``D̃_μ = η`` exactly (``1 - s/w = 0/(w(w + s))`` with a normal, finite
    denominator, ``1 - μ/w = 1``), so those are written without its square
    root and divisions (bitwise the same; ~3 of ~3.7 µs at 588 rows).
    """
    bits = mu.view(np.int64)
    for i in range(s.shape[0]):
        a = s[i]
        c = mu[i]
        if bits[i] == 0 and 1e-150 < a < 1e150:  # μ_i = +0
            ds[i] = 0.0
            dm[i] = eta + sigma * 0.0
            continue
        w = math.sqrt(a * a + c * c)
        if w == 0.0:
            oa = 1.0 - _INV_SQRT2
            oc = 1.0 - _INV_SQRT2
        else:
            # 1 - a/w and 1 - c/w without cancellation
            oa = c * c / (w * (w + a)) if a > 0.0 else 1.0 - a / w
            oc = a * a / (w * (w + c)) if c > 0.0 else 1.0 - c / w
        both = a > 0.0 and c > 0.0
        ds[i] = eta * oa + ((1.0 - eta) * c if both else 0.0)
        dm[i] = eta * oc + ((1.0 - eta) * a if both else 0.0) + sigma * ds[i]


@njit(cache=True)
def _chol(M: np.ndarray, reg0: float, skip_plain: bool = False) -> tuple[np.ndarray, float]:
    """Cholesky factor of ``M + reg·diag(M)`` as a new lower-triangular array.

    The schedule of :func:`_chol_shifted` (with no shift), and the
    relative regularization ``reg`` it returns.
    """
    k = M.shape[0]
    L = np.empty((k, k))
    reg = _chol_shifted(M, np.zeros(k), L, reg0, skip_plain)
    for i in range(k):
        for j in range(i + 1, k):
            L[i, j] = 0.0
    return L, reg


def _potrf(a: np.ndarray) -> int:
    """LAPACK ``potrf`` in place on the lower triangle of a C-contiguous matrix.

    Compiled code only (the implementation is the overload below). Returns
    LAPACK's ``info``: 0 on success, ``k > 0`` if the leading minor of order
    ``k`` is not positive definite. The strict upper triangle is not touched.
    """
    raise NotImplementedError


@overload(_potrf)
def _potrf_impl(a):
    ensure_lapack()
    xxpotrf = _LAPACK().numba_xxpotrf(a.dtype)
    kind = ord(get_blas_kind(a.dtype, "cholesky"))
    # 'U' of the Fortran-order view is the lower triangle of the C-order matrix
    # (as numba's own np.linalg.cholesky calls it)
    upper = ord("U")

    def impl(a):
        n = a.shape[0]
        if n == 0:
            return 0
        return xxpotrf(kind, upper, n, a.ctypes, n)

    return impl


@njit(cache=True)
def _chol_shifted(
    base: np.ndarray, shift: np.ndarray, work: np.ndarray, reg0: float, skip_plain: bool
) -> float:
    """Lower Cholesky factor of ``M + reg·diag(M)``, ``M = base + diag(shift)``, into ``work``.

    ``reg`` is 0 first, then ``reg0``, increased by 10 on each failure (14
    tries), and a diagonal factor is the last resort. With ``skip_plain`` the
    attempt with ``reg = 0`` is skipped: a caller whose previous, similar
    matrix needed ``reg0`` saves a failing factorization. The regularization
    is relative to each diagonal entry (a row with a huge diagonal, e.g. a
    nearly inactive constraint, does not inflate the others'), with
    ``max(|M_ii|, 1e-12·max_j |M_jj|)`` for tiny or negative entries.

    Nothing is allocated: ``base`` and ``work`` are ``k×k`` C-contiguous,
    the factorization is LAPACK ``potrf`` in place on ``work``, and only lower
    triangles are read and written (the strict upper triangle of ``work`` is
    left as garbage). Returns ``reg`` (0 if none, -1 for the diagonal).
    """
    k = base.shape[0]
    if not skip_plain:
        work[:, :] = base
        for i in range(k):
            work[i, i] = base[i, i] + shift[i]
        if _potrf(work) == 0:
            return 0.0
    top = 0.0
    for i in range(k):
        top = max(top, abs(base[i, i] + shift[i]))
    top = max(top, 1e-300)
    reg = reg0
    for _attempt in range(14):
        work[:, :] = base
        ok = True
        for i in range(k):
            mii = base[i, i] + shift[i]
            work[i, i] = mii + reg * max(abs(mii), 1e-12 * top)
            if not np.isfinite(work[i, i]):
                ok = False
        if ok and _potrf(work) == 0:
            return reg
        reg *= 10.0
    work[:, :] = 0.0
    for i in range(k):
        work[i, i] = math.sqrt(abs(base[i, i] + shift[i]) + top)
    return -1.0


@njit(cache=True)
def _same1(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality of two float64 vectors of the same length.

    The bits' differences are OR-ed over the whole vector and tested once (a
    loop without an exit vectorizes; the vectors compared, rows of ``[A; G]``
    and of ``P``, are short and almost always equal).
    """
    ia = a.view(np.int64)
    ib = b.view(np.int64)
    diff = np.int64(0)
    for i in range(ia.shape[0]):
        diff |= ia[i] ^ ib[i]
    return diff == 0


@njit(cache=True)
def _same2(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality of two C-contiguous float64 matrices of the same shape."""
    for i in range(a.shape[0]):  # noqa: SIM110 (explicit loop for numba)
        if not _same1(a[i], b[i]):
            return False
    return True


# indices into the factor cache tuple of new_cache
C_STATE, C_P, C_L, C_LT, C_ROWS, C_V, C_HAVE_V, C_GRAM, C_IN_GRAM, C_MEMBERS = range(10)
# the workspace of _newton_direction (see new_cache)
C_WS_ROWS, C_WS_STATE, C_WS_GRAM, C_WS_V, C_WS_FACTOR, C_WS_SHIFT = range(10, 16)
# the chord reuse across calls (see new_cache)
C_CHORD = 16
# slots of cache[C_CHORD]
CH_ACTIVE = 0  # 1.0 while L is the factor of an earlier P (P_ref, the copy C_P), not this call's
CH_LAMBDA = 1  # estimate of λ_min(P_ref + σI) (-1 until estimated)
CH_STALE = 2  # 1.0: the last refinement contracted slowly, refactor at the next call
CH_RATIO = 3  # contraction factor of the last refinement
CH_LINV = 4  # 1.0 if the chord's L⁻ᵀ (see _chord_parts) is that of the current L
_CH_HEAD = 8  # slots before ΔP and L⁻ᵀ in cache[C_CHORD]


def new_cache(n: int, me: int, mi: int) -> tuple[np.ndarray, ...]:
    """Empty factor cache for the kernels (problem sizes n, me, mi).

    Order (see the ``C_*`` indices): state ``[valid, reg_p, σ, n_members]``,
    copy of ``P``, ``L``, ``Lᵀ`` (``LLᵀ = P + σI``), copy of the rows
    ``[A; G]``, their rows ``L⁻¹[aᵢ; gᵢ]``, valid flags of those, the Gram
    matrix of those rows, the flags of the rows whose Gram entries are
    computed in the current solve and the list of those rows.

    Then (``C_WS_*``) the workspace of the Newton direction: the row
    indices ``S`` of the last Schur complement and ``[|S|, valid]``, its Gram
    block ``[VVᵀ]_SS`` and rows ``V_S`` (reused while ``S`` is unchanged,
    which is most steps; invalid at the start of every Newton loop), the
    buffer of its Cholesky factor and its diagonal shift ``diag(σ, C_S)``.
    Flat arrays of the largest sizes; only the part in use is ever written.

    Then (``C_CHORD``, one flat array: every array of the cache costs the
    call's dispatch about a microsecond) the state of the chord reuse of an
    earlier factor across calls (slots ``CH_*``), then ``ΔP = P - P_ref``
    of the current call and the explicit inverse, transposed, ``L⁻ᵀ`` (a
    chord's triangular solves are matrix-vector products with it), see
    :func:`_chord_parts`.
    """
    m = me + mi
    return (
        np.zeros(4),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros((m, n)),
        np.zeros((m, n)),
        np.zeros(m, dtype=np.bool_),
        np.zeros((m, m)),
        np.zeros(m, dtype=np.bool_),
        np.zeros(m, dtype=np.int64),
        np.zeros(m, dtype=np.int64),
        np.zeros(2, dtype=np.int64),
        np.empty(m * m),
        np.empty(m * n),
        np.empty(m * m),
        np.empty(m),
        np.concatenate((np.array([0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(2 * n * n))),
    )


def invalidate_cache(cache: tuple[np.ndarray, ...]) -> None:
    """Mark every factor of a cache stale (the next call recomputes them)."""
    cache[C_STATE][0] = 0.0
    cache[C_HAVE_V][:] = False
    cache[C_CHORD][CH_ACTIVE] = 0.0


@njit(cache=True, fastmath={"reassoc", "contract"})
def _dot_range(a: np.ndarray, b: np.ndarray, lo: int, hi: int) -> float:
    """``Σ_{lo ≤ j < hi} a_j b_j``, its sum reassociated (a vectorized loop).

    A plain loop's sum is serial (one term every ~4 cycles, the latency of an
    addition); BLAS' dot costs a call. The order of the terms depends only on
    ``lo`` and ``hi``, so equal inputs give bitwise equal sums.
    """
    t = 0.0
    for j in range(lo, hi):
        t += a[j] * b[j]
    return t


@njit(cache=True)
def _fwd(L: np.ndarray, r: np.ndarray, out: np.ndarray) -> None:
    """Solve ``L out = r`` (L lower triangular; ``out`` may be ``r``)."""
    k = L.shape[0]
    for i in range(k):
        out[i] = (r[i] - _dot_range(L[i], out, 0, i)) / L[i, i]


@njit(cache=True)
def _bwd(LT: np.ndarray, r: np.ndarray, out: np.ndarray) -> None:
    """Solve ``LT out = r`` (LT upper triangular, LT = Lᵀ)."""
    k = LT.shape[0]
    for i in range(k - 1, -1, -1):
        out[i] = (r[i] - _dot_range(LT[i], out, i + 1, k)) / LT[i, i]


@njit(cache=True)
def _bwd_lower(L: np.ndarray, r: np.ndarray) -> None:
    """Solve ``Lᵀ out = r`` in place (``r`` becomes ``out``), reading rows of ``L``.

    Column-oriented back substitution: no transposed copy of ``L`` is needed.
    """
    k = L.shape[0]
    for i in range(k - 1, -1, -1):
        t = r[i] / L[i, i]
        r[i] = t
        if t != 0.0:
            Li = L[i]
            for j in range(i):
                r[j] -= Li[j] * t


@njit(cache=True)
def _fwd_columns(L: np.ndarray, R: np.ndarray) -> None:
    """Solve ``L Y = R`` in place (``R`` becomes ``Y``), column by column.

    Each column gets the same operations in the same order, so its result
    does not depend on how many columns are solved together; the loop over
    the columns is the inner one (contiguous, vectorized).
    """
    n = L.shape[0]
    k = R.shape[1]
    for i in range(n):
        Ri = R[i]
        for j in range(i):
            c = L[i, j]
            Rj = R[j]
            for t in range(k):
                Ri[t] -= c * Rj[t]
        d = L[i, i]
        for t in range(k):
            Ri[t] = Ri[t] / d


@njit(cache=True)
def _fwd_many(L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve ``L Y = R`` for a block of right-hand sides (columns of R).

    Blocked forward substitution: the update of each block of rows by the
    rows already solved is one matrix product.
    """
    n = L.shape[0]
    k = R.shape[1]
    Y = np.empty_like(R)
    bs = 48
    for b0 in range(0, n, bs):
        b1 = min(n, b0 + bs)
        T = R[b0:b1].copy()
        if b0 > 0:
            T -= np.ascontiguousarray(L[b0:b1, :b0]) @ Y[:b0]
        for i in range(b0, b1):
            for j in range(b0, i):
                c = L[i, j]
                for t in range(k):
                    T[i - b0, t] -= c * Y[j, t]
            inv = 1.0 / L[i, i]
            for t in range(k):
                Y[i, t] = T[i - b0, t] * inv
    return Y


@njit(cache=True)
def _lower_times_row(LiT: np.ndarray, g: np.ndarray, out: np.ndarray) -> None:
    """``out = LiTᵀ g`` for an upper triangular ``LiT``, from ``g``'s nonzeros only.

    ``out = Σ_{g_j ≠ 0} g_j LiT[j, j:]``: a row with a few nonzeros (the rows
    of an RHC QP's G have 1-12) costs a few contiguous updates instead of
    ``n²/2`` terms.
    """
    n = g.shape[0]
    for k in range(n):
        out[k] = 0.0
    for j in range(n):
        c = g[j]
        if c != 0.0:
            for k in range(j, n):
                out[k] += c * LiT[j, k]


@njit(cache=True)
def _row(A: np.ndarray, G: np.ndarray, i: int) -> np.ndarray:
    """Row ``i`` of the stacked matrix ``[A; G]``."""
    me = A.shape[0]
    return A[i] if i < me else G[i - me]


@njit(cache=True)
def _factor_exact(P: np.ndarray, sigma: float, cache: tuple) -> float:
    """Cholesky factor of ``P + σI`` into the cache (every ``L⁻¹`` row dropped).

    Returns the regularization that was added (0 if none).
    """
    state = cache[C_STATE]
    if sigma == 0.0:
        L, reg = _chol(P, 1e-12)
    else:
        K = P.copy()
        for j in range(P.shape[0]):
            K[j, j] += sigma
        L, reg = _chol(K, 1e-12)
    cache[C_P][:, :] = P
    cache[C_L][:, :] = L
    cache[C_LT][:, :] = L.T
    cache[C_HAVE_V][:] = False
    chord = cache[C_CHORD]
    chord[CH_ACTIVE] = 0.0
    chord[CH_LAMBDA] = -1.0
    chord[CH_STALE] = 0.0
    chord[CH_LINV] = 0.0
    state[0] = 1.0
    state[1] = reg
    state[2] = sigma
    return reg


@njit(cache=True)
def _chord_parts(cache: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Views ``(ΔP, L⁻ᵀ)`` (``n×n`` each) into the flat array ``cache[C_CHORD]``.

    The inverse is kept transposed (upper triangular, row-major): ``L⁻¹ r``
    for a row ``r`` with a few nonzeros is then a few contiguous row updates
    (:func:`_lower_times_row`).
    """
    n = cache[C_P].shape[0]
    flat = cache[C_CHORD]
    dP = flat[_CH_HEAD : _CH_HEAD + n * n].reshape((n, n))
    LiT = flat[_CH_HEAD + n * n : _CH_HEAD + 2 * n * n].reshape((n, n))
    return dP, LiT


@njit(cache=True)
def _lambda_min(L: np.ndarray) -> float:
    """Estimate of the smallest eigenvalue of ``LLᵀ`` (inverse iteration, 6 steps).

    An upper estimate (the Rayleigh quotient of the last iterate, ``1/‖z‖``
    for ``z = (LLᵀ)⁻¹v``, ``‖v‖ = 1``); 4n² flops a step.
    """
    n = L.shape[0]
    v = np.empty(n)
    for j in range(n):
        v[j] = 1.0 + 0.5 * math.sin(1.0 + 7.0 * j)  # any vector with all components
    nrm = math.sqrt(np.dot(v, v))
    v /= nrm
    z = np.empty(n)
    lam = math.inf
    for _ in range(6):
        _fwd(L, v, z)
        _bwd_lower(L, z)
        nrm = math.sqrt(np.dot(z, z))
        if not nrm > 0.0 or not np.isfinite(nrm):
            return 0.0
        lam = 1.0 / nrm
        for j in range(n):
            v[j] = z[j] / nrm
    return lam


@njit(cache=True)
def _factor_p(P: np.ndarray, sigma: float, cache: tuple) -> float:
    """Cholesky factor of ``P + σI`` into the cache, reused if ``P, σ`` are unchanged.

    A factor kept from an earlier call (a cache kept with ``reuse_factors``)
    of a nearby unregularized ``P_ref`` (same σ, ``‖P - P_ref‖_F ≤
    _CHORD_ADMIT·λ_min(P_ref + σI)``, not marked stale) is kept as well, as a
    chord: ``ΔP = P - P_ref`` goes to the chord part of the cache
    (:func:`_chord_parts`, with ``L⁻¹``, made once per factor) and the Newton
    directions are refined against ``P`` (:func:`_chord_refine`). A ``P``
    bitwise equal to ``P_ref`` or numerically equal to it (``ΔP = 0``, e.g. a
    sign-of-zero change) is not a chord: the former reuses the exact factor,
    the latter is refactored, as without a cache. Within one call without a
    kept cache the first factorization is always exact (the cache is
    invalidated), so such a call never takes the chord.

    Returns the regularization that was added (0 if none).
    """
    state = cache[C_STATE]
    chord = cache[C_CHORD]
    if state[0] == 1.0 and state[2] == sigma:
        if _same2(P, cache[C_P]):
            chord[CH_ACTIVE] = 0.0
            return state[1]
        if state[1] == 0.0 and chord[CH_STALE] == 0.0:
            dP, LiT = _chord_parts(cache)
            n = P.shape[0]
            np.subtract(P, cache[C_P], dP)
            flat = cache[C_CHORD][_CH_HEAD : _CH_HEAD + n * n]
            d2 = np.dot(flat, flat)  # BLAS: a plain loop's sum is serial (~4 cycles a term)
            if chord[CH_LAMBDA] < 0.0:
                chord[CH_LAMBDA] = _lambda_min(cache[C_L])
            if d2 > 0.0 and math.sqrt(d2) <= _CHORD_ADMIT * chord[CH_LAMBDA]:
                if chord[CH_LINV] != 1.0:
                    Li = np.eye(n)
                    _fwd_columns(cache[C_L], Li)
                    LiT[:, :] = Li.T
                    chord[CH_LINV] = 1.0
                chord[CH_ACTIVE] = 1.0
                return 0.0
    return _factor_exact(P, sigma, cache)


@njit(cache=True)
def _start_call(A: np.ndarray, G: np.ndarray, cache: tuple, resumed: bool) -> None:
    """Per-call part of the cache: drop stale ``L⁻¹`` rows and Gram entries.

    A row's ``L⁻¹`` row is stale if the row differs from the copy it was
    computed from, or if the factor ``L`` changed (:func:`_factor_p` then
    drops them all). A new solve (``resumed`` False) empties the Gram set, so
    that its entries are computed as in a solve without a cache. A resumed
    solve keeps the entries between rows whose ``L⁻¹`` rows are still valid:
    with the same ``L`` and rows it uses the entries one uninterrupted call
    would. So does a call that keeps an earlier factor as a chord
    (:func:`_factor_p`): its Gram entries are those of that factor, whichever
    call computed them.
    """
    keep = resumed or cache[C_CHORD][CH_ACTIVE] == 1.0
    rows = cache[C_ROWS]
    have = cache[C_HAVE_V]
    in_gram = cache[C_IN_GRAM]
    members = cache[C_MEMBERS]
    for i in range(A.shape[0] + G.shape[0]):
        if have[i] and not _same1(_row(A, G, i), rows[i]):
            have[i] = False
        if not (keep and have[i]):
            in_gram[i] = False
    kept = 0
    for t in range(int(cache[C_STATE][3])):
        i = members[t]
        if in_gram[i]:
            members[kept] = i
            kept += 1
    cache[C_STATE][3] = kept


@njit(cache=True)
def _add_rows(A: np.ndarray, G: np.ndarray, rows: np.ndarray, k: int, cache: tuple) -> None:
    """Make the Gram entries of the rows ``rows[:k]`` (of ``[A; G]``) available.

    Computes ``L⁻¹`` of the rows that have none (from the explicit inverse
    when it is at hand, else one block triangular solve) and the Gram entries
    between each new row and every row already in the set or new before it
    (reassociated dot products), then adds the new rows to the set.
    """
    L = cache[C_L]
    V = cache[C_V]
    have = cache[C_HAVE_V]
    saved = cache[C_ROWS]
    gram = cache[C_GRAM]
    in_gram = cache[C_IN_GRAM]
    members = cache[C_MEMBERS]
    n = L.shape[0]
    nn = 0
    for t in range(k):
        if not in_gram[rows[t]]:
            nn += 1
    if nn == 0:
        return  # (most steps: no allocation)
    new = np.empty(nn, dtype=np.int64)
    need = np.empty(nn, dtype=np.int64)
    nn = 0
    nv = 0
    for t in range(k):
        i = rows[t]
        if in_gram[i]:
            continue
        new[nn] = i
        nn += 1
        if not have[i]:
            need[nv] = i
            nv += 1
    if nv > 0:
        if cache[C_CHORD][CH_LINV] == 1.0:
            # the explicit inverse of L is at hand (made for a chord on this
            # L, whether or not this call's P is a chord): L⁻¹ r from the
            # rows of L⁻ᵀ at r's nonzeros (rows of an RHC QP's G have a few);
            # never in a call without a kept cache, which factors afresh
            # (rows with many nonzeros, such as an RHC QP's equality rows, by
            # a matrix-vector product each: a matrix product of a few rows
            # costs BLAS a packed copy of L⁻ᵀ, several times the product)
            LiT = _chord_parts(cache)[1]
            for t in range(nv):
                i = need[t]
                g = _row(A, G, i)
                nz = 0
                for j in range(n):
                    if g[j] != 0.0:
                        nz += 1
                if nz * _SPARSE_ROW <= n:
                    _lower_times_row(LiT, g, V[i])
                else:
                    _mtv(LiT, g, V[i])
        elif n < _BLOCK_N:
            R = np.empty((n, nv))
            for t in range(nv):
                R[:, t] = _row(A, G, need[t])
            _fwd_columns(L, R)
            for t in range(nv):
                V[need[t]] = R[:, t]
        elif nv < 4:
            for t in range(nv):
                i = need[t]
                _fwd(L, _row(A, G, i), V[i])
        else:
            R = np.empty((n, nv))
            for t in range(nv):
                R[:, t] = _row(A, G, need[t])
            Y = _fwd_many(L, R)
            for t in range(nv):
                V[need[t]] = Y[:, t]
        for t in range(nv):
            i = need[t]
            saved[i] = _row(A, G, i)
            have[i] = True
    nm = int(cache[C_STATE][3])
    # the Gram entries of each new row with the members and the new rows
    # before it (and itself): one pass over each row of V for all new rows
    for c in range(nm + nn):
        ic = members[c] if c < nm else new[c - nm]
        vc = V[ic]
        for a in range(nn):
            if c >= nm and c - nm > a:
                continue
            ia = new[a]
            g = _dot_range(V[ia], vc, 0, n)
            gram[ia, ic] = g
            gram[ic, ia] = g
    for t in range(nn):
        in_gram[new[t]] = True
        members[nm + t] = new[t]
    cache[C_STATE][3] = nm + nn


@njit(cache=True)
def _residuals(
    qp: tuple,
    y: tuple,
    ybar: tuple,
    sigma: float,
    sigma_x: float,
    target: tuple,
    live: np.ndarray,
    eta: float,
    res: tuple,
    unscale: tuple,
    s_known: bool = False,
) -> tuple[float, float, float, float, float, float, float]:
    """Residual ``r = e_σ(y; ȳ) - t`` into ``res = (r1, r2, r3, ŝ, Px)``.

    ``s_known`` (only with ``σ = 0``): ``res[3]`` already holds the slack
    ``s = h - G x`` of this ``x`` (updated along the last step by the Newton
    loop), so the product ``G x`` is skipped.

    Returns ``(merit, e_inf, prim, dual, gap, outer, gap_margin)``: ``½‖r‖²``,
    ``‖r‖∞``, the primal residual, the dual residual and duality gap with
    ``μ₊`` (rows not ``live`` left out), ``‖e(y)‖₂``, the unregularized
    error, and the round-off of the gap evaluated as the plain sum of its
    terms ``xᵀPx + qᵀx + bᵀλ + hᵀμ₊`` (a few ulps of the sum of their
    magnitudes; the convergence test keeps that margin, up to half the
    tolerance, so that such an evaluation also passes).
    The three residuals are those of the unscaled problem when the data are
    an equilibrated copy: ``unscale = (d, e_a, e_g, c)`` multiplies the
    entries of the dual residual by ``d·c``, of the primal residual by
    ``e_a`` and ``e_g`` and the gap by ``c`` (all ones without scaling).
    """
    P, q, A, b, G, h = qp
    x, lam, mu = y
    xb, lb, mb = ybar
    t1, t2, t3 = target
    r1, r2, r3, s, Px = res
    u_d, u_a, u_g, u_c = unscale
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    _mv(P, x, Px)  # into the buffer: no temporary
    prim = 0.0
    # the gap xᵀPx + qᵀx + bᵀλ + hᵀμ₊ is evaluated as the equal sum of small
    # terms xᵀr_d - λᵀ(Ax - b) + μ₊ᵀ(h - Gx) (r_d the dual residual with μ₊),
    # whose round-off is far below that of the sum of its (possibly huge)
    # terms; ``size`` is the sum of the magnitudes of those terms
    gap = 0.0
    size = 0.0
    for j in range(n):
        r1[j] = Px[j] + q[j]
        size += abs(x[j] * Px[j]) + abs(x[j] * q[j])
    if me > 0:
        _axpy_rows(A, lam, r1)
        _mv(A, x, r2)  # into the buffer (no temporaries), then r2 - b in place
        for i in range(me):
            r2[i] -= b[i]
            prim = max(prim, abs(r2[i]) * u_a[i])
            gap -= lam[i] * r2[i]
            size += abs(b[i] * lam[i])
    negative = False
    if mi > 0:
        if not s_known:
            _mv(G, x, s)  # G x into the buffer, then h - G x in place
            for i in range(mi):
                s[i] = h[i] - s[i]
        for i in range(mi):
            if live[i]:
                prim = max(prim, -s[i] * u_g[i])
                if mu[i] > 0.0:
                    gap += mu[i] * s[i]
                    size += abs(h[i] * mu[i])
                elif mu[i] < 0.0:
                    negative = True
        _axpy_rows(G, mu, r1)
    dual = 0.0
    if negative:
        # dual residual with μ₊: add back the negative part
        mneg = np.zeros(mi)
        for i in range(mi):
            if live[i] and mu[i] < 0.0:
                mneg[i] = mu[i]
        dvec = r1.copy()
        _axpy_rows(G, -mneg, dvec)
        for j in range(n):
            dual = max(dual, abs(dvec[j]) * u_d[j])
            gap += x[j] * dvec[j]
    else:
        for j in range(n):
            dual = max(dual, abs(r1[j]) * u_d[j])
            gap += x[j] * r1[j]
    dual *= u_c
    # margin for the round-off of an evaluation of the gap as the plain sum of
    # its terms (as qpsolvers does), at most half the value itself
    gap = abs(gap) * u_c
    gap_margin = _GAP_ROUNDOFF * size * u_c
    outer = 0.0
    e_inf = 0.0
    merit = 0.0
    if sigma > 0.0:
        for j in range(n):
            outer += r1[j] * r1[j]
            r1[j] += sigma_x * (x[j] - xb[j])
        for i in range(me):
            outer += r2[i] * r2[i]
            r2[i] -= sigma * (lam[i] - lb[i])
        _phi_eta_rows(s, mu, eta, r3)
        for i in range(mi):
            if live[i]:
                outer += r3[i] * r3[i]
                s[i] += sigma * (mu[i] - mb[i])
    _phi_eta_rows(s, mu, eta, r3)
    for j in range(n):
        r1[j] -= t1[j]
        e_inf = max(e_inf, abs(r1[j]))
        merit += r1[j] * r1[j]
    for i in range(me):
        r2[i] -= t2[i]
        e_inf = max(e_inf, abs(r2[i]))
        merit += r2[i] * r2[i]
    for i in range(mi):
        if live[i]:
            r3[i] -= t3[i]
        else:
            r3[i] = 0.0
        e_inf = max(e_inf, abs(r3[i]))
        merit += r3[i] * r3[i]
    if sigma == 0.0:
        outer = merit
    return 0.5 * merit, e_inf, prim, dual, gap, math.sqrt(outer), gap_margin


@njit(cache=True)
def _chord_refine(
    dP: np.ndarray,
    LiT: np.ndarray,
    v_s: np.ndarray,
    Ls: np.ndarray,
    dx: np.ndarray,
    nu: np.ndarray,
) -> float:
    """Refine ``(dx, ν)`` from the chord system's solution to the one with ``P_ref + ΔP``.

    ``(dx, ν)`` solves ``M [dx; ν] = [f1; -g]`` with ``M`` the reduced system
    of :func:`_newton_direction` built on ``L`` (``LLᵀ = P_ref + σI``, ``LiT
    = L⁻ᵀ``), the rows ``v_s`` and the Schur factor ``Ls`` of this step; the system of the
    current ``P`` differs by ``ΔP`` in the leading block only, so its
    residual is ``[-ΔP dx; 0]``, and iterative refinement with ``M`` (Newton's
    chord) updates ``d ← d + M⁻¹[-ΔP δx; 0]`` with the last correction ``δx``
    (``6n² + 4n|S| + 2|S|²`` flops a step, in matrix-vector products but
    for the Schur factor's triangular solves). It stops when the estimated error
    of ``dx`` (the last correction times the contraction factor) is below
    ``_CHORD_TOL·‖dx‖∞``. Returns the contraction factor ``‖δx_k‖/‖δx_{k-1}‖``
    (the largest seen), or ``math.inf`` if it exceeded ``_CHORD_MAX_RATIO`` or
    ``_CHORD_ITERS`` steps did not reach the tolerance (``dx, ν`` are then
    garbage).
    """
    n = dx.shape[0]
    nb = nu.shape[0]
    delta = dx.copy()
    prev = 0.0
    for j in range(n):
        prev = max(prev, abs(dx[j]))
    if prev == 0.0:
        return 0.0
    r = np.empty(n)
    u1 = np.empty(n)
    rhs = np.empty(nb)
    worst = 0.0
    for _ in range(_CHORD_ITERS):
        _mv(dP, delta, r)
        for j in range(n):
            r[j] = -r[j]
        _mtv(LiT, r, u1)
        if nb > 0:
            _mv(v_s, u1, rhs)
            _fwd(Ls, rhs, rhs)
            _bwd_lower(Ls, rhs)
            _mtv_sub(v_s, rhs, u1, delta)  # (delta as scratch: rewritten below)
            for i in range(nb):
                nu[i] += rhs[i]
        _mv(LiT, u1, delta)
        size = 0.0
        dxn = 0.0
        for j in range(n):
            dx[j] += delta[j]
            size = max(size, abs(delta[j]))
            dxn = max(dxn, abs(dx[j]))
        ratio = size / prev
        worst = max(worst, ratio)
        if not ratio <= _CHORD_MAX_RATIO:
            return math.inf
        if size * ratio <= _CHORD_TOL * dxn:
            return worst
        prev = size
    return math.inf


@njit(cache=True)
def _newton_direction(
    qp: tuple,
    sigma: float,
    res: tuple,
    ds: np.ndarray,
    dm: np.ndarray,
    live: np.ndarray,
    cache: tuple,
    step: tuple,
    reg_hint: float,
    ws: tuple,
    scratch: tuple,
) -> float:
    """Newton direction ``S_σ d = -r`` into ``step = (dx, dλ, dμ, Gdx)``.

    Returns the regularization added to the Schur complement (0 if none).
    ``reg_hint > 0`` (the regularization the previous step needed) starts the
    factorization at that regularization instead of trying none first.
    ``ws`` is the workspace part of the cache (:func:`new_cache`), made
    invalid by the Newton loop when it starts. ``scratch = (idx, f1, u1, tmp,
    rhs, nu)``: int64 ``me + mi``, float ``n, n, n, me + mi, me + mi``.

    While the factor of ``P`` is a chord (``cache[C_CHORD][CH_ACTIVE]``, see
    :func:`_factor_p`), the direction is refined to the current ``P`` by
    :func:`_chord_refine`; if that does not contract fast, ``P`` is factored
    exactly (the Gram set emptied) and the direction computed again. A
    contraction slower than ``_CHORD_REFRESH`` marks the chord stale: the
    next call refactors.
    """
    P, _q, A, _b, G, _h = qp
    r1, r2, r3, _s, _Px = res
    dx, dlam, dmu, Gdx = step
    n = dx.shape[0]
    me = dlam.shape[0]
    mi = dmu.shape[0]
    chord = cache[C_CHORD]
    idx, f1, u1, tmp, rhs_buf, nu_buf = scratch
    for i in range(me):
        idx[i] = i
    for j in range(n):
        f1[j] = -r1[j]
    ns = 0
    for i in range(mi):
        if not live[i]:
            continue
        if ds[i] > _DROP * dm[i]:
            idx[me + ns] = me + i
            ns += 1
        elif r3[i] != 0.0:
            c = r3[i] / dm[i]
            for j in range(n):
                f1[j] += c * G[i, j]
    nb = me + ns
    rows, state, gram_buf, v_buf, factor_buf, shift = ws
    gram_s = gram_buf[: nb * nb].reshape((nb, nb))
    v_s = v_buf[: nb * n].reshape((nb, n))
    Ls = factor_buf[: nb * nb].reshape((nb, nb))
    while True:
        _add_rows(A, G, idx, nb, cache)
        L = cache[C_L]
        LT = cache[C_LT]
        V = cache[C_V]
        gram = cache[C_GRAM]
        same = state[1] == 1 and state[0] == nb
        if same:
            for a in range(nb):
                if rows[a] != idx[a]:
                    same = False
                    break
        if not same:
            # Σ = [VVᵀ]_SS + diag(σ, C_S): gather the Gram block and the rows V_S
            for a in range(nb):
                ia = idx[a]
                g = gram[ia]
                Sa = gram_s[a]
                for c in range(nb):
                    Sa[c] = g[idx[c]]
                v_s[a] = V[ia]
                rows[a] = ia
            state[0] = nb
            state[1] = 1
        is_chord = chord[CH_ACTIVE] == 1.0
        dP, LiT = _chord_parts(cache)
        if is_chord:
            _mtv(LiT, f1, u1)
        else:
            _fwd(L, f1, u1)
        rhs = rhs_buf[:nb]
        _mv(v_s, u1, rhs)
        for i in range(me):
            shift[i] = sigma
            rhs[i] += r2[i]
        for k in range(ns):
            i = idx[me + k] - me
            shift[me + k] = dm[i] / ds[i]
            rhs[me + k] -= r3[i] / ds[i]
        if reg_hint > 0.0:
            reg_s = _chol_shifted(gram_s, shift, Ls, reg_hint, True)
        else:
            reg_s = _chol_shifted(gram_s, shift, Ls, 1e-13, False)
        nu = nu_buf[:nb]
        _fwd(Ls, rhs, nu)
        _bwd_lower(Ls, nu)
        _mtv_sub(v_s, nu, u1, tmp)
        if not is_chord:
            _bwd(LT, u1, dx)
            break
        _mv(LiT, u1, dx)
        ratio = _chord_refine(dP, LiT, v_s, Ls, dx, nu)
        chord[CH_RATIO] = ratio
        if ratio <= _CHORD_MAX_RATIO:
            if ratio > _CHORD_REFRESH:
                chord[CH_STALE] = 1.0
            break
        # the chord does not contract: factor P exactly and start again (an
        # empty Gram set and workspace, as a call without a kept factor)
        _factor_exact(P, cache[C_STATE][2], cache)
        cache[C_IN_GRAM][:] = False
        cache[C_STATE][3] = 0
        state[1] = 0
    for i in range(me):
        dlam[i] = nu[i]
    _mv(G, dx, Gdx)
    k = 0
    for i in range(mi):
        if k < ns and idx[me + k] == me + i:
            dmu[i] = nu[me + k]
            k += 1
        elif live[i]:
            dmu[i] = (ds[i] * Gdx[i] - r3[i]) / dm[i]
        else:
            dmu[i] = 0.0
    return reg_s


@njit(cache=True)
def _gradient_direction(
    qp: tuple,
    sigma: float,
    sigma_x: float,
    res: tuple,
    ds: np.ndarray,
    dm: np.ndarray,
    live: np.ndarray,
    step: tuple,
) -> float:
    """Steepest descent ``d = -S_σᵀ r`` of ``½‖r‖²`` into ``step``; returns ``‖d‖²``."""
    P, _q, A, _b, G, _h = qp
    r1, r2, r3, _s, _Px = res
    dx, dlam, dmu, Gdx = step
    me = dlam.shape[0]
    mi = dmu.shape[0]
    gx = P @ r1 + sigma_x * r1
    if me > 0:
        gx += A.T @ r2
        dlam[:] = -(A @ r1 - sigma * r2)
    if mi > 0:
        gx -= G.T @ (ds * r3)
        dmu[:] = -(G @ r1 + dm * r3)
        for i in range(mi):
            if not live[i]:
                dmu[i] = 0.0
    dx[:] = -gx
    gn2 = 0.0
    for v in (dx, dlam, dmu):
        for i in range(v.shape[0]):
            gn2 += v[i] * v[i]
    if mi > 0:
        Gdx[:] = G @ dx
    return gn2


@njit(cache=True)
def _direction_effect(
    qp: tuple, sigma: float, sigma_x: float, step: tuple, dr1: np.ndarray, dr2: np.ndarray
) -> None:
    """Change of the (affine) blocks ``e1, e2`` of ``e_σ`` along ``step``."""
    P, _q, A, _b, G, _h = qp
    dx, dlam, dmu, _Gdx = step
    _mv(P, dx, dr1)
    if sigma_x != 0.0:
        for j in range(dx.shape[0]):
            dr1[j] += sigma_x * dx[j]
    if A.shape[0] > 0:
        _axpy_rows(A, dlam, dr1)
        _mv(A, dx, dr2)
        for i in range(dr2.shape[0]):
            dr2[i] -= sigma * dlam[i]
    _axpy_rows(G, dmu, dr1)


@njit(cache=True)
def _merit_at(
    alpha: float,
    res: tuple,
    step: tuple,
    dr1: np.ndarray,
    dr2: np.ndarray,
    mu: np.ndarray,
    sigma: float,
    t3: np.ndarray,
    live: np.ndarray,
    eta: float,
    trial: tuple,
) -> float:
    """``½‖e_σ(y + α d) - t‖²`` (``e1, e2`` exactly from their change)."""
    r1, r2, _r3, s, _Px = res
    _dx, _dlam, dmu, Gdx = step
    s_tr, mu_tr, r3_tr = trial
    m = 0.0
    for i in range(r1.shape[0]):
        v = r1[i] + alpha * dr1[i]
        m += v * v
    for i in range(r2.shape[0]):
        v = r2[i] + alpha * dr2[i]
        m += v * v
    for i in range(s.shape[0]):
        s_tr[i] = s[i] - alpha * Gdx[i] + sigma * alpha * dmu[i]
        mu_tr[i] = mu[i] + alpha * dmu[i]
    phi_eta(s_tr, mu_tr, eta, r3_tr)
    for i in range(s.shape[0]):
        if live[i]:
            v = r3_tr[i] - t3[i]
            m += v * v
    return 0.5 * m


@njit(cache=True)
def _line_search(
    alpha: float,
    slope: float,
    merit: float,
    tries: int,
    res: tuple,
    step: tuple,
    dr: tuple,
    mu: np.ndarray,
    sigma: float,
    t3: np.ndarray,
    live: np.ndarray,
    eta: float,
    trial: tuple,
) -> float:
    """Backtracking (halving) from ``alpha`` until ``m(α) ≤ merit - α·slope``.

    Returns the accepted step length, or 0 if none of ``tries`` is accepted.
    """
    dr1, dr2 = dr
    for _ in range(tries):
        m_new = _merit_at(alpha, res, step, dr1, dr2, mu, sigma, t3, live, eta, trial)
        if m_new <= merit - alpha * slope:
            return alpha
        alpha *= 0.5
    return 0.0


@njit(cache=True)
def _finish(
    qp: tuple, y: tuple, Px: np.ndarray, info: np.ndarray, status: int, it_res: tuple
) -> None:
    """Write the final status, residuals, objective and finiteness into ``info``."""
    _P, q, _A, _b, _G, _h = qp
    x, lam, mu = y
    e_inf, prim, dual, gap = it_res
    info[INFO_STATUS] = status
    info[INFO_E_INF] = e_inf
    info[INFO_PRIM] = prim
    info[INFO_DUAL] = dual
    info[INFO_GAP] = gap
    obj = 0.0
    for j in range(x.shape[0]):
        obj += x[j] * (0.5 * Px[j] + q[j])
    info[INFO_OBJ] = obj
    total = 0.0
    for v in (x, lam, mu):
        for i in range(v.shape[0]):
            total += v[i]
    info[INFO_FINITE] = 1.0 if np.isfinite(total) else 0.0


@njit(cache=True)
def _take(buf: np.ndarray, start: int, size: int) -> tuple[np.ndarray, int]:
    """The view ``buf[start : start + size]`` and the offset after it."""
    return buf[start : start + size], start + size


@njit(cache=True)
def _keep_alive(owners: tuple) -> None:
    """Nothing: a use of the ``owners`` of borrowed views that keeps them alive up to here."""


@njit(cache=True)
def _newton_loop(
    qp: tuple,
    y: tuple,
    ybar: tuple,
    sigma: float,
    sigma_x: float,
    target: tuple,
    live: np.ndarray,
    eta: float,
    tols: tuple,
    max_iter: int,
    info: np.ndarray,
    dir_out: np.ndarray,
    cache: tuple,
    unscale: tuple,
    lazy: int = 0,
) -> int:
    """Damped semismooth Newton on ``e_σ(y; ȳ) = t`` from ``y`` (updated in place).

    With ``lazy`` > 0 the Cholesky factor of ``P`` (σ = 0) is made only when
    the first step is needed (a state that already meets the tolerance costs
    one residual evaluation), with :func:`_start_call` (``resumed`` iff
    ``lazy == 2``) after it; a singular ``P`` then ends the loop as
    ``ST_STALLED``, with the regularization in ``info[INFO_REG_P]``.

    ``tols = (tol_e, eps_p, eps_d, eps_g, use_spec, inner_tol, strict)``.
    Returns ``ST_CONVERGED`` when ``‖e_σ - t‖∞ ≤ tol_e`` (``use_spec``
    False) or the primal, dual and gap residuals are below ``eps_p, eps_d,
    eps_g`` (``use_spec`` True); ``ST_SUBPROBLEM_DONE`` (only with ``σ > 0``)
    when ``‖e_σ‖₂ ≤ inner_tol`` and ``‖e(y)‖₂`` is below its value at the
    start, or ``‖e_σ‖₂ ≤ 1e-12``, or ``‖e_σ‖₂`` has stagnated (not halved
    in ``_STALL_STEPS`` steps) below ``_STALL_RATIO`` times ``‖e(ȳ)‖₂``
    (its round-off floor), or after ``_MAX_INNER_ITERS`` steps;
    ``ST_MAX_ITER`` when ``info[INFO_ITERS]`` reaches ``max_iter``;
    ``ST_STALLED`` or ``ST_NONFINITE`` otherwise, and with ``strict`` also
    ``ST_STALLED`` as soon as a Schur complement needs a regularization or
    the Newton step fails the line search. Iteration counts accumulate in
    ``info``; the residuals of the final state are written to it as well.
    ``dir_out`` receives the last step direction.
    """
    tol_e, eps_p, eps_d, eps_g, use_spec, inner_tol, strict = tols
    x, lam, mu = y
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    # one scratch buffer for the loop, used through borrowed views (no reference
    # counts in the helpers); ``scratch`` itself is kept alive to the end
    m = me + mi
    scratch = np.empty(7 * n + 5 * me + 11 * mi + _NONMONOTONE)
    iscratch = np.empty(m, dtype=np.int64)
    buf = borrowed(scratch)
    r1, o = _take(buf, 0, n)
    r2, o = _take(buf, o, me)
    r3, o = _take(buf, o, mi)
    s_hat, o = _take(buf, o, mi)
    p_x, o = _take(buf, o, n)
    res = (r1, r2, r3, s_hat, p_x)
    dx, o = _take(buf, o, n)
    dlam, o = _take(buf, o, me)
    dmu, o = _take(buf, o, mi)
    g_dx, o = _take(buf, o, mi)
    step = (dx, dlam, dmu, g_dx)
    dr1, o = _take(buf, o, n)
    dr2, o = _take(buf, o, me)
    dr = (dr1, dr2)
    s_tr, o = _take(buf, o, mi)
    mu_tr, o = _take(buf, o, mi)
    r3_tr, o = _take(buf, o, mi)
    trial = (s_tr, mu_tr, r3_tr)
    ds, o = _take(buf, o, mi)
    dm, o = _take(buf, o, mi)
    hist, o = _take(buf, o, _NONMONOTONE)
    hist[:] = -math.inf
    # the Newton direction's scratch (see _newton_direction)
    f1, o = _take(buf, o, n)
    u1, o = _take(buf, o, n)
    tmp, o = _take(buf, o, n)
    rhs, o = _take(buf, o, m)
    nu, o = _take(buf, o, m)
    nd = (borrowed(iscratch), f1, u1, tmp, rhs, nu)
    # a proximal subproblem may span several calls (resumed solves)
    start = info[INFO_SUB_START]
    prev_ei = math.inf
    slow = 0
    # non-monotone line search (Grippo, Lampariello & Lucidi, SIAM J. Numer.
    # Anal. 1986): a step is accepted against the largest merit of the last
    # _NONMONOTONE steps, so that the Newton step may cross the kinks of many
    # rows at once instead of being cut back to the first one
    k_hist = 0
    # a Schur complement that needed a regularization is usually followed by
    # similar ones in the same subproblem: start their factorization there
    reg_hint = 0.0
    if info[INFO_RESUME] == 1.0:
        prev_ei = info[INFO_PREV_E]
        slow = int(info[INFO_SLOW])
        reg_hint = info[INFO_REG_HINT]
        k_hist = int(info[INFO_K_HIST])
        for t in range(_NONMONOTONE):
            hist[t] = info[INFO_HIST + t]
    info[INFO_RESUME] = 0.0
    ws = (
        cache[C_WS_ROWS],
        cache[C_WS_STATE],
        cache[C_WS_GRAM],
        cache[C_WS_V],
        cache[C_WS_FACTOR],
        cache[C_WS_SHIFT],
    )
    ws[1][1] = 0  # the kept Gram block may be stale: L or the Gram entries may have changed
    # with σ = 0 the slack after a step is s - α G dx (the step's G dx is known),
    # which saves the residual evaluation's product G x; recomputed exactly at
    # the start and after every _SLACK_UPDATES updates (round-off)
    s_known = False
    s_updates = 0
    while True:
        merit, e_inf, prim, dual, gap, outer, gap_margin = _residuals(
            qp, y, ybar, sigma, sigma_x, target, live, eta, res, unscale, s_known
        )
        if info[INFO_SUB_OUTER0] < 0.0:
            info[INFO_SUB_OUTER0] = outer
        outer0 = info[INFO_SUB_OUTER0]
        if not np.isfinite(merit):
            status = ST_NONFINITE
            break
        if use_spec:
            gap_tol = max(0.5 * eps_g, eps_g - gap_margin)
            if prim <= eps_p and dual <= eps_d and gap <= gap_tol:
                status = ST_CONVERGED
                break
        elif e_inf <= tol_e:
            status = ST_CONVERGED
            break
        # the stall state before this evaluation: what a resumed loop starts from
        # (it evaluates this state again)
        slow_in = slow
        prev_in = prev_ei
        if sigma > 0.0:
            ei = math.sqrt(2.0 * merit)
            slow = slow + 1 if ei > 0.5 * prev_ei else 0
            prev_ei = ei
            if (
                (ei <= inner_tol and outer < outer0)
                or ei <= _INNER_TOL_MIN
                or (slow >= _STALL_STEPS and ei <= _STALL_RATIO * outer0)
                or info[INFO_ITERS] - start >= _MAX_INNER_ITERS
            ):
                status = ST_SUBPROBLEM_DONE
                break
        if info[INFO_ITERS] >= max_iter:
            status = ST_MAX_ITER
            info[INFO_RESUME] = 1.0
            info[INFO_PREV_E] = prev_in
            info[INFO_SLOW] = slow_in
            info[INFO_REG_HINT] = reg_hint
            info[INFO_K_HIST] = k_hist
            for t in range(_NONMONOTONE):
                info[INFO_HIST + t] = hist[t]
            break
        if lazy > 0:
            P, _q, A, _b, G, _h = qp
            info[INFO_REG_P] = _factor_p(P, 0.0, cache)
            if info[INFO_REG_P] != 0.0:
                status = ST_STALLED
                break
            _start_call(A, G, cache, lazy == 2)
            lazy = 0
        info[INFO_ITERS] += 1

        _jac_diag(res[3], mu, eta, sigma, ds, dm)
        reg_s = _newton_direction(qp, sigma, res, ds, dm, live, cache, step, reg_hint, ws, nd)
        if not strict:
            # every _REG_RETRY-th step tries without regularization again
            reg_hint = max(reg_s, 0.0) if info[INFO_ITERS] % _REG_RETRY != 0 else 0.0
        if strict and reg_s != 0.0:
            status = ST_STALLED
            break
        info[INFO_REG_S] = max(info[INFO_REG_S], reg_s)
        _direction_effect(qp, sigma, sigma_x, step, dr[0], dr[1])
        t3 = target[2]
        hist[k_hist % _NONMONOTONE] = merit
        k_hist += 1
        m_ref = merit
        for v in hist:
            m_ref = max(m_ref, v)
        alpha = _line_search(
            1.0, 2.0 * _ARMIJO * merit, m_ref, 40, res, step, dr, mu, sigma, t3, live, eta, trial
        )
        if strict and alpha == 0.0:
            status = ST_STALLED
            break
        if alpha > 0.0:
            info[INFO_ALPHA_SUM] += alpha
        else:
            info[INFO_GRAD_STEPS] += 1
            gn2 = _gradient_direction(qp, sigma, sigma_x, res, ds, dm, live, step)
            if gn2 == 0.0 or not np.isfinite(gn2):
                status = ST_STALLED
                break
            _direction_effect(qp, sigma, sigma_x, step, dr[0], dr[1])
            alpha = _line_search(
                2.0 * merit / gn2, _ARMIJO * gn2, merit, 60, res, step, dr, mu, sigma, t3,
                live, eta, trial,
            )  # fmt: skip
            if alpha == 0.0:
                status = ST_STALLED
                break
        for j in range(n):
            x[j] += alpha * dx[j]
            dir_out[j] = dx[j]
        for i in range(me):
            lam[i] += alpha * dlam[i]
            dir_out[n + i] = dlam[i]
        for i in range(mi):
            mu[i] += alpha * dmu[i]
            dir_out[n + me + i] = dmu[i]
        s_known = sigma == 0.0 and s_updates < _SLACK_UPDATES
        if s_known:
            for i in range(mi):
                s_hat[i] -= alpha * g_dx[i]
            s_updates += 1
        else:
            s_updates = 0
    _finish(qp, y, res[4], info, status, (e_inf, prim, dual, gap))
    info[INFO_OUTER] = outer
    _keep_alive((scratch, iscratch))  # the owners of the borrowed views, released after this
    return status


@njit(cache=True)
def rnn_newton(
    qp: tuple,
    y: tuple,
    target: tuple,
    eta: float,
    tol_e: float,
    max_iter: int,
    info: np.ndarray,
    dir_out: np.ndarray,
    cache: tuple,
) -> None:
    """Drive ``e(y) - t`` to ``‖·‖∞ ≤ tol_e`` from ``y = (x, λ, μ)`` (in place).

    The network's own error function (no regularization, every row kept): one
    sub-interval of the real-time mode. ``qp = (P, q, A, b, G, h)``, ``target
    = (t1, t2, t3)``; ``info`` (see ``INFO_*``), ``dir_out`` (last step) and
    ``cache`` (see :func:`new_cache`) as for :func:`rnn_prox`.
    """
    # views without reference counts: the caller owns every array for the call
    qp, y, target, info, dir_out, cache = borrowed((qp, y, target, info, dir_out, cache))
    P, _q, A, _b, G, h = qp
    live_owner = np.ones(h.shape[0], dtype=np.bool_)
    live = borrowed(live_owner)
    info[INFO_REG_P] = _factor_p(P, 0.0, cache)
    _start_call(A, G, cache, False)
    info[INFO_RESUME] = 0.0  # a new target: nothing to resume
    tols = (tol_e, 0.0, 0.0, 0.0, False, 0.0, False)
    n, me, mi = y[0].shape[0], y[1].shape[0], y[2].shape[0]
    ones_owner = np.ones(n + me + mi)
    ones = borrowed(ones_owner)
    unscale = (ones[:n], ones[n : n + me], ones[n + me :], 1.0)
    _newton_loop(
        qp, y, y, 0.0, 0.0, target, live, eta, tols, max_iter, info, dir_out, cache, unscale
    )
    _keep_alive((live_owner, ones_owner))


@njit(cache=True)
def rnn_prox(
    qp: tuple,
    y: tuple,
    ybar: tuple,
    sigma: float,
    sigma_primal: float,
    eta: float,
    eps: tuple,
    max_iter: int,
    info: np.ndarray,
    dir_out: np.ndarray,
    cache: tuple,
    unscale: tuple,
) -> None:
    """Converged mode: semismooth Newton, then a proximal-point loop if needed.

    Phase 1 (``info[INFO_PHASE] = 0``): the network's own ``e(y) = 0`` by
    damped semismooth Newton, as long as it is well posed: it ends on
    convergence, or as soon as ``P`` or a Schur complement is singular, the
    Newton step fails the line search, the state is not finite or
    ``PHASE1_ITERS`` steps are used. Phase 2 (``info[INFO_PHASE] = 1``)
    restarts from the initial state, which ``ybar`` holds: it solves
    ``e_σ(y; ȳ) = 0`` inexactly (FBstab's inner tolerance rule), sets
    ``ȳ ← y`` and repeats. Both phases stop when the primal, dual and gap
    residuals of ``y`` are below ``eps = (eps_p, eps_d, eps_g)``
    (``ST_CONVERGED``); phase 2 also when the step ``y - ȳ`` of an outer
    iteration is an infeasibility certificate (``ST_PRIMAL_INFEASIBLE``,
    ``ST_DUAL_INFEASIBLE``; ``dir_out`` then holds it), and both when
    ``info[INFO_ITERS]`` reaches ``max_iter`` (``ST_MAX_ITER``; calling again
    with the same ``ybar`` and ``info`` resumes).

    Parameters
    ----------
    qp :
        ``(P, q, A, b, G, h)``, C-contiguous float64.
    y :
        ``(x, λ, μ)``, updated in place.
    ybar :
        A copy of the initial ``y``; the proximal centre in phase 2 (updated
        in place).
    sigma :
        Proximal weight σ > 0 of the multipliers in phase 2 (same units as
        ``P``): the value of the first subproblem and the reference of the
        adaptive weight (``info[INFO_SIGMA]``). A subproblem that needed gradient fallback
        steps multiplies it by ``_SIGMA_UP`` for the next one (up to
        ``_SIGMA_MAX·max(1, max_j P_jj)``); one solved without them (and
        before the inner step cap) by ``_SIGMA_DOWN``, down to
        ``_SIGMA_MIN·sigma`` (larger proximal steps where the multipliers are
        large and far from the start).
    sigma_primal :
        Proximal weight σ_x > 0 of ``x`` in the first subproblem; later ones
        keep the ratio ``σ_x / σ = sigma_primal / sigma``.
    eta :
        η of φ_η.
    eps :
        Tolerances on the primal residual, dual residual and duality gap.
    max_iter :
        Limit on the cumulative ``info[INFO_ITERS]``.
    info :
        Zeroed on the first call (``INFO_SIZE``), accumulated over calls.
    dir_out :
        Receives the last step direction, or the certificate.
    cache :
        Factor cache of :func:`new_cache`.
    unscale :
        ``(d, e_a, e_g, c)``: the residuals are measured on the problem
        before equilibration (see :func:`_residuals`; ones for none).
    """
    P, q, A, b, G, h = qp
    x, lam, mu = y
    xb, lb, mb = ybar
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    eps_p, eps_d, eps_g = eps
    live_owner = np.empty(mi, dtype=np.bool_)
    zeros_owner = np.zeros(n + me + mi)
    live = borrowed(live_owner)  # kept alive to the end (see _keep_alive)
    absent_rows(G, h, eps_p, live)
    for i in range(mi):
        if not live[i]:
            mu[i] = 0.0
            mb[i] = 0.0
    zs = borrowed(zeros_owner)
    zeros = (zs[:n], zs[n : n + me], zs[n + me :])
    resumed = info[INFO_ITERS] > 0.0  # a later call of one solve (info carried over)
    if info[INFO_PHASE] == 0.0:
        # P is factored by the loop when its first step is needed: a state
        # that already meets the tolerance costs one residual evaluation
        tols = (0.0, eps_p, eps_d, eps_g, True, 0.0, True)
        budget = min(max_iter, PHASE1_ITERS)
        status = _newton_loop(
            qp, y, y, 0.0, 0.0, zeros, live, eta, tols, budget, info, dir_out, cache, unscale,
            2 if resumed else 1,
        )  # fmt: skip
        if status == ST_CONVERGED or (status == ST_MAX_ITER and budget == max_iter):
            _keep_alive((live_owner, zeros_owner))
            return
        info[INFO_PHASE] = 1.0
        info[INFO_RESUME] = 0.0  # phase 1's loop is not resumed by phase 2
        info[INFO_SUB_START] = info[INFO_ITERS]
        info[INFO_SUB_OUTER0] = -1.0
        info[INFO_SUB_GRAD0] = info[INFO_GRAD_STEPS]
        x[:] = xb
        lam[:] = lb
        mu[:] = mb
    if info[INFO_SIGMA] == 0.0:
        info[INFO_SIGMA] = sigma
    sig = info[INFO_SIGMA]
    p_scale = 1.0
    for j in range(n):
        p_scale = max(p_scale, abs(P[j, j]))
    sigma_max = max(sigma, _SIGMA_MAX * p_scale)
    # the primal weight follows the dual one at the requested ratio
    ratio = sigma_primal / sigma
    info[INFO_REG_P] = _factor_p(P, sig * ratio, cache)
    _start_call(A, G, cache, resumed)
    norms = data_norms(P, q, A, b, G, h)
    inner_tol = info[INFO_INNER_TOL]
    if inner_tol == 0.0:
        inner_tol = _INNER_TOL_MAX
    while True:
        tols = (0.0, eps_p, eps_d, eps_g, True, inner_tol, False)
        before = info[INFO_ITERS]
        status = _newton_loop(
            qp, y, ybar, sig, sig * ratio, zeros, live, eta, tols, max_iter, info, dir_out,
            cache, unscale,
        )  # fmt: skip
        if status != ST_SUBPROBLEM_DONE:
            break
        info[INFO_PROX_ITERS] += 1
        if info[INFO_ITERS] == before:
            info[INFO_ITERS] += 1  # an outer iteration uses at least one unit of the budget
        d = np.empty(n + me + mi)
        for j in range(n):
            d[j] = x[j] - xb[j]
        for i in range(me):
            d[n + i] = lam[i] - lb[i]
        for i in range(mi):
            d[n + me + i] = mu[i] - mb[i]
        if primal_certificate(A, b, G, h, d[n : n + me], d[n + me :], _CERT_TOL, norms):
            status = ST_PRIMAL_INFEASIBLE
        elif dual_certificate(P, q, A, G, d[:n], _CERT_TOL, norms):
            status = ST_DUAL_INFEASIBLE
        if status != ST_SUBPROBLEM_DONE:
            dir_out[:] = d
            info[INFO_STATUS] = status
            break
        xb[:] = x
        lb[:] = lam
        mb[:] = mu
        capped = info[INFO_ITERS] - info[INFO_SUB_START] >= _MAX_INNER_ITERS
        new_sig = sig
        if info[INFO_GRAD_STEPS] > info[INFO_SUB_GRAD0]:
            new_sig = min(sig * _SIGMA_UP, sigma_max)
        elif not capped:
            new_sig = max(sig * _SIGMA_DOWN, _SIGMA_MIN * sigma)
        if new_sig != sig:
            sig = new_sig
            info[INFO_SIGMA] = sig
            info[INFO_REG_P] = _factor_p(P, sig * ratio, cache)
            _start_call(A, G, cache, resumed)
        info[INFO_SUB_START] = info[INFO_ITERS]
        info[INFO_SUB_OUTER0] = -1.0
        info[INFO_SUB_GRAD0] = info[INFO_GRAD_STEPS]
        inner_tol = max(_INNER_TOL_MIN, min(inner_tol * _INNER_DECREASE, info[INFO_OUTER]))
    info[INFO_INNER_TOL] = inner_tol
    _keep_alive((live_owner, zeros_owner))


#: Layout of the ``work`` array of :func:`rnn_converged_call`: ``info``
#: (``INFO_SIZE`` slots), then the step direction and the proximal centre
#: ``ȳ``, ``n + me + mi`` entries each.
WORK_INFO = 0
WORK_DIR = INFO_SIZE


def work_size(n: int, me: int, mi: int) -> int:
    """Length of the ``work`` array of :func:`rnn_converged_call` for sizes n, me, mi."""
    return INFO_SIZE + 2 * (n + me + mi)


@njit(cache=True)
def rnn_converged_call(
    qp: tuple,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    work: np.ndarray,
    sigma: float,
    sigma_primal: float,
    eta: float,
    tol: float,
    max_iter: int,
    first: bool,
    cache: tuple,
    unscale: tuple,
) -> None:
    """One compiled call of the converged mode: start, :func:`rnn_prox`, ``z = μ₊``.

    The per-call work of :mod:`.rnn` that used to be Python (a numba dispatch
    with ~40 arrays through nested tuples, several small allocations and
    copies) in one dispatch with few arguments; the iterates are those of
    :func:`rnn_prox` called with the same data, bitwise.

    Parameters
    ----------
    qp :
        ``(P, q, A, b, G, h)``, C-contiguous float64.
    x, lam, mu :
        The state ``(x, λ, μ)``, updated in place. With ``first`` they hold the
        initial state (non-finite entries are set to zero and negative
        multipliers to +0 here, as ``np.maximum(μ, 0)``).
    z :
        Receives ``μ₊`` (``np.maximum(μ, 0)``, bitwise, NaN kept) of the final state.
    work :
        ``work_size(n, me, mi)`` float64 entries: ``info`` (see ``INFO_*``;
        ``work[:INFO_SIZE]``), the last step direction or certificate, and the
        proximal centre ``ȳ``. Written with ``first``, carried over otherwise
        (a solve split into several calls by a time limit resumes).
    sigma, sigma_primal, eta :
        As for :func:`rnn_prox` (σ and σ_x in the units of ``P``).
    tol :
        Tolerance on the primal and dual residuals and the duality gap.
    max_iter :
        Limit on the cumulative Newton steps (``info[INFO_ITERS]``).
    first :
        True for the first call of a solve.
    cache, unscale :
        As for :func:`rnn_prox`.
    """
    # views without reference counts: the caller owns every array for the call
    qp, x, lam, mu, z, work, cache, unscale = borrowed((qp, x, lam, mu, z, work, cache, unscale))
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    k = n + me + mi
    info = work[:INFO_SIZE]
    direction = work[WORK_DIR : WORK_DIR + k]
    c = WORK_DIR + k
    xb = work[c : c + n]
    lb = work[c + n : c + n + me]
    mb = work[c + n + me : c + k]
    if first:
        info[:] = 0.0
        direction[:] = 0.0
        zero_nonfinite(x, lam, mu)
        for i in range(mi):
            if mu[i] <= 0.0:
                mu[i] = 0.0  # np.maximum(μ, 0) of the start, bitwise (-0.0 becomes +0.0)
        xb[:] = x
        lb[:] = lam
        mb[:] = mu
    rnn_prox(
        qp, (x, lam, mu), (xb, lb, mb), sigma, sigma_primal, eta, (tol, tol, tol), max_iter,
        info, direction, cache, unscale,
    )  # fmt: skip
    for i in range(mi):
        v = mu[i]
        # np.maximum(v, 0.0) exactly: v if v > 0 or NaN, else +0.0 (also for -0.0)
        z[i] = v if (v > 0.0 or v != v) else 0.0


@njit(cache=True)
def _phi_eta_rows(s: np.ndarray, mu: np.ndarray, eta: float, out: np.ndarray) -> None:
    """:func:`phi_eta`, bitwise, with a shortcut for the inactive rows.

    At ``μ_i = +0`` and ``0 < s_i < ∞`` (a row with slack and no multiplier:
    most rows of an RHC QP) ``φ_η(s_i, 0) = +0`` exactly (the formula's
    ``2 s μ / (s + μ + w)`` and ``s₊ μ₊`` are +0), so its square root and
    division are skipped. ``μ_i = -0`` and every other case take the formula.
    """
    for i in range(s.shape[0]):
        a = s[i]
        c = mu[i]
        if c == 0.0 and 0.0 < a < math.inf and math.copysign(1.0, c) > 0.0:
            out[i] = 0.0
            continue
        w = math.sqrt(a * a + c * c)
        fb = 2.0 * a * c / (a + c + w) if a + c > 0.0 else a + c - w
        out[i] = eta * fb + (1.0 - eta) * max(a, 0.0) * max(c, 0.0)
