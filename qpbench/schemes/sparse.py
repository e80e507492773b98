"""The RHC scheme (9) uncondensed: a sparse, stage-wise QP beside the dense QP (10).

Where :class:`qpbench.schemes.rhc.RHCBuilder` eliminates the predicted angles and
inputs with (7) and keeps only ``vec(ΔŨ)``, this builder keeps them as variables
and writes the dynamics (4)-(6) as equality constraints, in the layout of an
optimal-control QP (the one HPIPM solves, stage by stage).

Stages ``k = 0 .. N`` of one step, with p joints:

- state ``s_k = (θ(k+k'|k), u(k+k'-1|k))`` for ``k' = k``, size ``nx_k = 2p``
  [rad, rad/s], for ``k >= 1``; ``s_0 = (θ(k), u(k-1))`` is known and is not a
  variable (``nx_0 = 0``);
- input ``Δu(k+k'|k)`` [rad/s], size ``nu_k = p`` for ``k < Nu`` and ``0`` after
  (increments are zero past the control horizon);
- dynamics ``s_{k+1} = A s_k + B Δu_k`` with ``A = [[I, τI], [0, I]]``,
  ``B = [[τI], [I]]``: ``u(k+i|k) = u(k+i-1|k) + Δu(k+i|k)`` (5)-(6) and
  ``θ(k+i+1|k) = θ(k+i|k) + τ u(k+i|k)`` (4);
- general constraints: only the terminal equality (9e) at stage N,
  ``J θ(k+N|k) = r_d(k+N) - f(θ(k)) + J θ(k)``, ``ng_N = m``.

The variable vector is ordered ``[Δu_0, s_1, Δu_1, s_2, ..., s_N]`` (HPIPM's
``[x0 u0 x1 u1 ...]`` with ``x0`` empty). The limits (9b)-(9d) are box bounds
``lb <= z <= ub`` on the states and inputs; the velocity part of the states
after the control horizon, equal to ``u(k+Nu-1|k)``, is unbounded (``±inf``),
so the constraint set is exactly that of (10), without duplicated rows.

In qpsolvers' names: ``P`` (block diagonal), ``q``, ``A`` (the dynamics rows of
each stage followed by that stage's general rows, i.e. HPIPM's
``[gap_0, g_0, gap_1, g_1, ..., g_N]``), ``b``, ``lb``, ``ub``; ``G = h = None``.
All matrices are ``scipy.sparse`` CSC with a pattern that is the same at every
step. The objective equals (9a) up to a constant, so the optimal ``vec(ΔŨ)``
is that of (10); :attr:`SparseProblem.du_index` picks it out of ``z``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from qpsolvers import Problem

from qpbench.model.robot import PANDA, Robot
from qpbench.schemes.rhc import RHCSettings, rhc_metadata, settings_from_metadata

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class StageStructure:
    """Sizes of each stage of an optimal-control QP, as HPIPM takes them.

    Attributes
    ----------
    N
        Number of stages minus one (the prediction horizon).
    nx
        States per stage, length ``N + 1``.
    nu
        Inputs per stage, length ``N + 1`` (``nu[N] = 0``).
    ng
        General (non-dynamics) constraint rows per stage, length ``N + 1``.
    """

    N: int
    nx: tuple[int, ...]
    nu: tuple[int, ...]
    ng: tuple[int, ...]

    def __post_init__(self) -> None:
        for name in ("nx", "nu", "ng"):
            if len(getattr(self, name)) != self.N + 1:
                raise ValueError(f"{name} must have N + 1 = {self.N + 1} entries")

    @property
    def n_variables(self) -> int:
        """Total number of variables ``Σ nx + Σ nu``."""
        return sum(self.nx) + sum(self.nu)

    @property
    def n_rows(self) -> int:
        """Total number of constraint rows ``Σ_{k>=1} nx_k + Σ ng``."""
        return sum(self.nx[1:]) + sum(self.ng)

    def as_array(self) -> IntArray:
        """``[[nx], [nu], [ng]]``, shape ``(3, N + 1)`` (how files store it)."""
        return np.array([self.nx, self.nu, self.ng], dtype=np.int64)

    @classmethod
    def from_array(cls, array: ArrayLike) -> StageStructure:
        """Inverse of :meth:`as_array`."""
        arr = np.asarray(array, dtype=np.int64)
        if arr.ndim != 2 or arr.shape[0] != 3 or arr.shape[1] < 1:
            raise ValueError(f"stage structure has shape {arr.shape}, expected (3, N + 1)")
        return cls(
            N=arr.shape[1] - 1,
            nx=tuple(int(v) for v in arr[0]),
            nu=tuple(int(v) for v in arr[1]),
            ng=tuple(int(v) for v in arr[2]),
        )

    def options(self) -> dict[str, object]:
        """casadi ``conic(..., "hpipm", {...})`` structure options ``N, nx, nu, ng``."""
        return {"N": self.N, "nx": list(self.nx), "nu": list(self.nu), "ng": list(self.ng)}


class SparseProblem(Problem):
    """A :class:`qpsolvers.Problem` that also knows its stages and its ΔŨ.

    Attributes
    ----------
    stages
        Stage structure (for HPIPM); None if unknown.
    du_index
        Index map to the condensed variable: ``x10 = z[du_index]``, with
        ``x10[j*Nu + i] = Δu_j(k+i|k)``; None if unknown.
    """

    stages: StageStructure | None
    du_index: IntArray | None

    def __init__(
        self,
        P: sp.csc_matrix,
        q: Array,
        G: sp.csc_matrix | None = None,
        h: Array | None = None,
        A: sp.csc_matrix | None = None,
        b: Array | None = None,
        lb: Array | None = None,
        ub: Array | None = None,
        stages: StageStructure | None = None,
        du_index: IntArray | None = None,
    ) -> None:
        super().__init__(P, q, G, h, A, b, lb, ub)
        self.stages = stages
        self.du_index = du_index

    def condensed_x(self, z: ArrayLike) -> Array:
        """``vec(ΔŨ)`` [rad/s] of a solution ``z`` of this problem."""
        if self.du_index is None:
            raise ValueError("this problem has no index map to vec(ΔŨ)")
        return np.asarray(z, dtype=float)[self.du_index]


class _Pattern:
    """A fixed CSC pattern filled from values given in a fixed (COO) order."""

    def __init__(self, rows: IntArray, cols: IntArray, shape: tuple[int, int]) -> None:
        order = np.lexsort((rows, cols))  # CSC: by column, then row
        if len(order) > 1:
            r, c = rows[order], cols[order]
            if np.any((r[1:] == r[:-1]) & (c[1:] == c[:-1])):
                raise ValueError("duplicate entries in a sparse pattern")
        self.order = order
        self.indices = rows[order].astype(np.int32)
        self.indptr = np.searchsorted(cols[order], np.arange(shape[1] + 1)).astype(np.int32)
        self.shape = shape

    def matrix(self, values: Array) -> sp.csc_matrix:
        """The CSC matrix with ``values`` (COO order) at the pattern's entries."""
        return sp.csc_matrix(
            (values[self.order], self.indices.copy(), self.indptr.copy()), shape=self.shape
        )


