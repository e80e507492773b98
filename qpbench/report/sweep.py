"""The report's sweep section: one per ``RESULTS/sweep/<name>/summary.csv`` found.

For each sweep: what was swept, the table of grid points × configs, and
heatmaps over the first two axes (the others held at their first value) and
line plots along the first axis, of MSRE, recovery time, p99 solve time and
deadline misses (:mod:`qpbench.report.figures.sweep`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench.errors import QPBenchError
from qpbench.loop.sweep import META, SUMMARY, SWEEP_DIR, read_sweep_summary
from qpbench.report.figures import sweep as sweep_figures
from qpbench.report.markdown import margin_cell, markdown_table, number
from qpbench.report.plots import FigureWriter

logger = logging.getLogger(__name__)

#: Metrics drawn, in order.
FIGURE_METRICS = ("msre", "recovery_time", "time_p99", "deadline_misses")


@dataclass
class SweepResult:
    """A sweep found under a results directory.

    Attributes
    ----------
    name
        Sweep name.
    folder
        ``RESULTS/sweep/<name>``.
    columns
        Grid columns of the summary (from ``sweep.json``, else guessed).
    axes
        The swept ones among them (not a clipped ``Nu``).
    table
        The summary.
    """

    name: str
    folder: Path
    columns: list[str]
    axes: list[str]
    table: pd.DataFrame


def find_sweeps(dirs: Sequence[Path]) -> list[SweepResult]:
    """Every ``sweep/<name>/summary.csv`` under ``dirs`` (a bad or foreign one is refused)."""
    found = []
    for d in dirs:
        for summary in sorted((Path(d) / SWEEP_DIR).glob(f"*/{SUMMARY}")):
            folder = summary.parent
            table = read_sweep_summary(folder)  # a foreign or bad file: refused by name
            columns: list[str] = []
            axes: list[str] = []
            try:
                meta = json.loads((folder / META).read_text())
                columns = [c for c in meta.get("columns", []) if c in table.columns]
                axes = [c for c in meta.get("axes", {}) if c in table.columns]
            except (OSError, ValueError, AttributeError):
                pass
            if not columns:
                first = list(table.columns)
                columns = first[1 : first.index("config")] if "config" in first else []
            if not axes:
                axes = [c for c in columns if not (c == "Nu" and "N" in columns)]
            for c in columns:
                if len(table) and not pd.api.types.is_numeric_dtype(table[c]):
                    raise QPBenchError(
                        f"{summary}: sweep parameter column {c!r} is not numeric "
                        "(not a qpbench sweep summary?)"
                    )
            if len(table) and columns:
                found.append(SweepResult(folder.name, folder, columns, axes, table))
    return found


def _table(result: SweepResult) -> pd.DataFrame:
    t = result.table
    rows: list[dict[str, Any]] = []
    for _, r in t.iterrows():
        row = {c: number(r[c], "g") for c in result.columns}
        row.update(
            {
                "config": r["config"],
                "status": r["status"],
                "MSRE [m]": number(r.get("msre"), ".2e"),
                "recovery [s]": number(r.get("recovery_time"), ".3g"),
                "θ margin": margin_cell(r.get("margin_theta")),
                "dθ margin": margin_cell(r.get("margin_dtheta")),
                "ddθ margin": margin_cell(r.get("margin_ddtheta")),
                "time med [ms]": number(1e3 * float(r.get("time_median", "nan")), ".3g"),
                "time p99 [ms]": number(1e3 * float(r.get("time_p99", "nan")), ".3g"),
                "misses": number(r.get("deadline_misses"), ".1%"),
            }
        )
        rows.append(row)
    return pd.DataFrame(rows)


def _figures(result: SweepResult, w: FigureWriter) -> None:
    t = result.table[result.table.status == "ok"]
    axes = [c for c in result.axes if t[c].nunique() > 1]
    configs = list(dict.fromkeys(t["config"]))
    if not axes or not configs:
        w.note(f"Sweep `{result.name}`: no finished run varies along an axis; no figure.")
        return
    fixed = {a: sorted(t[a].dropna().unique())[0] for a in axes[2:]}
    held = ", ".join(f"{a} = {v:g}" for a, v in fixed.items())
    held = f" ({held})" if held else ""
    for metric in FIGURE_METRICS:
        if metric not in t or not pd.to_numeric(t[metric], errors="coerce").notna().any():
            continue
        label = sweep_figures.METRICS[metric][0]
        if len(axes) >= 2:
            w.add(
                f"sweep_{result.name}_{metric}_heatmap",
                f"Sweep `{result.name}`: {label} over {axes[0]} × {axes[1]}{held}, per config.",
                lambda m=metric, title=f"{result.name}: {label}": sweep_figures.heatmap_figure(
                    t, axes[0], axes[1], m, configs, fixed, title
                ),
            )
        w.add(
            f"sweep_{result.name}_{metric}_lines",
            f"Sweep `{result.name}`: {label} along {axes[0]}"
            + (f", one line per {axes[1]}" if len(axes) >= 2 else "")
            + f"{held}, per config.",
            lambda m=metric: sweep_figures.line_figure(
                t, axes[0], axes[1] if len(axes) >= 2 else None, m, configs, fixed
            ),
        )


def section_sweeps(dirs: Sequence[Path], out: Path, with_figures: bool = True) -> str:
    """The Markdown of every sweep under ``dirs`` ("" if there is none).

    Parameters
    ----------
    dirs
        Results directories.
    out
        Report directory (figures go to ``out/figures``).
    with_figures
        Draw the figures.
    """
    sweeps = find_sweeps(dirs)
    if not sweeps:
        return ""
    parts = [
        "## Parameter sweeps\n",
        "Each grid point of a sweep file (`qpbench sweep`) in closed loop with each "
        "config: metrics as in the closed-loop tables; time = solver time per step; "
        "misses = share of steps whose solve time exceeds τ.\n",
    ]
    for result in sweeps:
        points = result.table["point"].nunique() if "point" in result.table else len(result.table)
        axes = ", ".join(
            f"{c} ∈ {{{', '.join(f'{v:g}' for v in sorted(result.table[c].dropna().unique()))}}}"
            for c in result.columns
        )
        parts.append(f"### Sweep `{result.name}`\n\n{points} grid points: {axes}.\n")
        parts.append(markdown_table(_table(result), f"Sweep `{result.name}`", index=False))
        bad = result.table[result.table.status != "ok"]
        for _, r in bad.iterrows():
            parts.append(f"- `{r['point']}` / `{r['config']}`: {r['status']}: {r.get('error', '')}")
        if with_figures:
            w = FigureWriter(out)
            _figures(result, w)
            w.flush()
            parts.extend(w.parts)
    return "\n".join(parts)
