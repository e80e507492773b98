"""Solver statistics of the instance results (`reports/README.md`, "Solver metrics").

A row that is not a success (``success`` false, including ``timeout``, ``error``
and ``crashed``) counts at its time limit in every runtime statistic.

Runtime statistics are taken per instance family (``scenario``) and only over
the instances with an accepted reference solution (``reference_solver`` not
null, :func:`has_reference`): an instance without one is infeasible or unsolved
by every solver, and counting it at the time limit for everybody would only
flatten the comparison. Those instances are judged apart
(:func:`no_reference_stats`): did the solver say "not found" (correct) or claim
a solution (wrong)?"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Collection, Sequence

import numpy as np
import pandas as pd

logger = logging.getLogger(__name__)

#: Shift of the shifted geometric mean of runtimes [s].
SHIFT = 1e-3


#: Time limit assumed for rows that record none [s].
DEFAULT_TIME_LIMIT = 10.0


#: Instance families shown first, in this order (others follow, sorted).
FAMILY_ORDER = ("fig1", "fig8", "experiment")


#: Statuses that are no answer at all (neither "found" nor "not found").
NO_ANSWER = ("timeout", "error", "crashed")


#: Smallest success rate of a solver that may be called "fastest" [fraction].
MIN_SUCCESS = 0.95


def has_reference(df: pd.DataFrame) -> pd.Series:
    """Boolean per row: the row's instance has an accepted reference solution.

    A table without a ``reference_solver`` column counts every instance as having one.
    """
    if "reference_solver" not in df:
        return pd.Series(True, index=df.index)
    ref = df["reference_solver"]
    return ref.notna() & (ref.fillna("").astype(str).str.len() > 0)


def family_key(name: str) -> tuple[int, str]:
    """Sort key of an instance family: :data:`FAMILY_ORDER` first, then by name."""
    if name in FAMILY_ORDER:
        return (FAMILY_ORDER.index(name), "")
    return (len(FAMILY_ORDER), name)


def families(df: pd.DataFrame) -> list[str]:
    """The families (``scenario``) with at least one instance with an accepted reference."""
    names = df.loc[has_reference(df), "scenario"].dropna().unique()
    return sorted((str(n) for n in names), key=family_key)


def reference_solvers(df: pd.DataFrame) -> dict[str, int]:
    """Solver that made the accepted reference → number of instances, over ``df``."""
    if "reference_solver" not in df:
        return {}
    per_instance = df[has_reference(df)].drop_duplicates("instance")
    counts = per_instance["reference_solver"].astype(str).value_counts()
    return {str(k): int(v) for k, v in counts.items()}


def add_effective_runtime(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``effective_runtime`` [s]: the runtime if ``success``, else the time limit."""
    df = df.copy()
    df["success"] = df["success"].fillna(False).astype(bool)
    limit = df["time_limit"].astype(float) if "time_limit" in df else pd.Series(np.nan, df.index)
    fallback = float(limit.max()) if limit.notna().any() else DEFAULT_TIME_LIMIT
    limit = limit.fillna(fallback)
    runtime = df["runtime"].astype(float)
    df["effective_runtime"] = np.where(df["success"] & runtime.notna(), runtime, limit)
    df["effective_limit"] = limit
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

    Runtimes count each failure at its time limit (``effective_runtime``); ``limit``
    is that limit, so that a statistic at it is shown as a failure, not a time.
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
                "limit": float(rows["effective_limit"].max())
                if "effective_limit" in rows
                else math.inf,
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


#: Runtime statistics shown as ">limit" when they reach the time limit.
AT_LIMIT_COLUMNS = ("median", "p99")


def time_cell(value: float, limit: float, fmt: str = ".3g") -> str:
    """A time [s] in ms, or ``>limit`` when it is the time limit a failure counts at."""
    if value is None or math.isnan(value):
        return "—"
    if value >= limit * (1 - 1e-9):
        return ">limit"
    return format(1e3 * value, fmt)


def fmt_or_dash(value: float, formatter: Callable[[float], str]) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return formatter(value)


