"""The paper's figures, composed from :mod:`.panels`.

- :func:`arm_figure`: Figs. 1, 8 and 10, panels (a)-(f);
- :func:`joint_figure`: Fig. 2 (angles and velocities);
- :func:`error_figure`: Fig. 3 (tracking errors side by side);
- :func:`dnn_figure`: Fig. 7 (top view, error and distance from a reference run,
  per DNN setting);
- :func:`scheme_figure`: Fig. 9 style (top view, error, angles, velocities);
- :func:`overlay_error_figure`: several tracking errors on one axis.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from qpbench.model.robot import Robot
from qpbench.report.figures import panels
from qpbench.report.figures.style import ACTUAL_COLOR, DISTURBANCE_STYLE, config_style, new_figure

logger = logging.getLogger(__name__)


def arm_figure(
    record: pd.DataFrame, robot: Robot, title: str, disturbance_time: float | None = None
) -> Figure:
    """Fig. 1 layout: top view, 3-D arm, error, angles, velocities, accelerations."""
    fig = new_figure(15, 8.5)
    grid = fig.add_gridspec(2, 3)
    panels.top_view(fig.add_subplot(grid[0, 0]), record, disturbance_time)
    panels.arm_view(fig.add_subplot(grid[0, 1], projection="3d"), record, robot)
    ax = fig.add_subplot(grid[0, 2])
    panels.tracking_error(ax, record, disturbance_time)
    ax.set_title("tracking error")
    for i, quantity in enumerate(("angle", "velocity", "acceleration")):
        ax = fig.add_subplot(grid[1, i])
        panels.joints(ax, record, robot.limits, quantity, disturbance_time, legend=False)
    _joint_legend(fig, ax)
    fig.suptitle(title)
    return fig


def _joint_legend(fig: Figure, ax: Axes) -> None:
    """One legend of the joint colours below the figure."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize="small")


def joint_figure(record: pd.DataFrame, robot: Robot, title: str) -> Figure:
    """Fig. 2 layout: joint angles and velocities with their limits."""
    fig = new_figure(11, 4.2)
    axes = fig.subplots(1, 2)
    panels.joints(axes[0], record, robot.limits, "angle", legend=False)
    panels.joints(axes[1], record, robot.limits, "velocity", legend=False)
    _joint_legend(fig, axes[1])
    fig.suptitle(title)
    return fig


def error_figure(records: Mapping[str, pd.DataFrame], title: str) -> Figure:
    """Fig. 3 layout: one tracking-error panel per labelled record, shared y axis."""
    n = max(len(records), 1)
    fig = new_figure(4.6 * n, 3.8)
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    for ax, (label, record) in zip(axes, records.items(), strict=False):
        panels.tracking_error(ax, record)
        ax.set_title(label, fontsize="small")
    fig.suptitle(title)
    return fig


def path_distance(record: pd.DataFrame, reference: pd.DataFrame) -> np.ndarray:
    """``‖f(θ(t)) − f_ref(θ(t))‖`` [m] at the steps both records have (in order)."""
    n = min(len(record), len(reference))
    cols = ["f_x", "f_y", "f_z"]
    a = record[cols].to_numpy(dtype=float)[:n]
    b = reference[cols].to_numpy(dtype=float)[:n]
    return np.linalg.norm(a - b, axis=1)


