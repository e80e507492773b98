r"""The simplified dual neural network (DNN) of [21] as a qpsolvers backend.

Equations used (Liu & Wang, "A simplified dual neural network for quadratic
programming with its KWTA application", IEEE TNN 17(6), 2006). For

    minimize ½ xᵀWx + cᵀx   subject to   Bx = d,   l ≤ Ex ≤ u,

with ``W ≻ 0`` and ``B`` of full row rank, the network has one neuron per row of
``E`` and reads

    state:   ε dv/dt = -E x + g(E x - v),
    output:  x = Q Eᵀ v + s,
    Q = W⁻¹ - W⁻¹Bᵀ(BW⁻¹Bᵀ)⁻¹BW⁻¹,   s = -Q c + W⁻¹Bᵀ(BW⁻¹Bᵀ)⁻¹d,

where ``g`` is the projection onto ``[l, u]`` and ``ε = 1/γ``. Here
``W = P, c = q, B = A, d = b, E = G`` (boxes folded in), ``l = -∞, u = h``.
With ``z = -v ≥ 0`` (qpsolvers' sign) and ``H = G Q Gᵀ``, ``c_z = G s - h``,
the state equation is the projection network on the dual,

    dz/dt = γ ((z + c_z - H z)₊ - z),   x = s - Q Gᵀ z,
    λ = -(AP⁻¹Aᵀ)⁻¹ (b + AP⁻¹(q + Gᵀz)),

whose equilibria are exactly the KKT points. Its right-hand side is piecewise
linear and globally Lipschitz.

Modes (setting ``mode``):

``"converged"`` (default)
    Explicit Euler with ``γ Δt = β = min(1, 1/λ_max(H))``: locally the
    iteration matrix has eigenvalues ``1 - β`` and ``1 - β λ(H_AA)`` in
    ``(-1, 1)``, so it is a stable discretization of the flow (β = 1 is the
    projected-gradient step on the dual). It stops when the residuals
    are below ``eps_abs`` (default 1e-9), or at ``max_iter`` / ``time_limit``.
    Convergence is linear and can be slow on ill-conditioned duals.

``"realtime"``
    The network evolves for ``window`` s (default 0.01) from its previous state
    with ``gamma`` (default 100). Integrated by LSODA (``scipy.integrate``,
    rtol 1e-8, atol 1e-10) with the exact generalized Jacobian
    ``γ(D(I - H) - I)``: the stiffness ratio ``γ λ_max(H)·window`` reaches
    thousands at γ = 5e4, and LSODA switches between Adams and BDF with error
    control, stepping over the kinks of the piecewise-linear field by step
    rejection.

Equality constraint (setting ``equality``):

``"closed_form"`` (default)
    ``Ax = b`` is eliminated through ``Q`` and ``s`` above: the output
    satisfies it exactly at every instant, whatever the state.
``"rows"``
    ``Ax = b`` is folded into the inequality rows as ``Ax ≤ b`` and
    ``-Ax ≤ -b``, i.e. a two-sided row ``l = u = b`` of [21]'s form
    ``min ½xᵀWx + cᵀx s.t. l ≤ Ex ≤ u`` without ``B``; then ``Q = P⁻¹``,
    the equality multiplier is ``λ = z₊ - z₋`` of the two rows, and the
    network evolves the equality like any other constraint (in real-time
    mode it holds only as far as the network has converged: the reading of
    the paper's Fig. 7, where the tracking error depends on γ).

Warm start: the state is ``z`` only; settings ``init_z`` / ``init_z_box``
set it (with ``equality="rows"``, ``init_y`` sets the two rows of each
equality to ``(λ₊, λ₋)``, and ``init_state``, the full state returned in
``extras["state"]``, takes precedence over all three). ``initvals`` (x) is
accepted and not used, since it is a function of ``z``; so is ``init_y`` (λ)
with ``equality="closed_form"``. ``P`` must be positive definite; a semidefinite
``P`` is regularized (reported in ``extras["regularization"]``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import qpsolvers
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from ._dense import DenseQP, join_duals, residuals, split_duals, to_dense
from .certificates import infeasibility_status, primal_infeasible

logger = logging.getLogger(__name__)


@dataclass
class DNNSettings:
    """Settings of :func:`dnn_solve_problem`.

    Attributes
    ----------
    mode : ``"converged"`` or ``"realtime"``.
    eps_abs, eps_rel : residual tolerances (as for the RNN).
    max_iter : Euler steps in converged mode.
    time_limit : wall-time limit in s, None for none.
    gamma : γ = 1/ε, 1/s.
    window : pseudo-time per call in real-time mode, s.
    rtol, atol : LSODA tolerances in real-time mode.
    init_y, init_z, init_z_box : warm start (only ``z`` is state; with
        ``equality="rows"`` also ``λ`` through ``init_y``).
    equality : ``"closed_form"`` or ``"rows"`` (see the module docstring).
    init_state : the network's full state ``z`` (as in ``extras["state"]``)
        to start from; overrides ``init_z``, ``init_z_box`` and ``init_y``.
    """

    mode: str = "converged"
    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 20_000
    time_limit: float | None = None
    gamma: float = 100.0
    window: float = 0.01
    rtol: float = 1e-8
    atol: float = 1e-10
    init_y: np.ndarray | None = None
    init_z: np.ndarray | None = None
    init_z_box: np.ndarray | None = None
    equality: str = "closed_form"
    init_state: np.ndarray | None = None

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> DNNSettings:
        """Build settings from keyword settings, ignoring unknown keys with a log."""
        known = {k: v for k, v in kwargs.items() if k in cls.__dataclass_fields__}
        for k in kwargs.keys() - known.keys():
            logger.debug("dnn: ignoring unknown setting %r", k)
        st = cls(**known)
        if st.mode not in ("converged", "realtime"):
            raise qpsolvers.ParamError(
                f"dnn: mode must be 'converged' or 'realtime', not {st.mode!r}"
            )
        if st.equality not in ("closed_form", "rows"):
            raise qpsolvers.ParamError(
                f"dnn: equality must be 'closed_form' or 'rows', not {st.equality!r}"
            )
        return st


def fold_equalities(qp: DenseQP) -> DenseQP:
    """``Ax = b`` as the inequality rows ``Ax ≤ b``, ``-Ax ≤ -b`` after ``Gx ≤ h``.

    The result has no equality rows; its multipliers are ``(z, z₊, z₋)`` for
    ``(G, A, -A)``, and ``λ = z₊ - z₋``. The bookkeeping of ``qp`` (kept rows,
    box indices) still applies to its first ``mi`` multipliers.
    """
    n = qp.n
    return dataclasses.replace(
        qp,
        A=np.zeros((0, n)),
        b=np.zeros(0),
        G=np.ascontiguousarray(np.vstack([qp.G, qp.A, -qp.A])),
        h=np.ascontiguousarray(np.concatenate([qp.h, qp.b, -qp.b])),
    )


def _initial_state(qp: DenseQP, net_qp: DenseQP, st: DNNSettings) -> np.ndarray:
    """Network state ``z`` from the warm-start settings (zero where missing)."""
    mi = net_qp.h.shape[0]
    if st.init_state is not None:
        z = np.asarray(st.init_state, dtype=np.float64).reshape(-1)
        if z.shape[0] == mi:
            return np.maximum(z, 0.0)
        logger.debug("dnn: init_state of length %d ignored (state has %d)", z.shape[0], mi)
    z = join_duals(qp, st.init_z, st.init_z_box)
    if net_qp is qp:
        return z
    me = qp.b.shape[0]
    lam = np.zeros(me)
    if st.init_y is not None and me > 0:
        lam[:] = np.asarray(st.init_y, dtype=np.float64).reshape(-1)
    return np.concatenate([z, np.maximum(lam, 0.0), np.maximum(-lam, 0.0)])


@dataclass
class DualNetwork:
    """Precomputed affine maps of the network (see module docstring)."""

    H: np.ndarray
    c: np.ndarray
    QGt: np.ndarray
    s: np.ndarray
    lam0: np.ndarray
    lam_g: np.ndarray
    regularization: float

    @classmethod
    def build(cls, qp: DenseQP) -> DualNetwork:
        """Factor ``P`` and ``AP⁻¹Aᵀ`` and form ``H``, ``c``, the output maps."""
        n, me = qp.n, qp.b.shape[0]
        P = qp.P
        reg = 0.0
        scale = max(1.0, float(np.max(np.abs(np.diag(P)), initial=0.0)))
        for _ in range(8):
            try:
                cf = sla.cho_factor(P + reg * np.eye(n), lower=True)
                break
            except np.linalg.LinAlgError:
                reg = 1e-10 * scale if reg == 0.0 else reg * 100.0
        else:
            cf = sla.cho_factor(P + scale * np.eye(n), lower=True)
            reg = scale
        Pi_q = sla.cho_solve(cf, qp.q)
        Pi_Gt = sla.cho_solve(cf, qp.G.T) if qp.G.shape[0] else np.zeros((n, 0))
        if me:
            Pi_At = sla.cho_solve(cf, qp.A.T)
            Sa = qp.A @ Pi_At
            Sa_pinv = np.linalg.pinv(Sa, rcond=1e-12, hermitian=True)
            # λ = -Sa⁻¹ (b + A P⁻¹ q + A P⁻¹ Gᵀ z)
            lam0 = -Sa_pinv @ (qp.b + qp.A @ Pi_q)
            lam_g = -Sa_pinv @ (qp.A @ Pi_Gt)
            # x = -P⁻¹(q + Aᵀλ + Gᵀz)
            s = -Pi_q - Pi_At @ lam0
            QGt = Pi_Gt + Pi_At @ lam_g
        else:
            lam0 = np.zeros(0)
            lam_g = np.zeros((0, qp.G.shape[0]))
            s = -Pi_q
            QGt = Pi_Gt
        H = qp.G @ QGt
        H = 0.5 * (H + H.T)
        c = qp.G @ s - qp.h
        return cls(H=H, c=c, QGt=QGt, s=s, lam0=lam0, lam_g=lam_g, regularization=reg)

    def output(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Primal output ``x`` and equality multipliers ``λ`` of state ``z``."""
        return self.s - self.QGt @ z, self.lam0 + self.lam_g @ z

    def field(self, z: np.ndarray, gamma: float) -> np.ndarray:
        """Right-hand side ``γ((z + c - Hz)₊ - z)``."""
        return gamma * (np.maximum(z + self.c - self.H @ z, 0.0) - z)

    def jacobian(self, z: np.ndarray, gamma: float) -> np.ndarray:
        """Generalized Jacobian ``γ(D(I - H) - I)``, ``D = [z + c - Hz > 0]``."""
        d = (z + self.c - self.H @ z) > 0.0
        J = -np.eye(z.shape[0])
        J[d] += np.eye(z.shape[0])[d] - self.H[d]
        return gamma * J