def format_stats(stats: pd.DataFrame, reference: Collection[str] = ()) -> pd.DataFrame:
    """Display table of :func:`solver_stats`, best cell per column and start in bold.

    The ``x_error`` of a solver in ``reference`` (it made the reference
    solutions) is marked "(ref.)" and is never bold: it is 0 by construction.
    """
    shown = pd.DataFrame(index=stats.index)
    shown["rows"] = stats["rows"].astype(int)
    for col, (header, higher, fmt) in STAT_COLUMNS.items():
        cells = []
        for (solver, start), value in stats[col].items():
            group = stats.xs(start, level="start")[col]
            if col == "x_error":
                group = group[~group.index.isin(list(reference))]
            group = group.dropna()
            best = group.max() if higher else group.min()
            text = fmt_or_dash(value, fmt)
            limit = float(stats.loc[(solver, start), "limit"]) if "limit" in stats else math.inf
            if col in AT_LIMIT_COLUMNS:
                text = time_cell(value, limit)
            elif col in ("shgeom", "shgeom_ratio") and stats.loc[(solver, start), "success"] == 0:
                text = "fail"
            if col == "x_error" and solver in reference:
                cells.append(f"{text} (ref.)")
                continue
            tie = len(group) > 1 and not group.empty and text == fmt_or_dash(best, fmt)
            cells.append(f"**{text}**" if tie else text)
        shown[header] = cells
    shown["failures (status)"] = stats["failures"]
    shown["warm-started [%]"] = [
        fmt_or_dash(v, lambda x: f"{100 * x:.0f}") for v in stats["warm_started"]
    ]
    return shown.reset_index()


def winners(
    df: pd.DataFrame,
    levels: Sequence[str],
    shift: float = SHIFT,
    reference: Collection[str] = (),
) -> pd.DataFrame:
    """Best solver per (settings, start) for each headline metric, with its value.

    ``df`` should be one family's rows with an accepted reference. The solvers
    in ``reference`` (they made the reference) are left out of the ``x_error``
    column, where they would win by construction.
    """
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
                values = group[col]
                if col == "x_error":
                    values = values[~values.index.isin(list(reference))]
                    header = f"{header[:-1]}, excl. reference solver)" if reference else header
                values = values.dropna()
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


def ranked_fastest(stats: pd.DataFrame, min_success: float = MIN_SUCCESS) -> pd.DataFrame:
    """Solvers with success ≥ ``min_success``, fastest first by shifted geometric mean.

    ``stats`` is a :func:`solver_stats` table; each solver keeps its best start.
    Returns columns solver, start, success, shgeom [s].
    """
    flat = stats.reset_index()
    ok = flat[(flat["success"] >= min_success) & flat["shgeom"].notna()]
    ok = ok.sort_values(["shgeom", "solver", "start"]).drop_duplicates("solver")
    return ok[["solver", "start", "success", "shgeom"]].reset_index(drop=True)


def no_reference_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per (solver, settings, start), the answers on instances without an accepted reference.

    ``df`` holds only such rows. Columns: ``instances``; ``not_found`` (the
    solver said so: correct); ``no_answer`` (status in :data:`NO_ANSWER`: it
    gave none within the limit); ``found`` (it claimed a solution: wrong, unless
    the reference failed on a feasible QP); ``found_within_tol`` (of those, with
    all three residuals ≤ ε: a sign that the instance may be feasible after
    all); ``time_median``, ``time_max`` [s]: time to answer, the measured
    runtime, or the time limit where none was measured (timeout, crash);
    ``time_limit`` [s]; ``statuses``.
    """
    out = []
    res_cols = ["primal_residual", "dual_residual", "duality_gap"]
    for (solver, level, start), rows in df.groupby(["solver", "settings", "start"], sort=True):
        found = rows["found"].fillna(False).astype(bool)
        tol = rows["success_tol"].astype(float) if "success_tol" in rows else math.nan
        within = (rows[res_cols].astype(float).le(tol, axis=0)).all(axis=1) & found
        t = rows["runtime"].astype(float)
        limit = rows["time_limit"].astype(float) if "time_limit" in rows else t * math.nan
        t = t.fillna(limit).fillna(DEFAULT_TIME_LIMIT)
        status = rows["status"].fillna("?")
        no_answer = ~found & status.isin(NO_ANSWER)
        out.append(
            {
                "solver": solver,
                "settings": level,
                "start": start,
                "instances": int(rows["instance"].nunique()),
                "not_found": int((~found & ~no_answer).sum()),
                "no_answer": int(no_answer.sum()),
                "found": int(found.sum()),
                "found_within_tol": int(within.sum()),
                "time_median": float(t.median()),
                "time_max": float(t.max()),
                "time_limit": float(limit.max()) if limit.notna().any() else DEFAULT_TIME_LIMIT,
                "statuses": ", ".join(f"{k} {v}" for k, v in status.value_counts().items()),
            }
        )
    return pd.DataFrame(out)
