"""Each solver of the closed loop on its best formulation, the other one beside it.

A QP solver that the settings table allows on both forms runs in the closed loop
twice: as ``<solver>`` on the condensed QP (10) and as ``<solver>-sparse`` on
the uncondensed scheme (9) (:data:`qpbench.loop.compare.CONFIGS`). The
closed-loop table shows each solver once, on the form :func:`split_best`
chooses by :data:`BEST_RULE`; the runs not chosen go to a second table.

Configs of one solver are grouped by name: ``<solver>``, ``<solver>-sparse``
and ``<solver>-converged``; the reference chain and the real-time configs of
the neural solvers stand alone.
"""

from __future__ import annotations

import logging
import math

import pandas as pd

from qpbench.loop.compare import CONFIGS, SPARSE_SUFFIX

logger = logging.getLogger(__name__)

#: How :func:`split_best` chooses, in the words of the report.
BEST_RULE = (
    "each solver appears once, on its best formulation: among its runs with status `ok`, "
    "every step run and no failed step, the one with the lowest median solver time per "
    "step; if none qualifies, its `ok` run with the fewest failed steps (then the lowest "
    "median), else its condensed run"
)

#: Display names of the formulations.
FORMULATION_NAMES = {"condensed": "condensed (10)", "sparse": "sparse (9)"}

#: Config name suffixes that belong to their solver's group.
_GROUP_SUFFIXES = (SPARSE_SUFFIX, "-converged")


def formulation_of(row: pd.Series) -> str:
    """``condensed`` or ``sparse``: the summary's column, else the config's, else the name."""
    value = row.get("formulation")
    if isinstance(value, str) and value:
        return value
    config = CONFIGS.get(str(row.get("config")))
    if config is not None:
        return config.formulation
    return "sparse" if str(row.get("config")).endswith(SPARSE_SUFFIX) else "condensed"


def solver_family(config: str, solver: object = None) -> str | None:
    """The solver whose group ``config`` is in (``<solver>[-sparse|-converged]``), or None.

    None for the reference chain and for configs with their own mode (real time).
    """
    known = CONFIGS.get(config)
    name = known.solver if known is not None else (solver if isinstance(solver, str) else None)
    if name is None or name == "reference":
        return None
    if config == name or any(config == name + suffix for suffix in _GROUP_SUFFIXES):
        return name
    return None


def _eligible(row: pd.Series) -> bool:
    failed = pd.to_numeric(row.get("failed_steps"), errors="coerce")
    complete = row.get("complete", True)
    complete = True if pd.isna(complete) else str(complete).lower() in ("true", "1", "1.0")
    return row.get("status") == "ok" and complete and pd.notna(failed) and failed == 0


def _median(row: pd.Series) -> float:
    value = pd.to_numeric(row.get("time_median"), errors="coerce")
    return float(value) if pd.notna(value) else math.inf


def _choose(group: pd.DataFrame) -> object:
    """Index label of the run :data:`BEST_RULE` picks in one solver's group."""
    eligible = [i for i, r in group.iterrows() if _eligible(r)]
    if eligible:
        return min(eligible, key=lambda i: (_median(group.loc[i]), str(group.loc[i, "config"])))
    ok = group[group["status"] == "ok"]
    if len(ok):
        failed = pd.to_numeric(ok["failed_steps"], errors="coerce").fillna(math.inf)
        return min(ok.index, key=lambda i: (failed[i], _median(ok.loc[i])))
    condensed = [i for i, r in group.iterrows() if formulation_of(r) == "condensed"]
    return condensed[0] if condensed else group.index[0]


def split_best(rows: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One scenario's runs: (the chosen run of each group, the runs not chosen).

    Both tables get ``formulation`` (filled in), ``family`` (:func:`solver_family`),
    ``group`` (the family, else the config) and ``other_time_median`` [s]: the
    lowest median solver time of the group's other runs (NaN if none).
    """
    rows = rows.copy()
    rows["formulation"] = [formulation_of(r) for _, r in rows.iterrows()]
    solvers = rows["solver"] if "solver" in rows else pd.Series(None, index=rows.index)
    families = [solver_family(str(c), s) for c, s in zip(rows["config"], solvers, strict=True)]
    rows["family"] = families
    rows["group"] = [f or str(c) for f, c in zip(families, rows["config"], strict=True)]
    chosen = [_choose(g) for _, g in rows.groupby("group", sort=False)]
    rows["other_time_median"] = math.nan
    for _, g in rows.groupby("group", sort=False):
        for i in g.index:
            others = pd.to_numeric(g.drop(index=i)["time_median"], errors="coerce").dropna()
            if len(others):
                rows.loc[i, "other_time_median"] = float(others.min())
    best = rows.loc[chosen]
    return best, rows.drop(index=chosen)


def table_position(row: pd.Series) -> str:
    """The config whose place in the table order a run takes: its condensed sibling's."""
    family = row.get("family")
    if isinstance(family, str) and family in CONFIGS:
        return family
    return str(row["config"])


def formulation_cell(row: pd.Series) -> str:
    """``condensed (10)`` or ``sparse (9)``."""
    form = str(row.get("formulation") or "condensed")
    return FORMULATION_NAMES.get(form, form)


def eligible(row: pd.Series) -> bool:
    """Whether a run meets :data:`BEST_RULE`'s condition (ok, complete, no failed step)."""
    return _eligible(row)


def fastest_solvers(rows: pd.DataFrame) -> pd.DataFrame:
    """One scenario's solvers on their best formulation, fastest first.

    Only solver families (:func:`solver_family`: every QP solver, hpipm and
    qpoases like the others, and the converged neural configs) whose chosen
    run meets :data:`BEST_RULE`'s condition; no reference, no real-time config.
    """
    best, _ = split_best(rows)
    keep = [i for i, r in best.iterrows() if isinstance(r["family"], str) and _eligible(r)]
    out = best.loc[keep]
    order = sorted(out.index, key=lambda i: (_median(out.loc[i]), str(out.loc[i, "config"])))
    return out.loc[order]
