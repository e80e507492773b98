"""Small MPC QPs from outside the RHC loop: walking, balancing and quadrotor MPC.

Condensed linear MPC, the form in which an embedded controller hands a QP to a
dense solver. For a discrete linear model ``x⁺ = A_d x + B_d u`` over ``N``
steps, the predicted states are ``X = S_x x0 + S_u U`` and each problem is::

    minimize ½ Uᵀ(S_uᵀ Q̄ S_u + R̄)U + (S_uᵀ Q̄ (S_x x0 - X_ref))ᵀU
    subject to C S_u U ≤ d - C S_x x0     (state constraints, rows of G)
               lb ≤ U ≤ ub                (input limits, box)

with ``Q̄``, ``R̄`` block diagonal. The systems (SI units):

- ``lipm``: walking robot, linear inverted pendulum (cart-table) model per
  horizontal axis, state ``(c, ċ, c̈)`` of the centre of mass [m, m/s, m/s²],
  input the jerk [m/s³], sampling 0.1 s, CoM height 0.8 m; the ZMP
  ``c - (z_c/g) c̈`` tracks a footstep staircase and stays within ±0.1 m
  (x) and ±0.05 m (y) of it; both axes, ``2N`` variables;
- ``cartpole``: inverted pendulum on a cart linearized upright (cart 1 kg,
  pole 0.1 kg, 0.5 m), state ``(p, θ, ṗ, θ̇)`` [m, rad, m/s, rad/s], force
  input ±10 N, sampling 0.02 s, ``|p| ≤ 1`` m and ``|θ| ≤ 0.5`` rad,
  balancing from a tilted start; ``N`` variables;
- ``quadrotor``: quadrotor linearized at hover (0.5 kg, arm 0.17 m), 12
  states (position, attitude, their rates), 4 rotor thrust deviations
  within ``[-m g/4, 3 m g/4]`` N, sampling 0.05 s, tilt angles ≤ 0.5 rad and
  altitude ≥ -1.5 m of the hover point, flying to the origin from an offset;
  ``4N`` variables.

Horizons stay within a few time constants of the slowest mode (2 s for the
cart-pole, 10 s for walking): beyond, condensing an unstable or integrating
model gives matrices no solver handles at 1e-6. Every problem has 16-400
variables. The set is seeded and rebuilt on every
call (no files)::

    python problems/small_mpc.py            # sizes and a PIQP check of each
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import qpsolvers
from scipy.linalg import expm

logger = logging.getLogger(__name__)

GRAVITY = 9.81  # m/s²


@dataclass(frozen=True)
class LinearModel:
    """A discrete linear model with its MPC weights and limits.

    Attributes
    ----------
    A, B : ``x⁺ = A x + B u``.
    Q, R : diagonal stage weights of the state error and the input.
    C, d : state constraints ``C x ≤ d`` at every predicted step (may be empty).
    u_min, u_max : input limits.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    C: np.ndarray
    d: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray


