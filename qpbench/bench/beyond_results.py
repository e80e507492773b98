"""The results of ``qpbench beyond``: ``OUT/beyond/``, in the solve results' format.

``qpbench beyond`` is another source of instances for the one harness: its rows
are built by the same row function (:func:`qpbench.bench.rows.make_row`) and
stored by the same kill-safe store (:class:`~qpbench.bench.results.ResultsStore`:
``OUT/beyond/journal.jsonl`` folded into ``OUT/beyond/results.parquet``, one
process at a time through ``OUT/beyond/.lock``), so their columns, statuses,
validity check and metrics are those of ``qpbench solve`` (`reports/README.md`,
"Results table"). A problem ``NAME`` of the subset is the instance
``maros_meszaros_dense/NAME`` of scenario ``maros_meszaros_dense``, step 0, start
``cold``, without a reference solution (``x_error`` is ``inf`` and
``reference_solver`` null) and without a deadline (``tau`` null).

:func:`read_results` gives the report's view of that table, one row per
(problem, solver, level): :data:`COLUMNS`. ``OUT/beyond/run.json`` holds the
commands of the runs into the folder (:func:`read_meta`).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench.bench.results import RESULTS_FILE as RESULTS_FILE
from qpbench.bench.results import load_results
from qpbench.fileio import write_atomic

logger = logging.getLogger(__name__)

#: Subfolder of the results directory.
BEYOND_DIR = "beyond"
#: The scenario name of the subset's rows (and the prefix of their instance names).
SET_NAME = "maros_meszaros_dense"
#: A results file of an older qpbench (before beyond shared the solve format).
OLD_RESULTS_FILE = "results.csv"
#: The run's settings (for the report's "produced by" line).
META_FILE = "run.json"
#: The report's view (:func:`read_results`): ``problem`` is the name in the subset,
#: ``level`` the settings level; the others are the results table's columns.
COLUMNS = (
    "problem",
    "solver",
    "level",
    "n",
    "n_eq",
    "n_ineq",
    "success_tol",
    "time_limit",
    "status",
    "found",
    "success",
    "runtime",
    "primal_residual",
    "dual_residual",
    "duality_gap",
    "iterations",
    "error",
    "finished_at",
)


def instance_name(problem: str) -> str:
    """The ``instance`` of a subset problem's rows."""
    return f"{SET_NAME}/{problem}"


def read_results(folder: Path | str) -> pd.DataFrame:
    """The rows of ``folder`` (``OUT/beyond``) in the report's view :data:`COLUMNS`.

    Raises
    ------
    ResultsFileError
        If ``folder/results.parquet`` exists but is unreadable.
    """
    folder = Path(folder)
    old = folder / OLD_RESULTS_FILE
    if old.is_file():
        logger.warning("%s: from an older qpbench, not read (a rerun recomputes its rows)", old)
    df = load_results(folder)
    df = df[df["scenario"] == SET_NAME]
    view = df.assign(
        problem=df["instance"].str.slice(len(SET_NAME) + 1),
        level=df["settings"],
    )
    return view[list(COLUMNS)].reset_index(drop=True)


def write_meta(folder: Path | str, meta: dict[str, Any]) -> None:
    """Write ``run.json`` (the commands of the runs into the folder, and settings)."""
    write_atomic(Path(folder) / META_FILE, json.dumps(meta, indent=1).encode("utf-8"))


def run_commands(meta: dict[str, Any]) -> list[str]:
    """The command lines of every run into a folder, oldest first, from its ``run.json``.

    ``commands`` lists them; a folder written before runs were listed has a single
    ``command`` instead. [] if neither is there.
    """
    commands = meta.get("commands")
    if commands is None:
        commands = [meta["command"]] if meta.get("command") else []
    return [str(c) for c in commands if c]


def read_meta(folder: Path | str) -> dict[str, Any]:
    """``run.json`` of a results folder, or {} if absent or unreadable."""
    try:
        meta = json.loads((Path(folder) / META_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}
