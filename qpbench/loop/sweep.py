"""Parameter sweeps (``qpbench sweep SWEEP.toml``): a grid of scenarios in closed loop.

A sweep file is a scenario file (:mod:`qpbench.model.scenario`) in which any
numeric or string field may be a list, e.g. ``N = [2, 5, 8]`` and
``Q = [100, 2000, 20000]``, also in a table (``trajectory.radius = [0.05, 0.1]``,
``man.<param> = [...]``); ``disturbance.delta`` is a sweep axis when it is a
list of 7-vectors. The grid is the product of the lists, in file order. An
optional ``[sweep]`` table holds ``configs`` (loop configs of
:data:`qpbench.loop.compare.CONFIGS` run at every grid point; default
``["reference", "rnn-realtime"]``) and ``stop`` (seconds of each run; default:
the whole duration); ``--configs`` and ``--stop`` override them.

Horizons: ``Nu <= N`` must hold at every point.

- If ``Nu`` is a list, the points with ``Nu > N`` are **dropped** (and listed
  in ``sweep.json``), so ``N = [2, 5]``, ``Nu = [2, 5]`` gives three points.
- If ``Nu`` is a scalar (or absent: 5) and ``N`` a list, ``Nu`` is **clipped**
  to ``min(Nu, N)`` at each point (the ``Nu`` column of the summary says the
  value used): ``N = [2, 5, 8]``, ``Nu = 5`` runs (2, 2), (5, 5), (8, 5).

Every point is validated as a scenario file; an invalid combination is one
:class:`~qpbench.errors.ScenarioError` naming the field and the grid point.

Results go to ``OUT/sweep/<name>/``: ``summary.csv`` (one row per point and
config: the grid values, ``status``, MSRE [m], recovery time after the
disturbance [s], the three limit margins, solve time per step (median, p99)
[s], ``deadline_misses`` (share of steps whose solve time exceeds τ) and the
step counts), ``sweep.json`` (the axes) and ``records/<point>/<config>.csv``.
The summary is rewritten after every run, so an interrupted sweep keeps what it
finished and a rerun skips the (point, config) pairs already there.
"""

from __future__ import annotations

import copy
import io
import itertools
import json
import logging
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from qpbench import cluster as dask_cluster
from qpbench.errors import QPBenchError, ScenarioError
from qpbench.fileio import FolderLock, write_atomic
from qpbench.loop.compare import CONFIGS, RUN_TIME_LIMIT
from qpbench.loop.distributed import LoopRun, loop_task, lost_run_error, write_record
from qpbench.loop.metrics import missed_deadlines
from qpbench.model.scenario import Scenario, scenario_from_dict
from qpbench.versions import record_run

logger = logging.getLogger(__name__)

SWEEP_DIR = "sweep"
SUMMARY = "summary.csv"
META = "sweep.json"
RECORDS = "records"
DEFAULT_CONFIGS = ("reference", "rnn-realtime")
#: Fields that name or describe a scenario: never sweep axes.
_NOT_AXES = ("name", "description", "scheme")
_SWEEP_KEYS = {"configs", "stop"}
#: Columns of ``summary.csv`` after the grid values.
RESULT_COLUMNS = [
    "config",
    "status",
    "msre",
    "recovery_time",
    "margin_theta",
    "margin_dtheta",
    "margin_ddtheta",
    "time_median",
    "time_p99",
    "time_max",
    "deadline_misses",
    "failed_steps",
    "relaxed_steps",
    "brake_steps",
    "steps",
    "tau",
    "complete",
    "wall_time",
    "record",
    "error",
]


