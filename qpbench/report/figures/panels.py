"""Single panels drawn from a closed-loop record (one row per step).

A record has the columns of :class:`qpbench.loop.simulate.ClosedLoopResult.record`:
``t`` [s], ``theta_j`` [rad], ``u_j`` [rad/s], ``ddtheta_j`` [rad/s²],
``r_d_x/y/z`` and ``f_x/y/z`` [m], ``error`` [m], ``fallback``.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from qpbench.loop.metrics import RECOVERY_THRESHOLD, joint_columns
from qpbench.model.robot import JointLimits, Robot
from qpbench.report.figures.style import (
    ACTUAL_COLOR,
    DESIRED_STYLE,
    DISTURBANCE_POINT,
    DISTURBANCE_STYLE,
    FALLBACK_COLORS,
    FALLBACK_MARKER,
    START_STYLE,
    THRESHOLD_STYLE,
    LineStyle,
    joint_color,
    pose_color,
)

logger = logging.getLogger(__name__)

#: Quantity name → (record prefix, limits attribute prefix, axis label).
QUANTITIES = {
    "angle": ("theta", "theta", r"joint angle $\theta$ [rad]"),
    "velocity": ("u", "dtheta", r"joint velocity $\dot\theta$ [rad/s]"),
    "acceleration": ("ddtheta", "ddtheta", r"joint acceleration $\ddot\theta$ [rad/s$^2$]"),
}
#: Smallest error drawn on a log axis [m] (an exact zero would vanish).
ERROR_FLOOR = 1e-12


def _disturbance_index(record: pd.DataFrame, disturbance_time: float | None) -> int | None:
    if disturbance_time is None or not np.isfinite(disturbance_time):
        return None
    t = record["t"].to_numpy()
    after = np.nonzero(t > disturbance_time + 1e-12)[0]
    return int(after[0]) if after.size else None


def top_view(
    ax: Axes,
    record: pd.DataFrame,
    disturbance_time: float | None = None,
    color: str = ACTUAL_COLOR,
    linestyle: LineStyle = "-",
) -> None:
    """Desired (dashed black) and actual end-effector path, seen from above [m]."""
    ax.plot(record["r_d_x"], record["r_d_y"], lw=1.2, label="desired $r_d$", **DESIRED_STYLE)
    ax.plot(
        record["f_x"], record["f_y"], color=color, ls=linestyle, lw=1.0, label=r"actual $f(\theta)$"
    )
    ax.plot(record["f_x"].iloc[0], record["f_y"].iloc[0], ms=5, label="start", **START_STYLE)
    k = _disturbance_index(record, disturbance_time)
    if k is not None:
        ax.plot(
            record["f_x"].iloc[k],
            record["f_y"].iloc[k],
            ms=9,
            mew=2,
            label="disturbance",
            **DISTURBANCE_POINT,
        )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize="x-small", loc="best")
    ax.set_title("top view")


def arm_view(ax: Axes, record: pd.DataFrame, robot: Robot, n_poses: int = 6) -> None:
    """3-D view: the arm at ``n_poses`` instants (light → dark) and the paths [m]."""
    theta = record[joint_columns("theta", robot.dof)].to_numpy()
    picks = np.linspace(0, len(record) - 1, n_poses).round().astype(int)
    for i, k in enumerate(picks):
        pts = robot.points(theta[k])
        shade = pose_color(i, n_poses)
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], marker="o", color=shade, ms=2.5, lw=1.5)
    ax.plot(record["r_d_x"], record["r_d_y"], record["r_d_z"], lw=1.0, **DESIRED_STYLE)
    ax.plot(record["f_x"], record["f_y"], record["f_z"], color=ACTUAL_COLOR, lw=1.0)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"tracking process ({n_poses} poses, light → dark)")
    ax.tick_params(labelsize="x-small")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax.set_aspect("equal")
    ax.view_init(elev=20, azim=-60)


def tracking_error(
    ax: Axes,
    record: pd.DataFrame,
    disturbance_time: float | None = None,
    label: str | None = None,
    col: str = ACTUAL_COLOR,
    mark_fallbacks: bool = True,
    linestyle: LineStyle = "-",
) -> None:
    """Tracking error ``‖f(θ) - r_d‖`` [m] on a log axis, fallback steps marked."""
    t = record["t"].to_numpy()
    e = np.maximum(record["error"].to_numpy(dtype=float), ERROR_FLOOR)
    ax.semilogy(t, e, color=col, ls=linestyle, lw=1.0, label=label)
    positive = e[e > ERROR_FLOOR]
    if positive.size:  # an exact zero at t = 0 would stretch the axis over decades
        ax.set_ylim(bottom=max(ERROR_FLOOR, float(np.percentile(positive, 1)) / 3))
    ax.set_ylim(top=max(ax.get_ylim()[1], 3 * RECOVERY_THRESHOLD))  # keep the 1e-3 m line
    if mark_fallbacks and "fallback" in record:
        fb = record["fallback"].fillna("").astype(str)
        for kind, tick in FALLBACK_COLORS.items():
            sel = (fb == kind).to_numpy()
            if sel.any():
                ax.plot(t[sel], e[sel], FALLBACK_MARKER, color=tick, ms=8, label=f"{kind} step")
    ax.axhline(RECOVERY_THRESHOLD, label="1e-3 m", **THRESHOLD_STYLE)
    if disturbance_time is not None and np.isfinite(disturbance_time):
        ax.axvline(disturbance_time, label="disturbance", **DISTURBANCE_STYLE)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [m]")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize="x-small", loc="best")


def joints(
    ax: Axes,
    record: pd.DataFrame,
    limits: JointLimits,
    quantity: str,
    disturbance_time: float | None = None,
    legend: bool = True,
) -> None:
    """The seven joints' ``quantity`` (solid) and its limits (dashed, same colour).

    Joints that share a limit value overprint their dashed lines.
    """
    prefix, lim, ylabel = QUANTITIES[quantity]
    t = record["t"].to_numpy()
    values = record[joint_columns(prefix)].to_numpy()
    lower = getattr(limits, f"{lim}_min")
    upper = getattr(limits, f"{lim}_max")
    for j in range(values.shape[1]):
        ax.plot(t, values[:, j], color=joint_color(j), lw=1.0, label=f"joint {j + 1}")
        for bound in (lower[j], upper[j]):
            ax.axhline(bound, color=joint_color(j), lw=0.7, ls="--")
    if disturbance_time is not None and np.isfinite(disturbance_time):
        ax.axvline(disturbance_time, **DISTURBANCE_STYLE)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{quantity} (dashed: limits)")
    if legend:
        ax.legend(fontsize="xx-small", ncol=2, loc="center right")
