"""The results table of ``qpbench solve`` (`reports/README.md`, "Results table"), kill-safe.

One row per (instance, solver, settings, start). Rows are appended, as they
finish, to ``RESULTS/journal.jsonl`` (one JSON object a line, flushed after
each row; :func:`journal_line`), and consolidated from time to time and at the end into
``RESULTS/results.parquet``, written to a temporary file and renamed, so the
Parquet file is always complete. A SIGKILL at any point leaves every finished
row either in the Parquet file or in the journal; :func:`load_results` reads
both, ignores a truncated last journal line and any line that does not fit
:data:`SCHEMA` (e.g. ``"step": "abc"``), and drops duplicates (the last copy of
a key wins). A rerun consolidates first and skips the keys present. One
process at a time writes a results directory (:class:`ResultsStore` holds
``RESULTS/.lock``). An unreadable ``results.parquet`` is an error
(:class:`ResultsFileError`), not something to overwrite: the journal holds only
the rows since the last consolidation, so the table cannot be rebuilt from it.

Columns (:data:`SCHEMA`): the required columns, then

- ``success`` (bool): status ``solved`` and all three residuals ≤ ``success_tol``;
- ``success_tol``: ε of the settings level (1e-3 for ``default``);
- ``time_limit`` (s): the per-call limit; statistics count a failure at this
  value (``runtime`` keeps the measured median, null if the call never
  returned);
- ``n_repeats``: timed calls after the warm-up; ``runtime_min``,
  ``runtime_max`` (s);
- ``warm_started``: whether initial values were given (false for the first
  step of a scenario, or if the previous step has no solution);
- ``reference_solver`` (null if no reference was accepted);
- ``z_box`` (always null for qpbench instances, which have no box);
- ``error``: the error message of an ``error``/``timeout``/``crashed`` row;
- ``dump_dir``, ``finished_at`` (UTC ISO time);
- ``tau`` (s): the scenario's sampling interval τ, from the instance metadata;
  ``deadline_miss``: ``runtime`` > τ, or no runtime at all (a step without a
  solution in time);
- ``hot`` rows only (one persistent session per chain, :mod:`qpbench.bench.chains`):
  ``setup_time`` (s, the session's setup, on the row of the step where it was
  opened, else null), ``session_reopens`` (reopenings of the chain so far,
  after a crash, a hang, an error or a resume), ``session_native`` (the
  session keeps the solver's native workspace, rather than calling it afresh),
  ``warm_mode`` (``shifted`` or ``unshifted``);
- ``sha256``: of the instance file the row was computed on. A rerun drops the
  rows whose instance file now has another content (or whose row has no hash,
  written before this column existed) and computes them again
  (:meth:`ResultsStore.drop_stale`).

Files written before these columns existed read with them null.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from qpbench.errors import QPBenchError
from qpbench.fileio import FolderLock, temporary_name, with_filename
from qpbench.solvers.settings import is_level_name

logger = logging.getLogger(__name__)

RESULTS_FILE = "results.parquet"
JOURNAL_FILE = "journal.jsonl"
KEY = ("instance", "solver", "settings", "start")
STATUSES = ("solved", "not_solved", "timeout", "error", "crashed", "invalid_solution")

_F = pa.float64()
_VEC = pa.list_(pa.float64())

#: Column name → Arrow type, in table order. The required columns come first.
SCHEMA = pa.schema(
    [
        ("instance", pa.string()),
        ("scenario", pa.string()),
        ("step", pa.int64()),
        ("n", pa.int64()),
        ("n_eq", pa.int64()),
        ("n_ineq", pa.int64()),
        ("solver", pa.string()),
        ("settings", pa.string()),
        ("start", pa.string()),
        ("found", pa.bool_()),
        ("status", pa.string()),
        ("runtime", _F),
        ("solver_time", _F),
        ("iterations", _F),
        ("primal_residual", _F),
        ("dual_residual", _F),
        ("duality_gap", _F),
        ("x_error", _F),
        ("obj_rel_error", _F),
        ("x", _VEC),
        ("y", _VEC),
        ("z", _VEC),
        ("success", pa.bool_()),
        ("success_tol", _F),
        ("time_limit", _F),
        ("n_repeats", pa.int64()),
        ("runtime_min", _F),
        ("runtime_max", _F),
        ("warm_started", pa.bool_()),
        ("reference_solver", pa.string()),
        ("z_box", _VEC),
        ("error", pa.string()),
        ("dump_dir", pa.string()),
        ("finished_at", pa.string()),
        ("formulation", pa.string()),
        ("tau", _F),
        ("deadline_miss", pa.bool_()),
        ("setup_time", _F),
        ("session_reopens", pa.int64()),
        ("session_native", pa.bool_()),
        ("warm_mode", pa.string()),
        ("sha256", pa.string()),
    ]
)

_INT_COLUMNS = tuple(f.name for f in SCHEMA if f.type == pa.int64())

#: Start modes of the rows: ``paced`` is a ``hot`` chain whose steps start at the τ ticks.
STARTS = ("cold", "warm", "hot", "paced")

REQUIRED_COLUMNS = tuple(SCHEMA.names[: SCHEMA.get_field_index("z") + 1])


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [float(v) for v in value.reshape(-1)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def journal_line(row: dict[str, Any]) -> str:
    """One journal line for ``row`` (a scalar NaN becomes null).

    Rows whose numbers are all finite (nearly all of them) are written by orjson,
    about ten times faster than :mod:`json`; a row holding inf, or NaN inside a
    vector, goes through :mod:`json`, which writes ``Infinity``/``NaN`` so that
    they read back as they were.
    """
    record: dict[str, Any] = {}
    finite = True
    for k, v in row.items():
        kind = type(v)
        if kind is float or isinstance(v, np.floating):
            if math.isnan(v):
                v = None
            elif math.isinf(v):
                finite = False
        elif kind is np.ndarray and v.dtype.kind == "f" and not np.isfinite(v).all():
            finite = False
        record[k] = v
    if finite:
        try:
            return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY).decode() + "\n"
        except orjson.JSONEncodeError:  # e.g. a non-contiguous array: json takes it
            pass
    record = {k: _jsonable(v) for k, v in record.items()}
    return json.dumps(record, allow_nan=True) + "\n"


def _parse_line(line: str) -> Any:
    """A journal line as written by :func:`journal_line` (orjson, else :mod:`json`)."""
    try:
        return orjson.loads(line)
    except orjson.JSONDecodeError:  # Infinity or NaN, which only json reads
        return json.loads(line)


def _empty_table() -> pa.Table:
    return SCHEMA.empty_table()


class ResultsFileError(QPBenchError):
    """``results.parquet`` cannot be read (truncated, garbage, another schema)."""

    def __init__(self, path: Path, reason: str) -> None:
        self.path = path
        super().__init__(
            f"{path}: unreadable results table ({reason}); move it away to start afresh "
            "(the journal beside it holds only the rows since the last consolidation)"
        )


def _table_from_rows(rows: list[dict[str, Any]], source: Path | None = None) -> pa.Table:
    """Rows as a table of :data:`SCHEMA`; with ``source``, rows that do not fit are dropped."""
    clean = [{name: row.get(name) for name in SCHEMA.names} for row in rows]
    try:
        return pa.Table.from_pylist(clean, schema=SCHEMA)
    except (pa.ArrowException, TypeError, ValueError, OverflowError):
        if source is None:
            raise
    good = []
    for i, row in enumerate(clean):
        try:
            pa.Table.from_pylist([row], schema=SCHEMA)
        except (pa.ArrowException, TypeError, ValueError, OverflowError) as exc:
            logger.warning("%s: row %d does not fit the schema, ignored (%s)", source, i + 1, exc)
            continue
        good.append(row)
    return pa.Table.from_pylist(good, schema=SCHEMA)


def read_parquet(path: Path) -> pa.Table:
    """``results.parquet`` as a table of :data:`SCHEMA`.

    Raises
    ------
    ResultsFileError
        If the file is truncated, not Parquet, or lacks columns.
    """
    try:
        table = pq.read_table(path)
        missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
        if missing:
            shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
            raise ResultsFileError(path, f"not a qpbench results table: no column {shown}")
        table = _conform(table)
    except OSError as exc:
        if exc.errno is not None:  # a real I/O error, not pyarrow's ArrowInvalid
            raise
        raise ResultsFileError(path, f"{type(exc).__name__}: {exc}") from exc
    except (pa.ArrowException, ValueError, KeyError, TypeError) as exc:
        raise ResultsFileError(path, f"{type(exc).__name__}: {exc}") from exc
    for name in KEY:
        if table.column(name).null_count:
            raise ResultsFileError(path, f"not a qpbench results table: null {name!r}")
    statuses = set(table.column("status").to_pylist())
    bad = sorted(str(v) for v in statuses - set(STATUSES))
    if bad:
        raise ResultsFileError(path, f"unknown status {_short(bad[0])}")
    return table


def read_journal(path: Path) -> list[dict[str, Any]]:
    """Rows of a journal file; a truncated or corrupt line, or one without its key, is skipped."""
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    with open(path, encoding="utf-8", errors="replace") as f:  # a bad byte spoils one line
        for lineno, line in enumerate(f, 1):
            if not line.endswith("\n"):
                logger.warning("%s:%d: truncated last line ignored", path, lineno)
                break
            try:
                row = _parse_line(line)
            except ValueError:
                logger.warning("%s:%d: corrupt line ignored", path, lineno)
                continue
            if not (isinstance(row, dict) and all(isinstance(row.get(k), str) for k in KEY)):
                logger.warning("%s:%d: not a result row, ignored", path, lineno)
            elif row.get("status") not in STATUSES:
                logger.warning(
                    "%s:%d: unknown status %s, row ignored", path, lineno, _short(row.get("status"))
                )
            else:
                rows.append(row)
    return rows


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _dedupe(table: pa.Table) -> pa.Table:
    if table.num_rows == 0:
        return table
    keys = pd.DataFrame({k: table.column(k).to_pylist() for k in KEY})
    keep = ~keys.duplicated(keep="last")
    if bool(keep.all()):
        return table
    return table.filter(pa.array(keep.to_numpy()))


def _conform(table: pa.Table) -> pa.Table:
    """``table`` with the columns of :data:`SCHEMA`; missing ones (older files) null."""
    for name in SCHEMA.names:
        if name not in table.column_names:
            field_type = SCHEMA.field(name).type
            table = table.append_column(name, pa.nulls(table.num_rows, type=field_type))
    return table.select(SCHEMA.names).cast(SCHEMA)


def _read_table(out_dir: Path) -> pa.Table:
    parts = []
    parquet_path = out_dir / RESULTS_FILE
    if parquet_path.exists():
        parts.append(read_parquet(parquet_path))
    journal = read_journal(out_dir / JOURNAL_FILE)
    if journal:
        parts.append(_table_from_rows(journal, out_dir / JOURNAL_FILE))
    if not parts:
        return _empty_table()
    return _dedupe(pa.concat_tables(parts))


def load_results(out_dir: Path | str) -> pd.DataFrame:
    """All finished rows of a results directory (Parquet file plus journal).

    Parameters
    ----------
    out_dir
        The ``--out`` directory of ``qpbench solve``.

    Returns
    -------
    :
        One row per key, columns as :data:`SCHEMA`; list columns hold
        ``numpy`` arrays or None.
    """
    return _read_table(Path(out_dir)).to_pandas()


def check_schema(df: pd.DataFrame) -> None:
    """Check that a results table has the required columns and valid values.

    Raises
    ------
    ValueError
        Naming the missing column, the bad value or the duplicated key.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"results table lacks columns {missing}")
    bad = {str(v) for v in set(df["settings"]) if not is_level_name(str(v))}
    if bad:
        raise ValueError(f"unknown settings levels {sorted(bad)}")
    bad = set(df["start"]) - set(STARTS)
    if bad:
        raise ValueError(f"unknown start values {sorted(bad)}")
    bad = set(df["status"]) - set(STATUSES)
    if bad:
        raise ValueError(f"unknown status values {sorted(bad)}")
    dup = df.duplicated(list(KEY))
    if dup.any():
        raise ValueError(f"{int(dup.sum())} duplicated (instance, solver, settings, start) rows")
    for col in (
        "primal_residual",
        "dual_residual",
        "duality_gap",
        "x_error",
        "obj_rel_error",
    ):
        values = df[col].to_numpy(dtype=float)
        if np.any(np.isnan(values)) or np.any(values < 0):
            raise ValueError(f"column {col} has NaN or negative values")


