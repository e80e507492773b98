"""The RNN model (14) of the paper as a qpsolvers backend.

The network state is ``y = (x, λ, μ)`` and its error function is
``e(y) = P_rnn y + v`` of (12)-(13), with the third block read as
``e3 = ηh + l`` (the printed ``ηh + 1`` is a typesetting slip)::

    e1 = W x + q + Fᵀλ + Mᵀμ,   e2 = F x - g,
    e3 = φ_η(h - M x, μ) = η(s + μ - √(s² + μ²)) + (1-η) s₊ μ₊,   s = h - Mx.

The network (14) is ``S ẏ = -γ Υ(e)`` with ``Υ_i(e_i) = exp(κ e_i) - exp(-κ e_i)``
and ``S = ∂e/∂y`` (generalized Jacobian, choices in :mod:`._rnn_kernel`). In
qpsolvers' names ``W = P``, ``F = A``, ``g = b``, ``M = G`` and boxes are folded
into ``G``.

Residuals, as qpsolvers' :class:`~qpsolvers.Solution` computes them
(∞-norms, with ``z = μ₊``): primal ``max(‖Ax - b‖, ‖(Gx - h)₊‖)``, dual
``‖Px + q + Aᵀλ + Gᵀz‖``, duality gap ``|xᵀPx + qᵀx + bᵀλ + hᵀz|``.

Two modes (setting ``mode``):

``"converged"`` (default)
    Solves the QP to the residual tolerance ``eps_abs`` (default 1e-9), in
    two phases (:func:`._rnn_kernel.rnn_prox`).

    1. Damped semismooth Newton on ``e(y) = 0``: a step ``Δy = -α S⁻¹ e``
       is the explicit Euler step of length ``α/(2κγ)`` of the flow
       ``S ẏ = -γ Υ'(0) e``, which is (14) with its activation linearized
       at the equilibrium (``Υ'(0) = 2κ``); with ``α = 1`` it is the
       semismooth Newton step. ``α`` is chosen by Armijo backtracking on the
       merit ``½‖e‖²`` (the Lyapunov function of the paper's Theorem 1),
       non-monotone: against the largest merit of the last 10 steps, so that
       a step may cross the kinks of many rows at once.
       This phase is used while it is well posed, and left (without its
       result) as soon as ``P`` or a Schur complement of ``S`` is singular,
       the Newton step fails the line search or 50 steps have not converged.
    2. Otherwise, a proximal-point loop as in FBstab
       (https://github.com/dliaomcp/fbstab): from the initial state, each
       outer iteration solves the regularized system ``e_σ(y; ȳ) = 0``
       (``σ_x(x - x̄)`` added to ``e1``, ``-σ(λ - λ̄)`` to ``e2`` and
       ``σ(μ - μ̄)`` to the slack in ``e3``; σ starts at ``sigma``, default
       1e-8, and adapts: ×10 after a subproblem whose Newton steps failed the
       line search, ×0.1 after a well-solved one, within ``[1e-2·sigma,
       1e-4·max(1, max P_jj)]``; σ_x starts at ``sigma_primal``, default
       3e-6, and keeps its ratio to σ) by the same damped Newton method
       (gradient steps ``-Sᵀe`` as a fallback), then sets ``ȳ ← y``. The
       regularized system has a unique
       root for every convex QP, so this converges for a semidefinite ``P``
       (LPs included), dependent or zero rows and non-unique multipliers. On
       an infeasible or unbounded problem the iterates diverge and their
       differences converge to a certificate; each outer step is tested as
       one (:mod:`.certificates`), giving ``primal_infeasible`` or
       ``dual_infeasible``.

    Rows ``0·x ≤ h_i`` with ``-eps_abs ≤ h_i ≤ 0`` (round-off right-hand
    sides) constrain nothing; their multiplier stays 0 and they are left out
    of the Newton system and the duality gap (``φ_η(h_i, μ_i) = 0`` would
    drive ``μ_i`` to infinity). Both phases stop as soon as the three
    residuals are below the tolerance. The gap is evaluated as the equal sum
    ``xᵀr_d - λᵀ(Ax - b) + zᵀ(h - Gx)`` of small terms, and its test keeps a
    margin for the round-off of the plain sum ``xᵀPx + qᵀx + bᵀλ + hᵀz``
    (a few ulps of the sum of the terms' magnitudes, at most half the
    tolerance), so that a caller evaluating it that way (qpsolvers) sees it
    below the tolerance too unless its terms are so large that their
    round-off alone exceeds it.

    Tiny QPs (at most ``TINY_N = 48`` variables and ``TINY_M = 160`` rows,
    :mod:`._rnn_tiny`) first take up to 6 Newton steps on the same
    equilibrium with the exact projection (``η = 0``): primal-dual
    active-set steps, each the exact KKT solve of the rows it predicts
    active, in plain loops. The first state that passes the test above is
    the result (1-3 steps on most small MPC QPs, against 5-9 of phase 1).
    A problem they do not finish (a singular ``P``, dependent active rows,
    cycling, infeasibility) goes to the two phases above from the same start,
    so its result is the one it would have had without them.

``"realtime"``
    The paper's use: the network evolves for a pseudo-time window ``window``
    (default 0.01 s) from its previous state, with γ = 100, κ = 3, η = 0.95.
    Integrator: along any solution of (14) on which ``S`` is nonsingular,
    ``ė = S ẏ = -γ Υ(e)``, i.e. ``ė_i = -2γ sinh(κ e_i)``, whose exact
    solution is ``e_i(t) = (2/κ) artanh(tanh(κ e_i(0)/2) exp(-2κγ t))``. So the
    state at the end of a sub-interval is the root of ``e(y) = ê(t)``, which
    is computed by semismooth Newton started from the state at the start of the
    sub-interval (continuation) to ``‖e(y) - ê(t)‖∞ ≤ 1e-12 + 1e-8‖ê - e(y₀)‖∞``.
    There is no time-discretization error at all (the error is the Newton
    residual), the exponential activation is integrated exactly and the
    stiffness (rate ``2κγ = 600 s⁻¹`` and more for large ``e``) costs nothing.
    For a strictly convex QP, ``e(y) = r`` has a unique root for each ``r``
    (a strongly monotone inclusion), so the root found is the state of the
    flow; the window is split in halves (up to ``max_substeps``) whenever the
    Newton solve from the previous sub-interval's state fails. This mode
    follows the network's own ``e`` (no proximal term, every row kept); an
    infeasible problem shows as a window that cannot be followed
    (``stalled``) or, where the final state or step is one, as a
    certificate.

A converged-mode call is one compiled call
(:func:`._rnn_kernel.rnn_converged_call`: cleanup of the start, the proximal
centre, the solve and ``z = μ₊``), with the inputs checked and converted once
in Python (:func:`._dense.to_dense` takes dense float64 C-contiguous arrays
without a copy) and the solution's extras built from one read of the kernel's
info array.

Both modes run with one BLAS thread (:mod:`._blas`) on all but small problems:
a Newton step makes many small BLAS/LAPACK calls, which OpenBLAS' threads slow
down on a loaded machine.

Warm start (both modes): ``initvals`` gives ``x``, settings ``init_y`` and
``init_z`` (and ``init_z_box``) give ``λ`` and ``μ`` in qpsolvers' sign and
shape conventions. Missing parts start at zero.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import qpsolvers

from ._blas import blas_known_single, single_threaded_blas
from ._dense import DenseQP, equilibrate, join_duals, residuals, split_duals, to_dense
from ._rnn_kernel import (
    INFO_ALPHA_SUM,
    INFO_DUAL,
    INFO_E_INF,
    INFO_FINITE,
    INFO_GAP,
    INFO_GRAD_STEPS,
    INFO_ITERS,
    INFO_OBJ,
    INFO_PRIM,
    INFO_PROX_ITERS,
    INFO_REG_P,
    INFO_REG_S,
    INFO_SIZE,
    INFO_STATUS,
    PHASE1_ITERS,
    ST_CONVERGED,
    ST_DUAL_INFEASIBLE,
    ST_MAX_ITER,
    ST_NONFINITE,
    ST_PRIMAL_INFEASIBLE,
    ST_STALLED,
    WORK_DIR,
    invalidate_cache,
    new_cache,
    phi_eta,
    rnn_converged_call,
    rnn_newton,
    work_size,
    zero_nonfinite,
)
from ._rnn_tiny import TINY_STEPS, is_tiny, rnn_tiny
from .certificates import infeasibility_status

logger = logging.getLogger(__name__)

_CACHE_SIZE = 8
_CACHE: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = {}


def _factor_cache(qp: DenseQP) -> tuple[np.ndarray, ...]:
    """The kernel's factor cache for the problem's sizes (a small LRU).

    Within one call the factors are always reused across Newton iterations.
    Across calls only with ``reuse``: otherwise :func:`solve_dense` marks every
    entry invalid first, so that a call is as stateless as any other solver's.

    The kernel validates every cached factor against a bitwise copy of the
    data it came from, so sharing one cache between problems of the same size
    is safe; the kernel holds the GIL, so calls from several threads do not
    interleave.
    """
    key = (qp.n, qp.b.shape[0], qp.h.shape[0])
    cache = _CACHE.pop(key, None)
    if cache is None:
        cache = new_cache(*key)
        if len(_CACHE) >= _CACHE_SIZE:
            del _CACHE[next(iter(_CACHE))]
    _CACHE[key] = cache
    return cache


def _solved_tiny(
    qp: DenseQP,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    work: np.ndarray,
    st: RNNSettings,
) -> bool:
    """True if the tiny path (:mod:`._rnn_tiny`) solved the QP (of :func:`is_tiny` size).

    The state ``(x, λ, μ)``, ``z`` and ``work``'s info are then its solution.
    """
    steps = min(TINY_STEPS, st.max_iter)
    return rnn_tiny(_qp_tuple(qp), x, lam, mu, z, work, _tolerance(qp, st), st.eta, steps)


def _kernel_cache(
    qp: DenseQP, cache: tuple[np.ndarray, ...] | None, st: RNNSettings
) -> tuple[np.ndarray, ...]:
    """The cache a kernel call uses: ``cache`` or the shared one, invalidated without reuse."""
    if cache is None:
        cache = _factor_cache(qp)
    if not st.reuse_factors:
        invalidate_cache(cache)
    return cache


def clear_cache() -> None:
    """Drop the factor caches of :func:`rnn_solve_problem`."""
    _CACHE.clear()


_STATUS = {
    ST_CONVERGED: "solved",
    ST_MAX_ITER: "max_iter",
    ST_STALLED: "stalled",
    ST_NONFINITE: "nonfinite",
    ST_PRIMAL_INFEASIBLE: "primal_infeasible",
    ST_DUAL_INFEASIBLE: "dual_infeasible",
}
_TIME_LIMIT = -1  # status code of a converged-mode solve cut by time_limit
#: Iteration limit of a solve without a time limit (and of real-time mode):
#: Newton steps, far more than the RHC QPs need (a few to 30).
DEFAULT_MAX_ITER = 200
#: Iteration limit of a converged-mode solve with a time limit and no
#: ``max_iter``: effectively none, the time limit binds.
_UNCAPPED = 2**62


@dataclass
class RNNSettings:
    """Settings of :func:`rnn_solve_problem` (all keyword settings).

    Attributes
    ----------
    mode : ``"converged"`` or ``"realtime"``.
    eps_abs : absolute tolerance on the primal, dual and gap residuals
        (converged mode).
    eps_rel : relative tolerance; the tolerance used is
        ``eps_abs + eps_rel·max(1, ‖q‖∞, ‖b‖∞, ‖h‖∞)``.
    max_iter : iteration limit (Newton steps in converged mode, per sub-interval
        in real-time mode). None (default): :data:`DEFAULT_MAX_ITER` without a
        time limit; with ``time_limit`` in converged mode, none (the time
        limit binds, as for the solvers that have one).
    time_limit : wall-time limit in s (converged mode), None for none.
    gamma : γ of (14), 1/s.
    kappa : κ of the activation Υ.
    eta : η of the NCP function φ_η, in (0, 1).
    window : pseudo-time integrated per call in real-time mode, s (the
        sampling interval τ).
    max_substeps : maximum number of window halvings in real-time mode.
    sigma : initial proximal weight σ of the multipliers in the second phase
        of the converged mode (same units as ``P``; adapted per subproblem,
        see the module docstring).
    sigma_primal : initial proximal weight σ_x of ``x`` in that phase (same
        units as ``P``); it follows σ's adaptation at the ratio
        ``sigma_primal / sigma``. Larger than σ by default: a weak primal
        weight lets ``x`` run far along the null space of a semidefinite
        ``P`` (LP-like problems), where the Newton steps then cross the kinks
        of many rows and are cut to tiny lengths; a weak dual weight lets the
        multipliers grow as far as they must (some problems need 1e8).
    scaling : number of Ruiz equilibration iterations applied before a
        converged-mode solve (0: none; the residuals are always those of the
        problem as given). Worth it on badly scaled data; the RHC QPs are
        well scaled and solve faster without.
    init_y, init_z, init_z_box : initial multipliers (warm start).
    reuse_factors : keep the Cholesky factor of P and the rows L⁻¹Gᵀ from one
        call to the next (what a session does): reused as they are while P and
        G stay bitwise equal, and while G is equal and P has moved only a
        little from the P they were made for (an MPC chain, where P = W
        depends on J(θ)), used as the *chord* of each Newton step, whose
        direction is then refined against the current P (see
        :mod:`._rnn_kernel`): the answer is that of a fresh solve to the
        tolerance, not bit for bit. Off by default, so that a plain call is as
        stateless as any other solver's and repeated solves of one instance
        are not flattered.
    """

    mode: str = "converged"
    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int | None = None
    time_limit: float | None = None
    gamma: float = 100.0
    kappa: float = 3.0
    eta: float = 0.95
    window: float = 0.01
    max_substeps: int = 10
    sigma: float = 1e-8
    sigma_primal: float = 3e-6
    scaling: int = 0
    reuse_factors: bool = False
    init_y: np.ndarray | None = None
    init_z: np.ndarray | None = None
    init_z_box: np.ndarray | None = None

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> RNNSettings:
        """Build settings from keyword settings, ignoring unknown keys with a log."""
        fields = cls.__dataclass_fields__
        if all(k in fields for k in kwargs):
            st = cls(**kwargs)
        else:
            known = {k: v for k, v in kwargs.items() if k in fields}
            for k in kwargs.keys() - known.keys():
                logger.debug("rnn: ignoring unknown setting %r", k)
            st = cls(**known)
        if st.mode != "converged" and st.mode != "realtime":
            raise qpsolvers.ParamError(
                f"rnn: mode must be 'converged' or 'realtime', not {st.mode!r}"
            )
        if not (st.sigma > 0.0 and st.sigma_primal > 0.0):
            raise qpsolvers.ParamError(
                f"rnn: sigma and sigma_primal must be > 0, got {st.sigma} and {st.sigma_primal}"
            )
        if not 0.0 < st.eta < 1.0:
            raise qpsolvers.ParamError(f"rnn: eta must be in (0, 1), got {st.eta}")
        if st.max_iter is None:
            timed = st.time_limit is not None and st.mode == "converged"
            st.max_iter = _UNCAPPED if timed else DEFAULT_MAX_ITER
        return st


_WARM_KEYS = ("init_y", "init_z", "init_z_box")
_NO_WARM = (None, None, None)
_SETTINGS_CACHE: dict[tuple, RNNSettings] = {}


def check_settings(kwargs: dict[str, Any]) -> tuple[RNNSettings, tuple[Any, Any, Any]]:
    """Checked settings without their warm-start arrays, and those arrays.

    The settings of a call are checked once per distinct set of (hashable)
    values and shared between the calls that pass the same ones; the returned
    object must not be modified.
    """
    if not kwargs:  # qpsolvers.solve_problem(problem, "rnn") without settings
        st = _SETTINGS_CACHE.get(())
        if st is None:
            st = _SETTINGS_CACHE[()] = RNNSettings.from_kwargs({})
        return st, _NO_WARM
    warm = (kwargs.get("init_y"), kwargs.get("init_z"), kwargs.get("init_z_box"))
    rest = {k: v for k, v in kwargs.items() if k not in _WARM_KEYS}
    try:
        key = tuple(sorted(rest.items()))
        st = _SETTINGS_CACHE.get(key)
    except TypeError:  # an unhashable value: checked at every call
        return RNNSettings.from_kwargs(rest), warm
    if st is None:
        st = RNNSettings.from_kwargs(rest)
        if len(_SETTINGS_CACHE) < 256:
            _SETTINGS_CACHE[key] = st
    return st, warm


def flow_target(e0: np.ndarray, t: float, gamma: float, kappa: float) -> np.ndarray:
    """Exact solution of ``ė = -γ(exp(κe) - exp(-κe))`` after pseudo-time ``t``.

    Parameters
    ----------
    e0 :
        Error at time 0.
    t :
        Pseudo-time, s.
    gamma, kappa :
        γ (1/s) and κ of (14).

    Returns
    -------
    :
        ``e(t) = (2/κ) artanh(tanh(κ e0 / 2) exp(-2κγ t))``.
    """
    r = math.exp(-2.0 * kappa * gamma * t)
    th = np.tanh(0.5 * kappa * e0) * r
    np.clip(th, -1.0 + 1e-16, 1.0 - 1e-16, out=th)
    return (2.0 / kappa) * np.arctanh(th)


def error_function(
    qp: DenseQP, x: np.ndarray, lam: np.ndarray, mu: np.ndarray, eta: float
) -> np.ndarray:
    """The error ``e = P_rnn y + v`` of (13), stacked ``(e1, e2, e3)``."""
    e1 = qp.P @ x + qp.q + qp.A.T @ lam + qp.G.T @ mu
    e2 = qp.A @ x - qp.b
    e3 = np.empty_like(mu)
    phi_eta(qp.h - qp.G @ x, mu, eta, e3)
    return np.concatenate([e1, e2, e3])


def _start_vector(v: Any, size: int) -> np.ndarray:
    """A new float64 vector of ``size`` entries from ``v`` (zeros for None)."""
    if v is None or size == 0:
        return np.zeros(size)
    if type(v) is np.ndarray and v.dtype == np.float64 and v.shape == (size,):
        return v.copy()  # the common case, without np.array's conversion and reshape
    out = np.array(v, dtype=np.float64).reshape(-1)
    if out.shape[0] != size:
        raise qpsolvers.ParamError(f"rnn: initial values of shape {np.shape(v)}, need ({size},)")
    return out


def _start_arrays(
    qp: DenseQP, initvals: Any, warm: tuple[Any, Any, Any], clip: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, λ, μ)`` to start from, new arrays (non-finite entries not yet zeroed:
    the converged mode's compiled call does that).

    ``warm = (init_y, init_z, init_z_box)`` in qpsolvers' conventions. ``clip``
    False: the negative entries of ``μ`` are left for the caller to clip (the
    converged mode's compiled call does).
    """
    x = _start_vector(initvals, qp.q.shape[0])
    lam = _start_vector(warm[0], qp.b.shape[0])
    mu = join_duals(qp, warm[1], warm[2], clip)
    return x, lam, mu


