"""``qpbench report [RESULTS...] [--out reports/]``: Markdown report with PNG figures.

Each RESULTS directory may hold

- ``results.parquet`` (and ``journal.jsonl``): the instance benchmark of
  ``qpbench solve`` (:mod:`qpbench.results`);
- ``loop/summary.csv`` and ``loop/<scenario>/<config>.csv``: the closed-loop
  comparison of ``qpbench loop`` (:mod:`qpbench.loop_compare`).

The report is written section by section, as qpbenchmark does: a header
(date, CPU, versions, git commit, sha256 of every input file), the instance
families, one section per settings level (success rate, runtime statistics,
residual medians, accuracy; cold and warm), the closed-loop table in the form of
the paper's Table II, the scheme comparison (Table II proper) and the figures.
Whatever is missing is said in the report and skipped. A RESULTS directory
that does not exist or a file that cannot be read raises :class:`ReportError`.

Runtime statistics follow SPEC section 6: a row that is not a success
(``success`` false, which includes ``timeout``, ``error`` and ``crashed``)
counts at its time limit, so no failing solver is dropped.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import math
import os
import platform
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import figures
from .errors import QPBenchError
from .loop_metrics import loop_metrics
from .results import JOURNAL_FILE, KEY, RESULTS_FILE, SPEC_COLUMNS, load_results
from .robot import PANDA
from .store import package_versions, sha256_file

logger = logging.getLogger(__name__)

#: Shift of the shifted geometric mean of runtimes [s].
SHIFT = 1e-3
#: Time limit assumed for rows that record none [s].
DEFAULT_TIME_LIMIT = 10.0
#: Settings levels, in report order.
LEVELS = ("default", "low", "mid", "high")
#: Loop configs, in table order (others follow, sorted).
CONFIG_ORDER = (
    "reference",
    "rnn-converged",
    "rnn-realtime",
    "dnn-converged",
    "dnn-realtime-g100",
    "dnn-realtime-g5e4",
    "osqp",
    "clarabel",
    "proxqp",
    "piqp",
    "daqp",
    "quadprog",
)
#: Records shown in the paper-figure panels, first found wins.
PAPER_CONFIGS = ("rnn-realtime", "rnn-converged", "reference")
#: A limit margin below this counts as a violation [rad, rad/s, rad/s²].
MARGIN_TOL = -1e-9
LOOP_DIR = "loop"
SUMMARY = "summary.csv"


class ReportError(QPBenchError):
    """A RESULTS directory or one of its files cannot be used (one-line message)."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


# --- inputs -------------------------------------------------------------------------


@dataclass
class Inputs:
    """Everything read from the RESULTS directories.

    Attributes
    ----------
    results
        Instance rows (:func:`qpbench.results.load_results`) of all directories,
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
        record["fallback"] = record["fallback"].fillna("").astype(str)
    return record


def _read_results(folder: Path, inputs: Inputs) -> pd.DataFrame | None:
    files = [folder / RESULTS_FILE, folder / JOURNAL_FILE]
    present = [p for p in files if p.exists() and p.stat().st_size > 0]
    if not present:
        return None
    try:
        df = load_results(folder)
    except Exception as exc:  # pyarrow raises many types on a corrupt file
        raise ReportError(f"{folder}: unreadable results table: {exc}") from exc
    missing = [c for c in SPEC_COLUMNS if c not in df.columns]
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
            from .scenario import load_scenario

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
        inputs.results = add_effective_runtime(df)
    if loops:
        loop = pd.concat(loops, ignore_index=True)
        inputs.loop = loop.drop_duplicates(["scenario", "config"], keep="last").reset_index(
            drop=True
        )
    return inputs


# --- statistics ---------------------------------------------------------------------


def add_effective_runtime(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``effective_runtime`` [s]: the runtime if ``success``, else the time limit."""
    df = df.copy()
    df["success"] = df["success"].fillna(False).astype(bool)
    limit = df["time_limit"].astype(float) if "time_limit" in df else pd.Series(np.nan, df.index)
    fallback = float(limit.max()) if limit.notna().any() else DEFAULT_TIME_LIMIT
    limit = limit.fillna(fallback)
    runtime = df["runtime"].astype(float)
    df["effective_runtime"] = np.where(df["success"] & runtime.notna(), runtime, limit)
    return df