def dnn_figure(
    records: Mapping[str, pd.DataFrame],
    title: str,
    reference: pd.DataFrame | None = None,
    disturbance_time: float | None = None,
    labels: Mapping[str, str] | None = None,
) -> Figure:
    """Fig. 7 layout: per loop config, a top view and the tracking error, and a third
    panel with the end-effector's distance [m] from the ``reference`` run.

    ``records`` is keyed by loop config name, whose style (:func:`.style.config_style`)
    draws the row, so the γ settings differ in line style; ``labels`` maps a
    config to the name in its top view's title (default: the config). The third panel shows
    how far each run departs from the converged one even where the tracking
    errors look alike (distances below :data:`.panels.ERROR_FLOOR` are drawn at
    it); without ``reference`` it is left out.
    """
    n = max(len(records), 1)
    ncols = 3 if reference is not None else 2
    fig = new_figure(5.0 * ncols, 3.8 * n)
    axes = fig.subplots(n, ncols, squeeze=False)
    for row, (config, record) in zip(axes, records.items(), strict=False):
        style = config_style(config)
        name = (labels or {}).get(config, config)
        panels.top_view(row[0], record, disturbance_time, style.color, style.linestyle)
        row[0].set_title(f"top view, {name}", fontsize="small")
        panels.tracking_error(
            row[1], record, disturbance_time, col=style.color, linestyle=style.linestyle
        )
        row[1].set_title(
            f"tracking error, {config} (max {record['error'].max():.3g} m)", fontsize="small"
        )
        if reference is not None:
            raw = path_distance(record, reference)
            dist = np.maximum(raw, panels.ERROR_FLOOR)
            t = record["t"].to_numpy()[: len(dist)]
            ax = row[2]
            ax.semilogy(t, dist, color=style.color, ls=style.linestyle, lw=1.0)
            if disturbance_time is not None and np.isfinite(disturbance_time):
                ax.axvline(disturbance_time, **DISTURBANCE_STYLE)
            top = float(dist.max()) if dist.size else panels.ERROR_FLOOR
            ax.set_ylim(bottom=panels.ERROR_FLOOR / 2, top=max(1e-2, 3 * top))
            ax.set_xlabel("t [s]")
            ax.set_ylabel(r"$\|f(\theta) - f_{ref}\|$ [m]")
            ax.grid(True, which="major", alpha=0.3)
            ax.set_title(
                f"distance from reference, {config} (max {float(raw.max()):.2g} m)",
                fontsize="small",
            )
    fig.suptitle(title)
    return fig


def scheme_figure(
    records: Mapping[str, pd.DataFrame],
    robot: Robot,
    title: str,
    disturbance_time: float | None = None,
    colors: Mapping[str, str] | None = None,
) -> Figure:
    """Figs. 9-10 layout: per labelled record, top view, error, angles, velocities.

    ``colors`` maps a label to its colour (default: :data:`.style.ACTUAL_COLOR`).
    """
    n = max(len(records), 1)
    fig = new_figure(18, 4.0 * n)
    axes = fig.subplots(n, 4, squeeze=False)
    for row, (label, record) in zip(axes, records.items(), strict=False):
        col = (colors or {}).get(label, ACTUAL_COLOR)
        panels.top_view(row[0], record, disturbance_time, col)
        panels.tracking_error(row[1], record, disturbance_time, col=col)
        panels.joints(row[2], record, robot.limits, "angle", disturbance_time, legend=False)
        panels.joints(row[3], record, robot.limits, "velocity", disturbance_time, legend=False)
        for ax, what in zip(row, ("top view", "tracking error", "angle", "velocity"), strict=True):
            ax.set_title(f"{label}: {what}", fontsize="small")
    _joint_legend(fig, axes[-1][3])
    fig.suptitle(title)
    return fig


def overlay_error_figure(
    records: Mapping[str, pd.DataFrame],
    title: str,
    disturbance_time: float | None = None,
    colors: Mapping[str, str] | None = None,
) -> Figure:
    """Tracking errors of several labelled records on one log axis.

    ``colors`` maps a label to its colour; a label without one takes its loop
    config's style if the label is a config name.
    """
    fig = new_figure(9, 4.2)
    ax = fig.add_subplot()
    for i, (label, record) in enumerate(records.items()):
        t_d = disturbance_time if i == len(records) - 1 else None  # one vertical line
        style = config_style(label)
        col = (colors or {}).get(label, style.color)
        ls = "-" if colors and label in colors else style.linestyle
        panels.tracking_error(
            ax, record, t_d, label=label, col=col, mark_fallbacks=False, linestyle=ls
        )
    handles, labels = ax.get_legend_handles_labels()
    keep = {lab: h for h, lab in zip(handles, labels, strict=True)}  # drop repeated 1e-3 m
    ax.legend(keep.values(), keep.keys(), fontsize="x-small", loc="best")
    ax.set_title(title)
    return fig
