"""Controllers that turn the arm's state into one QP per sampling step.

A controller builds a :class:`qpsolvers.Problem` from ``(k, θ(k), u(k-1))``,
turns a solution into the increment ``Δu(k)`` of the joint velocity
``u(k) = u(k-1) + Δu(k)`` applied during ``[kτ, (k+1)τ)``, and offers a
relaxed QP for the first fallback of `problems/README.md` ("Closed loop"). The RHC scheme (9) is
here, in both formulations: :class:`RHCController` hands the solver the condensed
QP (10), :class:`SparseRHCController` the uncondensed scheme (9) itself
(`problems/SPARSE.md`); other schemes register in :data:`CONTROLLERS`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from qpsolvers import Problem

from qpbench.model.robot import PANDA, Robot
from qpbench.model.scenario import Scenario
from qpbench.model.trajectory import Trajectory
from qpbench.schemes import SCHEME_CONTROLLERS
from qpbench.schemes.rhc import RHCBuilder, RHCSettings
from qpbench.schemes.sparse import SparseProblem, SparseRHCBuilder

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


class Controller(Protocol):
    """What the closed loop needs from a scheme."""

    scheme: str
    tau: float

    def problem(self, k: int, theta: Array, u_prev: Array) -> Problem:
        """The QP at step ``k`` for θ(k) [rad] and u(k-1) [rad/s]."""
        ...

    def metadata(self, k: int, theta: Array, u_prev: Array) -> dict[str, np.ndarray]:
        """Data from which :meth:`problem` can be rebuilt (stored in instance files)."""
        ...

    def relaxed(self, problem: Problem) -> Problem | None:
        """The same QP without its equality constraints, or None if it has none."""
        ...

    def increment(self, x: Array, u_prev: Array) -> Array:
        """Input increment Δu(k) [rad/s] from a solution ``x``: u(k) = u(k-1) + Δu(k)."""
        ...


class _HorizonReference:
    """What both RHC forms share: the desired positions over the horizon, and the
    QP of each step and its metadata from the subclass's ``builder``.

    Parameters
    ----------
    scenario
        Horizons, weights and sampling interval.
    trajectory
        Desired path; the reference for step ``k`` is ``r_d(kτ)``.
    """

    scheme = "rhc"
    builder: RHCBuilder | SparseRHCBuilder

    def __init__(self, scenario: Scenario, trajectory: Trajectory) -> None:
        self.tau = scenario.tau
        self.trajectory = trajectory
        self._offsets = np.arange(1, scenario.N + 1)
        self._last: tuple[int, Array] | None = None

    def reference(self, k: int) -> Array:
        """r_d(k+1) … r_d(k+N) [m], shape ``(N, 3)``."""
        if self._last is None or self._last[0] != k:
            self._last = (k, self.trajectory.position((k + self._offsets) * self.tau))
        return self._last[1]

    def problem(self, k: int, theta: Array, u_prev: Array) -> Problem:
        """The QP at step ``k``: (10) or, for the sparse form, (9) uncondensed."""
        return self.builder.build(theta, u_prev, self.reference(k))

    def metadata(self, k: int, theta: Array, u_prev: Array) -> dict[str, np.ndarray]:
        """Instance metadata (`problems/README.md`), the same for both forms."""
        return self.builder.metadata(theta, u_prev, self.reference(k))


class RHCController(_HorizonReference):
    """The RHC scheme (9) → QP (10) of `problems/README.md` ("Closed loop").

    Parameters
    ----------
    scenario
        Horizons, weights and sampling interval.
    trajectory
        Desired path; the reference for step ``k`` is ``r_d(kτ)``.
    robot
        Kinematics and limits.
    """

    formulation = "condensed"

    def __init__(self, scenario: Scenario, trajectory: Trajectory, robot: Robot = PANDA):
        super().__init__(scenario, trajectory)
        self.builder = RHCBuilder(RHCSettings.from_scenario(scenario, robot.limits), robot)

    def relaxed(self, problem: Problem) -> Problem | None:
        """QP (10) without the terminal constraint (9e)."""
        return Problem(P=problem.P, q=problem.q, G=problem.G, h=problem.h)

    def increment(self, x: Array, u_prev: Array) -> Array:
        """``Δu(k|k)``, the first row of ΔŨ."""
        return x[:: self.builder.settings.Nu]


class SparseRHCController(_HorizonReference):
    """The RHC scheme (9) handed to the solver uncondensed (`problems/SPARSE.md`).

    The same closed loop as :class:`RHCController`: the same reference, the
    same optimal ``vec(ΔŨ)``, the same fallback. The QP is
    :meth:`SparseRHCBuilder.build`'s (angles, inputs and increments all
    variables, the dynamics (4)-(6) as equalities, the limits as bounds); the
    relaxed QP drops only the terminal rows (9e) and keeps the dynamics; the
    increment Δu(k|k) is read through the builder's index map to ``vec(ΔŨ)``.

    Parameters
    ----------
    scenario
        Horizons, weights and sampling interval.
    trajectory
        Desired path; the reference for step ``k`` is ``r_d(kτ)``.
    robot
        Kinematics and limits.
    """

    formulation = "sparse"

    def __init__(self, scenario: Scenario, trajectory: Trajectory, robot: Robot = PANDA):
        super().__init__(scenario, trajectory)
        self.builder = SparseRHCBuilder(RHCSettings.from_scenario(scenario, robot.limits), robot)
        #: z indices of Δu(k|k), joint by joint: the first column of ΔŨ.
        self._first = self.builder.du_index[:: self.builder.settings.Nu].copy()

    def relaxed(self, problem: Problem) -> Problem | None:
        """QP (9) without the terminal constraint (9e); the dynamics rows stay."""
        if not isinstance(problem, SparseProblem):
            raise TypeError("the sparse controller relaxes only its own SparseProblem")
        return self.builder.without_terminal(problem)

    def increment(self, x: Array, u_prev: Array) -> Array:
        """``Δu(k|k)`` [rad/s], ``z[du_index]``'s first row of ΔŨ."""
        return np.asarray(x, dtype=float)[self._first]


