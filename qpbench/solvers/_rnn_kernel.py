"""Compiled kernel of the RNN model (14): damped semismooth Newton on e(y) = t.

State ``y = (x, λ, μ)`` and error function (paper (12)-(13), ERRATA 5-6)::

    e1 = P x + q + Aᵀλ + Gᵀμ
    e2 = A x - b
    e3 = φ_η(s, μ),   s = h - G x,
    φ_η(a, c) = η (a + c - √(a² + c²)) + (1 - η) a₊ c₊

``S = ∂e/∂y`` has the block ``S31 = -D_s G``, ``S33 = D_μ`` with the diagonal
``D_s = η(1 - s/w) + (1-η) ∂s₊ μ₊`` and ``D_μ = η(1 - μ/w) + (1-η) s₊ ∂μ₊``,
``w = √(s² + μ²)``. Generalized-Jacobian choices (ERRATA 7): at ``w = 0``,
``s/w = μ/w = 1/√2``; ``∂z₊ = 1`` if ``z > 0`` else 0. Then ``D_s + D_μ ≥
η(2 - √2) > 0`` everywhere.

Linear algebra (the μ-block is diagonal). Rows with ``D_s ≤ drop·D_μ``
(inactive, in practice exactly ``D_s = 0`` when ``μ = 0 < s``) are eliminated:
``Δμ_i = (D_s,i g_iΔx - e3_i) / D_μ,i``. The other rows ``S`` stay as
multipliers of the quasi-definite system::

    [ P    Aᵀ   G_Sᵀ ] [Δx ]   [ -e1 + Σ_{i∉S} g_i e3_i / D_μ,i ]
    [ A    0    0    ] [Δλ ] = [ -e2                            ]
    [ G_S  0   -C_S  ] [Δμ_S]  [ e3_S / D_s,S                   ]

with ``C_S = D_μ,S / D_s,S ∈ [0, 1/drop)``, solved by a Cholesky factor
``P = LLᵀ`` (computed once per call) and the Schur complement
``Σ = VᵀV + C``, ``V = L⁻¹[Aᵀ G_Sᵀ]`` of size ``me + |S|`` (typically a few
dozen), with ``L⁻¹g_i`` cached per row. ``P`` and ``Σ`` get a small
regularization only if their Cholesky fails (singular S), which turns the step
into an inexact Newton step.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

# status codes returned in info[0]
ST_CONVERGED = 0
ST_MAX_ITER = 1
ST_STALLED = 2
ST_NONFINITE = 3

# info: status, iters, alpha_sum, e_inf, prim, dual, gap, reg_p, reg_s, n_grad,
# objective ½xᵀPx + qᵀx and 1.0 if (x, λ, μ) is finite, at the final state
INFO_SIZE = 12

_INV_SQRT2 = 1.0 / math.sqrt(2.0)


@njit
def phi_eta(s: np.ndarray, mu: np.ndarray, eta: float, out: np.ndarray) -> None:
    """Penalized Fischer–Burmeister function, elementwise, cancellation-free."""
    for i in range(s.shape[0]):
        a = s[i]
        c = mu[i]
        w = math.sqrt(a * a + c * c)
        fb = 2.0 * a * c / (a + c + w) if a + c > 0.0 else a + c - w
        out[i] = eta * fb + (1.0 - eta) * max(a, 0.0) * max(c, 0.0)


@njit
def zero_nonfinite(x: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> None:
    """Set the non-finite entries of three vectors to zero, in place."""
    for v in (x, lam, mu):
        for i in range(v.shape[0]):
            if not np.isfinite(v[i]):
                v[i] = 0.0


@njit
def _jac_diag(s: np.ndarray, mu: np.ndarray, eta: float, ds: np.ndarray, dm: np.ndarray) -> None:
    for i in range(s.shape[0]):
        a = s[i]
        c = mu[i]
        w = math.sqrt(a * a + c * c)
        if w == 0.0:
            oa = 1.0 - _INV_SQRT2
            oc = 1.0 - _INV_SQRT2
        else:
            # 1 - a/w and 1 - c/w without cancellation
            oa = c * c / (w * (w + a)) if a > 0.0 else 1.0 - a / w
            oc = a * a / (w * (w + c)) if c > 0.0 else 1.0 - c / w
        ds[i] = eta * oa + ((1.0 - eta) * c if (a > 0.0 and c > 0.0) else 0.0)
        dm[i] = eta * oc + ((1.0 - eta) * a if (a > 0.0 and c > 0.0) else 0.0)


@njit
def _chol(M: np.ndarray, reg0: float) -> tuple[np.ndarray, float]:
    """Cholesky factor of ``M + reg·I``, increasing ``reg`` from 0 on failure."""
    k = M.shape[0]
    try:
        return np.linalg.cholesky(M), 0.0
    except Exception:
        pass
    reg = 0.0
    scale = 1.0
    for i in range(k):
        scale = max(scale, abs(M[i, i]))
    for _attempt in range(12):
        Mr = M.copy()
        for i in range(k):
            Mr[i, i] += reg
        ok = True
        L = np.zeros((k, k))
        for j in range(k):
            d = Mr[j, j]
            for p in range(j):
                d -= L[j, p] * L[j, p]
            if not (d > 1e-300) or not np.isfinite(d):
                ok = False
                break
            L[j, j] = math.sqrt(d)
            inv = 1.0 / L[j, j]
            for i in range(j + 1, k):
                t = Mr[i, j]
                for p in range(j):
                    t -= L[i, p] * L[j, p]
                L[i, j] = t * inv
        if ok:
            return L, reg
        reg = reg0 * scale if reg == 0.0 else reg * 100.0
    # last resort: diagonal
    L = np.zeros((k, k))
    for i in range(k):
        L[i, i] = math.sqrt(abs(M[i, i]) + scale)
    return L, -1.0


@njit
def _same1(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality of two float64 vectors of the same length."""
    ia = a.view(np.int64)
    ib = b.view(np.int64)
    for i in range(ia.shape[0]):  # noqa: SIM110 (explicit loop for numba)
        if ia[i] != ib[i]:
            return False
    return True


