"""Closed-loop metrics (`reports/README.md`, "Closed-loop metrics") from a closed-loop record."""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from qpbench.model.robot import JointLimits

logger = logging.getLogger(__name__)

#: Settling window after the start or after a disturbance [s].
SETTLE_TIME = 0.5
#: Error level that counts as "back on the path" [m].
RECOVERY_THRESHOLD = 1e-3


def missed_deadlines(times: object, tau: float | None) -> np.ndarray:
    """The deadline rule of the project, per step: the step time [s] exceeds the
    sampling interval ``tau`` [s], or there is no finite time (no answer in time).

    Used by the instance rows (``deadline_miss``), the report and the sweeps alike.
    Returns booleans as floats, all NaN without ``tau`` (no deadline: never a miss).
    """
    cells = pd.Series(np.ravel(np.asarray(times, dtype=object)))  # None: no time
    t = pd.to_numeric(cells, errors="coerce").to_numpy(dtype=float)
    if tau is None or not math.isfinite(float(tau)):
        return np.full(t.shape, np.nan)
    return (~(np.isfinite(t) & (t <= float(tau)))).astype(float)


@dataclass(frozen=True)
class LoopMetrics:
    """Summary of one closed-loop run.

    Attributes
    ----------
    msre
        Maximal steady-state residual error [m].
    recovery_time
        Time from the disturbance to the first ``e <= 1e-3`` m [s]; ``inf`` if the
        error never returns, NaN without a disturbance.
    margin_theta, margin_dtheta, margin_ddtheta
        Smallest distance to the angle [rad], velocity [rad/s] and
        acceleration [rad/s²] limits; negative means a violation.
    failed_steps
        Steps whose QP had no accepted solution.
    relaxed_steps, brake_steps
        Steps that used fallback 1 (no terminal constraint) and 2 (braking).
    time_median, time_p99, time_max
        Solver time per step [s].
    steps
        Number of steps.
    """

    msre: float
    recovery_time: float
    margin_theta: float
    margin_dtheta: float
    margin_ddtheta: float
    failed_steps: int
    relaxed_steps: int
    brake_steps: int
    time_median: float
    time_p99: float
    time_max: float
    steps: int

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict, for JSON and tables."""
        return asdict(self)


def joint_columns(prefix: str, p: int = 7) -> list[str]:
    """Column names ``prefix_0 … prefix_{p-1}`` of a record."""
    return [f"{prefix}_{j}" for j in range(p)]


def margin(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """``min(v - lower, upper - v)`` over all rows and joints (NaN rows ignored)."""
    values = np.asarray(values, dtype=float)
    gaps = np.minimum(values - lower, upper - values)
    return float(np.nanmin(gaps)) if np.isfinite(gaps).any() else math.nan


def msre(t: np.ndarray, error: np.ndarray, disturbance_time: float | None) -> float:
    """Max error [m] over ``t >= 0.5`` s, or ``t >= t_d + 0.5`` s after a disturbance."""
    start = SETTLE_TIME if disturbance_time is None else disturbance_time + SETTLE_TIME
    window = error[t >= start - 1e-12]
    return float(np.max(window)) if window.size else math.nan


def recovery_time(t: np.ndarray, error: np.ndarray, disturbance_time: float | None) -> float:
    """From ``t_d`` to the first instant after it with ``e <= 1e-3`` m [s]."""
    if disturbance_time is None:
        return math.nan
    after = (t > disturbance_time + 1e-12) & (error <= RECOVERY_THRESHOLD)
    if not after.any():
        return math.inf
    return float(t[np.argmax(after)] - disturbance_time)


def loop_metrics(
    record: pd.DataFrame, limits: JointLimits, disturbance_time: float | None
) -> LoopMetrics:
    """Compute :class:`LoopMetrics` from a closed-loop record."""
    t = record["t"].to_numpy()
    error = record["error"].to_numpy()
    times = record["solve_time"].to_numpy()
    return LoopMetrics(
        msre=msre(t, error, disturbance_time),
        recovery_time=recovery_time(t, error, disturbance_time),
        margin_theta=margin(
            record[joint_columns("theta")].to_numpy(),
            limits.theta_min,
            limits.theta_max,
        ),
        margin_dtheta=margin(
            record[joint_columns("u")].to_numpy(), limits.dtheta_min, limits.dtheta_max
        ),
        margin_ddtheta=margin(
            record[joint_columns("ddtheta")].to_numpy(),
            limits.ddtheta_min,
            limits.ddtheta_max,
        ),
        failed_steps=int((~record["accepted"]).sum()),
        relaxed_steps=int((record["fallback"] == "relaxed").sum()),
        brake_steps=int((record["fallback"] == "brake").sum()),
        time_median=float(np.median(times)),
        time_p99=float(np.percentile(times, 99)),
        time_max=float(np.max(times)),
        steps=len(record),
    )
