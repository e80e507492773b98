"""The results table of ``qpbench beyond``: ``OUT/beyond/results.csv``, kill-safe.

One row per (problem, solver, level), appended and flushed as each solve
finishes. A run killed mid-write leaves at most a truncated last line: the
reader drops it (and any row that does not have every column), and a rerun
rewrites the file without it (:func:`~qpbench.fileio.write_atomic`) before
appending, skipping the keys present. Duplicate keys: the last row wins. One
process at a time writes the folder (``OUT/beyond/.lock``).

Columns (`reports/README.md`, "Beyond RHC"): :data:`COLUMNS`.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import threading
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench.errors import QPBenchError
from qpbench.fileio import FolderLock, with_filename, write_atomic

logger = logging.getLogger(__name__)

#: Subfolder of the results directory.
BEYOND_DIR = "beyond"
RESULTS_FILE = "results.csv"
#: The run's settings (for the report's "produced by" line).
META_FILE = "run.json"
KEY = ("problem", "solver", "level")
COLUMNS = (
    *KEY,
    "n",  # variables
    "n_eq",  # equality rows
    "n_ineq",  # inequality rows (box not counted)
    "success_tol",  # ε of the level's success test
    "time_limit",  # s
    "status",  # solved, not_solved, timeout, error, crashed, invalid_solution
    "found",  # the solver said found
    "success",  # solved and all three residuals ≤ success_tol
    "runtime",  # s, wall time of the one call (empty if it never returned)
    "primal_residual",
    "dual_residual",
    "duality_gap",
    "iterations",
    "error",
    "finished_at",  # UTC ISO time
)
_BOOL = ("found", "success")
_FLOAT = (
    "success_tol",
    "time_limit",
    "runtime",
    "primal_residual",
    "dual_residual",
    "duality_gap",
    "iterations",
)
_INT = ("n", "n_eq", "n_ineq")


class BeyondResultsError(QPBenchError):
    """``results.csv`` exists but is not a results table of ``qpbench beyond``."""


def _complete_lines(text: str) -> list[str]:
    lines = text.split("\n")
    return lines[:-1]  # the last piece is "" after a final newline, else a cut line


def _rows(path: Path) -> list[dict[str, str]]:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return []
    lines = _complete_lines(text)
    if not lines:
        return []
    reader = csv.reader(lines)
    header = next(reader)
    if tuple(header) != COLUMNS:
        raise BeyondResultsError(f"{path}: not a qpbench beyond results table (header {header})")
    rows: dict[tuple[str, ...], dict[str, str]] = {}
    for fields in reader:
        if len(fields) != len(COLUMNS):
            logger.warning("%s: dropped a row with %d fields", path, len(fields))
            continue
        row = dict(zip(COLUMNS, fields, strict=True))
        key = tuple(row[k] for k in KEY)
        rows.pop(key, None)
        rows[key] = row
    return list(rows.values())


def read_results(path: Path | str) -> pd.DataFrame:
    """The rows of a ``results.csv`` (typed; empty cells as NaN/None).

    Raises
    ------
    BeyondResultsError
        If the file exists but its header is not :data:`COLUMNS`.
    """
    df = pd.DataFrame(_rows(Path(path)), columns=list(COLUMNS))
    for col in _FLOAT + _INT:
        df[col] = pd.to_numeric(df[col], errors="coerce")
    for col in _BOOL:
        df[col] = df[col].astype(str).str.lower() == "true"
    for col in ("error", "finished_at"):
        df[col] = df[col].where(df[col].astype(str).str.len() > 0, None)
    return df


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float) and math.isnan(value):
        return ""
    return " ".join(str(value).splitlines())  # one physical line per row


def _line(values: list[Any]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(values)
    return buffer.getvalue()


class BeyondStore:
    """Appends rows to ``folder/results.csv``; thread-safe.

    Parameters
    ----------
    folder
        ``OUT/beyond`` (created).

    Raises
    ------
    FolderBusyError
        If another live process writes the same folder.
    BeyondResultsError
        If an existing ``results.csv`` is not a results table.
    """

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        self._lock = FolderLock(self.folder, "qpbench beyond")
        self.path = self.folder / RESULTS_FILE
        try:
            rows = _rows(self.path)
            body = "".join(_line([row[c] for c in COLUMNS]) for row in rows)
            write_atomic(self.path, (_line(list(COLUMNS)) + body).encode("utf-8"))
            self._file = open(self.path, "a", encoding="utf-8", newline="")  # noqa: SIM115
        except BaseException:
            self._lock.release()
            raise
        self.keys = {tuple(row[k] for k in KEY) for row in rows}
        #: The time limits (s) of the stored rows, as written.
        self.time_limits = {row["time_limit"] for row in rows if row.get("time_limit")}
        self.n_existing = len(rows)
        self._mutex = threading.Lock()

    def has(self, key: tuple[str, str, str]) -> bool:
        """Whether a row with this key is stored."""
        return key in self.keys

    def append(self, row: dict[str, Any]) -> None:
        """Write one row (flushed)."""
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown columns {sorted(unknown)}")
        text = _line([_cell(row.get(c)) for c in COLUMNS])
        with self._mutex:
            try:
                self._file.write(text)
                self._file.flush()
            except OSError as exc:
                raise with_filename(exc, self.path) from None
            self.keys.add(tuple(str(row[k]) for k in KEY))

    def write_meta(self, meta: dict[str, Any]) -> None:
        """Write ``run.json`` (the settings of the latest run)."""
        write_atomic(self.folder / META_FILE, json.dumps(meta, indent=1).encode("utf-8"))

    def close(self) -> None:
        """Close the file and release the folder."""
        try:
            self._file.close()
        finally:
            self._lock.release()

    def __enter__(self) -> BeyondStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
