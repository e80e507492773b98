"""Solver sections of the report: per family and settings level, and the instances
without an accepted reference.

Runtime statistics are over the instances that have an accepted reference
(:func:`~qpbench.report.stats.has_reference`), one table per (settings level,
family); the other instances get their own table of answers (correct "not
found" vs wrong "found") in :func:`section_no_reference`.
"""

from __future__ import annotations

import logging

import pandas as pd

from qpbench.report.inputs import LEVELS
from qpbench.report.markdown import eps_text, markdown_table
from qpbench.report.stats import (
    families,
    fmt_or_dash,
    format_stats,
    has_reference,
    no_reference_stats,
    reference_solvers,
    solver_stats,
    time_cell,
    winners,
)

logger = logging.getLogger(__name__)


def level_order(df: pd.DataFrame) -> list[str]:
    """The settings levels present in ``df``, in :data:`LEVELS` order, others after."""
    present = set(df["settings"])
    return [lv for lv in LEVELS if lv in present] + sorted(present - set(LEVELS))


def level_tolerances(df: pd.DataFrame) -> dict[str, float]:
    """Settings level → ε of its success test (from ``success_tol``), where recorded."""
    if "success_tol" not in df:
        return {}
    return {str(k): float(v) for k, v in df.groupby("settings")["success_tol"].first().items()}


def level_options(level: str, eps: float | None) -> str:
    """What distinguishes a level: `` (ε = 0.001: eps_abs = ε, eps_rel = 0)``, or the
    solvers' own default options for ``default``, which is judged at the same ε as ``low``."""
    from qpbench.solvers.settings import LEVELS as SETTINGS_LEVELS

    known = SETTINGS_LEVELS.get(level)
    if known is None:
        return f" (ε = {eps_text(eps)})" if eps else ""
    eps = eps or known.success_tol
    if known.eps_abs is None:
        return f" (ε = {eps_text(eps)}: each solver's own default options, judged at ε)"
    return (
        f" (ε = {eps_text(eps)}: options eps_abs = {eps_text(known.eps_abs)}, eps_rel = 0, "
        "in each solver's own names)"
    )


def ref_text(counts: dict[str, int]) -> str:
    """ "quadprog" or "quadprog (95), clarabel (6)": who made the references of a family."""
    if not counts:
        return "—"
    if len(counts) == 1:
        return next(iter(counts))
    return ", ".join(f"{k} ({v})" for k, v in counts.items())


def _sizes(rows: pd.DataFrame) -> str:
    def values(col: str) -> str:
        return "/".join(str(v) for v in sorted(rows[col].dropna().unique()))

    return f"n = {values('n')}, n_eq = {values('n_eq')}, n_ineq = {values('n_ineq')}"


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


def pooled_overview(df: pd.DataFrame, levels: list[str], shift: float) -> pd.DataFrame:
    """Success [%] and shifted geometric mean [ms] per (solver, start) and level, all
    families pooled; ``df`` holds only rows with an accepted reference."""
    table: pd.DataFrame | None = None
    for level in levels:
        data = df[df["settings"] == level]
        if data.empty:
            continue
        stats = solver_stats(data, shift)
        cols = pd.DataFrame(
            {
                f"`{level}` success [%]": [f"{100 * v:.1f}" for v in stats["success"]],
                f"`{level}` shgeom [ms]": [
                    fmt_or_dash(v, lambda x: f"{1e3 * x:.3g}") for v in stats["shgeom"]
                ],
            },
            index=stats.index,
        )
        table = cols if table is None else table.join(cols, how="outer")
    if table is None:
        return pd.DataFrame()
    return table.fillna("—").reset_index()