def _tolerance(qp: DenseQP, st: RNNSettings) -> float:
    if st.eps_rel <= 0.0:
        return st.eps_abs
    scale = 1.0
    for v in (qp.q, qp.b, qp.h):
        if v.size:
            scale = max(scale, float(np.max(np.abs(v))))
    return st.eps_abs + st.eps_rel * scale


def _qp_tuple(qp: DenseQP) -> tuple[np.ndarray, ...]:
    return (qp.P, qp.q, qp.A, qp.b, qp.G, qp.h)


def _run_converged(
    qp: DenseQP,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    work: np.ndarray,
    st: RNNSettings,
    cache: tuple[np.ndarray, ...],
    unscale: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None,
) -> None:
    """The converged mode: :func:`._rnn_kernel.rnn_converged_call` on ``work``.

    ``(x, λ, μ)`` hold the initial state (not yet cleaned of non-finite
    entries) and are updated in place; ``z`` receives ``μ₊`` and ``work``
    (:func:`._rnn_kernel.work_size`) the info array, direction and proximal
    centre. ``unscale``: the kernel's read-only ones of these sizes, if the
    caller keeps them (:func:`_unit_scale` otherwise).
    """
    n, me = qp.q.shape[0], qp.b.shape[0]
    tol = st.eps_abs if st.eps_rel <= 0.0 else _tolerance(qp, st)
    if st.scaling > 0:
        zero_nonfinite(x, lam, mu)  # before scaling, as the unscaled start (μ < 0: the kernel)
        data_qp, d, e_a, e_g, c = equilibrate(qp, st.scaling)
        x /= d
        lam *= c / e_a
        mu *= c / e_g
        unscale = (1.0 / d, 1.0 / e_a, 1.0 / e_g, 1.0 / c)
        for v in unscale[:3]:
            v.flags.writeable = False  # one compiled signature with the unscaled case
    else:
        data_qp = qp
        if unscale is None:
            unscale = _unit_scale(n, me, mu.shape[0])
    data = (data_qp.P, data_qp.q, data_qp.A, data_qp.b, data_qp.G, data_qp.h)
    sigma, sigma_x, eta = st.sigma, st.sigma_primal, st.eta
    if st.time_limit is None:
        rnn_converged_call(
            data, x, lam, mu, z, work, sigma, sigma_x, eta, tol, st.max_iter, True, cache, unscale
        )
    else:
        start = time.perf_counter()
        deadline = start + st.time_limit
        chunk = _first_chunk(qp, st.time_limit)
        iters = 0
        first = True
        while True:
            # resumed where it stopped (the kernel carries its whole state
            # over), so the iterates do not depend on the chunks (up to BLAS
            # round-off), which are sized to about a quarter of the time left
            budget = min(iters + chunk, st.max_iter)
            rnn_converged_call(
                data, x, lam, mu, z, work, sigma, sigma_x, eta, tol, budget, first, cache, unscale
            )
            first = False
            iters = int(work[INFO_ITERS])
            if work[INFO_STATUS] != ST_MAX_ITER or iters >= st.max_iter:
                break
            now = time.perf_counter()
            if now > deadline:
                work[INFO_STATUS] = _TIME_LIMIT
                break
            per_iter = (now - start) / max(iters, 1.0)
            chunk = int(min(max(0.25 * (deadline - now) / max(per_iter, 1e-9), 5), 10**6))
    if st.scaling > 0:
        m = n + me + mu.shape[0]
        direction = work[WORK_DIR : WORK_DIR + m]
        x *= d
        lam *= e_a / c
        mu *= e_g / c
        direction[:n] *= d
        direction[n : n + me] *= e_a
        direction[n + me :] *= e_g
        work[INFO_OBJ] /= c
        np.maximum(mu, 0.0, out=z)