def shifted_geometric_mean(values: np.ndarray, shift: float = SHIFT) -> float:
    """``exp(mean(log(v + shift))) - shift``, for values ≥ 0 (same unit as ``shift``)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return math.nan
    return float(np.exp(np.mean(np.log(values + shift))) - shift)


def _failures(rows: pd.DataFrame) -> str:
    bad = rows[~rows["success"]]
    if bad.empty:
        return "0"
    # A "solved" row that is not a success returned a solution above ε.
    status = bad["status"].fillna("?").replace({"solved": "inaccurate"})
    counts = status.value_counts()
    return f"{len(bad)} (" + ", ".join(f"{s} {n}" for s, n in counts.items()) + ")"


def _median(values: pd.Series) -> float:
    v = values.to_numpy(dtype=float)
    v = v[~np.isnan(v)]
    return float(np.median(v)) if v.size else math.nan


def solver_stats(df: pd.DataFrame, shift: float = SHIFT) -> pd.DataFrame:
    """Per (solver, start): success rate, runtime statistics, residual and error medians.

    Runtimes count each failure at its time limit (``effective_runtime``).
    Returns a numeric table indexed by (solver, start); times in seconds.
    """
    out = []
    for (solver, start), rows in df.groupby(["solver", "start"], sort=True):
        t = rows["effective_runtime"].to_numpy(dtype=float)
        out.append(
            {
                "solver": solver,
                "start": start,
                "rows": len(rows),
                "success": float(rows["success"].mean()),
                "failures": _failures(rows),
                "median": float(np.median(t)),
                "p99": float(np.percentile(t, 99)),
                "shgeom": shifted_geometric_mean(t, shift),
                "primal_residual": _median(rows["primal_residual"]),
                "dual_residual": _median(rows["dual_residual"]),
                "duality_gap": _median(rows["duality_gap"]),
                "x_error": _median(rows["x_error"]),
                "warm_started": float(rows["warm_started"].fillna(False).mean())
                if "warm_started" in rows
                else math.nan,
            }
        )
    table = pd.DataFrame(out).set_index(["solver", "start"])
    for start in table.index.get_level_values("start").unique():
        sel = table.index.get_level_values("start") == start
        best = table.loc[sel, "shgeom"].min()
        table.loc[sel, "shgeom_ratio"] = table.loc[sel, "shgeom"] / best if best > 0 else math.nan
    return table


#: Stats column → (header, higher is better, formatter).
STAT_COLUMNS: dict[str, tuple[str, bool, Callable[[float], str]]] = {
    "success": ("success [%]", True, lambda v: f"{100 * v:.1f}"),
    "median": ("median [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "p99": ("p99 [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "shgeom": ("shifted geo. mean [ms]", False, lambda v: f"{1e3 * v:.3g}"),
    "shgeom_ratio": ("shgeom / best", False, lambda v: f"{v:.2f}"),
    "primal_residual": ("primal res. (median)", False, lambda v: f"{v:.1e}"),
    "dual_residual": ("dual res. (median)", False, lambda v: f"{v:.1e}"),
    "duality_gap": ("duality gap (median)", False, lambda v: f"{v:.1e}"),
    "x_error": ("x_error (median)", False, lambda v: f"{v:.1e}"),
}


def _fmt(value: float, formatter: Callable[[float], str]) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return formatter(value)


def format_stats(stats: pd.DataFrame) -> pd.DataFrame:
    """Display table of :func:`solver_stats`, best cell per column and start in bold."""
    shown = pd.DataFrame(index=stats.index)
    shown["rows"] = stats["rows"].astype(int)
    for col, (header, higher, fmt) in STAT_COLUMNS.items():
        cells = []
        for (_, start), value in stats[col].items():
            group = stats.xs(start, level="start")[col].dropna()
            best = group.max() if higher else group.min()
            text = _fmt(value, fmt)
            tie = len(group) > 1 and not group.empty and text == _fmt(best, fmt)
            cells.append(f"**{text}**" if tie else text)
        shown[header] = cells
    shown["failures (status)"] = stats["failures"]
    shown["warm-started [%]"] = [_fmt(v, lambda x: f"{100 * x:.0f}") for v in stats["warm_started"]]
    return shown.reset_index()


def winners(df: pd.DataFrame, levels: Sequence[str], shift: float = SHIFT) -> pd.DataFrame:
    """Best solver per (settings, start) for each headline metric, with its value."""
    rows = []
    metrics = ("success", "shgeom", "median", "p99", "primal_residual", "x_error")
    for level in levels:
        data = df[df["settings"] == level]
        if data.empty:
            continue
        stats = solver_stats(data, shift)
        for start in stats.index.get_level_values("start").unique():
            group = stats.xs(start, level="start")
            row = {"settings": level, "start": start}
            for col in metrics:
                header, higher, fmt = STAT_COLUMNS[col]
                values = group[col].dropna()
                if values.empty:
                    row[header] = "—"
                    continue
                best = values.max() if higher else values.min()
                text = fmt(best)
                tied = [name for name, v in values.items() if fmt(v) == text]
                names = "all" if len(tied) == len(values) > 1 else "/".join(tied)
                row[header] = f"{names} ({text})"
            rows.append(row)
    return pd.DataFrame(rows)


# --- Markdown -----------------------------------------------------------------------


def markdown_table(df: pd.DataFrame, title: str, index: bool = True) -> str:
    """A one-line bold title, then the table (``df.to_markdown``, or a plain pipe table)."""
    try:
        body = df.to_markdown(index=index, disable_numparse=True)
    except ImportError:  # tabulate missing
        frame = df.reset_index() if index else df
        head = "| " + " | ".join(map(str, frame.columns)) + " |"
        rule = "|" + "|".join("---" for _ in frame.columns) + "|"
        lines = ["| " + " | ".join(map(str, row)) + " |" for row in frame.to_numpy()]
        body = "\n".join([head, rule, *lines])
    return f"**{title}**\n\n{body}\n"


def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if sha.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
        suffix = " (with uncommitted changes)" if dirty.stdout.strip() else ""
        return sha.stdout.strip() + suffix
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_info() -> str:
    """CPU model name and logical core count."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical cores"