class SparseRHCBuilder:
    """Builds the uncondensed RHC QP (9) for successive states.

    Parameters
    ----------
    settings
        Horizons, weights and limits (the same as for the dense QP (10)).
    robot
        Kinematic model giving ``f(θ)`` and ``J(θ)``.
    terminal
        Include the terminal constraint (9e) (``False`` gives the relaxed QP the
        closed loop falls back on, which keeps the dynamics).
    """

    def __init__(self, settings: RHCSettings, robot: Robot = PANDA, terminal: bool = True) -> None:
        self.settings = settings
        self.robot = robot
        self.terminal = terminal
        s = settings
        p = robot.dof
        self.p = p
        self.m = 3
        N, Nu = s.N, s.Nu
        nx = (0, *([2 * p] * N))
        nu = tuple([p] * Nu + [0] * (N + 1 - Nu))
        ng = tuple([0] * N + [self.m if terminal else 0])
        self.stages = StageStructure(N=N, nx=nx, nu=nu, ng=ng)
        #: Stages of the relaxed QP (no general rows): :meth:`without_terminal`.
        self.relaxed_stages = StageStructure(N=N, nx=nx, nu=nu, ng=(0,) * (N + 1))
        # Offsets of each stage's state and input in z.
        off_x = np.zeros(N + 1, dtype=np.int64)
        off_u = np.zeros(N + 1, dtype=np.int64)
        pos = 0
        for k in range(N + 1):
            off_x[k] = pos
            pos += nx[k]
            off_u[k] = pos
            pos += nu[k]
        self.n = pos
        self.off_x, self.off_u = off_x, off_u
        #: θ and u parts of state k (k >= 1), each of length p.
        self.theta_idx = [off_x[k] + np.arange(p) for k in range(N + 1)]
        self.vel_idx = [off_x[k] + p + np.arange(p) for k in range(N + 1)]
        self.du_idx = [off_u[k] + np.arange(p) for k in range(Nu)]
        # x10[j*Nu + i] = z[off_u[i] + j]
        self.du_index = (off_u[:Nu][None, :] + np.arange(p)[:, None]).ravel().astype(np.int64)
        self._build_patterns()
        self._build_bounds()

    # --- constant parts -----------------------------------------------------------

    def _build_patterns(self) -> None:
        s, p, m, N, Nu = self.settings, self.p, self.m, self.settings.N, self.settings.Nu
        tau = s.tau
        # Hessian: a dense p×p block per θ_k (2 Jᵀ Q_k J), diagonals for u_k and Δu_k.
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        for k in range(1, N + 1):
            t = self.theta_idx[k]
            rows.append(np.repeat(t, p))
            cols.append(np.tile(t, p))
        self._n_theta_block = N * p * p
        diag = [self.vel_idx[k] for k in range(1, Nu + 1)] + [self.du_idx[k] for k in range(Nu)]
        diag_idx = np.concatenate(diag)
        rows.append(diag_idx)
        cols.append(diag_idx)
        self._P = _Pattern(np.concatenate(rows), np.concatenate(cols), (self.n, self.n))
        # Constant diagonal values: 2 R1 on u(k+i|k) (state i+1), 2 R2 on Δu(k+i|k).
        R1 = s.R1_diag.reshape(p, Nu)  # [joint, i]
        R2 = s.R2_diag.reshape(p, Nu)
        self._P_diag = np.concatenate(
            [2.0 * R1[:, k - 1] for k in range(1, Nu + 1)] + [2.0 * R2[:, k] for k in range(Nu)]
        )
        # Equality rows: stage k's dynamics (2p rows), then stage N's terminal rows (m).
        a_rows: list[IntArray] = []
        a_cols: list[IntArray] = []
        a_vals: list[Array] = []
        row = 0
        eye = np.arange(p)
        self._dyn_rows = []
        for k in range(N):
            r_theta = row + eye  # θ_{k+1} = θ_k + τ u_{k-1} + τ Δu_k
            r_vel = row + p + eye  # u_k = u_{k-1} + Δu_k
            self._dyn_rows.append(row)
            if k >= 1:
                for r, c, v in (
                    (r_theta, self.theta_idx[k], 1.0),
                    (r_theta, self.vel_idx[k], tau),
                    (r_vel, self.vel_idx[k], 1.0),
                ):
                    a_rows.append(r)
                    a_cols.append(c)
                    a_vals.append(np.full(p, v))
            if k < Nu:
                for r, v in ((r_theta, tau), (r_vel, 1.0)):
                    a_rows.append(r)
                    a_cols.append(self.du_idx[k])
                    a_vals.append(np.full(p, v))
            for r, c in ((r_theta, self.theta_idx[k + 1]), (r_vel, self.vel_idx[k + 1])):
                a_rows.append(r)
                a_cols.append(c)
                a_vals.append(np.full(p, -1.0))
            row += 2 * p
        self._terminal_row = row
        n_term = m if self.terminal else 0
        if self.terminal:
            a_rows.append(np.repeat(row + np.arange(m), p))
            a_cols.append(np.tile(self.theta_idx[N], m))
        self._A_const = np.concatenate(a_vals)
        self._A = _Pattern(np.concatenate(a_rows), np.concatenate(a_cols), (row + n_term, self.n))
        self.n_eq = row + n_term

    def _build_bounds(self) -> None:
        s, N, Nu = self.settings, self.settings.N, self.settings.Nu
        lim = s.limits
        lb = np.full(self.n, -np.inf)
        ub = np.full(self.n, np.inf)
        for k in range(1, N + 1):
            lb[self.theta_idx[k]] = lim.theta_min
            ub[self.theta_idx[k]] = lim.theta_max
        for k in range(1, Nu + 1):
            lb[self.vel_idx[k]] = lim.dtheta_min
            ub[self.vel_idx[k]] = lim.dtheta_max
        for k in range(Nu):
            lb[self.du_idx[k]] = s.tau * lim.ddtheta_min
            ub[self.du_idx[k]] = s.tau * lim.ddtheta_max
        self.lb, self.ub = lb, ub

    # --- per step -----------------------------------------------------------------

    def build(self, theta: ArrayLike, u_prev: ArrayLike, r_d: ArrayLike) -> SparseProblem:
        """The uncondensed QP (9) at one sampling instant.

        Parameters
        ----------
        theta
            θ(k) [rad], shape ``(p,)``.
        u_prev
            u(k-1) [rad/s], shape ``(p,)``.
        r_d
            r_d(k+1) … r_d(k+N) [m], shape ``(N, m)``.
        """
        s, p, m, N = self.settings, self.p, self.m, self.settings.N
        theta = np.asarray(theta, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        r_d = np.asarray(r_d, dtype=float)
        if r_d.shape != (N, m):
            raise ValueError(f"r_d has shape {r_d.shape}, expected ({N}, {m})")
        f, J = self.robot.fk_and_jacobian(theta)
        Qd = s.Q_diag.reshape(m, N)  # [dimension, i]: vec of the N×m error
        # Tracking error at stage k: J θ_k - c_k with c_k = r_d(k+k) - f(θ(k)) + J θ(k).
        c = r_d - f + J @ theta  # (N, m)
        blocks = 2.0 * np.einsum("di,de,dj->eij", J, Qd, J)  # (N, p, p): 2 Jᵀ Q_k J
        blocks = blocks + blocks.transpose(0, 2, 1)  # exactly symmetric (then halved)
        blocks *= 0.5
        P = self._P.matrix(np.concatenate([blocks.ravel(), self._P_diag]))
        q = np.zeros(self.n)
        grads = -2.0 * (Qd.T * c) @ J  # (N, p): -2 Jᵀ Q_k c_k
        for k in range(1, N + 1):
            q[self.theta_idx[k]] = grads[k - 1]
        terminal = J.ravel() if self.terminal else np.empty(0)
        A = self._A.matrix(np.concatenate([self._A_const, terminal]))
        b = np.zeros(self.n_eq)
        # Stage 0's dynamics: -θ_1 + τ Δu_0 = -(θ(k) + τ u(k-1)), -u_0 + Δu_0 = -u(k-1).
        b[:p] = -(theta + s.tau * u_prev)
        b[p : 2 * p] = -u_prev
        if self.terminal:
            b[self._terminal_row :] = c[-1]
        return SparseProblem(
            P=P,
            q=q,
            A=A,
            b=b,
            lb=self.lb.copy(),
            ub=self.ub.copy(),
            stages=self.stages,
            du_index=self.du_index.copy(),
        )

    def without_terminal(self, problem: SparseProblem) -> SparseProblem:
        """``problem`` without the terminal rows (9e): the closed loop's relaxed QP.

        Only the last ``m`` rows of ``A z = b`` go; the dynamics rows (4)-(6), the
        bounds and the cost are those of ``problem``, so the relaxed QP is the
        one a builder with ``terminal=False`` makes at the same state. A problem
        without terminal rows is returned as it is.
        """
        rows = self._terminal_row
        if problem.A is None or problem.A.shape[0] == rows:
            return problem
        A = sp.csc_matrix(problem.A[:rows])
        A.sort_indices()
        return SparseProblem(
            P=problem.P,
            q=problem.q,
            A=A,
            b=np.asarray(problem.b)[:rows].copy(),
            lb=problem.lb,
            ub=problem.ub,
            stages=self.relaxed_stages,
            du_index=self.du_index.copy(),
        )

    def metadata(
        self, theta: ArrayLike, u_prev: ArrayLike, r_d: ArrayLike
    ) -> dict[str, np.ndarray]:
        """The same metadata as the dense file's (:meth:`RHCBuilder.metadata`)."""
        return rhc_metadata(self.settings, theta, u_prev, r_d)


def build_sparse_qp(
    theta: ArrayLike,
    u_prev: ArrayLike,
    r_d: ArrayLike,
    settings: RHCSettings,
    robot: Robot = PANDA,
) -> SparseProblem:
    """One-shot form of :meth:`SparseRHCBuilder.build`."""
    return SparseRHCBuilder(settings, robot).build(theta, u_prev, r_d)


def sparse_from_metadata(meta: Mapping[str, np.ndarray], robot: Robot = PANDA) -> SparseProblem:
    """The uncondensed QP (9) of an instance file, from its metadata alone.

    Works on the metadata of a dense (10) or a sparse (9) file alike.

    Raises
    ------
    ValueError
        If the metadata is not that of the RHC scheme.
    """
    scheme = str(np.asarray(meta["scheme"])) if "scheme" in meta else "rhc"
    if scheme != "rhc":
        raise ValueError(f"only the RHC scheme has a sparse form, not {scheme!r}")
    settings = settings_from_metadata(meta)
    return _builder_for(settings, robot).build(meta["theta"], meta["u_prev"], meta["r_d"])


_LAST_BUILDER: list[SparseRHCBuilder] = []


def _same_settings(a: RHCSettings, b: RHCSettings) -> bool:
    if (a.tau, a.N, a.Nu) != (b.tau, b.N, b.Nu):
        return False
    pairs = [(a.Q_diag, b.Q_diag), (a.R1_diag, b.R1_diag), (a.R2_diag, b.R2_diag)]
    limits_a, limits_b = a.limits.as_dict(), b.limits.as_dict()
    pairs += [(limits_a[key], limits_b[key]) for key in limits_a]
    return all(np.array_equal(x, y) for x, y in pairs)


def _builder_for(settings: RHCSettings, robot: Robot) -> SparseRHCBuilder:
    """The builder of the last call if its settings are the same (a dump's steps)."""
    if _LAST_BUILDER:
        last = _LAST_BUILDER[0]
        if last.robot is robot and _same_settings(last.settings, settings):
            return last
    builder = SparseRHCBuilder(settings, robot)
    _LAST_BUILDER[:] = [builder]
    return builder