#: Pessimistic arithmetic rate for the first chunk of a timed solve [flop/s].
_FLOP_RATE = 2e8


_FIRST_CHUNK: dict[tuple[int, int, float], int] = {}


def _first_chunk(qp: DenseQP, time_limit: float) -> int:
    """:func:`_chunk_for` of the problem's sizes (cached: it runs every timed solve)."""
    key = (qp.q.shape[0], qp.b.shape[0] + qp.h.shape[0], time_limit)
    chunk = _FIRST_CHUNK.get(key)
    if chunk is None:
        chunk = _chunk_for(*key)
        if len(_FIRST_CHUNK) < 256:
            _FIRST_CHUNK[key] = chunk
    return chunk


def _chunk_for(n: int, m: int, time_limit: float) -> int:
    """Newton steps of a timed solve's first kernel call (5 to 50).

    As many as take at most a tenth of ``time_limit`` at a pessimistic rate
    (a Cholesky factor of ``P`` and a Schur complement of every row, per
    step): the RHC QPs then finish in one call, a large problem still checks
    its time every few steps.
    """
    flops = n**3 / 3.0 + n * n * m + n * m * min(m, n) + 1.0
    return int(min(max(0.1 * time_limit * _FLOP_RATE / flops, 5), PHASE1_ITERS))


