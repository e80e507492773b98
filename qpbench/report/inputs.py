"""Reading the RESULTS directories: instance results, loop summary and records."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from qpbench.bench.results import JOURNAL_FILE, KEY, REQUIRED_COLUMNS, RESULTS_FILE, load_results
from qpbench.errors import QPBenchError
from qpbench.fileio import sha256_file
from qpbench.loop.compare import CONFIGS, LOOP_DIR, SUMMARY
from qpbench.loop.metrics import loop_metrics
from qpbench.model.robot import PANDA
from qpbench.model.scenario import load_scenario
from qpbench.report.formulations import label_formulations
from qpbench.report.stats import add_effective_runtime
from qpbench.solvers.settings import LEVELS as SETTINGS_LEVELS

logger = logging.getLogger(__name__)

#: Settings levels, in report order (defined once, with the solver options).
LEVELS = tuple(SETTINGS_LEVELS)

#: Loop configs, in table order (others follow, sorted): the order of :data:`CONFIGS`.
CONFIG_ORDER = tuple(CONFIGS)


#: Records shown in the paper-figure panels, first found wins.
PAPER_CONFIGS = ("rnn-realtime", "rnn-converged", "reference")


class ReportError(QPBenchError):
    """A RESULTS directory or one of its files cannot be used (one-line message)."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


def config_key(config: str) -> tuple[int, str]:
    return (
        (CONFIG_ORDER.index(config), "") if config in CONFIG_ORDER else (len(CONFIG_ORDER), config)
    )


@dataclass
class Inputs:
    """Everything read from the RESULTS directories.

    Attributes
    ----------
    results
        Instance rows (:func:`qpbench.bench.results.load_results`) of all directories,
        with ``effective_runtime`` [s] added; None if there are none.
    loop
        Closed-loop summary rows, with ``source`` (the RESULTS directory);
        None if there are none.
    files
        (path, sha256) of every file read.
    notes
        What was missing or odd, for the report.
    """

    results: pd.DataFrame | None = None
    loop: pd.DataFrame | None = None
    files: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    _records: dict[tuple[str, str], pd.DataFrame | None] = field(default_factory=dict)

    def record(self, scenario: str, config: str) -> pd.DataFrame | None:
        """The per-step record of (scenario, config), or None if absent."""
        key = (scenario, config)
        if key in self._records:
            return self._records[key]
        record = None
        if self.loop is not None:
            rows = self.loop[(self.loop.scenario == scenario) & (self.loop.config == config)]
            for _, row in rows.iloc[::-1].iterrows():
                rel = row.get("record")
                if isinstance(rel, str) and rel:
                    path = Path(row["source"]) / LOOP_DIR / rel
                    if path.exists():
                        record = read_record(path)
                        self.files.append((str(path), sha256_file(path)))
                        break
        self._records[key] = record
        return record

    def pick(
        self, scenario: str, configs: Sequence[str] = PAPER_CONFIGS
    ) -> tuple[str, pd.DataFrame]:
        """The first of ``configs`` with a record for ``scenario``; ("", empty) if none."""
        for config in configs:
            record = self.record(scenario, config)
            if record is not None and len(record):
                return config, record
        return "", pd.DataFrame()

    def disturbance_time(self, scenario: str) -> float | None:
        """The scenario's disturbance time [s] from the loop summary, if any."""
        if self.loop is None or "disturbance_time" not in self.loop:
            return None
        values = self.loop.loc[self.loop.scenario == scenario, "disturbance_time"].dropna()
        return float(values.iloc[0]) if len(values) else None


def read_record(path: Path) -> pd.DataFrame:
    """A per-step closed-loop record (CSV), checked for the columns figures need."""
    try:
        record = pd.read_csv(path, keep_default_na=False, na_values=["nan", "NaN", ""])
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: unreadable closed-loop record: {exc}") from exc
    need = ["t", "error", "f_x", "f_y", "f_z", "r_d_x", "r_d_y", "r_d_z", "solve_time"]
    missing = [c for c in need if c not in record.columns]
    if missing:
        raise ReportError(f"{path}: closed-loop record lacks columns {missing}")
    if "fallback" in record:
        # an all-empty column reads as float NaN: cast before filling (pandas 4 will not)
        record["fallback"] = record["fallback"].astype(object).fillna("").astype(str)
    return record