ControllerFactory = Callable[[Scenario, Trajectory, Robot], Controller]

#: Scheme name -> controller factory (the condensed form for RHC).
CONTROLLERS: dict[str, ControllerFactory] = {"rhc": RHCController, **SCHEME_CONTROLLERS}

#: Formulations of the RHC scheme -> controller factory.
RHC_FORMULATIONS: dict[str, ControllerFactory] = {
    "condensed": RHCController,
    "sparse": SparseRHCController,
}


def make_controller(
    scenario: Scenario,
    trajectory: Trajectory,
    robot: Robot = PANDA,
    formulation: str = "condensed",
) -> Controller:
    """The controller of the scenario's scheme, in ``formulation``.

    Parameters
    ----------
    scenario, trajectory, robot
        What the controller tracks, and the arm.
    formulation
        ``"condensed"`` (the QP (10); MAN and MVN have only this one) or
        ``"sparse"`` (the uncondensed scheme (9); RHC only).

    Raises
    ------
    ValueError
        For an unknown scheme, or a formulation the scheme does not have.
    """
    if formulation not in RHC_FORMULATIONS:
        raise ValueError(
            f"unknown formulation {formulation!r}; known: {', '.join(RHC_FORMULATIONS)}"
        )
    if formulation != "condensed":
        if scenario.scheme != "rhc":
            raise ValueError(
                f"scheme {scenario.scheme!r} has no {formulation} formulation (RHC only)"
            )
        return RHC_FORMULATIONS[formulation](scenario, trajectory, robot)
    try:
        factory = CONTROLLERS[scenario.scheme]
    except KeyError:
        raise ValueError(
            f"scheme {scenario.scheme!r} has no controller; known: {sorted(CONTROLLERS)}"
        ) from None
    return factory(scenario, trajectory, robot)