_UNIT: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}


def _unit_scale(n: int, me: int, mi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The ``unscale`` argument of the kernel without scaling (read-only ones, shared)."""
    key = (n, me, mi)
    u = _UNIT.get(key)
    if u is None:
        ones = [np.ones(k) for k in key]
        for v in ones:
            v.flags.writeable = False
        u = (ones[0], ones[1], ones[2], 1.0)
        if len(_UNIT) < 64:
            _UNIT[key] = u
    return u


def _run_realtime(
    qp: DenseQP,
    x: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    st: RNNSettings,
    cache: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray, float, int]:
    n, me = qp.n, qp.b.shape[0]
    mi = qp.h.shape[0]
    info = np.zeros(INFO_SIZE)
    direction = np.zeros(n + me + mi)
    t = 0.0
    dt = st.window
    min_dt = st.window / 2.0**st.max_substeps
    iters = 0
    substeps = 0
    status = ST_CONVERGED
    while t < st.window * (1.0 - 1e-12):
        dt = min(dt, st.window - t)
        e0 = error_function(qp, x, lam, mu, st.eta)
        if not np.all(np.isfinite(e0)):
            status = ST_NONFINITE
            break
        target = flow_target(e0, dt, st.gamma, st.kappa)
        tol = 1e-12 + 1e-8 * float(np.max(np.abs(target - e0), initial=0.0))
        xs, ls, ms = x.copy(), lam.copy(), mu.copy()
        info[INFO_ITERS] = 0
        rnn_newton(
            _qp_tuple(qp), (xs, ls, ms), (target[:n], target[n : n + me], target[n + me :]),
            st.eta, tol, min(st.max_iter, 30), info, direction, cache,
        )  # fmt: skip
        iters += int(info[INFO_ITERS])
        if info[INFO_STATUS] == ST_CONVERGED:
            x[:], lam[:], mu[:] = xs, ls, ms
            t += dt
            substeps += 1
            dt *= 2.0
        elif dt > min_dt:
            dt *= 0.5
        else:
            # the flow cannot be followed (e.g. an infeasible problem, where e
            # cannot decay): keep the best effort and end the window
            if np.all(np.isfinite(xs)) and np.all(np.isfinite(ms)):
                x[:], lam[:], mu[:] = xs, ls, ms
            status = ST_STALLED
            break
    info[INFO_STATUS] = status
    info[INFO_ITERS] = iters
    e = error_function(qp, x, lam, mu, st.eta)
    info[INFO_E_INF] = float(np.max(np.abs(e), initial=0.0))
    return info, direction, t, substeps


#: The info slots :func:`solve_dense` reads (0 to INFO_PROX_ITERS).
_INFO_READ = 1 + max(
    INFO_STATUS, INFO_ITERS, INFO_ALPHA_SUM, INFO_E_INF, INFO_PRIM, INFO_DUAL, INFO_GAP,
    INFO_REG_P, INFO_REG_S, INFO_GRAD_STEPS, INFO_OBJ, INFO_FINITE, INFO_PROX_ITERS,
)  # fmt: skip

#: Problems with at least this many variables, or this many entries in
#: ``[A; G]``, run with one BLAS thread (:mod:`._blas`). Smaller ones (the RHC
#: QPs, solved in about 0.1 ms) skip the switch, whose few microseconds would
#: show in their solve time.
_SINGLE_THREAD_N = 64
_SINGLE_THREAD_NM = 16_384
_NO_SWITCH = contextlib.nullcontext()


def _blas_threads(n: int, m: int) -> contextlib.AbstractContextManager:
    """One BLAS thread for a problem of ``n`` variables and ``m`` rows, or no switch."""
    if (n >= _SINGLE_THREAD_N or n * m >= _SINGLE_THREAD_NM) and not blas_known_single():
        return single_threaded_blas()
    return _NO_SWITCH


def rnn_solve_problem(
    problem: qpsolvers.Problem,
    initvals: np.ndarray | None = None,
    verbose: bool = False,
    **settings: Any,
) -> qpsolvers.Solution:
    """Solve a convex QP with the RNN model (14) (qpsolvers backend signature).

    Parameters
    ----------
    problem :
        Any convex qpsolvers problem (dense or sparse, boxes allowed).
    initvals :
        Initial primal state ``x``.
    verbose :
        Log a one-line summary at INFO level.
    **settings :
        See :class:`RNNSettings`: ``mode`` (``"converged"`` | ``"realtime"``),
        ``eps_abs``, ``eps_rel``, ``max_iter``, ``time_limit`` (s), ``gamma``
        (1/s), ``kappa``, ``eta``, ``window`` (s), ``max_substeps``,
        ``sigma``, ``sigma_primal``, ``scaling``, ``reuse_factors``, ``init_y``,
        ``init_z``, ``init_z_box``.

    Returns
    -------
    :
        Solution with ``x``, ``y``, ``z``, ``z_box`` and ``extras``:
        ``status`` (``solved``, ``realtime``, ``max_iter``, ``time_limit``,
        ``stalled``, ``primal_infeasible``, ``dual_infeasible``,
        ``nonfinite``), ``iterations``, ``pseudo_time`` (s), ``e_inf``
        (final ‖e‖∞), ``primal_residual``, ``dual_residual``, ``duality_gap``,
        ``mode``, ``substeps``, ``regularization``, ``gradient_steps``,
        ``prox_iterations`` (outer iterations of the proximal phase).
        ``found`` is True iff the status is ``solved`` (converged mode) or
        ``realtime`` (real-time window integrated accurately).
    """
    t_start = time.perf_counter()
    st, warm = check_settings(settings)
    qp = to_dense(problem)
    return solve_dense(problem, qp, initvals, warm, st, None, t_start, verbose)


def solve_dense(
    problem: qpsolvers.Problem,
    qp: DenseQP,
    initvals: Any,
    warm: tuple[Any, Any, Any],
    st: RNNSettings,
    cache: tuple[np.ndarray, ...] | None,
    t_start: float,
    verbose: bool = False,
    work: np.ndarray | None = None,
    unscale: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None,
) -> qpsolvers.Solution:
    """The solve of :func:`rnn_solve_problem` once its inputs are checked.

    For callers that keep the checked parts across calls (a session).

    Parameters
    ----------
    problem :
        The problem the solution is for.
    qp :
        Its dense form (:func:`to_dense`).
    initvals, warm :
        Initial ``x`` and ``(init_y, init_z, init_z_box)`` (None: zero).
    st :
        Checked settings (their ``init_*`` fields are not read).
    cache :
        A factor cache of the problem's sizes (:func:`._rnn_kernel.new_cache`),
        or None for the shared one of :func:`_factor_cache` (looked up only if
        a kernel runs: not for a QP the tiny path solves); with
        ``st.reuse_factors`` False it is invalidated before the kernel runs.
    t_start :
        ``time.perf_counter()`` at the start of the call [s] (for
        ``build_time``).
    verbose :
        Log a one-line summary at INFO level.
    work, unscale :
        Converged mode: a kernel work array of the problem's sizes
        (:func:`._rnn_kernel.work_size`; overwritten) and the read-only ones
        of :func:`_unit_scale`, kept by the caller across calls (None: new
        ones / the shared ones).
    """
    if st.mode != "converged":
        cache = _kernel_cache(qp, cache, st)
        return _solve_realtime(problem, qp, initvals, warm, st, cache, t_start, verbose)
    n, me, mi = qp.q.shape[0], qp.b.shape[0], qp.h.shape[0]
    x, lam, mu = _start_arrays(qp, initvals, warm, clip=False)  # the kernel clips μ
    z = np.empty(mi)
    size = work_size(n, me, mi)
    if work is None or work.shape[0] != size:
        work = np.empty(size)
    t_build = time.perf_counter()
    if not (is_tiny(n, me + mi) and _solved_tiny(qp, x, lam, mu, z, work, st)):
        cache = _kernel_cache(qp, cache, st)
        with _blas_threads(n, me + mi):
            _run_converged(qp, x, lam, mu, z, work, st, cache, unscale)
    # one conversion of the info slots read here to Python floats (instead of
    # a float() of each numpy scalar)
    info = work[:_INFO_READ].tolist()
    code = int(info[INFO_STATUS])
    status = "time_limit" if code == _TIME_LIMIT else _STATUS[code]
    # the kernel's final state is the returned state
    finite = code != ST_NONFINITE and info[INFO_FINITE] == 1.0
    sol = qpsolvers.Solution(problem)
    if finite:
        # residuals (with z = μ₊) and objective of the final state, computed
        # by the kernel at its last residual evaluation
        prim, dual, gap, e_inf = info[INFO_PRIM], info[INFO_DUAL], info[INFO_GAP], info[INFO_E_INF]
        sol.obj = info[INFO_OBJ]
        sol.x = x
        sol.y = lam
        sol.z, sol.z_box = split_duals(qp, z, copy=False)  # z is this call's own array
    else:
        status = "nonfinite"
        prim = dual = gap = e_inf = math.inf
    sol.found = status == "solved"
    t_end = time.perf_counter()
    sol.build_time = t_build - t_start
    sol.solve_time = t_end - t_build
    sol.extras = {
        "status": status,
        "mode": "converged",
        "iterations": int(info[INFO_ITERS]),
        "pseudo_time": info[INFO_ALPHA_SUM] / (2.0 * st.kappa * st.gamma),
        "e_inf": e_inf,
        "primal_residual": prim,
        "dual_residual": dual,
        "duality_gap": gap,
        "substeps": 0,
        "regularization": max(info[INFO_REG_P], info[INFO_REG_S]),
        "gradient_steps": int(info[INFO_GRAD_STEPS]),
        "prox_iterations": int(info[INFO_PROX_ITERS]),
    }
    if verbose:
        logger.info("rnn: %s", sol.extras)
    return sol


def _solve_realtime(
    problem: qpsolvers.Problem,
    qp: DenseQP,
    initvals: Any,
    warm: tuple[Any, Any, Any],
    st: RNNSettings,
    cache: tuple[np.ndarray, ...],
    t_start: float,
    verbose: bool,
) -> qpsolvers.Solution:
    """:func:`solve_dense` in real-time mode (same arguments)."""
    x, lam, mu = _start_arrays(qp, initvals, warm)
    zero_nonfinite(x, lam, mu)
    t_build = time.perf_counter()
    with _blas_threads(qp.n, qp.b.shape[0] + qp.h.shape[0]):
        info, direction, pseudo_time, substeps = _run_realtime(qp, x, lam, mu, st, cache)
    code = int(info[INFO_STATUS])
    status = "realtime" if code == ST_CONVERGED else _STATUS[code]
    finite = code != ST_NONFINITE and bool(np.isfinite(x.sum() + lam.sum() + mu.sum()))
    if not finite:
        status = "nonfinite"
    if status != "realtime":
        # a plain Newton step is no certificate, but the real-time state of
        # an infeasible problem diverges along one (the converged mode tests
        # its proximal steps for certificates itself)
        status = infeasibility_status(qp, x, lam, mu, direction) or status
    sol = qpsolvers.Solution(problem)
    sol.found = status == "realtime"
    if finite:
        z = np.maximum(mu, 0.0)
        prim, dual, gap = residuals(qp, x, lam, z)
        sol.obj = float(0.5 * x @ qp.P @ x + qp.q @ x)
        sol.x = x
        sol.y = lam
        sol.z, sol.z_box = split_duals(qp, z, copy=False)
        e_inf = float(info[INFO_E_INF])
    else:
        prim = dual = gap = e_inf = math.inf
    t_end = time.perf_counter()
    sol.build_time = t_build - t_start
    sol.solve_time = t_end - t_build
    sol.extras = {
        "status": status,
        "mode": st.mode,
        "iterations": int(info[INFO_ITERS]),
        "pseudo_time": float(pseudo_time),
        "e_inf": e_inf,
        "primal_residual": float(prim),
        "dual_residual": float(dual),
        "duality_gap": float(gap),
        "substeps": substeps,
        "regularization": float(max(info[INFO_REG_P], info[INFO_REG_S])),
        "gradient_steps": int(info[INFO_GRAD_STEPS]),
        "prox_iterations": int(info[INFO_PROX_ITERS]),
    }
    if verbose:
        logger.info("rnn: %s", sol.extras)
    return sol


class RNNWorkspace:
    """Checked settings, a factor cache and kernel buffers kept from one solve to the next.

    What a session holds: :meth:`solve` skips the settings check and the
    shared cache's lookup of :func:`rnn_solve_problem`, its factors are this
    workspace's own (used across calls only with ``reuse_factors``), and the
    converged mode's work array (info, direction, proximal centre) and
    read-only unit scaling are allocated once per problem size, not per step.

    Parameters
    ----------
    settings :
        Keyword settings of :func:`rnn_solve_problem` (``init_*`` ignored).
    """

    def __init__(self, settings: dict[str, Any]) -> None:
        self.settings, _ = check_settings(settings)
        self._cache: tuple[np.ndarray, ...] | None = None
        self._work: np.ndarray | None = None
        self._unscale: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self._sizes = (0, 0, 0)

    def solve(
        self,
        problem: qpsolvers.Problem,
        initvals: np.ndarray | None = None,
        warm: tuple[Any, Any, Any] = (None, None, None),
    ) -> qpsolvers.Solution:
        """Solve ``problem`` from ``initvals`` and ``warm = (init_y, init_z, init_z_box)``."""
        t_start = time.perf_counter()
        qp = to_dense(problem)
        sizes = (qp.n, qp.b.shape[0], qp.h.shape[0])
        if self._cache is None or sizes != self._sizes:
            self._cache = new_cache(*sizes)
            self._work = np.empty(work_size(*sizes))
            self._unscale = _unit_scale(*sizes)
            self._sizes = sizes
        return solve_dense(
            problem, qp, initvals, warm, self.settings, self._cache, t_start,
            work=self._work, unscale=self._unscale,
        )  # fmt: skip