def section_header(inputs: Inputs, dirs: Sequence[Path], shift: float) -> str:
    """Title, run facts, versions and input files with their sha256."""
    facts = pd.DataFrame(
        {
            "value": [
                dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
                cpu_info(),
                f"{platform.system()} {platform.release()}",
                _git_commit(),
                ", ".join(f"`{d}`" for d in dirs),
                f"{1e3 * shift:g} ms",
            ]
        },
        index=["date", "CPU", "OS", "git commit", "results", "shift of geometric means"],
    )
    versions = pd.DataFrame({"version": package_versions()})
    files = pd.DataFrame(inputs.files, columns=["file", "sha256"]).drop_duplicates()
    parts = [
        "# qpbench report\n",
        "Benchmark of QP solvers on the receding-horizon-control (RHC) QPs of "
        "*RNN for Receding Horizon Control of Redundant Robot Manipulators*, and the "
        "closed-loop comparison. Generated by `qpbench report`; do not edit by hand.\n",
        markdown_table(facts, "Run"),
        markdown_table(versions, "Package and solver versions"),
        markdown_table(files, "Input files", index=False)
        if len(files)
        else "No input files were found.\n",
    ]
    if inputs.notes:
        parts.append("**Notes**\n\n" + "\n".join(f"- {n}" for n in inputs.notes) + "\n")
    return "\n".join(parts)


