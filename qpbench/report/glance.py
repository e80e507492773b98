"""The "Details at a glance" list below the report's answer, computed from the data.

Every number in it is taken from the results and loop tables; nothing is
written by hand:

- per family (instances with an accepted reference), the fastest solver at
  ``high`` by shifted geometric mean among those with success ≥
  :data:`~qpbench.report.stats.MIN_SUCCESS`, and its ratio to the next one;
- per family, the solver for an MPC loop: hot, success ≥ the threshold, fewest
  deadline misses (:mod:`~qpbench.report.mpc`), and which sessions are native;
- the instances without an accepted reference, and whether any solver claimed
  a solution on them;
- the closed-loop MSRE of ``rnn-realtime`` beside ``reference`` on fig1/fig8;
- per scenario of fig1/fig8, the fastest solver in closed loop, each solver on
  its best formulation (:mod:`~qpbench.report.loop_forms`; hpipm and qpoases
  are peers like any other);
- every loop run with a limit violation (margin < :data:`MARGIN_TOL`), and
  every loop run that did not finish.
"""

from __future__ import annotations

import logging
import math

import pandas as pd

from qpbench.report.levels import level_order, wrong_claims
from qpbench.report.loop_forms import fastest_solvers, formulation_cell
from qpbench.report.markdown import MARGIN_TOL
from qpbench.report.mpc import mpc_lines
from qpbench.report.stats import (
    MIN_SUCCESS,
    NO_ANSWER,
    SHIFT,
    families,
    has_reference,
    ranked_fastest,
    solver_stats,
)

logger = logging.getLogger(__name__)

#: Margin columns of the loop summary → (name, unit).
MARGINS = {
    "margin_theta": ("θ", "rad"),
    "margin_dtheta": ("dθ", "rad/s"),
    "margin_ddtheta": ("ddθ", "rad/s²"),
}


#: Level at which the fastest solver is named, if present.
HEADLINE_LEVEL = "high"


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3g} ms"


def fastest_lines(df: pd.DataFrame, shift: float = SHIFT) -> list[str]:
    """One line per family: the fastest solver at :data:`HEADLINE_LEVEL` and its lead."""
    levels = level_order(df)
    if not levels:
        return []
    level = HEADLINE_LEVEL if HEADLINE_LEVEL in levels else levels[-1]
    note = "" if level == HEADLINE_LEVEL else f" (no `{HEADLINE_LEVEL}` rows)"
    feasible = df[has_reference(df)]
    lines = []
    for fam in families(df):
        rows = feasible[(feasible["scenario"] == fam) & (feasible["settings"] == level)]
        if rows.empty:
            lines.append(f"`{fam}` at `{level}`{note}: no rows.")
            continue
        ranked = ranked_fastest(solver_stats(rows, shift), MIN_SUCCESS)
        head = f"`{fam}` at `{level}`{note}"
        if ranked.empty:
            lines.append(f"{head}: no solver reached {100 * MIN_SUCCESS:.0f}% success.")
            continue
        best = ranked.iloc[0]
        k = int(rows.loc[rows["start"] == best.start, "instance"].nunique())
        text = (
            f"{head}: fastest **{best.solver}** ({best.start}, over {k} instances), "
            "shifted geometric mean "
            f"{_ms(best.shgeom)}, success {100 * best.success:.1f}%"
        )
        if len(ranked) > 1:
            nxt = ranked.iloc[1]
            ratio = nxt.shgeom / best.shgeom if best.shgeom > 0 else math.inf
            text += f"; {ratio:.2f}× ahead of {nxt.solver} ({nxt.start}, {_ms(nxt.shgeom)})."
        else:
            text += f"; no other solver has success ≥ {100 * MIN_SUCCESS:.0f}%."
        lines.append(text)
    return lines


def no_reference_line(df: pd.DataFrame) -> list[str]:
    """A line on the instances without an accepted reference, if there are any."""
    missing = df[~has_reference(df)]
    if missing.empty:
        return []
    per = missing.groupby("scenario")["instance"].nunique()
    where = ", ".join(f"`{k}` {v}" for k, v in per.items())
    liars = wrong_claims(df)
    status = missing["status"].fillna("?")
    silent = int((~missing["found"].fillna(False).astype(bool) & status.isin(NO_ANSWER)).sum())
    if liars.empty:
        verdict = "no solver claimed a solution on them (correct)"
        if silent:
            verdict += (
                f"; {silent} of their {len(missing)} rows gave no answer (timeout, error, crash)"
            )
    else:
        names = ", ".join(sorted(set(liars["solver"])))
        verdict = f"**claimed a solution on them (wrong): {names}**"
    return [
        f"{missing['instance'].nunique()} instances have no accepted reference ({where}): "
        f"left out of the runtime statistics; {verdict}."
    ]