@dataclass(frozen=True)
class GridPoint:
    """One scenario of the grid.

    Attributes
    ----------
    name
        Scenario name, ``<sweep>-<axis><value>-…`` (also its records folder).
    values
        Axis → value at this point (``Nu`` included when it was clipped).
    scenario
        The validated scenario.
    """

    name: str
    values: Mapping[str, Any]
    scenario: Scenario


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file.

    Attributes
    ----------
    name
        The file's ``name``.
    path
        The file.
    axes
        Axis (dotted field name) → its values, in file order.
    points
        The grid points kept.
    dropped
        Grid values of the points dropped because ``Nu > N``.
    configs
        Loop configs of the ``[sweep]`` table (or the default).
    stop
        Seconds of each run from the ``[sweep]`` table, or None.
    """

    name: str
    path: Path
    axes: Mapping[str, list[Any]]
    points: list[GridPoint]
    dropped: list[dict[str, Any]] = field(default_factory=list)
    configs: tuple[str, ...] = DEFAULT_CONFIGS
    stop: float | None = None

    @property
    def columns(self) -> list[str]:
        """Grid columns of the summary: the axes, then ``Nu`` if it was clipped."""
        cols = list(self.axes)
        if "N" in self.axes and "Nu" not in self.axes:
            cols.append("Nu")
        return cols


def _slug(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    text = f"{value:g}" if isinstance(value, float) else str(value)
    text = text.lower().replace("+", "").replace("-", "m").replace(".", "p")
    return re.sub(r"[^a-z0-9_]", "_", text)


def _axis_label(axis: str) -> str:
    return re.sub(r"[^a-z0-9]", "", axis.rsplit(".", 1)[-1].lower())


def _find_axes(path: Path, data: Mapping[str, Any]) -> dict[str, list[Any]]:
    """Dotted field → list of values, for every list-valued field that is a sweep axis."""
    axes: dict[str, list[Any]] = {}

    def visit(table: Mapping[str, Any], prefix: str) -> None:
        for key, value in table.items():
            dotted = prefix + key
            if isinstance(value, dict):
                visit(value, dotted + ".")
                continue
            if not isinstance(value, list):
                continue
            if dotted == "disturbance.delta" and not any(isinstance(v, list) for v in value):
                continue  # one 7-vector, not an axis
            if dotted in _NOT_AXES:
                raise ScenarioError(path, dotted, "cannot be a list in a sweep")
            if not value:
                raise ScenarioError(path, dotted, "an empty list gives no grid point")
            nested = dotted != "disturbance.delta"
            if nested and any(isinstance(v, list | dict) for v in value):
                raise ScenarioError(path, dotted, f"a sweep axis lists scalars, got {value!r}")
            seen: list[Any] = []
            for v in value:
                if v in seen:
                    raise ScenarioError(path, dotted, f"value {v!r} listed twice")
                seen.append(v)
            axes[dotted] = value

    visit(data, "")
    return axes


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *tables, key = dotted.split(".")
    target = data
    for t in tables:
        target = target[t]
    target[key] = value


def _describe(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in values.items())


def sweep_from_dict(data: Mapping[str, Any], path: Path | str = "<dict>") -> Sweep:
    """Validate a parsed sweep table and expand its grid.

    Raises
    ------
    ScenarioError
        Naming the field (and the grid point, for a bad combination).
    """
    path = Path(path)
    base = copy.deepcopy(dict(data))
    options = base.pop("sweep", {})
    if not isinstance(options, dict):
        raise ScenarioError(path, "sweep", "must be a table")
    for key in options:
        if key not in _SWEEP_KEYS:
            allowed = ", ".join(sorted(_SWEEP_KEYS))
            raise ScenarioError(path, f"sweep.{key}", f"unknown key (allowed: {allowed})")
    configs = options.get("configs", list(DEFAULT_CONFIGS))
    if not isinstance(configs, list) or not configs or not all(isinstance(c, str) for c in configs):
        raise ScenarioError(path, "sweep.configs", f"must be a list of names, got {configs!r}")
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise ScenarioError(
            path, "sweep.configs", f"unknown {', '.join(unknown)} (known: {', '.join(CONFIGS)})"
        )
    stop = options.get("stop")
    if stop is not None and (
        not isinstance(stop, int | float) or isinstance(stop, bool) or not stop > 0
    ):
        raise ScenarioError(path, "sweep.stop", f"must be a number of seconds > 0, got {stop!r}")
    axes = _find_axes(path, base)
    name = base.get("name")
    if not isinstance(name, str) or not re.match(r"^[a-z0-9_-]+$", name):
        raise ScenarioError(path, "name", f"must match [a-z0-9_-]+, got {name!r}")
    if not axes:
        raise ScenarioError(path, "file", "no field is a list: not a sweep (use qpbench loop)")
    nu_axis = "Nu" in axes
    clip_nu = "N" in axes and not nu_axis
    scalar_nu = base.get("Nu", Scenario.Nu)
    points: list[GridPoint] = []
    dropped: list[dict[str, Any]] = []
    names: set[str] = set()
    for combo in itertools.product(*axes.values()):
        values = dict(zip(axes, combo, strict=True))
        point = copy.deepcopy(base)
        for axis, value in values.items():
            _set(point, axis, value)
        n, nu = point.get("N", Scenario.N), point.get("Nu", Scenario.Nu)
        if nu_axis and isinstance(n, int) and isinstance(nu, int) and nu > n:
            dropped.append(values)
            continue
        if clip_nu and isinstance(n, int) and isinstance(scalar_nu, int):
            point["Nu"] = min(scalar_nu, n)
            values["Nu"] = point["Nu"]
        label = "-".join(
            f"{_axis_label(a)}{axes[a].index(v) if isinstance(v, list) else _slug(v)}"
            for a, v in values.items()
            if not (clip_nu and a == "Nu")
        )
        point["name"] = f"{name}-{label}"
        try:
            scenario = scenario_from_dict(point, path)
        except ScenarioError as exc:
            raise ScenarioError(
                path, exc.field, f"{exc.reason} (at grid point {_describe(values)})"
            ) from None
        if scenario.name in names:
            raise ScenarioError(path, "name", f"two grid points are both named {scenario.name!r}")
        names.add(scenario.name)
        points.append(GridPoint(scenario.name, values, scenario))
    if not points:
        raise ScenarioError(path, "Nu", "every grid point has Nu > N: nothing to run")
    for values in dropped:
        logger.info("%s: grid point %s dropped (Nu > N)", path, _describe(values))
    return Sweep(
        name=name,
        path=path,
        axes=axes,
        points=points,
        dropped=dropped,
        configs=tuple(configs),
        stop=float(stop) if stop is not None else None,
    )


def sweep_dirs() -> list[Path]:
    """Folders searched for ``<name>.toml``: ``./problems/sweeps``, then the source tree's."""
    return [
        Path.cwd() / "problems" / "sweeps",
        Path(__file__).resolve().parents[2] / "problems" / "sweeps",
    ]


