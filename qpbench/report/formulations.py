"""Both formulations of each step: the condensed QP (10) and the sparse scheme (9).

A solver that ran on both appears twice in every table: as itself on (10), and
as ``<solver>-sparse`` on (9) (:data:`SPARSE_SUFFIX`). This section puts the two
side by side: the median cold runtime of each, their ratio, and the better one.
"""

from __future__ import annotations

import logging

import pandas as pd

from qpbench.loop.compare import SPARSE_SUFFIX
from qpbench.report.markdown import markdown_table, number

logger = logging.getLogger(__name__)

__all__ = ["SPARSE_SUFFIX", "base_solver", "label_formulations", "section_formulations"]


def label_formulations(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the solver of every sparse-form row renamed ``<solver>-sparse``."""
    if "formulation" not in df.columns:
        return df
    sparse = df["formulation"].fillna("condensed") == "sparse"
    if not sparse.any():
        return df
    df = df.copy()
    df.loc[sparse, "solver"] = df.loc[sparse, "solver"].astype(str) + SPARSE_SUFFIX
    return df


def base_solver(name: str) -> str:
    """``osqp-sparse`` -> ``osqp``."""
    return name.removesuffix(SPARSE_SUFFIX)


def section_formulations(df: pd.DataFrame, level: str = "high") -> str:
    """Per family, each solver's median cold runtime on (10) and on (9), and the ratio."""
    if "formulation" not in df.columns or not (df["formulation"] == "sparse").any():
        return ""
    rows = df[(df["settings"] == level) & (df["start"] == "cold") & df["success"].astype(bool)]
    parts = [
        "## Formulations: condensed (10) and sparse (9)\n",
        f"Median runtime of the cold rows that succeed at `{level}`, per formulation, on "
        "the same steps; ratio = (9) / (10); **bold**: the better form. A solver that "
        "runs on one form only shows a dash for the other. In every other table a "
        f"solver on (9) is named `<solver>{SPARSE_SUFFIX}`.\n",
    ]
    for family, fam in rows.groupby("scenario"):
        forms = set(fam["formulation"].fillna("condensed"))
        if "sparse" not in forms:
            continue
        table = []
        base = fam.assign(base=fam["solver"].map(base_solver))
        steps = set(fam.loc[fam["formulation"] == "sparse", "step"]) & set(
            fam.loc[fam["formulation"] != "sparse", "step"]
        )
        base = base[base["step"].isin(steps)] if steps else base
        for solver, g in base.groupby("base"):
            condensed = g.loc[g["formulation"] != "sparse", "runtime"].median()
            sparse = g.loc[g["formulation"] == "sparse", "runtime"].median()
            ratio = sparse / condensed if condensed > 0 and sparse > 0 else float("nan")
            better_sparse = (pd.notna(ratio) and ratio < 1) or pd.isna(condensed)
            cells = [number(condensed * 1e3, ".3g"), number(sparse * 1e3, ".3g")]
            if pd.notna(condensed) and pd.notna(sparse):
                cells[1 if better_sparse else 0] = f"**{cells[1 if better_sparse else 0]}**"
            table.append(
                {
                    "solver": solver,
                    "(10) [ms]": cells[0],
                    "(9) [ms]": cells[1],
                    "ratio (9)/(10)": number(ratio, ".2f"),
                }
            )
        parts.append(
            markdown_table(
                pd.DataFrame(table).set_index("solver"),
                f"{family}: median cold runtime per formulation at {level}"
                + (f" ({len(steps)} steps with both forms)" if steps else ""),
            )
        )
    return "\n".join(parts) + "\n"
