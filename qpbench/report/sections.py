"""Report sections: instance families, settings levels, closed loop, Table II."""

from __future__ import annotations

import logging
import math

import pandas as pd

from .inputs import CONFIG_ORDER, LEVELS, PAPER_CONFIGS, config_key
from .markdown import margin_cell, markdown_table, number
from .stats import format_stats, solver_stats, winners

logger = logging.getLogger(__name__)


def section_families(df: pd.DataFrame) -> str:
    """Sizes and counts of the instances per scenario."""
    rows = []

    def values(s: pd.Series) -> str:
        return ", ".join(str(v) for v in sorted(s.dropna().unique()))

    for scenario, g in df.groupby("scenario"):
        rows.append(
            {
                "scenario": scenario,
                "instances": g["instance"].nunique(),
                "steps": f"{int(g['step'].min())}–{int(g['step'].max())}",
                "n": values(g["n"]),
                "n_eq": values(g["n_eq"]),
                "n_ineq": values(g["n_ineq"]),
                "solvers": g["solver"].nunique(),
                "settings": values(g["settings"]),
                "rows": len(g),
                "reference solver": values(g["reference_solver"])
                if "reference_solver" in g
                else "—",
            }
        )
    table = pd.DataFrame(rows).set_index("scenario")
    return "## Instance families\n\n" + markdown_table(
        table, "Instances per scenario (n variables, n_eq equalities, n_ineq inequalities)"
    )


def _warm_note(df: pd.DataFrame) -> list[str]:
    """A warning when `warm` rows were mostly not given initial values."""
    warm = df[df["start"] == "warm"]
    if warm.empty or "warm_started" not in warm:
        return []
    share = float(warm["warm_started"].fillna(False).astype(bool).mean())
    if share >= 0.5:
        return []
    return [
        f"**Note:** only {100 * share:.0f}% of the `warm` rows were actually given initial "
        "values (the previous step's solution is needed, so a dump that keeps every K-th "
        "step has none); `warm` ≈ `cold` here.\n"
    ]


def section_levels(df: pd.DataFrame, shift: float) -> str:
    """Winner summary, then one table per settings level."""
    levels = [lv for lv in LEVELS if lv in set(df["settings"])]
    levels += sorted(set(df["settings"]) - set(LEVELS))
    tol = df.groupby("settings")["success_tol"].first().to_dict() if "success_tol" in df else {}
    parts = [
        "## Solvers per settings level\n",
        "Success: the solver reports a solution and the primal residual, dual residual "
        "and duality gap are all ≤ ε of the level (`default` is judged at 1e-3). "
        "Runtime statistics are over all rows; **a row that is not a success "
        "(including `timeout`, `error` and `crashed`) counts at its time limit**. "
        f"Shifted geometric mean: exp(mean(log(t + s))) − s with shift s = {1e3 * shift:g} ms. "
        "Residual and `x_error` medians are over the rows that returned a value. "
        "Bold: best value of the column among the solvers with the same start. "
        "Solvers without a `warm` row take no initial values.\n",
        *_warm_note(df),
        markdown_table(
            winners(df, levels, shift), "Winner per metric (value in brackets)", index=False
        ),
    ]
    for level in levels:
        stats = solver_stats(df[df["settings"] == level], shift)
        eps = tol.get(level)
        head = f"### Settings `{level}`" + (f" (ε = {eps:g})" if eps else "") + "\n"
        parts += [
            head,
            markdown_table(
                format_stats(stats), f"Solvers at `{level}`, cold and warm", index=False
            ),
        ]
    return "\n".join(parts)


def loop_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Display table of one scenario's closed-loop runs, best MSRE and time in bold."""
    rows = rows.sort_values("config", key=lambda s: s.map(config_key))
    ok = rows[rows["status"] == "ok"]
    best_msre = pd.to_numeric(ok["msre"], errors="coerce").min()
    best_time = pd.to_numeric(ok["time_median"], errors="coerce").min()
    out = []
    for _, r in rows.iterrows():
        msre = number(r.get("msre"), ".3e")
        time_med = number(1e3 * float(r.get("time_median", math.nan)), ".3g")
        ok_row = r["status"] == "ok"
        if ok_row and len(ok) > 1 and msre == number(best_msre, ".3e"):
            msre = f"**{msre}**"
        if ok_row and len(ok) > 1 and time_med == number(1e3 * best_time, ".3g"):
            time_med = f"**{time_med}**"
        status = str(r["status"]) + ("" if bool(r.get("complete", True)) else " (incomplete)")
        out.append(
            {
                "config": r["config"],
                "status": status,
                "MSRE [m]": msre,
                "recovery [s]": number(r.get("recovery_time"), ".3g"),
                "margin θ [rad]": margin_cell(r.get("margin_theta")),
                "margin dθ [rad/s]": margin_cell(r.get("margin_dtheta")),
                "margin ddθ [rad/s²]": margin_cell(r.get("margin_ddtheta")),
                "failed": number(r.get("failed_steps"), ".0f"),
                "relaxed": number(r.get("relaxed_steps"), ".0f"),
                "brake": number(r.get("brake_steps"), ".0f"),
                "time median [ms]": time_med,
                "p99 [ms]": number(1e3 * float(r.get("time_p99", math.nan)), ".3g"),
                "max [ms]": number(1e3 * float(r.get("time_max", math.nan)), ".3g"),
                "steps": number(r.get("steps"), ".0f"),
            }
        )
    return pd.DataFrame(out).set_index("config")


