"""``qpbench beyond``: every solver at every level on the dense Maros-Meszaros subset.

The neural solvers were designed for the RHC QPs (10); this benchmark checks
whether they hold up beyond them, on the public dense subset of Maros-Meszaros
(62 problems, n and constraints ≤ 1000, :mod:`qpbench.instances.dense_sets`),
beside every peer of the settings table (:data:`qpbench.solvers.settings.SOLVERS`)
that takes a dense QP and is installed (hpipm needs the stage layout of the
sparse scheme (9) and is skipped, as are solvers of a missing extra).

Each (problem, solver, level) is one cold ``qpsolvers`` call, timed (no
warm-up call, as in qpbenchmark), in a worker process (:mod:`.worker`) with a
wall-clock limit: a crash, a hang or an error is a recorded failure. Success:
status ``solved`` and the primal residual, dual residual and duality gap
(:mod:`qpbench.solvers.kkt`, qpsolvers' definitions) all ≤ the level's ε.
The options are the table's at each level, plus :data:`ITERATION_CAPS` for dnn
(its default cap is sized for the RHC loop; here the time limit binds instead,
as for the solvers that have their own time limit; rnn's default has no cap
when it is given a time limit). Each row is
built by the one row function of ``qpbench solve`` (:func:`.rows.make_row`) and
goes to ``OUT/beyond/results.parquet`` (:mod:`.beyond_results`: the solve
results' store and format) as it finishes; a rerun resumes. ``workers`` worker
processes run side by side, one problem each at a time (each times its own
solves: on a loaded machine they slow each other).
With ``cluster`` (``local`` or a Dask scheduler address, :mod:`qpbench.cluster`)
each problem's solves are one Dask task instead, in the worker process of a Dask
worker; the client writes the rows as tasks finish. The problem files are read on
the workers, at the client's path (a shared folder or the same checkout).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import qpsolvers

from qpbench import cluster as dask_cluster
from qpbench import noise
from qpbench.bench import validity
from qpbench.bench.beyond_results import (
    BEYOND_DIR,
    RESULTS_FILE,
    SET_NAME,
    instance_name,
    read_meta,
    run_commands,
    write_meta,
)
from qpbench.bench.reference_cache import CachedReference
from qpbench.bench.results import ResultsStore
from qpbench.bench.rows import Instance, make_row
from qpbench.bench.runner import RunSummary, SolverChoice, resolve_solvers, split_list
from qpbench.bench.worker import SolveTask, Worker, drive_workers
from qpbench.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, QPBenchError, RunError
from qpbench.fileio import FolderLock, sha256_file
from qpbench.instances import discovery
from qpbench.instances.dense_sets import DENSE_DIR, count_constraints, load_dense_set
from qpbench.solvers.settings import LEVELS, SOLVERS, SettingsLevel, custom_solver_info
from qpbench.versions import record_run

logger = logging.getLogger(__name__)

DEFAULT_TIME_LIMIT = 10.0  # s per solve
#: Iteration caps of the neural solvers here (dnn's default is sized for the RHC loop).
ITERATION_CAPS: dict[str, dict[str, Any]] = {
    "dnn": {"max_iter": 10**8},
}


def solver_options(solver: str, level: SettingsLevel, time_limit: float) -> dict[str, Any]:
    """Options of ``solver`` at ``level`` here: the settings table's, plus the caps.

    Parameters
    ----------
    solver
        A name of :data:`~qpbench.solvers.settings.SOLVERS`, or a custom
        solver's name (which gets ``eps_abs=ε, eps_rel=0``).
    level
        The settings level (e.g. ``LEVELS["mid"]``).
    time_limit
        Per-solve limit [s], for the solvers that have such an option.
    """
    info = SOLVERS.get(solver) or custom_solver_info(solver)
    options = info.settings(level, time_limit)
    options.update(ITERATION_CAPS.get(solver, {}))
    return options


@dataclass(frozen=True)
class BeyondConfig:
    """What ``qpbench beyond`` runs.

    Attributes
    ----------
    problems
        Folder of ``.mat`` files (the dense filter is applied to it).
    out
        Results directory; rows go to ``out/beyond/results.parquet``.
    levels
        Settings levels.
    solvers
        Solver names (default: the whole settings table).
    time_limit
        Wall-clock limit per solve [s].
    workers
        Worker processes run side by side (with ``cluster="local"``: the local
        cluster's Dask workers).
    cluster
        ``local`` or a Dask scheduler address: run on Dask (None: here). A local
        cluster this process started is written ``--workers K`` by :meth:`command`.
    only
        Run only these problems (default: all of the subset).
    max_size
        Run only the problems with ``n`` + constraints ≤ this (None: all).
    progress
        Show a progress bar.
    """

    problems: Path = DENSE_DIR
    out: Path = Path("results")
    levels: tuple[str, ...] = tuple(LEVELS)
    solvers: tuple[str, ...] = tuple(SOLVERS)
    time_limit: float = DEFAULT_TIME_LIMIT
    workers: int = 1
    cluster: str | None = None
    only: tuple[str, ...] = ()
    max_size: int | None = None
    progress: bool = True

    def command(self) -> str:
        """The ``qpbench beyond`` command line of this config."""
        parts = ["qpbench beyond", f"--out {self.out}"]
        if Path(self.problems) != DENSE_DIR:
            parts.append(f"--problems {self.problems}")
        if tuple(self.levels) != tuple(LEVELS):
            parts.append("--levels " + " ".join(self.levels))
        if tuple(self.solvers) != tuple(SOLVERS):
            parts.append("--solvers " + " ".join(self.solvers))
        if self.time_limit != DEFAULT_TIME_LIMIT:
            parts.append(f"--time-limit {self.time_limit:g}")
        spec = dask_cluster.as_asked(self.cluster)
        if spec is not None and spec != dask_cluster.LOCAL:
            parts.append(f"--cluster {spec}")
        if self.workers != 1:
            parts.append(f"--workers {self.workers}")
        if self.only:
            parts.append("--only " + " ".join(self.only))
        if self.max_size is not None:
            parts.append(f"--max-size {self.max_size}")
        return " ".join(parts)


@dataclass
class BeyondSummary:
    """What a run did, and its exit status."""

    path: Path
    problems: int = 0
    seconds: float = 0.0
    new_rows: Counter[str] = field(default_factory=Counter)
    present_rows: int = 0
    skipped_solvers: list[tuple[str, str]] = field(default_factory=list)
    interrupted: bool = False
    nothing_to_run: bool = False
    stale_rows: int = 0

    @property
    def exit_status(self) -> int:
        """0 ok, 1 no requested solver could run, 130 interrupted."""
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_FAILED if self.nothing_to_run else EXIT_OK

    def line(self) -> str:
        """One-line human summary."""
        total = sum(self.new_rows.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(self.new_rows.items())) or "none"
        status = "interrupted" if self.interrupted else "done"
        stale = (
            f", {self.stale_rows} stale rows dropped (problem file changed)"
            if self.stale_rows
            else ""
        )
        return (
            f"qpbench beyond {status} in {self.seconds:.1f} s: {self.problems} problems, "
            f"{total} new rows ({detail}), {self.present_rows} already present{stale} "
            f"-> {self.path}"
        )


def _solvers(names: Sequence[str], summary: BeyondSummary) -> list[SolverChoice]:
    """The requested solvers that take a dense QP and are installed (others noted)."""
    noted = RunSummary()
    choices = resolve_solvers(names, noted)  # unknown names: a usage error
    summary.skipped_solvers += noted.skipped_solvers
    out = []
    for choice in choices:
        if "condensed" not in choice.info.formulations:
            summary.skipped_solvers.append(
                (choice.name, "takes only the stage-structured sparse scheme (9)")
            )
        else:
            out.append(choice)
    return out


@dataclass
class _Problem:
    name: str
    path: Path
    problem: qpsolvers.Problem | None  # None in a Dask task's arguments: read there
    n: int
    n_eq: int
    n_ineq: int
    size: int  # n + constraints (count_constraints)
    sha256: str = ""  # of the .mat file the problem was read from


def _problems(config: BeyondConfig) -> list[_Problem]:
    """The subset's problems, filtered by ``only`` and ``max_size``.

    Raises
    ------
    QPBenchError
        Missing folder, no file, an unreadable file, or an unknown ``only`` name.
    """
    loaded = load_dense_set(config.problems)
    out = []
    for name, problem in loaded:
        n = int(problem.q.shape[0])
        size = n + count_constraints(problem)
        if config.only and name not in config.only:
            continue
        if config.max_size is not None and size > config.max_size:
            continue
        n_eq = 0 if problem.A is None else int(problem.A.shape[0])
        n_ineq = 0 if problem.G is None else int(problem.G.shape[0])
        path = Path(config.problems) / f"{name}.mat"
        out.append(_Problem(name, path, problem, n, n_eq, n_ineq, size, sha256_file(path)))
    unknown = set(config.only) - {name for name, _ in loaded}
    if unknown:
        raise QPBenchError(
            f"beyond: no such problem in {config.problems}: {', '.join(sorted(unknown))}"
        )
    return out


def _task(p: _Problem, solver: SolverChoice, level: str, time_limit: float) -> SolveTask:
    return SolveTask(
        path=str(p.path),
        solver=solver.spec,
        options=solver_options(solver.name, LEVELS[level], time_limit),
        initvals=None,
        repeats=1,
        sparse=solver.info.sparse,
        time_limit=time_limit,
    )


def solve_problem_task(
    p: _Problem, todo: list[tuple[SolverChoice, str]], time_limit: float
) -> list[dict[str, Any]]:
    """Dask task: the rows of ``todo`` on problem ``p`` (read here from ``p.path``).

    The solves run in this Dask worker's solver subprocess, one at a time, as in
    :func:`_run_jobs`; a crash or a hang is a recorded row, not a lost task.
    """
    from qpbench.bench.distributed import task_worker
    from qpbench.instances.dense_sets import read_mat_problem

    worker = task_worker()
    problem = read_mat_problem(p.path)
    here = replace(p, problem=problem)
    rows = []
    for solver, level in todo:
        task = _task(here, solver, level, time_limit)
        outcome = validity.check_outcome(worker.solve(task), problem)
        rows.append(_row(here, solver, level, task, outcome))
    return rows


#: The subset has no reference solutions: ``x_error`` is inf, ``reference_solver`` null.
NO_REFERENCE = CachedReference(
    x=None,
    y=None,
    z=None,
    solver="",
    residuals=(math.inf, math.inf, math.inf),
    accepted=False,
    note="the dense Maros-Meszaros subset has no reference solutions",
)


def _instance(p: _Problem) -> Instance:
    """The subset problem as an instance of the results table (step 0, no τ)."""
    ref = discovery.InstanceRef(
        path=p.path,
        name=instance_name(p.name),
        scenario=SET_NAME,
        step=0,
        dump_dir=p.path.parent,
        formulation="condensed",
    )
    return Instance(ref=ref, sha256=p.sha256, n=p.n, n_eq=p.n_eq, n_ineq=p.n_ineq, tau=None)


def _row(p: _Problem, solver: SolverChoice, level: str, task: SolveTask, outcome: Any) -> dict:
    """The results row: the one row function of ``qpbench solve``."""
    return make_row(
        p.problem, _instance(p), NO_REFERENCE, solver.name, level, "cold", outcome,
        task.time_limit, repeats=1, warm_started=False,
    )  # fmt: skip


def run_beyond(config: BeyondConfig) -> BeyondSummary:
    """Run the benchmark; rows go to ``config.out/beyond/results.parquet``.

    Raises
    ------
    QPBenchError
        Bad config, missing or unreadable problems, an unusable results folder.
    """
    from qpbench.progress import progress_bar

    started = time.perf_counter()
    folder = Path(config.out) / BEYOND_DIR
    summary = BeyondSummary(path=folder / RESULTS_FILE)
    if config.out.exists() and not config.out.is_dir():
        raise QPBenchError(f"{config.out}: not a directory")
    for level in config.levels:
        if level not in LEVELS:
            raise QPBenchError(f"beyond: unknown level {level!r} (known: {', '.join(LEVELS)})")
    if not config.time_limit > 0 or config.workers < 1:
        raise QPBenchError("beyond: the time limit must be > 0 s and workers >= 1")
    problems = _problems(config)
    summary.problems = len(problems)
    solvers = _solvers(split_list(config.solvers), summary)
    for name, reason in summary.skipped_solvers:
        logger.info("beyond: %s skipped: %s", name, reason)
    if not solvers:
        summary.nothing_to_run = True
        return summary
    out_lock = FolderLock(config.out, "qpbench beyond", shared=True)  # one command per --out
    try:
        store = ResultsStore(folder, "qpbench beyond")
    except BaseException:
        out_lock.release()
        raise
    try:
        stored = store.existing(["time_limit"])["time_limit"].dropna().unique()
        other = sorted(f"{t:g}" for t in stored if float(t) != config.time_limit)
        if other:
            raise QPBenchError(
                f"{store.parquet_path}: holds rows at a time limit of {', '.join(other)} s, "
                f"not {config.time_limit:g} s; rerun with that --time-limit or another --out"
            )
        record_run(config.out, "qpbench beyond")  # a refused run records nothing
        # rows computed on another content of a problem file are computed again
        summary.stale_rows = store.drop_stale({instance_name(p.name): p.sha256 for p in problems})
        earlier = read_meta(folder)
        skipped = {name: reason for name, reason in earlier.get("skipped_solvers") or []}
        skipped.update(summary.skipped_solvers)
        for choice in solvers:  # it runs now
            skipped.pop(choice.name, None)
        write_meta(
            folder,
            {
                "commands": [*run_commands(earlier), config.command()],
                "problems": str(config.problems),
                "time_limit": config.time_limit,
                "workers": config.workers,
                "skipped_solvers": sorted(skipped.items()),
            },
        )
        jobs: queue.Queue[tuple[_Problem, list[tuple[SolverChoice, str]]]] = queue.Queue()
        n_tasks = 0
        # largest problems first: the slowest jobs start early, the workers end together
        for p in sorted(problems, key=lambda p: (-p.size, p.name)):
            levels = dict.fromkeys(config.levels)  # a level given twice runs once
            wanted = [(s, lv) for s in solvers for lv in levels]
            key = instance_name(p.name)
            todo = [(s, lv) for s, lv in wanted if not store.has((key, s.name, lv, "cold"))]
            summary.present_rows += len(wanted) - len(todo)
            if todo:
                jobs.put((p, todo))
                n_tasks += len(todo)
        bar = progress_bar(
            total=n_tasks,
            desc="qpbench beyond",
            unit="solve",
            smoothing=0,
            disable=None if config.progress else True,
        )
        if config.cluster is not None:
            _run_on_cluster(jobs, config, store, summary, bar)
        else:
            _run_jobs(jobs, config, store, summary, bar)
        bar.close()
    finally:
        try:
            store.close()
        finally:
            out_lock.release()
    summary.seconds = time.perf_counter() - started
    return summary


def _record(store: ResultsStore, summary: BeyondSummary, bar: Any, row: dict[str, Any]) -> None:
    store.append(row)
    summary.new_rows[row["status"]] += 1
    bar.update(1)
    if row["status"] in ("error", "crashed", "timeout"):
        logger.info(
            "%s %s %s: %s (%s)", row["instance"], row["solver"], row["settings"], row["status"],
            row["error"],
        )  # fmt: skip


def _run_on_cluster(
    jobs: queue.Queue, config: BeyondConfig, store: ResultsStore, summary: BeyondSummary, bar: Any
) -> None:
    """Each job a Dask task (:func:`solve_problem_task`); rows written as tasks finish.

    A task lost on the cluster (its Dask workers kept dying) stops the run with
    :class:`~qpbench.errors.RunError` (exit status 1); none of its rows are stored.
    """
    from qpbench import cluster as dask_cluster

    tasks = []
    while not jobs.empty():
        p, todo = jobs.get_nowait()
        tasks.append(((p, todo), (replace(p, problem=None), todo, config.time_limit)))
    workers = config.workers if config.cluster == dask_cluster.LOCAL else None
    try:
        for done in dask_cluster.map_tasks(
            config.cluster, workers, "beyond", solve_problem_task, tasks
        ):
            p, todo = done.key
            if done.error is not None:
                raise RunError(
                    f"beyond: a task was lost on the cluster ({type(done.error).__name__}: "
                    f"{done.error}); its rows were not stored, a rerun computes them"
                )
            for row in done.result:
                _record(store, summary, bar, row)
    except KeyboardInterrupt:
        summary.interrupted = True


def _run_jobs(
    jobs: queue.Queue, config: BeyondConfig, store: ResultsStore, summary: BeyondSummary, bar: Any
) -> None:
    """Drain ``jobs`` with ``config.workers`` threads, each driving its own worker process."""
    count_lock = threading.Lock()
    # never more timed solver processes than cores: they would time the load
    n_workers = min(config.workers, max(jobs.qsize(), 1), os.cpu_count() or 1)

    def drain(worker: Worker, stop: threading.Event) -> None:
        worker.ensure_started()
        noise.calibrate(worker, config.out, "beyond", "before", n_workers)
        while not stop.is_set():
            try:
                p, todo = jobs.get_nowait()
            except queue.Empty:
                noise.calibrate(worker, config.out, "beyond", "after", n_workers)
                return
            for solver, level in todo:
                task = _task(p, solver, level, config.time_limit)
                outcome = validity.check_outcome(worker.solve(task), p.problem)
                if stop.is_set():  # interrupted: this solve was cut short, not a result
                    return
                row = _row(p, solver, level, task, outcome)
                with count_lock:
                    _record(store, summary, bar, row)

    workers = [Worker() for _ in range(n_workers)]
    try:
        drive_workers(workers, drain, kill=True)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        for w in workers:
            w.close()