def section_levels(df: pd.DataFrame, shift: float) -> str:
    """Per family: winner table; per settings level: one table per family; pooled overview.

    Only instances with an accepted reference enter these statistics.
    """
    levels = level_order(df)
    tol = level_tolerances(df)
    ref = has_reference(df)
    feasible = df[ref]
    n_all = int(df["instance"].nunique())
    n_out = int(df.loc[~ref, "instance"].nunique())
    fams = families(df)
    excluded = (
        f"**{n_out} of the {n_all} instances have no accepted reference** (infeasible, or no "
        "solver reached residuals ≤ 1e-9) and are **left out of every runtime statistic "
        "below**; they would count at the time limit for every solver. How each solver "
        "answered them is in the section *Instances without an accepted reference*.\n"
        if n_out
        else "Every instance has an accepted reference.\n"
    )
    parts = [
        "## Solvers per family and settings level\n",
        "Success: the solver reports a solution and the primal residual, dual residual "
        "and duality gap are all ≤ ε of the level (`default` is judged at 1e-3). "
        "Runtime statistics are per family; **a row that is not a success "
        "(including `timeout`, `error` and `crashed`) counts at its time limit**. "
        f"Shifted geometric mean: exp(mean(log(t + s))) − s with shift s = {1e3 * shift:g} ms. "
        "Residual and `x_error` medians are over the rows that returned a value. "
        "`x_error` = ‖x − x*‖∞ against the family's reference solution x*; **the solver "
        "that made the reference has `x_error` 0 by construction**: its cell is marked "
        "`(ref.)`, never bold, and it is left out of the `x_error` winner. "
        "Bold: best value of the column among the solvers with the same start. "
        "Solvers without a `warm` row take no initial values.\n",
        excluded,
        *_warm_note(feasible),
    ]
    if not fams:
        parts.append("No family has an instance with an accepted reference: no statistics.\n")
        return "\n".join(parts)
    parts.append("### Winner per metric, per family\n")
    refs: dict[str, dict[str, int]] = {}
    for fam in fams:
        rows = feasible[feasible["scenario"] == fam]
        refs[fam] = reference_solvers(rows)
        k = int(rows["instance"].nunique())
        parts.append(
            markdown_table(
                winners(rows, levels, shift, refs[fam]),
                f"`{fam}`: winner per metric (value in brackets); {k} instances, "
                f"reference by {ref_text(refs[fam])}",
                index=False,
            )
        )
    for level in levels:
        eps = tol.get(level)
        parts.append(f"### Settings `{level}`" + level_options(level, eps) + "\n")
        for fam in fams:
            rows = feasible[(feasible["scenario"] == fam) & (feasible["settings"] == level)]
            if rows.empty:
                parts.append(f"- `{fam}`: no rows at `{level}`.\n")
                continue
            fam_all = df[(df["scenario"] == fam) & (df["settings"] == level)]
            k, k_all = int(rows["instance"].nunique()), int(fam_all["instance"].nunique())
            count = f"{k} instances" if k == k_all else f"{k} of {k_all} instances (with reference)"
            title = (
                f"`{fam}` at `{level}` — {count}, {_sizes(rows)}; reference by "
                f"{ref_text(refs[fam])} (its `x_error` is 0 by construction)"
            )
            stats = solver_stats(rows, shift)
            parts.append(markdown_table(format_stats(stats, refs[fam]), title, index=False))
    if len(fams) > 1:
        parts += [
            "### Pooled overview\n",
            "All families pooled, **only the instances with an accepted reference** "
            f"({n_all - n_out} of {n_all}); families of different sizes are mixed here, so "
            "use the per-family tables to compare solvers.\n",
            markdown_table(
                pooled_overview(feasible, levels, shift),
                "Pooled: success and shifted geometric mean per level",
                index=False,
            ),
        ]
    return "\n".join(parts)


def _steps_text(rows: pd.DataFrame) -> str:
    """ "fig8-n5: 9 (steps 200–208)" per family, for the instances in ``rows``."""
    out = []
    for fam, g in rows.groupby("scenario"):
        steps = sorted(int(s) for s in g["step"].unique())
        span = (
            f"steps {steps[0]}–{steps[-1]}"
            if steps == list(range(steps[0], steps[-1] + 1)) and len(steps) > 2
            else "steps " + ", ".join(map(str, steps[:20])) + (" …" if len(steps) > 20 else "")
        )
        out.append(f"`{fam}`: {len(steps)} ({span})")
    return "; ".join(out)


def wrong_claims(df: pd.DataFrame) -> pd.DataFrame:
    """Rows of :func:`~qpbench.report.stats.no_reference_stats` with a claimed solution."""
    missing = df[~has_reference(df)]
    if missing.empty:
        return pd.DataFrame()
    table = no_reference_stats(missing)
    return table[table["found"] > 0]


def section_no_reference(df: pd.DataFrame) -> str:
    """How each solver answered the instances without an accepted reference."""
    missing = df[~has_reference(df)]
    parts = ["## Instances without an accepted reference\n"]
    if missing.empty:
        parts.append("Every instance has an accepted reference: nothing to show.\n")
        return "\n".join(parts)
    parts.append(
        f"{missing['instance'].nunique()} instances: {_steps_text(missing)}. No reference "
        "solution with residuals ≤ 1e-9 was found for them (infeasible QPs, or QPs that no "
        "reference solver solved that well). The right answer is **not found**; a "
        "solver that claims **found** is wrong, unless its residuals are ≤ ε (then the "
        "QP may be feasible and the reference failed: see the next column); a timeout, error "
        "or crash is no answer either way. Time to answer: "
        "the measured runtime; `>limit` where it reached the time limit (timeout, crash).\n"
    )
    table = no_reference_stats(missing)
    liars = table[table["found"] > 0]
    if liars.empty:
        parts.append("**No solver claimed a solution on any of them.**\n")
    else:
        who = ", ".join(
            f"`{r.solver}` at `{r.settings}` {r.start} ({r.found} of {r.instances})"
            for r in liars.itertuples()
        )
        parts.append(f"**Claimed a solution (wrong): {who}.**\n")
    shown = pd.DataFrame(
        {
            "solver": table["solver"],
            "settings": table["settings"],
            "start": table["start"],
            "instances": table["instances"].astype(str),
            "said not found (correct)": table["not_found"].astype(str),
            "no answer (timeout, error, crash)": table["no_answer"].astype(str),
            "claimed found (wrong)": [
                f"**{v} (wrong)**" if v else "0" for v in table["found"].astype(int)
            ],
            "of which residuals ≤ ε": table["found_within_tol"].astype(str),
            "time to answer median [ms]": [
                time_cell(v, lim)
                for v, lim in zip(table["time_median"], table["time_limit"], strict=True)
            ],
            "max [ms]": [
                time_cell(v, lim)
                for v, lim in zip(table["time_max"], table["time_limit"], strict=True)
            ],
            "statuses": table["statuses"],
        }
    )
    order = {lv: i for i, lv in enumerate(level_order(missing))}
    shown = shown.sort_values(
        ["solver", "settings", "start"], key=lambda s: s.map(order) if s.name == "settings" else s
    )
    parts.append(markdown_table(shown, "Answers on the instances without a reference", index=False))
    return "\n".join(parts)
