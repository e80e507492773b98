"""The report's "Beyond RHC" section: ``RESULTS/beyond/results.parquet`` of ``qpbench beyond``.

Per solver (rnn, dnn, then the peers in the settings table's order): the
success rate at each settings level, the shifted geometric mean of runtime
(shift :data:`SHIFT` = 10 s, a failure counted at its time limit, as
qpbenchmark does, and with :data:`SHORT_SHIFT` = 1 ms, which does not hide
factors between solves of a few ms) and its ratio to the best solver's, and the failures by
status; plus a performance profile. Without results the section says how to
produce them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from qpbench.bench.beyond_results import (
    BEYOND_DIR,
    OLD_RESULTS_FILE,
    RESULTS_FILE,
    read_meta,
    read_results,
    run_commands,
)
from qpbench.fileio import sha256_file
from qpbench.report import figures
from qpbench.report.inputs import LEVELS
from qpbench.report.markdown import markdown_table
from qpbench.report.plots import FigureWriter
from qpbench.report.stats import shifted_geometric_mean
from qpbench.solvers.settings import SOLVERS
from qpbench.versions import read_runs

logger = logging.getLogger(__name__)

#: Shift of the shifted geometric mean here [s] (qpbenchmark's).
SHIFT = 10.0
#: The second shift [s], that of the RHC tables.
SHORT_SHIFT = 1e-3
#: Failure classes, in table order: ``inaccurate`` = said solved, a residual above ε.
FAILURES = ("inaccurate", "not_solved", "invalid_solution", "timeout", "error", "crashed")
COMMAND = "qpbench beyond --out RESULTS"


def failure_class(df: pd.DataFrame) -> pd.Series:
    """Per row: ``""`` for a success, else its failure class (:data:`FAILURES`)."""
    cls = df["status"].astype(str).where(df["status"].astype(str) != "solved", "inaccurate")
    return cls.where(~df["success"], "")


def _solver_order(solvers: Sequence[str]) -> list[str]:
    known = [s for s in SOLVERS if s in set(solvers)]
    return known + sorted(set(solvers) - set(known))


def _levels(df: pd.DataFrame) -> list[str]:
    present = set(df["level"])
    return [lv for lv in LEVELS if lv in present] + sorted(present - set(LEVELS))


def _ms(seconds: float) -> str:
    """A time [s] in ms, 3 significant digits, without an exponent."""
    ms = 1e3 * seconds
    return f"{ms:.3g}" if ms < 1000 else f"{ms:.0f}"


def effective_runtime(df: pd.DataFrame) -> pd.Series:
    """Runtime of a success, else the time limit [s]."""
    return df["runtime"].where(df["success"], df["time_limit"]).fillna(df["time_limit"])


def summary_table(
    df: pd.DataFrame, shift: float = SHIFT, short_shift: float | None = SHORT_SHIFT
) -> pd.DataFrame:
    """Solver × level: ``solved/problems (rate)`` and ``shgeom [ms] (×best)`` at each shift.

    ``fail`` when a solver solved none (the mean is then the time limit, not a
    time). The second shgeom column (``short_shift``, None for none) follows the
    first.
    """
    df = df.assign(effective=effective_runtime(df))
    levels = _levels(df)
    out = pd.DataFrame(index=pd.Index(_solver_order(df["solver"].unique()), name="solver"))
    for level in levels:
        rows = df[df["level"] == level]
        by = rows.groupby("solver")
        solved, total = by["success"].sum(), by.size()
        out[f"`{level}` solved"] = [
            f"{int(solved[s])}/{int(total[s])} ({100 * solved[s] / total[s]:.0f}%)"
            if s in total
            else "—"
            for s in out.index
        ]
        for sh, label in ((shift, ""), (short_shift, f" {1e3 * (short_shift or 0):g} ms")):
            if sh is None:
                continue
            means = by["effective"].apply(lambda v, sh=sh: shifted_geometric_mean(v.to_numpy(), sh))
            best = means.min()
            out[f"`{level}` shgeom{label} [ms] (×best)"] = [
                ("fail" if solved[s] == 0 else f"{_ms(means[s])} (×{means[s] / best:.3g})")
                if s in means and best > 0
                else "—"
                for s in out.index
            ]
    return out


def failure_table(df: pd.DataFrame) -> pd.DataFrame:
    """Solver × failure class: counts over every level (only classes that occur)."""
    cls = failure_class(df)
    counts = pd.crosstab(df["solver"], cls)
    cols = [c for c in FAILURES if c in counts.columns]
    cols += sorted(set(counts.columns) - set(cols) - {""})
    table = counts.reindex(index=_solver_order(df["solver"].unique()), columns=cols, fill_value=0)
    table.index.name = "solver"
    table.insert(0, "solves", df.groupby("solver").size().reindex(table.index))
    table["failed"] = table[cols].sum(axis=1) if cols else 0
    return table.astype(str)


def _profile(df: pd.DataFrame, levels: list[str]) -> object:
    """Performance profile (:func:`figures.profile_figure`), one panel per level, in a row."""
    shaped = df.rename(columns={"problem": "instance"}).assign(
        scenario=df["level"], settings="Maros-Meszaros dense", start="cold"
    )
    return figures.profile_figure(
        shaped,
        ["Maros-Meszaros dense"],
        "Dense Maros-Meszaros: share of problems solved vs time",
        levels,
    )


def find_results(dirs: Sequence[Path]) -> Path | None:
    """The first ``DIR/beyond/results.parquet`` under ``dirs`` (None if there is none)."""
    for d in dirs:
        path = Path(d) / BEYOND_DIR / RESULTS_FILE
        if path.is_file():
            return path
        old = Path(d) / BEYOND_DIR / OLD_RESULTS_FILE
        if old.is_file():
            logger.warning("%s: from an older qpbench, not read (rerun qpbench beyond)", old)
    return None


def _produced_by(commands: list[str], recorded: int) -> str:
    """The section's "Produced by" clause, from the runs' commands and run records.

    Rows of several runs were timed at different times, which the sentence says.
    """
    if len(commands) == 1 and recorded <= 1:
        return f"Produced by `{commands[0]}`"
    if len(commands) > 1:
        runs = (
            f"Produced by {len(commands)} runs into one folder ("
            + "; ".join(f"`{c}`" for c in commands)
            + ")"
        )
    else:  # a folder from before runs were listed, written to more than once
        runs = (
            f"Produced by several runs into one folder (the latest: `{commands[0]}`; "
            "the header names the recorded ones)"
        )
    return (
        runs + ", whose rows were timed at different times: a ratio between rows of two "
        "runs also carries any change of the machine's speed between them"
    )


def section_beyond(
    dirs: Sequence[Path], out: Path, with_figures: bool = True
) -> tuple[str, list[tuple[str, str]]]:
    """The "Beyond RHC" section and the files it read (path, sha256).

    Parameters
    ----------
    dirs
        Results directories; the first with ``beyond/results.parquet`` is used.
    out
        Report directory (the figure goes to ``out/figures``).
    with_figures
        Draw the performance profile.
    """
    head = "## Beyond RHC: dense Maros-Meszaros\n"
    path = find_results(dirs)
    df = read_results(path.parent) if path is not None else None
    if df is None or df.empty:
        return (
            head + "\nNo results (`beyond/results.parquet`): run `qpbench beyond --out RESULTS` "
            "(or `qpbench all`) to fill this section.\n",
            [],
        )
    meta = read_meta(path.parent)
    commands = run_commands(meta) or [COMMAND]
    recorded = [r for r in read_runs(path.parents[1]) if r.get("command") == "qpbench beyond"]
    n_problems = df["problem"].nunique()
    limits = ", ".join(f"{v:g}" for v in sorted(df["time_limit"].dropna().unique()))
    levels = _levels(df)
    parts = [
        head,
        _produced_by(commands, len(recorded)) + f": {n_problems} problems of the dense subset of "
        "Maros-Meszaros (`problems/maros_meszaros_dense/`, n and constraints ≤ 1000), "
        "one cold call per problem, solver and settings level, each in a worker process "
        f"with a wall-clock limit of {limits} s. Success: status `solved` and primal "
        "residual, dual residual and duality gap ≤ the level's ε. shgeom: shifted "
        f"geometric mean of runtime in ms, shift {1e3 * SHIFT:g} ms, a failure counted at the "
        f"time limit (qpbenchmark's), and with shift {SHORT_SHIFT * 1e3:g} ms (`shgeom "
        f"{SHORT_SHIFT * 1e3:g} ms`: for solves of a few ms the 10 s shift hides factors "
        "of 2-3), each with its ratio to the best solver at that level "
        '(`reports/README.md`, "Beyond RHC").\n',
    ]
    skipped = meta.get("skipped_solvers") or []
    if skipped:
        parts.append(
            "Not run: " + "; ".join(f"{name} ({reason})" for name, reason in skipped) + ".\n"
        )
    parts.append(
        markdown_table(
            summary_table(df),
            f"Success rate and runtime per settings level ({n_problems} problems)",
        )
    )
    parts.append(
        markdown_table(
            failure_table(df),
            "Failures by status, all levels (inaccurate: said solved, a residual above ε)",
        )
    )
    if with_figures:
        w = FigureWriter(out)
        w.add(
            "beyond_profile",
            "Performance profile on the dense Maros-Meszaros subset: share of problems "
            "solved (success at the level's ε) within time t, one panel per settings level, "
            "one colour and marker per solver.",
            lambda: _profile(df, levels),
        )
        w.flush()
        parts.extend(w.parts)
    return "\n".join(parts), [(str(path), sha256_file(path))]