def section_loop(loop: pd.DataFrame) -> str:
    """Closed-loop metrics per scenario and config (form of the paper's Table II)."""
    parts = [
        "## Closed loop\n",
        "Per scenario and loop config (SPEC section 7): MSRE = max tracking error "
        "over t ≥ 0.5 s (over t ≥ t_d + 0.5 s after a disturbance at t_d); recovery = "
        "time from t_d to the first e ≤ 1e-3 m (`never`: not within the run; `—`: no "
        "disturbance); margins = smallest distance to the angle, velocity and "
        "acceleration limits (negative = violated); failed = steps without an accepted "
        "QP solution, of which relaxed (QP without (9e)) and brake (braking fallback); "
        "time = solver time per step. Bold: best MSRE and median time among `ok` runs. "
        "A run that timed out or crashed has status `timeout`/`crashed` and no metrics.\n",
    ]
    scenarios = sorted(loop["scenario"].unique())
    for scenario in scenarios:
        rows = loop[loop["scenario"] == scenario]
        scheme = (
            rows["scheme"].dropna().iloc[0]
            if "scheme" in rows and rows["scheme"].notna().any()
            else "rhc"
        )
        parts.append(
            markdown_table(loop_table(rows), f"Closed loop `{scenario}` (scheme {scheme})")
        )
        bad = rows[rows["status"] != "ok"]
        if "error" in bad and len(bad):
            for _, r in bad.iterrows():
                parts.append(f"- `{r['config']}`: {r['status']}: {r.get('error', '')}")
            parts.append("")
    return "\n".join(parts)


#: Scheme → (name, joint-limit levels, how handled, what is minimized).
SCHEMES = {
    "rhc": (
        "RHC (9)",
        "three: angle, velocity, acceleration",
        "directly, at each level",
        "both velocity and acceleration norms",
    ),
    "man": (
        "MAN (15)",
        "three: angle, velocity, acceleration",
        "indirectly, converted to the acceleration level",
        "acceleration norm",
    ),
    "mvn": (
        "MVN (16)",
        "two: angle, velocity",
        "indirectly, converted to the velocity level",
        "velocity norm",
    ),
}


#: The paper's MSRE column of Table II [m], on the paper's own path.
PAPER_MSRE = {"rhc": 2.789e-4, "man": 3.315e-3, "mvn": 3.142e-4}


def _scheme_scenario(base: str, scheme: str) -> str:
    return base if scheme == "rhc" else f"{base}-{scheme}"


def _scheme_row(loop: pd.DataFrame, scenario: str) -> pd.Series | None:
    rows = loop[(loop["scenario"] == scenario) & (loop["status"] == "ok")]
    for config in (*PAPER_CONFIGS, *CONFIG_ORDER):
        match = rows[rows["config"] == config]
        if len(match):
            return match.iloc[-1]
    return rows.iloc[-1] if len(rows) else None


def section_schemes(loop: pd.DataFrame | None) -> str:
    """Table II: the RHC scheme beside MAN (15) and MVN (16) on fig1 and fig8."""
    parts = ["## Table II: schemes\n"]
    rows = []
    for scheme, (name, levels, manner, minimized) in SCHEMES.items():
        r1 = None if loop is None else _scheme_row(loop, _scheme_scenario("fig1", scheme))
        r8 = None if loop is None else _scheme_row(loop, _scheme_scenario("fig8", scheme))
        if r8 is None:
            back = "not run"
        else:
            rec = float(r8.get("recovery_time", math.nan))
            back = f"yes ({rec:.3g} s)" if math.isfinite(rec) else "no"
        configs = sorted({str(r["config"]) for r in (r1, r8) if r is not None})
        rows.append(
            {
                "scheme": name,
                "joint-limit levels": levels,
                "limits handled": manner,
                "minimizes": minimized,
                "returns to path after disturbance (fig8)": back,
                "MSRE fig1 [m] (qpbench)": "not run" if r1 is None else number(r1["msre"], ".3e"),
                "MSRE fig8 [m] (qpbench, after t_d)": "not run"
                if r8 is None
                else number(r8["msre"], ".3e"),
                "loop config": ", ".join(configs) or "—",
                "MSRE [m]: paper's numbers on the paper's own path": f"{PAPER_MSRE[scheme]:.3e}",
            }
        )
    parts.append(
        "Scenarios: `fig1`/`fig8` for RHC, `fig1-man`/`fig8-man` for MAN and "
        "`fig1-mvn`/`fig8-mvn` for MVN; the loop config shown is the first of "
        f"{', '.join(PAPER_CONFIGS)} present, else any `ok` run. 'Returns to path' is "
        "computed: the recovery time after the disturbance is finite. The last column "
        "is **quoted from the paper (Table II), on the paper's own path and parameters**, "
        "not measured here.\n"
    )
    parts.append(markdown_table(pd.DataFrame(rows).set_index("scheme"), "Table II (schemes)"))
    if loop is None:
        parts.append("No closed-loop results: the measured columns are empty.\n")
    return "\n".join(parts)
