"""Solver statistics of the instance results (SPEC section 6).

A row that is not a success (``success`` false, including ``timeout``, ``error``
and ``crashed``) counts at its time limit in every runtime statistic."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

logger = logging.getLogger(__name__)

#: Shift of the shifted geometric mean of runtimes [s].
SHIFT = 1e-3


#: Time limit assumed for rows that record none [s].
DEFAULT_TIME_LIMIT = 10.0


def add_effective_runtime(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``effective_runtime`` [s]: the runtime if ``success``, else the time limit."""
    df = df.copy()
    df["success"] = df["success"].fillna(False).astype(bool)
    limit = df["time_limit"].astype(float) if "time_limit" in df else pd.Series(np.nan, df.index)
    fallback = float(limit.max()) if limit.notna().any() else DEFAULT_TIME_LIMIT
    limit = limit.fillna(fallback)
    runtime = df["runtime"].astype(float)
    df["effective_runtime"] = np.where(df["success"] & runtime.notna(), runtime, limit)
    return df


def shifted_geometric_mean(values: np.ndarray, shift: float = SHIFT) -> float:
    """``exp(mean(log(v + shift))) - shift``, for values ≥ 0 (same unit as ``shift``)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return math.nan
    return float(np.exp(np.mean(np.log(values + shift))) - shift)


def _failures(rows: pd.DataFrame) -> str:
    bad = rows[~rows["success"]]
    if bad.empty:
        return "0"
    # A "solved" row that is not a success returned a solution above ε.
    status = bad["status"].fillna("?").replace({"solved": "inaccurate"})
    counts = status.value_counts()
    return f"{len(bad)} (" + ", ".join(f"{s} {n}" for s, n in counts.items()) + ")"


def _median(values: pd.Series) -> float:
    v = values.to_numpy(dtype=float)
    v = v[~np.isnan(v)]
    return float(np.median(v)) if v.size else math.nan


def solver_stats(df: pd.DataFrame, shift: float = SHIFT) -> pd.DataFrame:
    """Per (solver, start): success rate, runtime statistics, residual and error medians.

    Runtimes count each failure at its time limit (``effective_runtime``).
    Returns a numeric table indexed by (solver, start); times in seconds.
    """
    out = []
    for (solver, start), rows in df.groupby(["solver", "start"], sort=True):
        t = rows["effective_runtime"].to_numpy(dtype=float)
        out.append(
            {
                "solver": solver,
                "start": start,
                "rows": len(rows),
                "success": float(rows["success"].mean()),
                "failures": _failures(rows),
                "median": float(np.median(t)),
                "p99": float(np.percentile(t, 99)),
                "shgeom": shifted_geometric_mean(t, shift),
                "primal_residual": _median(rows["primal_residual"]),
                "dual_residual": _median(rows["dual_residual"]),
                "duality_gap": _median(rows["duality_gap"]),
                "x_error": _median(rows["x_error"]),
                "warm_started": float(rows["warm_started"].fillna(False).mean())
                if "warm_started" in rows
                else math.nan,
            }
        )
    table = pd.DataFrame(out).set_index(["solver", "start"])
    for start in table.index.get_level_values("start").unique():
        sel = table.index.get_level_values("start") == start
        best = table.loc[sel, "shgeom"].min()
        table.loc[sel, "shgeom_ratio"] = table.loc[sel, "shgeom"] / best if best > 0 else math.nan
    return table


#: Stats column → (header, higher is better, formatter).
STAT_COLUMNS: dict[str, tuple[str, bool, Callable[[float], str]]] = {
    "success": ("success [%]", True, lambda v: f"{100 * v:.1f}"),
    "median": ("median [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "p99": ("p99 [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "shgeom": ("shifted geo. mean [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "shgeom_ratio": ("shgeom / best", False, lambda v: f"{v:.2f}"),
    "primal_residual": ("primal res. (median)", False, lambda v: f"{v:.1e}"),
    "dual_residual": ("dual res. (median)", False, lambda v: f"{v:.1e}"),
    "duality_gap": ("duality gap (median)", False, lambda v: f"{v:.1e}"),
    "x_error": ("x_error (median)", False, lambda v: f"{v:.1e}"),
}


def fmt_or_dash(value: float, formatter: Callable[[float], str]) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return formatter(value)


def format_stats(stats: pd.DataFrame) -> pd.DataFrame:
    """Display table of :func:`solver_stats`, best cell per column and start in bold."""
    shown = pd.DataFrame(index=stats.index)
    shown["rows"] = stats["rows"].astype(int)
    for col, (header, higher, fmt) in STAT_COLUMNS.items():
        cells = []
        for (_, start), value in stats[col].items():
            group = stats.xs(start, level="start")[col].dropna()
            best = group.max() if higher else group.min()
            text = fmt_or_dash(value, fmt)
            tie = len(group) > 1 and not group.empty and text == fmt_or_dash(best, fmt)
            cells.append(f"**{text}**" if tie else text)
        shown[header] = cells
    shown["failures (status)"] = stats["failures"]
    shown["warm-started [%]"] = [
        fmt_or_dash(v, lambda x: f"{100 * x:.0f}") for v in stats["warm_started"]
    ]
    return shown.reset_index()


def winners(df: pd.DataFrame, levels: Sequence[str], shift: float = SHIFT) -> pd.DataFrame:
    """Best solver per (settings, start) for each headline metric, with its value."""
    rows = []
    metrics = ("success", "shgeom", "median", "p99", "primal_residual", "x_error")
    for level in levels:
        data = df[df["settings"] == level]
        if data.empty:
            continue
        stats = solver_stats(data, shift)
        for start in stats.index.get_level_values("start").unique():
            group = stats.xs(start, level="start")
            row = {"settings": level, "start": start}
            for col in metrics:
                header, higher, fmt = STAT_COLUMNS[col]
                values = group[col].dropna()
                if values.empty:
                    row[header] = "—"
                    continue
                best = values.max() if higher else values.min()
                text = fmt(best)
                tied = [name for name, v in values.items() if fmt(v) == text]
                names = "all" if len(tied) == len(values) > 1 else "/".join(tied)
                row[header] = f"{names} ({text})"
            rows.append(row)
    return pd.DataFrame(rows)