def _ok_row(loop: pd.DataFrame, scenario: str, config: str) -> pd.Series | None:
    rows = loop[(loop["scenario"] == scenario) & (loop["config"] == config)]
    rows = rows[rows["status"] == "ok"]
    return rows.iloc[-1] if len(rows) else None


def fastest_loop_lines(loop: pd.DataFrame) -> list[str]:
    """Per scenario fig1/fig8: the fastest solver in closed loop, on its best formulation."""
    lines = []
    for scenario in ("fig1", "fig8"):
        rows = loop[loop["scenario"] == scenario]
        if rows.empty:
            continue
        ranked = fastest_solvers(rows)
        head = f"Closed loop `{scenario}`, each solver on its best formulation"
        if ranked.empty:
            lines.append(f"{head}: no solver ran every step without a failed step.")
            continue
        best = ranked.iloc[0]
        text = (
            f"{head}: fastest **{best.config}** ({formulation_cell(best)}), median "
            f"{_ms(float(best.time_median))} per step, of {len(ranked)} solvers without "
            "a failed step"
        )
        if len(ranked) > 1:
            nxt = ranked.iloc[1]
            text += f"; next {nxt.config} ({formulation_cell(nxt)}, {_ms(float(nxt.time_median))})"
        lines.append(text + ".")
    return lines


def loop_lines(loop: pd.DataFrame) -> list[str]:
    """MSRE of rnn-realtime vs reference on fig1/fig8; limit violations; unfinished runs."""
    lines = []
    for scenario in ("fig1", "fig8"):
        rnn, ref = _ok_row(loop, scenario, "rnn-realtime"), _ok_row(loop, scenario, "reference")
        if rnn is None or ref is None:
            absent = [c for c, r in (("rnn-realtime", rnn), ("reference", ref)) if r is None]
            lines.append(f"Closed loop `{scenario}`: no `ok` run of {', '.join(absent)}.")
            continue
        a, b = float(rnn["msre"]), float(ref["msre"])
        ratio = f" (ratio {a / b:.3f})" if b > 0 and math.isfinite(a) else ""
        after = " after the disturbance" if pd.notna(rnn.get("disturbance_time")) else ""
        lines.append(
            f"Closed loop `{scenario}`: MSRE{after} of rnn-realtime {a:.3e} m vs reference "
            f"{b:.3e} m{ratio}."
        )
    lines += fastest_loop_lines(loop)
    bad = []
    for _, r in loop.iterrows():
        for col, (name, unit) in MARGINS.items():
            v = pd.to_numeric(r.get(col), errors="coerce")
            if pd.notna(v) and float(v) < MARGIN_TOL:
                bad.append(f"`{r['scenario']}`/`{r['config']}` {name} {float(v):.3g} {unit}")
    if bad:
        lines.append(
            f"**Limit violations in closed loop (margin < {MARGIN_TOL:g})**: "
            + "; ".join(bad)
            + "."
        )
    elif len(loop):
        lines.append(f"No closed-loop run violated a limit (all margins ≥ {MARGIN_TOL:g}).")
    lost = loop[loop["status"] != "ok"]
    if len(lost):
        lines.append(
            "Closed-loop runs that did not finish: "
            + ", ".join(f"`{r.scenario}`/`{r.config}` ({r.status})" for r in lost.itertuples())
            + "."
        )
    return lines


def section_glance(
    results: pd.DataFrame | None, loop: pd.DataFrame | None, shift: float = SHIFT
) -> str:
    """The "Details at a glance" bullet list (Markdown), from the instance and loop tables."""
    lines: list[str] = []
    if results is not None and len(results):
        lines += fastest_lines(results, shift)
        lines += mpc_lines(results)
        lines += no_reference_line(results)
    else:
        lines.append("No instance results.")
    if loop is not None and len(loop):
        lines += loop_lines(loop)
    else:
        lines.append("No closed-loop results.")
    intro = (
        f"Generated from the data below. Fastest: by shifted geometric mean of runtime "
        f"(shift {1e3 * shift:g} ms) among solvers with success ≥ {100 * MIN_SUCCESS:.0f}%, "
        "best of its starts, over the instances with an accepted reference. MPC loop: "
        "hot rows, fewest steps over τ, then lowest p99. Closed loop: each QP solver (and "
        "converged neural config) on its best formulation, ranked by median solver time per "
        "step among the runs that are `ok`, complete and without a failed step.\n"
    )
    return "## Details at a glance\n\n" + intro + "\n" + "\n".join(f"- {x}" for x in lines) + "\n"