def resolve_sweep_path(name_or_path: str | Path) -> Path:
    """A sweep name (``fig3``) or a path to a ``.toml`` file, as a path."""
    text = str(name_or_path)
    if text.endswith(".toml") or os.sep in text:
        return Path(text)
    for folder in sweep_dirs():
        candidate = folder / f"{text}.toml"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for d in sweep_dirs() for p in d.glob("*.toml")})
    raise ScenarioError(text, "name", f"no sweep file of that name (known: {', '.join(known)})")


def load_sweep(name_or_path: str | Path) -> Sweep:
    """Read and validate a sweep file by name or path."""
    path = resolve_sweep_path(name_or_path)
    try:
        with path.open("rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise ScenarioError(path, "file", "not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "file", f"not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ScenarioError(path, "file", f"cannot be read: {exc}") from exc
    return sweep_from_dict(data, path)


# --- running ------------------------------------------------------------------


def deadline_misses(record: pd.DataFrame, tau: float) -> float:
    """Share of the steps that missed the deadline ``tau`` [s]
    (:func:`~qpbench.loop.metrics.missed_deadlines`; NaN without steps)."""
    misses = missed_deadlines(record["solve_time"], tau)
    return float(np.mean(misses)) if misses.size else math.nan


def summary_row(sweep: Sweep, point: GridPoint, run: LoopRun) -> dict[str, Any]:
    """The ``summary.csv`` row of a finished run."""
    row: dict[str, Any] = {"point": point.name, **{c: point.values.get(c) for c in sweep.columns}}
    for col in RESULT_COLUMNS:
        row[col] = run.row.get(col)
    row["tau"] = point.scenario.tau
    row["deadline_misses"] = math.nan
    if run.record:
        record = pd.read_csv(io.StringIO(run.record))
        row["deadline_misses"] = deadline_misses(record, point.scenario.tau)
        row["record"] = f"{RECORDS}/{point.name}/{run.row['config']}.csv"
    else:
        row["record"] = ""
    return row


def sweep_folder(out: Path, name: str) -> Path:
    """``out/sweep/<name>``."""
    return Path(out) / SWEEP_DIR / name


def read_sweep_summary(folder: Path) -> pd.DataFrame:
    """``summary.csv`` of a sweep folder (empty if none).

    Raises
    ------
    QPBenchError
        If it exists but cannot be read, or is not a sweep summary (no
        ``point``, ``config``, ``status`` or ``msre`` column, or a non-numeric
        ``msre``, e.g. another tool's ``summary.csv``).
    """
    path = folder / SUMMARY
    if not path.exists():
        return pd.DataFrame(columns=["point", *RESULT_COLUMNS])
    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise QPBenchError(f"{path}: unreadable sweep summary: {exc}") from exc
    missing = [c for c in ("point", "config", "status", "msre") if c not in table.columns]
    if missing:
        raise QPBenchError(f"{path}: not a qpbench sweep summary (no column {missing[0]!r})")
    if len(table) and not pd.api.types.is_numeric_dtype(table["msre"]):
        raise QPBenchError(f"{path}: not a qpbench sweep summary (column 'msre' not numeric)")
    return table


def _write_summary(folder: Path, sweep: Sweep, table: pd.DataFrame) -> None:
    columns = ["point", *sweep.columns, *RESULT_COLUMNS]
    extra = [c for c in table.columns if c not in columns]
    buffer = io.StringIO()
    table.reindex(columns=columns + extra).to_csv(buffer, index=False)
    write_atomic(folder / SUMMARY, buffer.getvalue().encode("utf-8"))


def _write_meta(folder: Path, sweep: Sweep, configs: Sequence[str]) -> None:
    meta = {
        "name": sweep.name,
        "file": str(sweep.path),
        "axes": dict(sweep.axes),
        "columns": sweep.columns,
        "configs": list(configs),
        "points": len(sweep.points),
        "dropped": sweep.dropped,
    }
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / META, (json.dumps(meta, indent=2) + "\n").encode("utf-8"))