def section_families(df: pd.DataFrame) -> str:
    """Sizes and counts of the instances per scenario."""
    rows = []

    def values(s: pd.Series) -> str:
        return ", ".join(str(v) for v in sorted(s.dropna().unique()))

    for scenario, g in df.groupby("scenario"):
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
                "reference solver": values(g["reference_solver"])
                if "reference_solver" in g
                else "—",
            }
        )
    table = pd.DataFrame(rows).set_index("scenario")
    return "## Instance families\n\n" + markdown_table(
        table, "Instances per scenario (n variables, n_eq equalities, n_ineq inequalities)"
    )


def section_levels(df: pd.DataFrame, shift: float) -> str:
    """Winner summary, then one table per settings level."""
    levels = [lv for lv in LEVELS if lv in set(df["settings"])]
    levels += sorted(set(df["settings"]) - set(LEVELS))
    tol = df.groupby("settings")["success_tol"].first().to_dict() if "success_tol" in df else {}
    parts = [
        "## Solvers per settings level\n",
        "Success: the solver reports a solution and the primal residual, dual residual "
        "and duality gap are all ≤ ε of the level (`default` is judged at 1e-3). "
        "Runtime statistics are over all rows; **a row that is not a success "
        "(including `timeout`, `error` and `crashed`) counts at its time limit**. "
        f"Shifted geometric mean: exp(mean(log(t + s))) − s with shift s = {1e3 * shift:g} ms. "
        "Residual and `x_error` medians are over the rows that returned a value. "
        "Bold: best value of the column among the solvers with the same start.\n",
        markdown_table(
            winners(df, levels, shift), "Winner per metric (value in brackets)", index=False
        ),
    ]
    for level in levels:
        stats = solver_stats(df[df["settings"] == level], shift)
        eps = tol.get(level)
        head = f"### Settings `{level}`" + (f" (ε = {eps:g})" if eps else "") + "\n"
        parts += [
            head,
            markdown_table(
                format_stats(stats), f"Solvers at `{level}`, cold and warm", index=False
            ),
        ]
    return "\n".join(parts)


def _config_key(config: str) -> tuple[int, str]:
    return (
        (CONFIG_ORDER.index(config), "") if config in CONFIG_ORDER else (len(CONFIG_ORDER), config)
    )


def _num(v: object, fmt: str) -> str:
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "—"
    if math.isnan(x):
        return "—"
    if math.isinf(x):
        return "never"
    return format(x, fmt)


def _margin(v: object) -> str:
    text = _num(v, ".3g")
    try:
        bad = float(v) < MARGIN_TOL  # type: ignore[arg-type]
    except (TypeError, ValueError):
        bad = False
    return f"**{text} (violated)**" if bad else text


def loop_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Display table of one scenario's closed-loop runs, best MSRE and time in bold."""
    rows = rows.sort_values("config", key=lambda s: s.map(_config_key))
    ok = rows[rows["status"] == "ok"]
    best_msre = pd.to_numeric(ok["msre"], errors="coerce").min()
    best_time = pd.to_numeric(ok["time_median"], errors="coerce").min()
    out = []
    for _, r in rows.iterrows():
        msre = _num(r.get("msre"), ".3e")
        time_med = _num(1e3 * float(r.get("time_median", math.nan)), ".3g")
        ok_row = r["status"] == "ok"
        if ok_row and len(ok) > 1 and msre == _num(best_msre, ".3e"):
            msre = f"**{msre}**"
        if ok_row and len(ok) > 1 and time_med == _num(1e3 * best_time, ".3g"):
            time_med = f"**{time_med}**"
        status = str(r["status"]) + ("" if bool(r.get("complete", True)) else " (incomplete)")
        out.append(
            {
                "config": r["config"],
                "status": status,
                "MSRE [m]": msre,
                "recovery [s]": _num(r.get("recovery_time"), ".3g"),
                "margin θ [rad]": _margin(r.get("margin_theta")),
                "margin dθ [rad/s]": _margin(r.get("margin_dtheta")),
                "margin ddθ [rad/s²]": _margin(r.get("margin_ddtheta")),
                "failed": _num(r.get("failed_steps"), ".0f"),
                "relaxed": _num(r.get("relaxed_steps"), ".0f"),
                "brake": _num(r.get("brake_steps"), ".0f"),
                "time median [ms]": time_med,
                "p99 [ms]": _num(1e3 * float(r.get("time_p99", math.nan)), ".3g"),
                "max [ms]": _num(1e3 * float(r.get("time_max", math.nan)), ".3g"),
                "steps": _num(r.get("steps"), ".0f"),
            }
        )
    return pd.DataFrame(out).set_index("config")