@njit
def _same2(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality of two C-contiguous float64 matrices of the same shape."""
    for i in range(a.shape[0]):  # noqa: SIM110 (explicit loop for numba)
        if not _same1(a[i], b[i]):
            return False
    return True


def new_cache(n: int, me: int, mi: int) -> tuple[np.ndarray, ...]:
    """Empty factor cache for :func:`rnn_newton` (problem sizes n, me, mi).

    Order: state ``[valid, reg_p]``, copy of ``P``, ``L``, ``Lᵀ``, copy of
    ``A``, ``L⁻¹Aᵀ`` rows, their valid flags, copy of ``G``, ``L⁻¹Gᵀ`` rows,
    their valid flags.
    """
    return (
        np.zeros(2),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros((me, n)),
        np.zeros((me, n)),
        np.zeros(me, dtype=np.bool_),
        np.zeros((mi, n)),
        np.zeros((mi, n)),
        np.zeros(mi, dtype=np.bool_),
    )


@njit
def _fwd(L: np.ndarray, r: np.ndarray, out: np.ndarray) -> None:
    """Solve ``L out = r`` (L lower triangular)."""
    k = L.shape[0]
    for i in range(k):
        t = r[i]
        for j in range(i):
            t -= L[i, j] * out[j]
        out[i] = t / L[i, i]


@njit
def _bwd(LT: np.ndarray, r: np.ndarray, out: np.ndarray) -> None:
    """Solve ``LT out = r`` (LT upper triangular, LT = Lᵀ)."""
    k = LT.shape[0]
    for i in range(k - 1, -1, -1):
        t = r[i]
        for j in range(i + 1, k):
            t -= LT[i, j] * out[j]
        out[i] = t / LT[i, i]


@njit
def _merit_at(
    alpha: float,
    r1: np.ndarray,
    dr1: np.ndarray,
    r2: np.ndarray,
    dr2: np.ndarray,
    s: np.ndarray,
    Gdx: np.ndarray,
    mu: np.ndarray,
    dmu: np.ndarray,
    t3: np.ndarray,
    eta: float,
    s_tr: np.ndarray,
    mu_tr: np.ndarray,
    r3_tr: np.ndarray,
) -> float:
    m = 0.0
    for i in range(r1.shape[0]):
        v = r1[i] + alpha * dr1[i]
        m += v * v
    for i in range(r2.shape[0]):
        v = r2[i] + alpha * dr2[i]
        m += v * v
    for i in range(s.shape[0]):
        s_tr[i] = s[i] - alpha * Gdx[i]
        mu_tr[i] = mu[i] + alpha * dmu[i]
    phi_eta(s_tr, mu_tr, eta, r3_tr)
    for i in range(s.shape[0]):
        v = r3_tr[i] - t3[i]
        m += v * v
    return 0.5 * m


@njit
def rnn_newton(
    P: np.ndarray,
    q: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    t1: np.ndarray,
    t2: np.ndarray,
    t3: np.ndarray,
    eta: float,
    tol_e: float,
    eps_p: float,
    eps_d: float,
    eps_g: float,
    use_spec: bool,
    max_iter: int,
    info: np.ndarray,
    dir_out: np.ndarray,
    c_state: np.ndarray,
    c_P: np.ndarray,
    c_L: np.ndarray,
    c_LT: np.ndarray,
    c_A: np.ndarray,
    c_VA: np.ndarray,
    c_have_a: np.ndarray,
    c_G: np.ndarray,
    c_VG: np.ndarray,
    c_have_g: np.ndarray,
) -> None:
    """Drive ``e(y) - t`` to zero from ``y = (x, lam, mu)`` (updated in place).

    Stops when ``‖e - t‖∞ ≤ tol_e`` (``use_spec=False``) or when the primal,
    dual and gap residuals of SPEC §6, computed with ``μ₊``, are below
    ``eps_p, eps_d, eps_g`` (``use_spec=True``), or after ``max_iter`` steps.
    ``info`` receives status, iterations, Σα (Newton steps taken, in units of
    the Euler step 1/(2κγ)), final ‖e - t‖∞, the three residuals, the
    regularizations used and the number of gradient fallback steps.
    ``dir_out`` receives the last step direction (for infeasibility checks).

    ``c_*`` is a factor cache (see :func:`new_cache`) that may be reused
    across calls with the same shapes: the Cholesky factor of ``P`` is reused
    only if ``P`` is bitwise equal to the copy ``c_P`` it was computed from,
    and a row ``L⁻¹aᵢ`` / ``L⁻¹gᵢ`` only if that row of ``A`` / ``G`` is
    bitwise equal to its stored copy, so the results are bitwise the same as
    without the cache.
    """
    n = x.shape[0]
    me = lam.shape[0]
    mi = mu.shape[0]
    drop = 1e-14
    sigma = 1e-4

    if c_state[0] == 1.0 and _same2(P, c_P):
        reg_p = c_state[1]
    else:
        L0, reg_p = _chol(P, 1e-12)
        c_P[:, :] = P
        c_L[:, :] = L0
        c_LT[:, :] = L0.T
        c_have_a[:] = False
        c_have_g[:] = False
        c_state[0] = 1.0
        c_state[1] = reg_p
    Lp = c_L
    LpT = c_LT
    # V rows: L⁻¹ aᵢ for equality rows (fixed), L⁻¹ gᵢ for inequality rows
    # (computed on first use), both kept in the cache
    VA = c_VA
    for i in range(me):
        if not (c_have_a[i] and _same1(A[i], c_A[i])):
            _fwd(Lp, A[i], VA[i])
            c_A[i] = A[i]
            c_have_a[i] = True
    VG = c_VG
    have = np.zeros(mi, dtype=np.bool_)

    s = np.empty(mi)
    r1 = np.empty(n)
    r2 = np.empty(me)
    r3 = np.empty(mi)
    ds = np.empty(mi)
    dm = np.empty(mi)
    f1 = np.empty(n)
    u1 = np.empty(n)
    dx = np.empty(n)
    dlam = np.empty(me)
    dmu = np.empty(mi)
    Gdx = np.empty(mi)
    dr1 = np.empty(n)
    dr2 = np.empty(me)
    s_tr = np.empty(mi)
    mu_tr = np.empty(mi)
    r3_tr = np.empty(mi)
    idx = np.empty(mi, dtype=np.int64)
    in_s = np.zeros(mi, dtype=np.bool_)
    tmp = np.empty(n)

    Px = np.zeros(n)
    alpha_sum = 0.0
    reg_s_max = 0.0
    n_grad = 0
    status = ST_MAX_ITER
    e_inf = np.inf
    prim = np.inf
    dual = np.inf
    gap = np.inf
    it = 0
    while True:
        # ---- residuals
        Gx = G @ x if mi > 0 else np.zeros(0)
        for i in range(mi):
            s[i] = h[i] - Gx[i]
        Px = P @ x
        for j in range(n):
            r1[j] = Px[j] + q[j]
        for i in range(me):
            li = lam[i]
            if li != 0.0:
                for j in range(n):
                    r1[j] += li * A[i, j]
        # dual residual with μ₊ on the side
        for j in range(n):
            tmp[j] = r1[j]
        for i in range(mi):
            mii = mu[i]
            if mii != 0.0:
                for j in range(n):
                    r1[j] += mii * G[i, j]
                if mii > 0.0:
                    for j in range(n):
                        tmp[j] += mii * G[i, j]
        Ax = A @ x if me > 0 else np.zeros(0)
        prim = 0.0
        for i in range(me):
            r2[i] = Ax[i] - b[i]
            prim = max(prim, abs(r2[i]))
        for i in range(mi):
            prim = max(prim, -s[i])
        dual = 0.0
        for j in range(n):
            dual = max(dual, abs(tmp[j]))
        g = 0.0
        for j in range(n):
            g += x[j] * (Px[j] + q[j])
        for i in range(me):
            g += b[i] * lam[i]
        for i in range(mi):
            if mu[i] > 0.0:
                g += h[i] * mu[i]
        gap = abs(g)
        phi_eta(s, mu, eta, r3)
        e_inf = 0.0
        merit = 0.0
        for j in range(n):
            r1[j] -= t1[j]
            e_inf = max(e_inf, abs(r1[j]))
            merit += r1[j] * r1[j]
        for i in range(me):
            r2[i] -= t2[i]
            e_inf = max(e_inf, abs(r2[i]))
            merit += r2[i] * r2[i]
        for i in range(mi):
            r3[i] -= t3[i]
            e_inf = max(e_inf, abs(r3[i]))
            merit += r3[i] * r3[i]
        merit *= 0.5
        if not np.isfinite(merit):
            status = ST_NONFINITE
            break
        if use_spec:
            if prim <= eps_p and dual <= eps_d and gap <= eps_g:
                status = ST_CONVERGED
                break
        elif e_inf <= tol_e:
            status = ST_CONVERGED
            break
        if it >= max_iter:
            status = ST_MAX_ITER
            break
        it += 1

        # ---- Newton direction
        _jac_diag(s, mu, eta, ds, dm)
        ns = 0
        for j in range(n):
            f1[j] = -r1[j]
        for i in range(mi):
            in_s[i] = ds[i] > drop * dm[i]
            if in_s[i]:
                idx[ns] = i
                ns += 1
                if not have[i]:
                    if not (c_have_g[i] and _same1(G[i], c_G[i])):
                        _fwd(Lp, G[i], VG[i])
                        c_G[i] = G[i]
                        c_have_g[i] = True
                    have[i] = True
            elif r3[i] != 0.0:
                c = r3[i] / dm[i]
                for j in range(n):
                    f1[j] += c * G[i, j]
        nb = me + ns
        W = np.empty((nb, n))
        for i in range(me):
            W[i] = VA[i]
        for k in range(ns):
            W[me + k] = VG[idx[k]]
        _fwd(Lp, f1, u1)
        Sig = W @ W.T
        rhs = W @ u1
        for i in range(me):
            rhs[i] += r2[i]
        for k in range(ns):
            i = idx[k]
            Sig[me + k, me + k] += dm[i] / ds[i]
            rhs[me + k] -= r3[i] / ds[i]
        Ls, reg_s = _chol(Sig, 1e-13)
        reg_s_max = max(reg_s_max, reg_s)
        nu = np.empty(nb)
        ytmp = np.empty(nb)
        _fwd(Ls, rhs, ytmp)
        _bwd(np.ascontiguousarray(Ls.T), ytmp, nu)
        for j in range(n):
            tmp[j] = u1[j]
        for k in range(nb):
            c = nu[k]
            for j in range(n):
                tmp[j] -= W[k, j] * c
        _bwd(LpT, tmp, dx)
        for i in range(me):
            dlam[i] = nu[i]
        Gdx_ = G @ dx if mi > 0 else np.zeros(0)
        for i in range(mi):
            Gdx[i] = Gdx_[i]
        for i in range(mi):
            if not in_s[i]:
                dmu[i] = (ds[i] * Gdx[i] - r3[i]) / dm[i]
        for k in range(ns):
            dmu[idx[k]] = nu[me + k]
        # change of e along the direction (exact for e1, e2)
        Pdx = P @ dx
        for j in range(n):
            dr1[j] = Pdx[j]
        for i in range(me):
            c = dlam[i]
            for j in range(n):
                dr1[j] += c * A[i, j]
        for i in range(mi):
            c = dmu[i]
            if c != 0.0:
                for j in range(n):
                    dr1[j] += c * G[i, j]
        Adx = A @ dx if me > 0 else np.zeros(0)
        for i in range(me):
            dr2[i] = Adx[i]

        # ---- Armijo backtracking on ½‖e - t‖²
        alpha = 1.0
        accepted = False
        for _ls in range(40):
            m_new = _merit_at(alpha, r1, dr1, r2, dr2, s, Gdx, mu, dmu, t3, eta, s_tr, mu_tr, r3_tr)
            if m_new <= (1.0 - 2.0 * sigma * alpha) * merit:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            # gradient fallback: d = -Sᵀ(e - t)
            n_grad += 1
            tmp2 = np.empty(mi)
            for i in range(mi):
                tmp2[i] = ds[i] * r3[i]
            gx = P @ r1
            for i in range(me):
                c = r2[i]
                for j in range(n):
                    gx[j] += c * A[i, j]
            for i in range(mi):
                c = tmp2[i]
                if c != 0.0:
                    for j in range(n):
                        gx[j] -= c * G[i, j]
            glam = A @ r1 if me > 0 else np.zeros(0)
            gmu = G @ r1 if mi > 0 else np.zeros(0)
            gn2 = 0.0
            for j in range(n):
                dx[j] = -gx[j]
                gn2 += gx[j] * gx[j]
            for i in range(me):
                dlam[i] = -glam[i]
                gn2 += glam[i] * glam[i]
            for i in range(mi):
                dmu[i] = -(gmu[i] + dm[i] * r3[i])
                gn2 += dmu[i] * dmu[i]
            if gn2 == 0.0 or not np.isfinite(gn2):
                status = ST_STALLED
                break
            Gdx_ = G @ dx if mi > 0 else np.zeros(0)
            for i in range(mi):
                Gdx[i] = Gdx_[i]
            Pdx = P @ dx
            for j in range(n):
                dr1[j] = Pdx[j]
            for i in range(me):
                c = dlam[i]
                for j in range(n):
                    dr1[j] += c * A[i, j]
            for i in range(mi):
                c = dmu[i]
                if c != 0.0:
                    for j in range(n):
                        dr1[j] += c * G[i, j]
            Adx = A @ dx if me > 0 else np.zeros(0)
            for i in range(me):
                dr2[i] = Adx[i]
            alpha = merit / gn2 * 2.0
            for _ls in range(60):
                m_new = _merit_at(
                    alpha,
                    r1,
                    dr1,
                    r2,
                    dr2,
                    s,
                    Gdx,
                    mu,
                    dmu,
                    t3,
                    eta,
                    s_tr,
                    mu_tr,
                    r3_tr,
                )
                if m_new <= merit - sigma * alpha * gn2:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                status = ST_STALLED
                break
        else:
            alpha_sum += alpha
        for j in range(n):
            x[j] += alpha * dx[j]
            dir_out[j] = dx[j]
        for i in range(me):
            lam[i] += alpha * dlam[i]
            dir_out[n + i] = dlam[i]
        for i in range(mi):
            mu[i] += alpha * dmu[i]
            dir_out[n + me + i] = dmu[i]

    info[0] = status
    info[1] = it
    info[2] = alpha_sum
    info[3] = e_inf
    info[4] = prim
    info[5] = dual
    info[6] = gap
    info[7] = reg_p
    info[8] = reg_s_max
    info[9] = n_grad
    # the loop always ends right after the residuals, so Px is P @ x here
    obj = 0.0
    for j in range(n):
        obj += x[j] * (0.5 * Px[j] + q[j])
    total = 0.0
    for j in range(n):
        total += x[j]
    for i in range(me):
        total += lam[i]
    for i in range(mi):
        total += mu[i]
    info[10] = obj
    info[11] = 1.0 if np.isfinite(total) else 0.0
