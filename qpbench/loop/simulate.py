"""The closed loop of `problems/README.md` ("Closed loop"): controller → QP → solver → arm.

At each step ``k``: build the QP from θ(k), u(k-1); solve it; if no solution is
accepted, fall back first to the QP without (9e), then to braking
``Δu = clip(-u(k-1), τ ddθ-, τ ddθ+)``; apply ``u(k) = u(k-1) + Δu(k|k)``,
``θ(k+1) = θ(k) + τ u(k)``, then the disturbance if one is due.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from qpsolvers import Problem, Solution

from qpbench.loop.metrics import LoopMetrics, joint_columns, loop_metrics
from qpbench.loop.solver import LoopOutcome, LoopSolver
from qpbench.model.robot import PANDA, THETA0, Robot
from qpbench.model.scenario import Scenario
from qpbench.schemes.controllers import Controller, make_controller
from qpbench.schemes.layout import controller_layout

logger = logging.getLogger(__name__)

#: Called before each solve with ``(k, problem, controller, theta, u_prev)``.
StepHook = Callable[[int, Problem, Controller, np.ndarray, np.ndarray], None]


@dataclass
class ClosedLoopResult:
    """A finished (or interrupted) closed-loop run.

    Attributes
    ----------
    scenario
        What was run.
    solver
        Label of the solver in the loop.
    record
        One row per step: ``k``, ``t`` [s], ``theta_j`` [rad], ``u_j`` [rad/s],
        ``ddtheta_j = Δu_j/τ`` [rad/s²], ``r_d_x/y/z`` and ``f_x/y/z`` [m],
        ``error`` [m], ``status``, ``accepted``, ``fallback``
        (``""``, ``relaxed`` or ``brake``), ``solver_used``, ``solve_time`` [s]
        (all solver calls of the step; for a session, data updates + solves),
        ``setup_time`` [s] (sessions opened at this step) and ``iterations``
        (or NaN).
    metrics
        Closed-loop metrics of the record (`reports/README.md`).
    complete
        False if the run was interrupted before its last step.
    """

    scenario: Scenario
    solver: str
    record: pd.DataFrame
    metrics: LoopMetrics
    complete: bool


def _brake(u_prev: np.ndarray, tau: float, robot: Robot) -> np.ndarray:
    lim = robot.limits
    return np.clip(-u_prev, tau * lim.ddtheta_min, tau * lim.ddtheta_max)


def _iterations(solution: Solution) -> float:
    extras = solution.extras or {}
    for key in ("iterations", "iter", "num_iter", "iter_count"):
        if key in extras:
            try:
                return float(extras[key])
            except (TypeError, ValueError):
                return np.nan
    return np.nan


def simulate(
    scenario: Scenario,
    solver: LoopSolver | None = None,
    robot: Robot = PANDA,
    on_step: StepHook | None = None,
    progress: bool = False,
    theta0: np.ndarray | None = None,
    stop: float | None = None,
    formulation: str = "condensed",
) -> ClosedLoopResult:
    """Run the closed loop of a scenario.

    Parameters
    ----------
    scenario
        Scheme, horizons, weights, path and disturbance.
    solver
        Solver in the loop (default: the high-accuracy reference).
    robot
        Kinematics and limits.
    on_step
        Hook called with each step's QP before it is solved (used by the dump).
    progress
        Show a progress bar.
    theta0
        Initial angles [rad] (default: the paper's θ(0)).
    stop
        Run only the first ``stop`` seconds of the scenario (the path keeps its
        period, so a short run is the start of the full one).
    formulation
        ``"condensed"``: the solver gets the QP (10); ``"sparse"``: the
        uncondensed scheme (9) (RHC only), warm-started unshifted.

    Returns
    -------
    :
        The record and its metrics. A KeyboardInterrupt ends the run early with
        ``complete=False``; the steps done so far are kept.
    """
    solver = solver or LoopSolver()
    p = robot.dof
    theta = np.array(THETA0 if theta0 is None else theta0, dtype=float)
    u_prev = np.zeros(p)
    trajectory = scenario.make_trajectory(robot.fk(theta))
    controller = make_controller(scenario, trajectory, robot, formulation)
    reset = getattr(solver, "reset", None)
    if reset is not None:  # fresh sessions, with the controller's horizon layout
        reset(controller_layout(controller))
    tau = scenario.tau
    n = scenario.n_steps if stop is None else min(scenario.n_steps, round(stop / tau))
    k_dist = scenario.disturbance_step
    delta = None if scenario.disturbance is None else np.asarray(scenario.disturbance.delta)
    if delta is not None and k_dist == 0:  # the arm starts displaced from the path's θ(0)
        theta = theta + delta

    thetas = np.full((n, p), np.nan)
    inputs = np.full((n, p), np.nan)
    accels = np.full((n, p), np.nan)
    r_ds = trajectory.position(np.arange(n) * tau)
    fs = np.full((n, 3), np.nan)
    solve_times = np.zeros(n)
    setup_times = np.zeros(n)
    iterations = np.full(n, np.nan)
    statuses: list[str] = []
    accepted_flags = np.zeros(n, dtype=bool)
    fallbacks: list[str] = []
    used: list[str] = []

    bar = None
    if progress:
        from qpbench.progress import progress_bar

        bar = progress_bar(
            total=n, desc=f"{scenario.name} [{solver.label}]", unit="step", leave=False
        )
    previous: Solution | None = None
    done = 0
    complete = False
    try:
        for k in range(n):
            thetas[k] = theta
            fs[k] = robot.fk(theta)
            problem = controller.problem(k, theta, u_prev)
            if on_step is not None:
                on_step(k, problem, controller, theta, u_prev)
            outcome: LoopOutcome = solver.solve(problem, previous)
            elapsed = outcome.runtime
            setup_times[k] = outcome.setup
            status, fallback = outcome.status, ""
            if outcome.accepted:
                du = controller.increment(outcome.solution.x, u_prev)
                previous = outcome.solution
            else:
                relaxed = controller.relaxed(problem)
                second = solver.solve(relaxed, previous) if relaxed is not None else None
                if second is not None:
                    elapsed += second.runtime
                    setup_times[k] += second.setup
                if second is not None and second.accepted:
                    fallback = "relaxed"
                    du = controller.increment(second.solution.x, u_prev)
                    previous = second.solution
                    outcome_used = second
                else:
                    fallback = "brake"
                    du = _brake(u_prev, tau, robot)
                    previous = None
                    outcome_used = None
                logger.info("%s step %d: %s -> fallback %s", scenario.name, k, status, fallback)
            accepted_flags[k] = outcome.accepted
            statuses.append(status)
            fallbacks.append(fallback)
            chosen = outcome if outcome.accepted else outcome_used
            used.append(chosen.solver if chosen is not None else "")
            iterations[k] = _iterations(outcome.solution)
            solve_times[k] = elapsed
            u = u_prev + du
            inputs[k] = u
            accels[k] = du / tau
            theta = theta + tau * u
            u_prev = u
            if delta is not None and k + 1 == k_dist:
                theta = theta + delta
            done = k + 1
            if bar is not None:
                bar.update(1)
        complete = True
    except KeyboardInterrupt:
        logger.warning("%s interrupted after %d of %d steps", scenario.name, done, n)
    finally:
        if bar is not None:
            bar.close()
        if reset is not None:  # release the sessions' workspaces
            reset(None)

    rows = slice(0, done)
    record = pd.DataFrame({"k": np.arange(done), "t": np.arange(done) * tau})
    for name, data in (("theta", thetas), ("u", inputs), ("ddtheta", accels)):
        for j, col in enumerate(joint_columns(name, p)):
            record[col] = data[rows, j]
    for i, axis in enumerate("xyz"):
        record[f"r_d_{axis}"] = r_ds[rows, i]
    for i, axis in enumerate("xyz"):
        record[f"f_{axis}"] = fs[rows, i]
    record["error"] = np.linalg.norm(fs[rows] - r_ds[rows], axis=1)
    record["status"] = statuses[:done]
    record["accepted"] = accepted_flags[rows]
    record["fallback"] = fallbacks[:done]
    record["solver_used"] = used[:done]
    record["solve_time"] = solve_times[rows]
    record["setup_time"] = setup_times[rows]
    record["iterations"] = iterations[rows]
    t_d = None if scenario.disturbance is None else scenario.disturbance.time
    metrics = loop_metrics(record, robot.limits, t_d)
    return ClosedLoopResult(scenario, solver.label, record, metrics, complete)