@dataclass(frozen=True)
class SweepConfig:
    """What ``qpbench sweep`` runs.

    Attributes
    ----------
    sweep
        Sweep name (``problems/sweeps/<name>.toml``) or path.
    configs
        Loop configs; None: the file's ``[sweep] configs``.
    out
        Results directory; files go to ``out/sweep/<name>/``.
    time_limit
        Wall-clock limit per run [s].
    stop
        Seconds of each run; None: the file's ``[sweep] stop``, else all.
    force
        Redo the (point, config) pairs already in the summary.
    progress
        Show a progress bar.
    cluster, workers
        ``local`` or a Dask scheduler address (None: this process, one run
        after the other), and the local worker processes.
    """

    sweep: str | Path
    configs: tuple[str, ...] | None = None
    out: Path = Path("results")
    time_limit: float = RUN_TIME_LIMIT
    stop: float | None = None
    force: bool = False
    progress: bool = True
    cluster: str | None = None
    workers: int | None = None


def check_configs(names: Sequence[str]) -> None:
    """Raise :class:`~qpbench.errors.QPBenchError` on an unknown loop config."""
    unknown = [c for c in names if c not in CONFIGS]
    if unknown:
        raise QPBenchError(
            f"unknown loop config(s) {', '.join(unknown)}; known: {', '.join(CONFIGS)}"
        )


def run_sweep(config: SweepConfig) -> pd.DataFrame:
    """Run every (grid point, config) not yet done; return the summary table.

    Raises
    ------
    FolderBusyError
        If another process runs the same sweep into the same ``out``.
    """
    sweep = load_sweep(config.sweep)
    configs = config.configs or sweep.configs
    check_configs(configs)
    stop = config.stop if config.stop is not None else sweep.stop
    folder = sweep_folder(config.out, sweep.name)
    # one command at a time into --out, one run at a time into a sweep folder
    with FolderLock(config.out, "qpbench sweep", shared=True), FolderLock(folder, "qpbench sweep"):
        record_run(config.out, "qpbench sweep")
        return _run_locked(config, sweep, configs, stop, folder)


def _run_locked(
    config: SweepConfig,
    sweep: Sweep,
    configs: Sequence[str],
    stop: float | None,
    folder: Path,
) -> pd.DataFrame:
    """:func:`run_sweep` once ``folder`` is locked against a second run."""
    from qpbench.progress import progress_bar

    _write_meta(folder, sweep, configs)
    table = read_sweep_summary(folder)
    done = set(zip(table.point, table.config, strict=True)) if len(table) else set()
    todo = [
        (p, c) for p in sweep.points for c in configs if config.force or (p.name, c) not in done
    ]
    logger.info(
        "sweep %s: %d points x %d configs, %d runs to do",
        sweep.name,
        len(sweep.points),
        len(configs),
        len(todo),
    )
    tasks = [((p, c), (p.scenario, CONFIGS[c], config.time_limit, stop)) for p, c in todo]
    bar = progress_bar(
        total=len(tasks), desc=f"sweep {sweep.name}", unit="run", disable=not config.progress
    )
    try:
        runs = dask_cluster.map_tasks(
            config.cluster, config.workers, f"qpbench-sweep-{sweep.name}", loop_task, tasks
        )
        for done_task in runs:
            point, name = done_task.key
            if done_task.error is not None:
                raise lost_run_error(f"qpbench sweep {point.name} / {name}", done_task.error)
            run = done_task.result
            write_record(folder / RECORDS / point.name, run)
            row = summary_row(sweep, point, run)
            keep = ~((table.point == point.name) & (table.config == name))
            new = pd.DataFrame([row])
            table = new if not keep.any() else pd.concat([table[keep], new], ignore_index=True)
            _write_summary(folder, sweep, table)
            logger.info("%s / %s: %s", point.name, name, row["status"])
            bar.update(1)
    finally:
        bar.close()
    return table