def section_loop(loop: pd.DataFrame) -> str:
    """Closed-loop metrics per scenario and config (form of the paper's Table II)."""
    parts = [
        "## Closed loop\n",
        "Per scenario and loop config (SPEC section 7): MSRE = max tracking error "
        "over t ≥ 0.5 s (over t ≥ t_d + 0.5 s after a disturbance at t_d); recovery = "
        "time from t_d to the first e ≤ 1e-3 m (`never`: not within the run; `—`: no "
        "disturbance); margins = smallest distance to the angle, velocity and "
        "acceleration limits (negative = violated); failed = steps without an accepted "
        "QP solution, of which relaxed (QP without (9e)) and brake (braking fallback); "
        "time = solver time per step. Bold: best MSRE and median time among `ok` runs. "
        "A run that timed out or crashed has status `timeout`/`crashed` and no metrics.\n",
    ]
    scenarios = sorted(loop["scenario"].unique())
    for scenario in scenarios:
        rows = loop[loop["scenario"] == scenario]
        scheme = (
            rows["scheme"].dropna().iloc[0]
            if "scheme" in rows and rows["scheme"].notna().any()
            else "rhc"
        )
        parts.append(
            markdown_table(loop_table(rows), f"Closed loop `{scenario}` (scheme {scheme})")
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
                "MSRE fig1 [m] (qpbench)": "not run" if r1 is None else _num(r1["msre"], ".3e"),
                "MSRE fig8 [m] (qpbench, after t_d)": "not run"
                if r8 is None
                else _num(r8["msre"], ".3e"),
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


# --- figures ------------------------------------------------------------------------


@dataclass
class FigureWriter:
    """Writes figures under ``out/figures`` and collects their Markdown."""

    out: Path
    parts: list[str] = field(default_factory=list)

    def add(self, name: str, caption: str, build: Callable[[], object]) -> None:
        """Build, save and reference one figure; a failure to draw is noted, not raised."""
        path = self.out / "figures" / f"{name}.png"
        try:
            fig = build()
            figures.save(fig, path)  # type: ignore[arg-type]
        except Exception as exc:  # a figure must not take the whole report down
            logger.exception("figure %s could not be drawn", name)
            self.note(f"Figure `{name}` could not be drawn: {type(exc).__name__}: {exc}")
            return
        self.parts.append(f"![{name}](figures/{path.name})\n\n*{caption}*\n")

    def note(self, text: str) -> None:
        """A line saying what was skipped."""
        self.parts.append(f"- {text}\n")


def _shown(config: str) -> str:
    return f"loop config `{config}`" + (
        "" if config == PAPER_CONFIGS[0] else f" (`{PAPER_CONFIGS[0]}` record absent)"
    )


def paper_figures(inputs: Inputs, w: FigureWriter) -> None:
    """Figs. 1, 2, 3, 7, 8 and 9-10 from the loop records."""
    robot = PANDA
    for scenario, fig_no in (("fig1", "1"), ("fig8", "8")):
        config, rec = inputs.pick(scenario)
        if not config:
            w.note(f"Fig. {fig_no}: no record of `{scenario}`; skipped.")
            continue
        t_d = inputs.disturbance_time(scenario)
        extra = f", disturbance at t = {t_d:g} s (red)" if t_d is not None else ""
        w.add(
            f"fig{fig_no}_{scenario}",
            f"Fig. {fig_no}: `{scenario}`, {_shown(config)}{extra}. (a) top view, desired "
            "dashed; (b) arm configurations; (c) tracking error; (d)-(f) joint angles, "
            "velocities and accelerations, limits dashed.",
            lambda rec=rec, s=scenario, c=config, t=t_d, f=fig_no: figures.arm_figure(
                rec, robot, f"Fig. {f} — {s} ({c})", t
            ),
        )
    config, rec = inputs.pick("fig2")
    if config:
        w.add(
            "fig2",
            f"Fig. 2: `fig2` (R1 = 0), {_shown(config)}: joint angles and velocities, "
            "limits dashed.",
            lambda: figures.joint_figure(rec, robot, f"Fig. 2 — fig2, R1 = 0 ({config})"),
        )
    else:
        w.note("Fig. 2: no record of `fig2`; skipped.")
    errs: dict[str, pd.DataFrame] = {}
    labels = {"fig1": "fig1 (Q=100, N=5)", "fig3a": "fig3a (Q=20000)", "fig3b": "fig3b (N=Nu=2)"}
    used = []
    for scenario, label in labels.items():
        config, rec = inputs.pick(scenario)
        if config:
            errs[f"{label}, {config}"] = rec
            used.append(scenario)
    if {"fig3a", "fig3b"} & set(used):
        w.add(
            "fig3",
            "Fig. 3: tracking errors of `fig3a` and `fig3b` beside `fig1` (config in each "
            "panel title); dashed grey line: 1e-3 m.",
            lambda: figures.error_figure(errs, "Fig. 3 — tracking errors"),
        )
    else:
        w.note("Fig. 3: no record of `fig3a` or `fig3b`; skipped.")
    dnn = {}
    for config, label in (("dnn-realtime-g100", "γ = 100"), ("dnn-realtime-g5e4", "γ = 5e4")):
        rec = inputs.record("fig1", config)
        if rec is not None:
            dnn[f"{label} ({config})"] = rec
    if dnn:
        w.add(
            "fig7_dnn",
            "Fig. 7: `fig1` with the DNN solver in real-time mode at γ = 100 and γ = 5e4: "
            "top view and tracking error; ticks on the error mark fallback steps.",
            lambda: figures.dnn_figure(dnn, "Fig. 7 — DNN in the loop"),
        )
    else:
        w.note("Fig. 7: no DNN real-time record of `fig1`; skipped.")
    for scheme, fig_no in (("mvn", "9"), ("man", "10")):
        scenario = f"fig8-{scheme}"
        config, rec = inputs.pick(scenario, (*PAPER_CONFIGS, *CONFIG_ORDER))
        if not config:
            w.note(f"Fig. {fig_no}: no record of `{scenario}`; skipped.")
            continue
        t_d = inputs.disturbance_time(scenario)
        name = SCHEMES[scheme][0]
        w.add(
            f"fig{fig_no}_{scheme}",
            f"Fig. {fig_no} style: {name} on `{scenario}`, loop config `{config}`, under the "
            "disturbance (red): top view, tracking error, joint angles and velocities with "
            "limits dashed.",
            lambda rec=rec, s=scenario, c=config, t=t_d, n=name: figures.scheme_figure(
                {f"{n}, {c}": rec}, robot, f"{n} — {s}", t
            ),
        )


def solver_figures(inputs: Inputs, w: FigureWriter) -> None:
    """Runtime per step, performance profile and residual distributions."""
    if inputs.loop is not None:
        for scenario in sorted(inputs.loop["scenario"].unique()):
            configs = sorted(
                inputs.loop.loc[inputs.loop.scenario == scenario, "config"], key=_config_key
            )
            recs = {c: r for c in configs if (r := inputs.record(scenario, c)) is not None}
            if len(recs) < 2:
                continue
            w.add(
                f"loop_runtime_{scenario}",
                f"Solver time per step along `{scenario}` in closed loop, one line per config "
                "(all solver calls of the step, fallbacks included).",
                lambda recs=recs, s=scenario: figures.loop_runtime_figure(
                    recs, f"Closed loop {s}: solver time per step"
                ),
            )
    df = inputs.results
    if df is None:
        w.note("Instance figures: no `results.parquet`; skipped.")
        return
    levels = [lv for lv in LEVELS if lv in set(df["settings"])]
    for level in levels:
        w.add(
            f"runtime_by_step_{level}",
            f"Runtime of each stored instance by step, settings `{level}`; solid cold, dashed "
            "warm; x = failure, drawn at its time limit.",
            lambda lv=level: figures.instance_runtime_figure(
                df, lv, f"Runtime by step, settings {lv}"
            ),
        )
    w.add(
        "performance_profile",
        "Performance profile: share of instances solved (success at the level's ε) "
        "within time t, per settings level; solid cold, dashed warm.",
        lambda: figures.profile_figure(df, levels, "Share of instances solved vs time"),
    )
    for level in levels:
        w.add(
            f"residuals_{level}",
            f"Distribution of the primal residual, dual residual and duality gap at "
            f"settings `{level}` (cold and warm pooled; boxes: quartiles, whiskers: "
            "min-max; red dashed: ε).",
            lambda lv=level: figures.residual_figure(df, lv, f"Residuals, settings {lv}"),
        )


# --- command ------------------------------------------------------------------------


def write_report(
    dirs: Sequence[Path], out: Path, shift: float = SHIFT, with_figures: bool = True
) -> Path:
    """Read ``dirs``, write ``out/report.md`` and ``out/figures/*.png``; return the report."""
    inputs = load_inputs(dirs)
    out.mkdir(parents=True, exist_ok=True)
    body: list[str] = []
    if inputs.results is not None and len(inputs.results):
        body.append(section_families(inputs.results))
        body.append(section_levels(inputs.results, shift))
    else:
        body.append("## Instances\n\nNo instance results (`results.parquet`): skipped.\n")
    if inputs.loop is not None and len(inputs.loop):
        body.append(section_loop(inputs.loop))
    else:
        body.append("## Closed loop\n\nNo closed-loop results (`loop/summary.csv`): skipped.\n")
    body.append(section_schemes(inputs.loop))
    if with_figures:
        w = FigureWriter(out)
        paper_figures(inputs, w)
        solver_figures(inputs, w)
        body.append("## Figures\n\n" + "\n".join(w.parts))
    # The header comes last so that it lists every file read, records included.
    text = section_header(inputs, dirs, shift) + "\n" + "\n".join(body)
    path = out / "report.md"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    logger.info("wrote %s", path)
    return path


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``qpbench report``."""
    parser = argparse.ArgumentParser(
        prog="qpbench report", description="Write a Markdown report with PNG figures."
    )
    parser.add_argument(
        "results",
        nargs="*",
        type=Path,
        default=[Path("results")],
        metavar="RESULTS",
        help="results directories (default: results)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("reports"), help="output directory (default: reports)"
    )
    parser.add_argument(
        "--shift",
        type=float,
        default=SHIFT,
        metavar="S",
        help=f"shift of the shifted geometric mean, in s (default {SHIFT:g})",
    )
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``qpbench report [RESULTS...] [--out reports/]``; raises :class:`ReportError`."""
    args = build_parser().parse_args(argv)
    path = write_report(args.results, args.out, args.shift, not args.no_figures)
    print(f"qpbench report: wrote {path}")
    return 0