def _converged(
    qp: DenseQP, net: DualNetwork, z: np.ndarray, st: DNNSettings, started: float
) -> tuple[np.ndarray, str, int, float]:
    """Euler steps of the network until converged; ``started`` is the call's start
    (``time.perf_counter()`` [s]), from which ``time_limit`` counts, so that the
    network's set-up (the dual matrix and its largest eigenvalue) is inside it."""
    lmax = float(np.linalg.eigvalsh(net.H)[-1]) if net.H.size else 0.0
    beta = min(1.0, 1.0 / lmax) if lmax > 0 else 1.0
    tol = st.eps_abs
    if st.eps_rel > 0:
        tol += st.eps_rel * max(
            1.0, *(float(np.max(np.abs(v), initial=0.0)) for v in (qp.q, qp.b, qp.h))
        )
    deadline = None if st.time_limit is None else started + st.time_limit
    H, c = net.H, net.c
    it = 0
    status = "max_iter"
    check = 10
    while True:
        if it % check == 0:
            x, lam = net.output(z)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
                status = "nonfinite"
                break
            if max(residuals(qp, x, lam, z)) <= tol:
                status = "solved"
                break
            if deadline is not None and time.perf_counter() > deadline:
                status = "time_limit"
                break
        if it >= st.max_iter:
            break
        z_new = (1.0 - beta) * z + beta * np.maximum(z + c - H @ z, 0.0)
        if it % 1000 == 999:
            dz = z_new - z
            if primal_infeasible(qp, net.lam_g @ dz, dz):
                z = z_new
                status = "primal_infeasible"
                break
        z = z_new
        it += 1
    return z, status, it, it * beta / st.gamma


