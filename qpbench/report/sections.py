"""Report sections: instance families, closed loop, Table II.

The solver sections are in :mod:`.levels`, the headline in :mod:`.glance`."""

from __future__ import annotations

import logging
import math

import pandas as pd

from qpbench.loop.compare import CONFIGS
from qpbench.report.inputs import CONFIG_ORDER, PAPER_CONFIGS, config_key
from qpbench.report.loop_forms import BEST_RULE, formulation_cell, split_best, table_position
from qpbench.report.markdown import margin_cell, markdown_table, number
from qpbench.report.stats import family_key, has_reference, reference_solvers

logger = logging.getLogger(__name__)


def section_families(df: pd.DataFrame) -> str:
    """Sizes and counts of the instances per scenario."""
    rows = []

    def values(s: pd.Series) -> str:
        return ", ".join(str(v) for v in sorted(s.dropna().unique()))

    for scenario, g in sorted(df.groupby("scenario"), key=lambda kv: family_key(str(kv[0]))):
        with_ref = g.loc[has_reference(g), "instance"].nunique()
        refs = reference_solvers(g)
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
                "with reference": with_ref,
                "without reference": g["instance"].nunique() - with_ref,
                "reference solver (instances)": ", ".join(f"{k} ({v})" for k, v in refs.items())
                or "—",
            }
        )
    table = pd.DataFrame(rows).set_index("scenario")
    return (
        "## Instance families\n\n"
        + markdown_table(
            table, "Instances per scenario (n variables, n_eq equalities, n_ineq inequalities)"
        )
        + "\n'with reference': instances whose reference solution (its own residuals "
        "≤ 1e-9) was accepted; the reference solver is the one that produced it, so its "
        "own `x_error` is 0 by construction. Instances without one are left out of the "
        "runtime statistics and shown in their own section.\n"
    )


def loop_table(rows: pd.DataFrame, bold: bool = True) -> pd.DataFrame:
    """Display table of one scenario's closed-loop runs, best MSRE and time in bold.

    Rows from :func:`~qpbench.report.loop_forms.split_best` also show their
    formulation and the median time of their solver's other formulation.
    """
    if "family" not in rows:
        rows = pd.concat(split_best(rows))
    rows = rows.assign(_pos=[table_position(r) for _, r in rows.iterrows()])
    rows = rows.sort_values("_pos", key=lambda s: s.map(config_key), kind="stable")
    ok = rows[rows["status"] == "ok"]
    best_msre = pd.to_numeric(ok["msre"], errors="coerce").min()
    best_time = pd.to_numeric(ok["time_median"], errors="coerce").min()
    out = []
    for _, r in rows.iterrows():
        msre = number(r.get("msre"), ".3e")
        time_med = number(1e3 * float(r.get("time_median", math.nan)), ".3g")
        ok_row = r["status"] == "ok" and bold
        if ok_row and len(ok) > 1 and msre == number(best_msre, ".3e"):
            msre = f"**{msre}**"
        if ok_row and len(ok) > 1 and time_med == number(1e3 * best_time, ".3g"):
            time_med = f"**{time_med}**"
        status = str(r["status"]) + ("" if bool(r.get("complete", True)) else " (incomplete)")
        out.append(
            {
                "config": r["config"],
                "formulation": formulation_cell(r),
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
                "other form: median [ms]": number(1e3 * float(r["other_time_median"]), ".3g"),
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
        "Per scenario and loop config (see `reports/README.md`): MSRE = max tracking error "
        "over t ≥ 0.5 s (over t ≥ t_d + 0.5 s after a disturbance at t_d); recovery = "
        "time from t_d to the first e ≤ 1e-3 m (`never`: not within the run; `—`: no "
        "disturbance); margins = smallest distance to the angle, velocity and "
        "acceleration limits (negative = violated); failed = steps without an accepted "
        "QP solution, of which relaxed (QP without (9e)) and brake (braking fallback); "
        "time = solver time per step. Bold: best MSRE and median time among `ok` runs. "
        "A run that timed out or crashed has status `timeout`/`crashed` and no metrics. "
        f"Formulations: {BEST_RULE}; `other form` is the median time of that solver's "
        "other formulation, whose full row is in the table below the scenario's.\n",
    ]
    legend = pd.DataFrame(
        [
            {"config": name, "solver": config.solver, "what runs": config.description}
            for name, config in CONFIGS.items()
            if name in set(loop["config"])
        ]
    )
    if len(legend):
        parts.append(markdown_table(legend.set_index("config"), "Loop configs"))
    scenarios = sorted(loop["scenario"].unique())
    for scenario in scenarios:
        rows = loop[loop["scenario"] == scenario]
        scheme = (
            rows["scheme"].dropna().iloc[0]
            if "scheme" in rows and rows["scheme"].notna().any()
            else "rhc"
        )
        best, others = split_best(rows)
        parts.append(
            markdown_table(loop_table(best), f"Closed loop `{scenario}` (scheme {scheme})")
        )
        if len(others):
            parts.append(
                markdown_table(
                    loop_table(others, bold=False),
                    f"Closed loop `{scenario}`: the formulation not chosen",
                )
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