class ResultsStore:
    """Append-only writer of a results directory.

    Only one process at a time writes a results directory: the store holds
    ``OUT/.lock`` (:class:`~qpbench.fileio.FolderLock`) from its creation to
    :meth:`close`, and a second run on the same folder is refused with a
    :class:`~qpbench.fileio.FolderBusyError` naming the holder's PID.

    Parameters
    ----------
    out_dir
        Directory of ``results.parquet`` and ``journal.jsonl`` (created).
    command
        The command holding the lock (named to a second run that is refused).

    Raises
    ------
    FolderBusyError
        If another live process writes the same directory.
    ResultsFileError
        If the existing ``results.parquet`` is unreadable.
    """

    def __init__(self, out_dir: Path | str, command: str = "qpbench solve") -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._lock = FolderLock(self.out_dir, command, shared=True)
        self.parquet_path = self.out_dir / RESULTS_FILE
        self.journal_path = self.out_dir / JOURNAL_FILE
        try:
            self.consolidate()  # fold a previous run's journal in
        except BaseException:
            self._lock.release()
            raise
        table = read_parquet(self.parquet_path) if self.parquet_path.exists() else None
        self._keys: set[tuple[str, str, str, str]] = set()
        #: sha256 of the instance of each stored row (None: not recorded).
        self._sha: dict[tuple[str, str, str, str], str | None] = {}
        self.n_existing = 0
        if table is not None:
            cols = [table.column(k).to_pylist() for k in KEY]
            keys = list(zip(*cols, strict=True))
            self._sha = dict(zip(keys, table.column("sha256").to_pylist(), strict=True))
            self._keys = set(keys)
            self.n_existing = table.num_rows
        self._journal = open(self.journal_path, "a", encoding="utf-8")  # noqa: SIM115
        self._pending = 0

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def has(self, key: tuple[str, str, str, str]) -> bool:
        """Whether a row with this key is already stored."""
        return key in self._keys

    def drop_stale(self, current: Mapping[str, str]) -> int:
        """Drop the rows computed on another content of an instance; return how many.

        ``current`` maps instance names (the ``instance`` column) to the sha256 of
        their files now. A stored row of such an instance whose ``sha256`` differs,
        or is null (written before the column existed), is removed from
        ``results.parquet`` (rewritten atomically), so the run computes it again.
        Rows of instances not in ``current`` are kept.
        """
        stale = {
            key for key, sha in self._sha.items() if key[0] in current and sha != current[key[0]]
        }
        if not stale:
            return 0
        self.consolidate()
        table = read_parquet(self.parquet_path)
        cols = [table.column(k).to_pylist() for k in KEY]
        keep = [key not in stale for key in zip(*cols, strict=True)]
        self._write_parquet(table.filter(pa.array(keep, type=pa.bool_())))
        self._keys -= stale
        for key in stale:
            self._sha.pop(key, None)
        logger.info("%s: %d stale rows dropped", self.parquet_path, len(stale))
        return len(stale)

    def existing(self, columns: Iterable[str]) -> pd.DataFrame:
        """The stored rows (Parquet file and journal), restricted to ``columns``."""
        return _read_table(self.out_dir).select(list(columns)).to_pandas()

    def append(self, row: dict[str, Any]) -> None:
        """Write one finished row to the journal (flushed immediately)."""
        unknown = set(row) - set(SCHEMA.names)
        if unknown:
            raise ValueError(f"unknown result columns {sorted(unknown)}")
        for name in _INT_COLUMNS:
            value = row.get(name)
            if value is not None and not -(2**63) <= value < 2**63:
                raise ValueError(f"result column {name!r} out of int64 range: {value}")
        try:
            self._journal.write(journal_line(row))
            self._journal.flush()
        except OSError as exc:  # a full disk: name the file
            raise with_filename(exc, self.journal_path) from None
        key = tuple(str(row[k]) for k in KEY)
        self._keys.add(key)  # type: ignore[arg-type]
        self._sha[key] = row.get("sha256")  # type: ignore[index]
        self._pending += 1

    def consolidate(self) -> int:
        """Fold the journal into ``results.parquet`` atomically; return row count."""
        journal = getattr(self, "_journal", None)
        if journal is not None:
            journal.flush()
        table = _read_table(self.out_dir)
        self._write_parquet(table)
        # The rows are now in the Parquet file: empty the journal. A kill
        # before this point only leaves duplicates, which readers drop.
        if journal is not None:
            journal.truncate(0)
            journal.seek(0)
        else:
            open(self.journal_path, "w").close()
        self._pending = 0
        return table.num_rows

    def _write_parquet(self, table: pa.Table) -> None:
        """``table`` as ``results.parquet``: a temporary file, synced, then renamed."""
        tmp = temporary_name(self.parquet_path)
        try:
            pq.write_table(table, tmp)
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp, self.parquet_path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise with_filename(exc, self.parquet_path) from None

    def close(self) -> None:
        """Consolidate, close the journal and release the folder's lock."""
        try:
            if not self._journal.closed:
                try:
                    self.consolidate()
                finally:
                    self._journal.close()
        finally:
            self._lock.release()