def _realtime(
    net: DualNetwork, z: np.ndarray, st: DNNSettings
) -> tuple[np.ndarray, str, int, float]:
    if z.size == 0:
        return z, "realtime", 0, st.window
    res = solve_ivp(
        lambda _t, v: net.field(v, st.gamma),
        (0.0, st.window),
        z,
        method="LSODA",
        jac=lambda _t, v: net.jacobian(v, st.gamma),
        rtol=st.rtol,
        atol=st.atol,
    )
    if not res.success:
        return res.y[:, -1], "integration_failed", int(res.nfev), float(res.t[-1])
    return res.y[:, -1], "realtime", int(res.nfev), st.window


def dnn_solve_problem(
    problem: qpsolvers.Problem,
    initvals: np.ndarray | None = None,
    verbose: bool = False,
    **settings: Any,
) -> qpsolvers.Solution:
    """Solve a strictly convex QP with the simplified dual network of [21].

    Parameters
    ----------
    problem :
        A qpsolvers problem with ``P ≻ 0`` (a semidefinite ``P`` is
        regularized).
    initvals :
        Accepted for the qpsolvers signature; not used (``x`` is an output).
    verbose :
        Log a one-line summary at INFO level.
    **settings :
        See :class:`DNNSettings`: ``mode``, ``eps_abs``, ``eps_rel``,
        ``max_iter``, ``time_limit`` (s), ``gamma`` (1/s), ``window`` (s),
        ``rtol``, ``atol``, ``init_z``, ``init_z_box``, ``init_y`` (used
        with ``equality="rows"`` only), ``equality``, ``init_state``.

    Returns
    -------
    :
        Solution with ``x, y, z, z_box`` and ``extras``: ``status``
        (``solved``, ``realtime``, ``max_iter``, ``time_limit``,
        ``primal_infeasible``, ``dual_infeasible``, ``nonfinite``,
        ``integration_failed``), ``iterations`` (Euler steps, or right-hand-side
        evaluations in real-time mode), ``pseudo_time`` (s), ``e_inf``
        (‖ż/γ‖∞ at the end), the three residuals, ``regularization``,
        ``equality`` and ``state`` (the network's state ``z`` at the end, to
        pass back as ``init_state``).
    """
    del initvals  # the state of the network is z only
    t_start = time.perf_counter()
    st = DNNSettings.from_kwargs(settings)
    qp = to_dense(problem)
    net_qp = fold_equalities(qp) if st.equality == "rows" and qp.b.shape[0] > 0 else qp
    z = _initial_state(qp, net_qp, st)
    with np.errstate(all="ignore"):
        net = DualNetwork.build(net_qp)
        t_build = time.perf_counter()
        if st.mode == "converged":
            z, status, iters, pseudo_time = _converged(net_qp, net, z, st, t_start)
        else:
            z, status, iters, pseudo_time = _realtime(net, z, st)
        x, lam = net.output(z)
    finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(z)) and np.all(np.isfinite(lam)))
    state = None
    sol = qpsolvers.Solution(problem)
    if not finite:
        status = "nonfinite"
        prim = dual = gap = e_inf = math.inf
    else:
        state = z.copy()
        z = np.maximum(z, 0.0)
        prim, dual, gap = residuals(net_qp, x, lam, z)
        e_inf = float(np.max(np.abs(net.field(z, 1.0)), initial=0.0))
        if status not in ("solved", "realtime"):
            direction = np.concatenate([x, lam, z])
            status = infeasibility_status(net_qp, x, lam, z, direction) or status
        mi, me = qp.h.shape[0], qp.b.shape[0]
        if net_qp is not qp:
            lam = z[mi : mi + me] - z[mi + me :]
            z = z[:mi]
        sol.x, sol.y = x, lam
        sol.z, sol.z_box = split_duals(qp, z)
        sol.obj = float(0.5 * x @ qp.P @ x + qp.q @ x)
    sol.found = status in ("solved", "realtime")
    t_end = time.perf_counter()
    sol.build_time = t_build - t_start
    sol.solve_time = t_end - t_build
    sol.extras = {
        "status": status,
        "mode": st.mode,
        "iterations": int(iters),
        "pseudo_time": float(pseudo_time),
        "e_inf": e_inf,
        "primal_residual": float(prim),
        "dual_residual": float(dual),
        "duality_gap": float(gap),
        "regularization": float(net.regularization),
        "equality": st.equality,
        "state": state,
    }
    if verbose:
        logger.info("dnn: %s", sol.extras)
    return sol
