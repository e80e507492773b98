"""Closed-loop runs as Dask tasks (``qpbench loop --cluster``, ``qpbench sweep``).

One (scenario, config) run is one task: :func:`loop_task` runs it with
:func:`qpbench.loop.compare.run_config` (its own child process with the wall
limit, so a crash or a hang is a ``crashed``/``timeout`` row and the Dask worker
lives on) into a scratch folder of the worker, and returns the summary row and
the per-step record as CSV text. Only the client writes files: the record
beside the summary, and the summary after every finished run, so an
interrupted comparison keeps what it finished and a rerun skips it.

A run whose Dask worker dies is rerun by the scheduler; after
:data:`qpbench.cluster.ALLOWED_FAILURES` deaths the comparison stops with a
:class:`~qpbench.errors.RunError` (exit status 1), the runs finished before it
kept. A solver that crashes or hangs inside its run is still a row
(``crashed``/``timeout``, from :func:`~qpbench.loop.compare.run_config`).
Scenarios travel with the task (they need not be files on the workers).
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench import cluster as dask_cluster
from qpbench.errors import RunError
from qpbench.fileio import write_atomic
from qpbench.loop.compare import (
    LOOP_DIR,
    LoopConfig,
    run_config,
    write_summary,
)
from qpbench.model.scenario import Scenario

logger = logging.getLogger(__name__)


@dataclass
class LoopRun:
    """A finished closed-loop run, as a task returns it.

    Attributes
    ----------
    row
        The summary row (:data:`qpbench.loop.compare.SUMMARY_COLUMNS`).
    record
        The per-step record as CSV text ("" if the run wrote none).
    """

    row: dict[str, Any]
    record: str


def loop_task(
    scenario: Scenario, config: LoopConfig, time_limit: float, stop: float | None
) -> LoopRun:
    """Dask task (or a plain call): one closed-loop run, in a scratch folder.

    Parameters
    ----------
    scenario
        What to run.
    config
        The loop config itself (never looked up by name: one built in Python runs too).
    time_limit
        Wall-clock limit of the run [s].
    stop
        Run only the first ``stop`` seconds [s].
    """
    dask_cluster.allow_children()
    scenario = replace(scenario, path=None)  # the child takes it as it is, not from a file
    with tempfile.TemporaryDirectory(prefix="qpbench-loop-") as scratch:
        row = run_config(scenario, config, Path(scratch), time_limit, stop)
        record_path = Path(scratch) / f"{config.name}.csv"
        record = record_path.read_text() if record_path.exists() else ""
    return LoopRun(row, record)


def lost_run_error(what: str, error: BaseException) -> RunError:
    """The error of the run when a task never came back from the cluster (its Dask
    workers kept dying): an infrastructure failure, not a row. The runs finished
    before it are stored; a rerun computes the rest."""
    return RunError(f"{what}: a run was lost on the cluster ({type(error).__name__}: {error})")


def write_record(folder: Path, run: LoopRun) -> None:
    """Write a run's record to ``folder/<config>.csv`` (atomically), if it has one."""
    if run.record:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / f"{run.row['config']}.csv", run.record.encode("utf-8"))


def compare_on_cluster(
    table: pd.DataFrame,
    todo: Sequence[tuple[Scenario, LoopConfig]],
    out: Path,
    time_limit: float,
    stop: float | None,
    cluster: str,
    workers: int | None,
    progress: bool,
) -> pd.DataFrame:
    """:func:`qpbench.loop.compare.compare`'s runs ``todo`` on a cluster; return the summary.

    Parameters
    ----------
    table
        The summary so far (rows of ``todo`` are replaced).
    todo
        (scenario, config) runs.
    out
        Results directory; files go to ``out/loop/``.
    time_limit
        Wall-clock limit per run [s].
    stop
        Run only the first ``stop`` seconds [s].
    cluster, workers
        ``local`` or a scheduler address; local worker processes.
    progress
        Show a progress bar.
    """
    from qpbench.progress import progress_bar

    tasks = [((s, c), (s, c, time_limit, stop)) for s, c in todo]
    bar = progress_bar(total=len(tasks), desc="closed loop", unit="run", disable=not progress)
    try:
        for done in dask_cluster.map_tasks(cluster, workers, "qpbench-loop", loop_task, tasks):
            scenario, config = done.key
            if done.error is not None:
                raise lost_run_error(f"qpbench loop {scenario.name} / {config.name}", done.error)
            run = done.result
            write_record(out / LOOP_DIR / scenario.name, run)
            keep = ~((table.scenario == scenario.name) & (table.config == config.name))
            table = pd.concat([table[keep], pd.DataFrame([run.row])], ignore_index=True)
            write_summary(out, table)
            logger.info("%s / %s: %s", scenario.name, config.name, run.row["status"])
            bar.update(1)
    finally:
        bar.close()
    return table
