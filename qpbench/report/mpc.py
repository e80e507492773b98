"""The solvers as an MPC loop runs them: cold, warm and hot side by side, deadline misses.

- :func:`start_comparison`: per family and settings level, each solver's median
  step time cold / warm / hot, the hot/cold ratio, success and x error per
  start, and whether its session is native;
- :func:`deadline_stats`: per family, solver and level, the share of ``hot``
  steps whose time exceeds the scenario's sampling interval τ and the worst
  step;
- :func:`mpc_best`: per family, the solver to put in an MPC loop: hot, success
  ≥ :data:`~qpbench.report.stats.MIN_SUCCESS` at the level, fewest deadline
  misses, then the lowest p99 step time.

Times are per step as each start measures them: ``cold`` and ``warm`` rows are
the median of R repeated calls after a warm-up call on the same data; a
``hot`` row is one update + solve, the first call on that step's data, as in a
loop. Failures count at their time limit (``effective_runtime``).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pandas as pd

from qpbench.loop.metrics import missed_deadlines
from qpbench.report.markdown import markdown_table, number
from qpbench.report.stats import (
    MIN_SUCCESS,
    add_effective_runtime,
    families,
    has_reference,
    time_cell,
)

logger = logging.getLogger(__name__)

#: Start modes, in display order.
STARTS = ("cold", "warm", "hot")
#: Level at which the MPC solver is named, if present.
HEADLINE_LEVEL = "high"


def _levels(df: pd.DataFrame) -> list[str]:
    from qpbench.report.levels import level_order

    return level_order(df)


def _native(rows: pd.DataFrame) -> bool | None:
    if "session_native" not in rows:
        return None
    values = rows["session_native"].dropna()
    return None if values.empty else bool(values.iloc[-1])


def native_text(value: bool | None) -> str:
    """``native``, ``per call`` or ``—`` (no hot rows)."""
    if value is None:
        return "—"
    return "native" if value else "per call"


def _misses(rows: pd.DataFrame) -> pd.Series:
    """Deadline miss per row: the stored flag, else runtime > τ (no runtime: a miss).

    A row without τ has no deadline: NaN (shown n/a), never a miss.
    """
    tau_known = rows["tau"].notna() if "tau" in rows else pd.Series(False, rows.index)
    if not tau_known.any():
        return pd.Series(np.nan, rows.index)
    if "deadline_miss" in rows and rows["deadline_miss"].notna().all():
        return rows["deadline_miss"].astype(bool)
    tau = rows["tau"].astype(float)
    # the one rule (no runtime: a miss), per row's own τ (NaN where a row has none)
    return pd.Series(
        [missed_deadlines([t], d)[0] for t, d in zip(rows["runtime"], tau, strict=True)],
        index=rows.index,
    )


def _paired_ratio(rows: pd.DataFrame, top: str, bottom: str) -> float:
    """Median effective runtime of ``top`` over that of ``bottom``, on their common instances."""
    a = rows[rows["start"] == top].groupby("instance")["effective_runtime"].median()
    b = rows[rows["start"] == bottom].groupby("instance")["effective_runtime"].median()
    common = a.index.intersection(b.index)
    if common.empty:
        return math.nan
    low = float(b[common].median())
    return float(a[common].median()) / low if low > 0 else math.nan


def start_comparison(df: pd.DataFrame) -> pd.DataFrame:
    """Per (family, settings, solver): what cold, warm and hot cost and give.

    Columns: ``median_<start>`` [s] (effective runtime), ``limit_<start>`` [s]
    (the time limit failures count at), ``success_<start>``
    [fraction], ``x_error_<start>`` (median), ``hot_cold`` (ratio of the hot
    and cold medians over the instances that have both: the hot chain may cover
    more steps than the cold sample, and other steps cost other times),
    ``native`` (bool or None), ``setup`` (median session
    setup [s]), ``reopens`` (largest count). Only instances with an accepted
    reference.
    """
    data = add_effective_runtime(df[has_reference(df)])
    out = []
    for (family, level, solver), rows in data.groupby(["scenario", "settings", "solver"]):
        row: dict[str, object] = {"scenario": family, "settings": level, "solver": solver}
        for start in STARTS:
            part = rows[rows["start"] == start]
            t = part["effective_runtime"].to_numpy(dtype=float)
            row[f"median_{start}"] = float(np.median(t)) if t.size else math.nan
            row[f"limit_{start}"] = float(part["effective_limit"].max()) if len(part) else math.inf
            row[f"success_{start}"] = float(part["success"].mean()) if len(part) else math.nan
            err = part["x_error"].to_numpy(dtype=float)
            err = err[np.isfinite(err)]
            row[f"x_error_{start}"] = float(np.median(err)) if err.size else math.nan
        row["hot_cold"] = _paired_ratio(rows, "hot", "cold")
        hot_rows = rows[rows["start"] == "hot"]
        row["native"] = _native(hot_rows)
        setup = hot_rows["setup_time"].dropna() if "setup_time" in hot_rows else pd.Series()
        row["setup"] = float(setup.median()) if len(setup) else math.nan
        reopens = (
            hot_rows["session_reopens"].dropna() if "session_reopens" in hot_rows else pd.Series()
        )
        row["reopens"] = int(reopens.max()) if len(reopens) else 0
        out.append(row)
    return pd.DataFrame(out)


def deadline_stats(df: pd.DataFrame, start: str = "hot") -> pd.DataFrame:
    """Per (family, solver, settings), the ``start`` steps against the deadline τ.

    Columns: ``steps``, ``tau`` [s], ``misses`` (count; NaN without τ),
    ``miss_share`` [fraction; NaN without τ], ``worst`` [s] (largest step time;
    the time limit for a step without an answer), ``worst_step``,
    ``worst_min``, ``worst_max`` [s] (that step's fastest and slowest pass),
    ``success`` [fraction], ``success_feasible`` [fraction] (over the steps with an
    accepted reference), ``infeasible_steps`` (those without: "not found" is the
    right answer there), ``p99`` [s]. All rows count, with or without an accepted
    reference: a loop has to answer at every step.
    """
    hot = df[df["start"] == start]
    out = []
    for (family, solver, level), rows in hot.groupby(["scenario", "solver", "settings"]):
        misses = _misses(rows)
        runtime = rows["runtime"].astype(float)
        limit = rows["time_limit"].astype(float) if "time_limit" in rows else runtime * math.nan
        t = runtime.where(runtime.notna(), limit)
        worst = int(np.nanargmax(t.to_numpy())) if t.notna().any() else 0
        tau = rows["tau"].dropna() if "tau" in rows else pd.Series(dtype=float)
        out.append(
            {
                "scenario": family,
                "solver": solver,
                "settings": level,
                "steps": len(rows),
                "tau": float(tau.iloc[0]) if len(tau) else math.nan,
                "misses": float(misses.sum()) if misses.notna().any() else math.nan,
                "miss_share": float(misses.mean()) if misses.notna().any() else math.nan,
                "worst": float(t.iloc[worst]) if t.notna().any() else math.nan,
                "worst_failed": bool(pd.isna(runtime.iloc[worst])) if len(rows) else False,
                "worst_step": int(rows["step"].iloc[worst]),
                "worst_min": _at(rows, "runtime_min", worst),
                "worst_max": _at(rows, "runtime_max", worst),
                "success": float(rows["success"].fillna(False).astype(bool).mean()),
                "success_feasible": float(
                    rows.loc[has_reference(rows), "success"].fillna(False).astype(bool).mean()
                )
                if has_reference(rows).any()
                else math.nan,
                "infeasible_steps": int((~has_reference(rows)).sum()),
                "p99": float(np.nanpercentile(t, 99)) if t.notna().any() else math.nan,
                "native": _native(rows),
            }
        )
    return pd.DataFrame(out)


def _at(rows: pd.DataFrame, column: str, i: int) -> float:
    if column not in rows:
        return math.nan
    value = rows[column].iloc[i]
    return math.nan if value is None or pd.isna(value) else float(value)


def _suffixed(stats: pd.DataFrame, suffix: str) -> pd.DataFrame:
    return stats.assign(settings=stats["settings"] + suffix)


def _misses_text(share: float, misses: float, steps: int) -> str:
    """``"1.5 (3/200)"``, or ``n/a (no τ)`` for steps without a deadline."""
    if math.isnan(share):
        return "n/a (no τ)"
    return f"{_pct(share)} ({int(misses)}/{steps})"


def mpc_best(df: pd.DataFrame, level: str = HEADLINE_LEVEL) -> pd.DataFrame:
    """Per family, the solvers ranked for an MPC loop at ``level`` (hot rows).

    Eligible: success ≥ :data:`MIN_SUCCESS` on the steps with an accepted reference
    (on the others, infeasible by design, no solver can succeed); order: fewest
    deadline misses, then lowest p99 step time, then name. Returns the
    :func:`deadline_stats` rows of the eligible solvers, best first within each family.
    """
    return rank_for_loop(deadline_stats(df), level)


def rank_for_loop(stats: pd.DataFrame, level: str = HEADLINE_LEVEL) -> pd.DataFrame:
    """:func:`mpc_best` from :func:`deadline_stats` rows already computed."""
    if stats.empty:
        return stats
    stats = stats[(stats["settings"] == level) & (stats["success_feasible"] >= MIN_SUCCESS)]
    return stats.sort_values(["scenario", "misses", "p99", "solver"]).reset_index(drop=True)


def _ms(seconds: float) -> str:
    return number(1e3 * seconds, ".3g")


def _pct(share: float) -> str:
    return number(100 * share, ".1f")


def mpc_lines(df: pd.DataFrame) -> list[str]:
    """The "Details at a glance" lines: the MPC-loop solver per family, native sessions."""
    if "start" not in df or not (df["start"] == "hot").any():
        return ["No `hot` rows (`qpbench solve --start hot`): no MPC-loop verdict."]
    levels = _levels(df[df["start"] == "hot"])
    level = HEADLINE_LEVEL if HEADLINE_LEVEL in levels else levels[-1]
    note = "" if level == HEADLINE_LEVEL else f" (no `{HEADLINE_LEVEL}` hot rows)"
    ranked = mpc_best(df, level)
    lines = []
    hot_families = sorted(set(df.loc[df["start"] == "hot", "scenario"]))
    order = [f for f in families(df) if f in hot_families] + [
        f for f in hot_families if f not in families(df)
    ]
    for family in order:
        rows = ranked[ranked["scenario"] == family]
        head = f"MPC loop `{family}` at `{level}`{note}"
        if rows.empty:
            lines.append(f"{head}: no solver reached {100 * MIN_SUCCESS:.0f}% success hot.")
            continue
        best = rows.iloc[0]
        misses = (
            f"deadline misses {_pct(best.miss_share)}% of {best.steps} steps "
            f"(τ = {_ms(best.tau)} ms)"
            if not math.isnan(best.miss_share)
            else f"deadline misses n/a ({best.steps} steps, no τ: give `--tau`)"
        )
        text = (
            f"{head}: **{best.solver}** (hot, {native_text(best.native)} session): "
            f"{misses}, worst step {_ms(best.worst)} ms, "
            f"success {_pct(best.success)}%"
        )
        if len(rows) > 1:
            nxt = rows.iloc[1]
            text += f"; next {nxt.solver} ({_pct(nxt.miss_share)}% misses)"
        lines.append(text + ".")
    stats = deadline_stats(df)
    natives = stats.drop_duplicates("solver").set_index("solver")["native"]
    lines.append(
        "Sessions: "
        + ", ".join(f"{s} {native_text(v)}" for s, v in sorted(natives.items()))
        + " (native: the solver's own workspace kept and updated; per call: a fresh "
        "call or setup at every step)."
    )
    return lines


def _comparison_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Display table: one row per solver, only the starts that have rows."""
    starts = [s for s in STARTS if rows[f"median_{s}"].notna().any()]
    names = "/".join(starts)
    shown = []
    for r in rows.sort_values("solver").itertuples():
        times = {s: time_cell(getattr(r, f"median_{s}"), getattr(r, f"limit_{s}")) for s in STARTS}
        failed = ">limit" in (times["hot"], times["cold"])
        hot = "hot" in starts
        shown.append(
            {
                "solver": r.solver,
                "session": native_text(r.native),
                **{f"{s} [ms]": times[s] for s in starts},
                "hot / cold": "—" if failed else number(r.hot_cold, ".2f"),
                f"success {names} [%]": "/".join(_pct(getattr(r, f"success_{s}")) for s in starts),
                f"x_error {names} (median)": "/".join(
                    number(getattr(r, f"x_error_{s}"), ".1e") for s in starts
                ),
                "setup [ms]": _ms(r.setup),
                "reopenings": str(r.reopens) if hot else "—",
            }
        )
    return pd.DataFrame(shown).set_index("solver")


def _deadline_table(rows: pd.DataFrame, levels: list[str]) -> pd.DataFrame:
    shown: dict[str, dict[str, str]] = {}
    for r in rows.itertuples():
        cell = shown.setdefault(str(r.solver), {"session": native_text(r.native)})
        if r.settings not in levels:
            continue
        cell[f"{r.settings}: misses [%]"] = _misses_text(r.miss_share, r.misses, r.steps)
        spread = ""
        if not math.isnan(r.worst_min) and r.worst_max > r.worst_min:
            spread = f", passes {_ms(r.worst_min)}–{_ms(r.worst_max)}"
        worst = ">limit" if r.worst_failed else _ms(r.worst)
        cell[f"{r.settings}: worst [ms] (step)"] = f"{worst} ({r.worst_step}{spread})"
    table = pd.DataFrame.from_dict(shown, orient="index")
    cols = ["session"] + [c for lv in levels for c in table.columns if c.startswith(f"{lv}:")]
    return table.reindex(columns=cols).fillna("—").sort_index()


def _warm_modes(df: pd.DataFrame) -> str:
    """How the hot rows were warm-started, from their ``warm_mode`` column."""
    if "warm_mode" not in df:
        return "warm mode not recorded"
    modes = sorted(df.loc[df["start"] == "hot", "warm_mode"].dropna().unique())
    text = {
        "shifted": "shifted one step along the horizon",
        "unshifted": "as it is, unshifted",
    }
    return "; ".join(text.get(m, str(m)) for m in modes) or "warm mode not recorded"


def _coverage(df: pd.DataFrame, family: str, level: str) -> str:
    """ "60 instances cold and warm, 1000 hot": what each start of a table covers."""
    rows = df[(df["scenario"] == family) & (df["settings"] == level) & has_reference(df)]
    counts: dict[int, list[str]] = {}
    for start in STARTS:
        n = int(rows.loc[rows["start"] == start, "instance"].nunique())
        if n:
            counts.setdefault(n, []).append(start)
    return ", ".join(f"{n} instances {' and '.join(s)}" for n, s in counts.items())


def section_mpc(df: pd.DataFrame) -> str:
    """The "MPC loop" section: cold / warm / hot per family and level, deadline misses."""
    parts = [
        "## Solvers in an MPC loop: cold, warm, hot\n",
        "`cold`: one qpsolvers call from nothing; `warm`: one qpsolvers call from the "
        "previous step's cold solution (x, and y, z where the solver's qpsolvers interface "
        "takes them); `hot`: each scenario's steps in order through one persistent solver "
        "session (native workspace updated with the new data, or a call per step where "
        "the solver has none), warm-started from the session's previous solution "
        f"({_warm_modes(df)}). Every start is timed the same way: one call per step, in "
        "step order, no warm-up call; with R passes a step's time is its median over the "
        "passes (a hot time is one update + solve, as a loop pays it). Failures count at "
        "the time limit. Instances with an accepted reference only. `hot / cold` is "
        "the ratio of the medians over the instances that have both rows (the hot "
        "chains cover more steps than the cold sample).\n",
    ]
    if "start" not in df or not (df["start"] == "hot").any():
        parts.append("No `hot` rows in the results: run `qpbench solve --start cold warm hot`.\n")
    comparison = start_comparison(df)
    levels = _levels(df)
    for family in families(df):
        for level in levels:
            rows = comparison[
                (comparison["scenario"] == family) & (comparison["settings"] == level)
            ]
            if rows.empty:
                continue
            parts.append(
                markdown_table(
                    _comparison_table(rows),
                    f"`{family}`, settings `{level}`: median step time per start "
                    f"({_coverage(df, family, level)})",
                )
            )
    stats = deadline_stats(df)
    if not stats.empty:
        parts.append(
            "### Deadline misses (hot)\n\n"
            "Share of hot steps whose time (update + solve) exceeds the scenario's sampling "
            "interval τ (a step without an answer counts as a miss), and the worst step, per "
            "solver and settings level. All hot rows count.\n"
        )
        for family in sorted(stats["scenario"].unique()):
            rows = stats[stats["scenario"] == family]
            tau = rows["tau"].dropna()
            tau_text = f"τ = {_ms(float(tau.iloc[0]))} ms" if len(tau) else "τ unknown"
            steps = ", ".join(
                f"{int(n)} at `{lv}`" for lv, n in rows.groupby("settings")["steps"].max().items()
            )
            parts.append(
                markdown_table(
                    _deadline_table(rows, _levels(rows)),
                    f"`{family}` ({tau_text}): deadline misses (hot steps: {steps})",
                )
            )
    paced = deadline_stats(df, "paced")
    if not paced.empty:
        parts.append(
            "### Paced beside back to back (hot)\n\n"
            "`paced` rows are hot chains whose steps start at the τ ticks, the process "
            "sleeping in between as a real-time loop does, so the wake-up cost is in; "
            "`hot` rows run the same steps back to back.\n"
        )
        for family in sorted(paced["scenario"].unique()):
            both = pd.concat(
                [
                    _suffixed(stats[stats["scenario"] == family], " hot"),
                    _suffixed(paced[paced["scenario"] == family], " paced"),
                ]
            )
            parts.append(
                markdown_table(
                    _deadline_table(both, sorted(set(both["settings"]))),
                    f"`{family}`: back to back (hot) and paced",
                )
            )
    return "\n".join(parts)
