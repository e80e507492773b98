"""Solver comparisons: runtime per step, performance profile, residual distributions.

The instance figures take the table of :func:`qpbench.bench.results.load_results` with
one extra column ``effective_runtime`` [s]: the runtime of a successful row, the
row's time limit otherwise (a failure counts at the time limit). Colours and
markers come from :mod:`.style`, one per solver (and per loop config's solver).

The stored steps of a scenario are a few contiguous windows (e.g. step 0 and
steps 400-549), so the runtime-by-step panels use a :class:`StepAxis`: each
window gets its own stretch of the x axis, the axis is broken (dotted line)
between windows, and no line joins two windows.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator, MaxNLocator

from qpbench.report.figures.style import (
    BREAK_STYLE,
    DEADLINE_STYLE,
    DISTURBANCE_STYLE,
    FAILURE_MARKER,
    NO_REFERENCE_COLOR,
    START_LINESTYLES,
    TOLERANCE_STYLE,
    config_style,
    legend_handles,
    new_figure,
    solver_style,
)

logger = logging.getLogger(__name__)

#: Smallest value drawn on a log axis (exact zeros would vanish).
LOG_FLOOR = 1e-18
#: Residual columns and their axis labels.
RESIDUALS = {
    "primal_residual": "primal residual",
    "dual_residual": "dual residual",
    "duality_gap": "duality gap",
}


def loop_runtime_figure(
    records: Mapping[str, pd.DataFrame],
    title: str,
    disturbance_time: float | None = None,
    window: int = 25,
) -> Figure:
    """Solver time per step [s] along the closed-loop trajectory, one line per config.

    ``records`` is keyed by loop config name (its style: :func:`.style.config_style`).
    Each step is a faint dot; the line is the running median over ``window`` steps.
    """
    fig = new_figure(11, 4.5)
    ax = fig.add_subplot()
    for label, record in records.items():
        style = config_style(label)
        t = record["t"].to_numpy()
        times = pd.Series(np.maximum(record["solve_time"].to_numpy(dtype=float), LOG_FLOOR))
        smooth = times.rolling(window, center=True, min_periods=1).median()
        med = float(times.median()) * 1e3
        ax.scatter(t, times, s=1.5, color=style.color, alpha=0.25, linewidths=0)
        ax.plot(
            t,
            smooth,
            lw=1.4,
            markevery=max(1, len(t) // 12),
            ms=5,
            label=f"{label} (median {med:.3g} ms)",
            **style.line(),
        )
    if disturbance_time is not None and np.isfinite(disturbance_time):
        ax.axvline(disturbance_time, label="disturbance", **DISTURBANCE_STYLE)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solver time per step [s]")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(f"{title} (dots: steps; lines: running median of {window} steps)")
    return fig


def _families(df: pd.DataFrame, families: Sequence[str] | None) -> list[str]:
    return list(families) if families is not None else sorted(df["scenario"].unique())


def step_runs(steps: Iterable[int]) -> list[tuple[int, int]]:
    """Maximal runs of consecutive steps, as ``(first, last)``, in order."""
    runs: list[tuple[int, int]] = []
    for k in sorted({int(k) for k in steps}):
        if runs and k == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], k)
        else:
            runs.append((k, k))
    return runs


@dataclass(frozen=True)
class StepAxis:
    """An x axis of steps compressed to the windows actually stored.

    Attributes
    ----------
    runs
        The windows, ``(first, last)`` step, in order.
    offsets
        x position of each window's first step.
    gap
        Width of the break between two windows [steps of x].
    """

    runs: tuple[tuple[int, int], ...]
    offsets: tuple[float, ...]
    gap: float

    @classmethod
    def of(cls, steps: Iterable[int], gap_share: float = 0.1) -> StepAxis:
        """The axis of ``steps``; a break is ``gap_share`` of the data width, at least 2."""
        runs = tuple(step_runs(steps))
        span = sum(last - first + 1 for first, last in runs)
        gap = max(2.0, gap_share * span)
        offsets, x = [], 0.0
        for first, last in runs:
            offsets.append(x)
            x += last - first + gap
        return cls(runs, tuple(offsets), gap)

    def position(self, steps: Iterable[int]) -> np.ndarray:
        """x positions of ``steps`` (each must lie in a window)."""
        k = np.asarray(list(steps), dtype=float)
        if not self.runs:
            return k
        firsts = np.array([first for first, _ in self.runs], dtype=float)
        i = np.clip(np.searchsorted(firsts, k, side="right") - 1, 0, len(firsts) - 1)
        return np.asarray(self.offsets)[i] + (k - firsts[i])

    def window_of(self, steps: Iterable[int]) -> np.ndarray:
        """Index of the window of each step."""
        k = np.asarray(list(steps), dtype=float)
        firsts = np.array([first for first, _ in self.runs], dtype=float)
        return np.clip(np.searchsorted(firsts, k, side="right") - 1, 0, max(len(firsts) - 1, 0))

    def ticks(self, per_window: int = 5) -> tuple[list[float], list[str]]:
        """Tick positions and step labels: whole steps inside each window."""
        positions: list[float] = []
        labels: list[str] = []
        span = sum(last - first + 1 for first, last in self.runs) or 1
        for (first, last), x0 in zip(self.runs, self.offsets, strict=True):
            n = max(1, round(per_window * (last - first + 1) / span))
            values = [first] if first == last else []
            if first != last:
                locator = MaxNLocator(nbins=n + 1, integer=True, min_n_ticks=2)
                values = [int(v) for v in locator.tick_values(first, last) if first <= v <= last]
                if not values or values[0] - first > 0.2 * (last - first):
                    values.insert(0, first)
            positions.extend(x0 + (v - first) for v in values)
            labels.extend(str(v) for v in values)
        return positions, labels

    def breaks(self) -> list[float]:
        """x positions of the breaks (middle of each gap)."""
        return [
            x0 + (last - first) + self.gap / 2
            for (first, last), x0 in zip(self.runs[:-1], self.offsets[:-1], strict=True)
        ]

    def decorate(self, ax: Axes) -> None:
        """Ticks, break lines and limits on ``ax``."""
        positions, labels = self.ticks()
        ax.set_xticks(positions, labels)
        for x in self.breaks():
            ax.axvline(x, zorder=1, **BREAK_STYLE)
        if self.runs:
            first, last = self.runs[-1]
            ax.set_xlim(-self.gap / 2, self.offsets[-1] + (last - first) + self.gap / 2)


def legend_height(entries: int) -> float:
    """Figure height [in] that a right-hand legend of ``entries`` x-small lines needs
    below the title."""
    return 0.19 * entries + 0.9


def _present_starts(df: pd.DataFrame) -> list[str]:
    return [s for s in START_LINESTYLES if (df["start"] == s).any()]


def _legend(fig: Figure, solvers: list[str], starts: list[str], below: bool = False) -> None:
    """One legend for the figure, outside the axes and the title: solvers, then starts."""
    handles = legend_handles(solvers, starts)
    if below:
        fig.legend(
            handles=handles,
            fontsize="x-small",
            loc="outside lower center",
            ncol=min(len(handles), 6),
        )
    else:
        fig.legend(handles=handles, fontsize="x-small", loc="outside right upper")


def instance_runtime_figure(
    df: pd.DataFrame,
    settings: str,
    title: str,
    scenario: str,
    solvers: Sequence[str] | None = None,
) -> Figure:
    """Runtime [s] of each instance of ``scenario`` by step, one panel per start.

    One panel per start (cold, warm, hot, stacked, same axes), its x axis a
    :class:`StepAxis` (each stored window of steps drawn apart, the axis broken
    between them, no line across a break); one line per solver of ``solvers``
    (default: all), in its colour and marker; failures are drawn at their time
    limit with an ``x``; the steps whose instance has no accepted reference
    (``reference_solver`` null) are shaded grey.
    """
    data = df[(df["settings"] == settings) & (df["scenario"] == scenario)]
    names = sorted(data["solver"].unique()) if solvers is None else list(solvers)
    data = data[data["solver"].isin(names)]
    starts = _present_starts(data) or ["cold"]
    fig = new_figure(9.0, max(2.3 * len(starts) + 0.9, legend_height(len(names) + 4)))
    axes = fig.subplots(len(starts), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    axis = StepAxis.of(data["step"].to_numpy(dtype=int))
    no_ref: list[int] = []
    if "reference_solver" in data:
        no_ref = sorted(data.loc[data["reference_solver"].isna(), "step"].unique())
    for ax, start in zip(axes, starts, strict=True):
        for i, x in enumerate(axis.position(no_ref)):
            label = "no accepted reference" if i == 0 and ax is axes[0] else None
            ax.axvspan(x - 0.5, x + 0.5, color=NO_REFERENCE_COLOR, zorder=0, label=label)
        sub = data[data["start"] == start]
        for solver in names:
            style = solver_style(solver)
            rows = sub[sub["solver"] == solver].sort_values("step")
            if rows.empty:
                continue
            steps = rows["step"].to_numpy(dtype=int)
            x = axis.position(steps)
            y = np.maximum(rows["effective_runtime"].to_numpy(dtype=float), LOG_FLOOR)
            window = axis.window_of(steps)
            for w in np.unique(window):
                sel = window == w
                ax.semilogy(
                    x[sel],
                    y[sel],
                    color=style.color,
                    marker=style.marker,
                    mfc=style.markerface,
                    ls=START_LINESTYLES[start],
                    lw=1.0,
                    ms=3.5,
                    markevery=max(1, int(sel.sum()) // 8),
                )
            fail = ~rows["success"].to_numpy(dtype=bool)
            if fail.any():
                ax.plot(x[fail], y[fail], FAILURE_MARKER, color=style.color, ms=8, mew=2)
        axis.decorate(ax)
        ax.set_title(f"{start}", fontsize="small")
        ax.set_ylabel("runtime [s]")
        ax.grid(True, which="major", alpha=0.3)
    axes[-1].set_xlabel("step k (axis broken between stored windows; x: failure, at time limit)")
    _legend(fig, names, starts)
    fig.suptitle(title)
    return fig


def profile_figure(
    df: pd.DataFrame,
    levels: Sequence[str],
    title: str,
    families: Sequence[str] | None = None,
    columns: int = 2,
) -> Figure:
    """Share of instances solved within time ``t`` [s] (log x), one panel per
    (settings level, family) pair, ``columns`` panels a row.

    Draw one family with its levels, or one level with its families: at most 6
    panels read at the report's width. A row counts as solved at its runtime if
    ``success`` is true, never otherwise; the share is over the rows of the
    panel. Pass only the instances with an accepted reference: the others cannot
    be "solved". ``families`` fixes the families and their order (default: every
    scenario, sorted).
    """
    fams = _families(df, families)
    pairs = [(lv, fam) for lv in levels for fam in fams] or [("", "")]
    nc = min(columns, len(pairs))
    nr = -(-len(pairs) // nc)
    solvers = sorted(df["solver"].unique())
    # at least 7.5 in wide: over a single panel, the centred title would reach into
    # the legend column on the right
    width = max(3.6 * nc + 2.0, 7.5)
    fig = new_figure(width, max(2.6 * nr + 0.7, legend_height(len(solvers) + 3)))
    axes = fig.subplots(nr, nc, sharex=True, sharey=True, squeeze=False).ravel()
    finite = df.loc[df["success"], "runtime"].dropna()
    lo = max(float(finite.min()) / 2 if len(finite) else 1e-5, 1e-7)
    hi = float(df["time_limit"].max()) if df["time_limit"].notna().any() else 10.0
    grid = np.logspace(np.log10(lo), np.log10(hi), 300)
    for ax in axes[len(pairs) :]:
        ax.set_visible(False)
    for i, (ax, (level, fam)) in enumerate(zip(axes, pairs, strict=False)):
        data = df[(df["settings"] == level) & (df["scenario"] == fam)]
        for solver in solvers:
            style = solver_style(solver)
            for start, linestyle in START_LINESTYLES.items():
                rows = data[(data["solver"] == solver) & (data["start"] == start)]
                if rows.empty:
                    continue
                solved = np.sort(rows.loc[rows["success"], "runtime"].to_numpy(dtype=float))
                share = np.searchsorted(solved, grid, side="right") / len(rows)
                ax.semilogx(
                    grid,
                    share,
                    color=style.color,
                    marker=style.marker,
                    mfc=style.markerface,
                    ls=linestyle,
                    lw=1.1,
                    ms=4,
                    markevery=(solvers.index(solver) * 7 % 30, 30),
                )
        k = data["instance"].nunique()
        ax.set_title(f"{fam} ({k} inst.), {level}", fontsize="small")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, which="major", alpha=0.3)
        if i >= len(pairs) - nc:
            ax.set_xlabel("time t [s]")
        if i % nc == 0:
            ax.set_ylabel("share solved ≤ t")
    _legend(fig, solvers, _present_starts(df))
    fig.suptitle(title)
    return fig


def residual_figure(df: pd.DataFrame, settings: str, title: str, scenario: str) -> Figure:
    """Box plots (log x) of the primal, dual residual and duality gap per solver, for
    one instance family: three panels side by side, one box per solver (a row each,
    names on the left).

    Cold and warm rows are pooled. Rows whose value is not finite (no solution
    returned) are counted in the solver's label, not drawn.
    """
    data = df[(df["settings"] == settings) & (df["scenario"] == scenario)]
    solvers = sorted(data["solver"].unique(), reverse=True)  # a, b, ... from the top
    fig = new_figure(11, 0.24 * max(len(solvers), 4) + 1.4)
    axes = fig.subplots(1, len(RESIDUALS), sharey=True, squeeze=False)[0]
    tol = data["success_tol"].dropna()
    for c, (col, label) in enumerate(RESIDUALS.items()):
        ax = axes[c]
        values, ticks = [], []
        for solver in solvers:
            v = data.loc[data["solver"] == solver, col].to_numpy(dtype=float)
            ok = np.isfinite(v)
            values.append(np.maximum(v[ok], LOG_FLOOR) if ok.any() else np.array([np.nan]))
            missing = int((~ok).sum())
            ticks.append(solver + (f" ({missing} none)" if missing else ""))
        boxes = ax.boxplot(
            values,
            tick_labels=ticks,
            whis=(0, 100),
            widths=0.6,
            patch_artist=True,
            orientation="horizontal",
            medianprops={"color": "black"},
        )
        for patch, solver in zip(boxes["boxes"], solvers, strict=True):
            patch.set_facecolor(solver_style(solver).color)
            patch.set_alpha(0.45)
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(LogLocator(numticks=5))
        if len(tol):
            ax.axvline(float(tol.iloc[0]), label="ε" if c == 0 else None, **TOLERANCE_STYLE)
        ax.set_title(label, fontsize="small")
        ax.tick_params(axis="y", labelsize="x-small")
        ax.grid(True, axis="x", which="major", alpha=0.3)
    if len(tol):
        fig.legend(fontsize="x-small", loc="outside right upper")
    fig.suptitle(f"{title} (whiskers: min-max)")
    return fig


def hot_runtime_figure(
    df: pd.DataFrame, scenario: str, levels: Sequence[str], title: str
) -> Figure:
    """Step time [s] of each solver's ``hot`` chain along the trajectory, with the deadline τ.

    One panel per settings level; x = step (a :class:`StepAxis`, broken between
    stored windows), y = the session's update + solve time (log), in each
    solver's colour and marker. A step without an answer (timeout, crash,
    error) is an ``x`` at its time limit. The dashed black line is the
    scenario's sampling interval τ.
    """
    data = df[(df["scenario"] == scenario) & (df["start"] == "hot")]
    panels = [lv for lv in levels if (data["settings"] == lv).any()] or list(levels)[:1]
    fig = new_figure(6.0 * len(panels) + 2.0, 4.3)
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    axis = StepAxis.of(data["step"].to_numpy(dtype=int))
    for ax, level in zip(axes, panels, strict=True):
        rows_level = data[data["settings"] == level]
        for solver in sorted(rows_level["solver"].unique()):
            rows = rows_level[rows_level["solver"] == solver].sort_values("step")
            style = solver_style(solver)
            steps = rows["step"].to_numpy(dtype=int)
            x = axis.position(steps)
            runtime = rows["runtime"].to_numpy(dtype=float)
            limit = rows["time_limit"].to_numpy(dtype=float) if "time_limit" in rows else runtime
            missing = ~np.isfinite(runtime)
            y = np.where(missing, limit, np.maximum(runtime, LOG_FLOOR))
            window = axis.window_of(steps)
            label = solver if ax is axes[0] else None
            for w in np.unique(window):
                sel = window == w
                ax.semilogy(
                    x[sel],
                    y[sel],
                    color=style.color,
                    marker=style.marker,
                    mfc=style.markerface,
                    lw=0.8,
                    ms=2.5,
                    markevery=max(1, int(sel.sum()) // 8),
                    label=label,
                )
                label = None
            if missing.any():
                ax.plot(x[missing], y[missing], FAILURE_MARKER, color=style.color, ms=8, mew=2)
        tau = rows_level["tau"].dropna() if "tau" in rows_level else pd.Series(dtype=float)
        if len(tau):
            ax.axhline(float(tau.iloc[0]), label="τ" if ax is axes[0] else None, **DEADLINE_STYLE)
        axis.decorate(ax)
        ax.set_title(f"settings {level}", fontsize="small")
        ax.set_xlabel("step k (axis broken between stored windows)")
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_ylabel("hot step time (update + solve) [s]")
    fig.legend(fontsize="x-small", loc="outside right upper")
    fig.suptitle(title)
    return fig