def recompute_metrics(df: pd.DataFrame, dump_dir: Path | str, out_dir: Path | str) -> pd.DataFrame:
    """Recompute every row's five metrics from its stored ``x``, ``y``, ``z``.

    Parameters
    ----------
    df
        A results table (e.g. :func:`load_results`).
    dump_dir
        The dump directory the ``instance`` names are relative to.
    out_dir
        The results directory, whose ``references/`` cache holds the
        reference solutions.

    Returns
    -------
    :
        The recomputed metrics, one row per row of ``df`` (same index).
    """
    from qpbench.bench import reference_cache
    from qpbench.fileio import sha256_file
    from qpbench.instances.format import read_instance
    from qpbench.solvers import kkt

    names = ("primal_residual", "dual_residual", "duality_gap", "x_error", "obj_rel_error")
    out: dict[Any, dict[str, float]] = {}
    for instance, group in df.groupby("instance"):
        path = Path(dump_dir) / str(instance)
        problem = read_instance(path).problem
        ref = reference_cache.load_cached(Path(out_dir), str(instance), sha256_file(path))
        x_ref = ref.x_ref if ref is not None else None
        for idx, row in group.iterrows():
            z_box = row.get("z_box", None)
            m = kkt.kkt_metrics(problem, row["x"], row["y"], row["z"], x_ref, z_box)
            out[idx] = m.as_dict()
    return pd.DataFrame.from_dict(out, orient="index", columns=list(names)).loc[df.index]