def discretize(Ac: np.ndarray, Bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization with sampling ``dt`` [s]."""
    nx, nu = Bc.shape
    M = np.zeros((nx + nu, nx + nu))
    M[:nx, :nx] = Ac
    M[:nx, nx:] = Bc
    E = expm(M * dt)
    return E[:nx, :nx], E[:nx, nx:]


def condense(
    model: LinearModel, x0: np.ndarray, x_ref: np.ndarray, horizon: int
) -> qpsolvers.Problem:
    """The condensed QP of ``model`` over ``horizon`` steps from ``x0``.

    Parameters
    ----------
    model : the system.
    x0 : initial state.
    x_ref : reference states, shape ``(horizon, nx)``.
    horizon : number of predicted steps ``N``.
    """
    A, B = model.A, model.B
    nx, nu = B.shape
    N = horizon
    Sx = np.zeros((N * nx, nx))
    Su = np.zeros((N * nx, N * nu))
    power = np.eye(nx)
    for k in range(N):
        power = A @ power
        Sx[k * nx : (k + 1) * nx] = power
    for k in range(N):
        block = B
        for i in range(k, N):
            Su[i * nx : (i + 1) * nx, k * nu : (k + 1) * nu] = block
            block = A @ block
    Qb = np.tile(model.Q, N)
    Rb = np.tile(model.R, N)
    free = Sx @ x0 - x_ref.reshape(-1)
    P = Su.T @ (Qb[:, None] * Su) + np.diag(Rb)
    P = 0.5 * (P + P.T)
    q = Su.T @ (Qb * free)
    G = h = None
    if model.C.shape[0] > 0:
        Cb = np.kron(np.eye(N), model.C)
        G = np.ascontiguousarray(Cb @ Su)
        h = np.tile(model.d, N) - Cb @ (Sx @ x0)
    lb = np.tile(model.u_min, N)
    ub = np.tile(model.u_max, N)
    return qpsolvers.Problem(P, q, G, h, None, None, lb, ub)


def lipm_axis(dt: float = 0.1, z_c: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cart-table model of one axis: ``(A, B, zmp row)`` with the jerk as input."""
    A = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([[dt**3 / 6], [dt**2 / 2], [dt]])
    zmp = np.array([1.0, 0.0, -z_c / GRAVITY])
    return A, B, zmp


def lipm_problem(horizon: int, phase: int, half_width: tuple[float, float]) -> qpsolvers.Problem:
    """Walking MPC over ``horizon`` steps of 0.1 s, both axes, footsteps every 0.8 s.

    Parameters
    ----------
    horizon : number of steps ``N``.
    phase : sample index within the gait where the horizon starts.
    half_width : ZMP margin around the footstep [m], x and y.
    """
    A1, B1, zmp = lipm_axis()
    A = np.kron(np.eye(2), A1)
    B = np.kron(np.eye(2), B1)
    Z = np.kron(np.eye(2), zmp[None, :])  # ZMP of both axes, (2, 6)
    steps = np.arange(phase + 1, phase + horizon + 1)
    foot = steps // 8  # a step every 0.8 s
    zx = 0.2 * foot  # 0.2 m strides
    zy = 0.1 * np.where(foot % 2 == 0, 1.0, -1.0)  # feet ±0.1 m apart
    x0 = np.array([0.2 * (phase // 8), 0.2 / 0.8, 0.0, 0.1 * (0.5 - (phase % 8) / 8), 0.0, 0.0])
    # cost on the ZMP error and the CoM velocity error, through a state weight:
    # the ZMP is linear in the state, so its error is tracked by C-rows in G and
    # by the weight on a reference state whose ZMP is the footstep
    Q = np.array([1.0, 1.0, 1e-2, 1.0, 1.0, 1e-2])
    R = np.array([1e-4, 1e-4])
    ref = np.zeros((horizon, 6))
    ref[:, 0] = zx
    ref[:, 1] = 0.2 / 0.8
    ref[:, 3] = zy
    hw = np.array(half_width)
    C = np.vstack([Z, -Z])
    model = LinearModel(A, B, Q, R, C, np.zeros(4), np.full(2, -np.inf), np.full(2, np.inf))
    problem = condense(model, x0, ref, horizon)
    # footstep-dependent ZMP bounds: Z x_k ≤ z_k + hw and -Z x_k ≤ -z_k + hw
    centre = np.stack([zx, zy], axis=1)
    d = np.concatenate([centre + hw, -centre + hw], axis=1).reshape(-1)
    problem.h = problem.h + d
    problem.lb = problem.ub = None
    return problem


def cartpole_model(dt: float = 0.02) -> LinearModel:
    """Inverted pendulum on a cart, linearized upright, ZOH at ``dt`` [s]."""
    mc, mp, ell = 1.0, 0.1, 0.5
    Ac = np.zeros((4, 4))
    Ac[0, 2] = Ac[1, 3] = 1.0
    Ac[2, 1] = -mp * GRAVITY / mc
    Ac[3, 1] = (mc + mp) * GRAVITY / (mc * ell)
    Bc = np.array([[0.0], [0.0], [1.0 / mc], [-1.0 / (mc * ell)]])
    A, B = discretize(Ac, Bc, dt)
    C = np.vstack([np.eye(4)[:2], -np.eye(4)[:2]])
    return LinearModel(
        A, B, np.array([10.0, 100.0, 1.0, 1.0]), np.array([0.1]), C,
        np.array([1.0, 0.5, 1.0, 0.5]), np.array([-10.0]), np.array([10.0]),
    )  # fmt: skip


def quadrotor_model(dt: float = 0.05) -> LinearModel:
    """Quadrotor linearized at hover, rotor thrust deviations as inputs, ZOH at ``dt`` [s]."""
    m, arm, inertia = 0.5, 0.17, np.array([3.2e-3, 3.2e-3, 5.5e-3])
    yaw_coef = 0.016  # rotor drag torque per thrust, m
    Ac = np.zeros((12, 12))
    Ac[0:3, 6:9] = np.eye(3)  # position ← velocity
    Ac[3:6, 9:12] = np.eye(3)  # attitude ← body rates
    Ac[6, 4] = GRAVITY  # ẍ = g θ
    Ac[7, 3] = -GRAVITY  # ÿ = -g φ
    mix = np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [0.0, arm, 0.0, -arm],
            [-arm, 0.0, arm, 0.0],
            [yaw_coef, -yaw_coef, yaw_coef, -yaw_coef],
        ]
    )
    Bc = np.zeros((12, 4))
    Bc[8] = mix[0] / m
    Bc[9:12] = mix[1:] / inertia[:, None]
    A, B = discretize(Ac, Bc, dt)
    C = np.zeros((5, 12))
    C[0, 3] = C[2, 4] = 1.0
    C[1, 3] = C[3, 4] = -1.0
    C[4, 2] = -1.0  # altitude ≥ -1.5
    hover = m * GRAVITY / 4
    Q = np.array([10, 10, 10, 1, 1, 1, 1, 1, 1, 0.1, 0.1, 0.1], dtype=float)
    return LinearModel(
        A, B, Q, np.full(4, 0.1), C, np.array([0.5, 0.5, 0.5, 0.5, 1.5]),
        np.full(4, -hover), np.full(4, 3 * hover),
    )  # fmt: skip


def small_mpc_set(seed: int = 0) -> Iterator[tuple[str, qpsolvers.Problem]]:
    """Yield ``(name, problem)`` of the set, 16-400 variables each.

    Parameters
    ----------
    seed : seed of the initial states.
    """
    rng = np.random.default_rng(seed)
    for horizon in (8, 16, 24, 32, 48, 64, 80, 100):
        for phase in (0, 3, 6):
            yield f"lipm_N{horizon}_p{phase}", lipm_problem(horizon, phase, (0.1, 0.05))
    cartpole = cartpole_model()
    for horizon in (16, 24, 32, 50, 64, 80, 100):
        for k in range(3):
            x0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.25, 0.25), 0.0, 0.0])
            problem = condense(cartpole, x0, np.zeros((horizon, 4)), horizon)
            yield f"cartpole_N{horizon}_{k}", problem
    quad = quadrotor_model()
    for horizon in (4, 8, 12, 20, 30, 50, 75, 100):
        for k in range(3):
            x0 = np.zeros(12)
            x0[:3] = rng.uniform(-1.0, 1.0, 3)
            x0[6:9] = rng.uniform(-0.5, 0.5, 3)
            yield f"quadrotor_N{horizon}_{k}", condense(quad, x0, np.zeros((horizon, 12)), horizon)


def main() -> None:
    """Print each problem's size and PIQP's status at 1e-6."""
    for name, problem in small_mpc_set():
        sol = qpsolvers.solve_problem(problem, "piqp", eps_abs=1e-6, eps_rel=0.0)
        m = 0 if problem.G is None else problem.G.shape[0]
        print(f"{name:24s} n={problem.q.size:4d} m={m:4d} found={sol.found}")


if __name__ == "__main__":
    main()