def _read_results(folder: Path, inputs: Inputs) -> pd.DataFrame | None:
    files = [folder / RESULTS_FILE, folder / JOURNAL_FILE]
    present = [p for p in files if p.exists() and p.stat().st_size > 0]
    if not present:
        return None
    try:
        df = load_results(folder)
    except QPBenchError as exc:  # names the file already
        raise ReportError(str(exc)) from exc
    except Exception as exc:  # pyarrow raises many types on a corrupt file
        raise ReportError(f"{folder}: unreadable results table: {exc}") from exc
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise ReportError(f"{folder / RESULTS_FILE}: results table lacks columns {missing}")
    inputs.files.extend((str(p), sha256_file(p)) for p in present)
    return df


def _summary_from_records(folder: Path) -> pd.DataFrame | None:
    """A loop summary computed from the records, when ``summary.csv`` is absent."""
    rows = []
    for path in sorted((folder / LOOP_DIR).glob("*/*.csv")):
        record = read_record(path)
        scenario, config = path.parent.name, path.stem
        t_d = None
        try:
            dist = load_scenario(scenario).disturbance
            t_d = dist.time if dist else None
        except QPBenchError:
            logger.debug("scenario %s unknown; no disturbance assumed", scenario)
        m = loop_metrics(record, PANDA.limits, t_d).as_dict()
        rows.append(
            {
                "scenario": scenario,
                "config": config,
                "status": "ok",
                "complete": True,
                **m,
                "disturbance_time": math.nan if t_d is None else t_d,
                "record": f"{scenario}/{path.name}",
            }
        )
    return pd.DataFrame(rows) if rows else None


def _read_loop(folder: Path, inputs: Inputs) -> pd.DataFrame | None:
    path = folder / LOOP_DIR / SUMMARY
    if path.exists():
        try:
            table = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise ReportError(f"{path}: unreadable loop summary: {exc}") from exc
        for col in ("scenario", "config", "status"):
            if col not in table.columns:
                raise ReportError(f"{path}: loop summary lacks column {col!r}")
        for col in ("msre", "recovery_time", "time_median"):
            numeric = pd.api.types.is_numeric_dtype(table[col]) if col in table else True
            if len(table) and not numeric:
                raise ReportError(f"{path}: loop summary column {col!r} is not numeric")
        inputs.files.append((str(path), sha256_file(path)))
        return table
    table = _summary_from_records(folder)
    if table is not None:
        inputs.notes.append(
            f"`{folder}`: no `loop/summary.csv`; closed-loop metrics recomputed from the records."
        )
    return table


def load_inputs(dirs: Sequence[Path]) -> Inputs:
    """Read every RESULTS directory; raise :class:`ReportError` on bad input."""
    inputs = Inputs()
    results, loops = [], []
    for folder in dirs:
        if not folder.is_dir():
            raise ReportError(f"{folder}: no such results directory")
        df = _read_results(folder, inputs)
        if df is None:
            inputs.notes.append(f"`{folder}`: no `{RESULTS_FILE}`; instance sections skipped.")
        else:
            df["source"] = str(folder)
            results.append(df)
        loop = _read_loop(folder, inputs)
        if loop is None:
            inputs.notes.append(f"`{folder}`: no closed-loop results (`loop/`).")
        else:
            loop["source"] = str(folder)
            loops.append(loop)
    if results:
        df = pd.concat(results, ignore_index=True)
        dup = df.duplicated(list(KEY), keep="last")
        if dup.any():
            inputs.notes.append(f"{int(dup.sum())} rows repeated across directories; last kept.")
            df = df[~dup].reset_index(drop=True)
        inputs.results = label_formulations(add_effective_runtime(df))
    if loops:
        loop = pd.concat(loops, ignore_index=True)
        inputs.loop = loop.drop_duplicates(["scenario", "config"], keep="last").reset_index(
            drop=True
        )
    return inputs
