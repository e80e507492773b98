"""``qpbench solve --cluster``: the chains of a run as Dask tasks; only the client writes.

The plan is the serial run's (:func:`~qpbench.bench.runner.plan_chains`) and so
are the rows: every task calls the serial runner's own functions
(:func:`~qpbench.bench.runner.run_chain_rows`,
:func:`~qpbench.bench.runner.run_session_chain`) in the Dask worker's solver
subprocess, under the one timing protocol of :mod:`qpbench.bench.chains`. Only
the executor differs. Units of work:

- **open**: a few instance files read, validated and given a reference
  solution (read from ``RESULTS/references/`` if a worker sees it);
- **cold** and **warm** chains in consecutive parts (:func:`_pieces`); a warm
  chain is submitted once every part of the cold chain of the same (scenario,
  solver, level) is in, since it starts from their solutions;
- **hot** and **paced** chains whole (one session from step to step), longest
  first;
- **noise**: the noise-floor workload (:mod:`qpbench.noise`) on every
  worker side by side, before the first chain and after the last.

A local cluster never runs more worker processes than the host has cores
(:func:`qpbench.cluster.open_cluster`), one solver subprocess per worker. Tasks
return their rows; the client appends each to the journal as the task
completes, so an interrupted client keeps every row of every finished task and
a rerun resumes. A task whose Dask worker dies is rerun by the scheduler; after
:data:`qpbench.cluster.ALLOWED_FAILURES` deaths the run stops with exit status 1
(:class:`~qpbench.errors.RunError`) and none of that task's rows are stored.

Instance files are read by the workers at the path the client found them:
the dump directories must be visible at the same path on every worker.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from qpbench import cluster as dask_cluster
from qpbench import noise
from qpbench.bench import reference_cache
from qpbench.bench.results import KEY, ResultsStore
from qpbench.bench.runner import (
    CONSOLIDATE_EVERY,
    Chains,
    HotResume,
    Previous,
    RunSummary,
    SolveConfig,
    SolverChoice,
    _chain,
    _initvals_from_store,
    _Instance,
    _open,
    _reopens_from_store,
    _vector,
    _warm_init,
    run_chain_rows,
    run_session_chain,
)
from qpbench.bench.worker import TaskError, Worker, WorkerDiedError
from qpbench.errors import InstanceError, RunError
from qpbench.instances import discovery
from qpbench.instances.load import InstanceCache

logger = logging.getLogger(__name__)

#: Steps per part of a cold or warm chain, at most.
MAX_PIECE = 64
#: Parts per worker, at least (when there are enough steps).
PIECES_PER_WORKER = 4


@dataclass(frozen=True)
class TaskSettings:
    """What the tasks need from the :class:`~qpbench.bench.runner.SolveConfig`.

    Attributes
    ----------
    out
        Results directory (its reference cache is read if visible).
    reference_time_limit
        Limit on each reference solve [s].
    tau
        Deadline τ of the files that carry none [s] (``--tau``).
    """

    out: str
    reference_time_limit: float
    tau: float | None = None


@dataclass
class InstanceResult:
    """What an ``open`` task found out about one instance file.

    Attributes
    ----------
    name
        The ``instance`` name.
    invalid
        Why the file was skipped, or "".
    instance
        The opened instance (sizes, hash, τ), if valid.
    reference
        The reference used, and whether it was computed in this task (the
        client then caches it).
    """

    name: str
    invalid: str = ""
    instance: _Instance | None = None
    reference: reference_cache.CachedReference | None = None
    new_reference: bool = False


_local = threading.local()


def task_worker() -> Worker:
    """The solver subprocess of this Dask worker thread (started on first use)."""
    dask_cluster.allow_children()
    worker = getattr(_local, "worker", None)
    if worker is None:
        worker = _local.worker = Worker()
    return worker


def _task_cache() -> InstanceCache:
    cache = getattr(_local, "cache", None)
    if cache is None:  # this worker thread's instances, kept over its tasks
        cache = _local.cache = InstanceCache()
    return cache


def _task_reference(
    worker: Worker, inst: _Instance, problem: Any, settings: TaskSettings
) -> tuple[reference_cache.CachedReference, bool]:
    """The reference from the cache or a new solve (and whether the client must cache it).

    A new reference is written to the cache here when this worker sees the
    results folder (a local cluster, a shared file system: the writes are
    atomic, so workers never see each other's half-written files); the second
    value is then False. Otherwise it is True, and the client writes it.
    """
    cached = reference_cache.load_cached(settings.out, inst.ref.name, inst.sha256)
    if cached is not None:
        return cached, False
    try:
        raw = worker.reference(str(inst.ref.path), settings.reference_time_limit)
        ref = reference_cache.judge(problem, raw)
    except (WorkerDiedError, TaskError) as exc:
        ref = reference_cache.judge(problem, None, note=f"reference failed: {exc}")
    if not ref.accepted:
        logger.info("%s: no accepted reference (%s)", inst.ref.name, ref.note)
    if Path(settings.out).is_dir():
        reference_cache.store_cached(Path(settings.out), inst.ref.name, inst.sha256, ref)
        return ref, False
    return ref, True


def open_batch(
    refs: Sequence[discovery.InstanceRef], settings: TaskSettings
) -> list[InstanceResult]:
    """Dask task: read, validate and find the reference of each instance file."""
    worker = task_worker()
    results = []
    for ref in refs:
        try:
            inst, problem = _open(ref, {}, _task_cache(), settings.tau)
        except InstanceError as exc:
            results.append(InstanceResult(ref.name, invalid=exc.reason))
            continue
        reference, new = _task_reference(worker, inst, problem, settings)
        results.append(InstanceResult(ref.name, "", inst, reference, new))
    return results


@dataclass(frozen=True)
class ChainJob:
    """One unit of work: a chain, or a consecutive part of a cold or warm chain.

    Attributes
    ----------
    solver, level, start
        What to run.
    refs
        Instance files, in step order.
    opened
        Their opened instances and references.
    inits
        ``warm``: per step, the initial values.
    all_steps
        ``hot``/``paced``: every step of the chain in the run (stored ones too).
    resume
        ``hot``/``paced``: the stored solutions and reopenings of the chain.
    """

    solver: SolverChoice
    level: str
    start: str
    refs: tuple[discovery.InstanceRef, ...]
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]]
    inits: tuple[Any, ...] | None = None
    all_steps: tuple[int, ...] = ()
    resume: HotResume | None = None


def run_job(job: ChainJob, config: SolveConfig) -> list[dict[str, Any]]:
    """Dask task: the rows of ``job``, by the serial runner's own functions."""
    worker = task_worker()
    cache = _task_cache()
    rows: list[dict[str, Any]] = []
    refs = list(job.refs)
    if job.start in ("hot", "paced"):
        assert job.resume is not None
        run_session_chain(
            worker, config, job.solver, job.level, job.start, refs, job.opened,
            list(job.all_steps), job.resume, rows.append, cache,
        )  # fmt: skip
    else:
        inits = None if job.inits is None else list(job.inits)
        run_chain_rows(
            worker, config, job.solver, job.level, job.start, refs, job.opened, rows.append,
            cache, inits,
        )  # fmt: skip
    return rows


def calibrate_task(out: str, stage: str, when: str, side_by_side: int) -> dict[str, Any]:
    """Dask task: the noise-floor workload in this worker's solver subprocess."""
    return noise.calibrate(task_worker(), out, stage, when, side_by_side)


def _pieces(refs: list[discovery.InstanceRef], n_workers: int) -> list[list[discovery.InstanceRef]]:
    """A cold or warm chain in consecutive parts (enough of them for every worker)."""
    size = max(1, min(MAX_PIECE, math.ceil(len(refs) / (PIECES_PER_WORKER * n_workers))))
    return [refs[i : i + size] for i in range(0, len(refs), size)]


def solve_on_cluster(
    config: SolveConfig,
    to_open: list[discovery.InstanceRef],
    chains: Chains,
    store: ResultsStore,
    summary: RunSummary,
    started: float,
) -> RunSummary:
    """Run the plan of :func:`~qpbench.bench.runner.run_solve` on ``config.cluster``.

    Raises
    ------
    RunError
        If a task is lost (its workers kept dying): nothing of it is stored, so a
        rerun computes it.
    """
    from qpbench.progress import progress_bar

    settings = TaskSettings(str(config.out), config.reference_time_limit, config.tau)
    local_config = replace(config, cluster=None, progress=False)
    n_rows = sum(len(refs) for _, refs in chains.values())
    stored_cold = _initvals_from_store(store) if store.n_existing else {}
    stored = (
        {s: _initvals_from_store(store, s) for s in ("hot", "paced")} if store.n_existing else {}
    )
    stored_reopens = _reopens_from_store(store) if store.n_existing else {}
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]] = {}
    cold: dict[tuple[str, str, str, int], Previous] = {}
    pending_cold: dict[tuple[str, str, str], int] = defaultdict(int)
    last = [time.monotonic(), CONSOLIDATE_EVERY]
    client_cache = InstanceCache()
    bar = progress_bar(
        total=n_rows, desc="qpbench solve", unit="solve", disable=None if config.progress else True
    )
    try:
        with (
            dask_cluster.open_cluster(config.cluster or dask_cluster.LOCAL, config.workers) as c,
            dask_cluster.TaskQueue(c, "qpbench-solve") as queue,
        ):
            logger.info("cluster %s: %d workers, dashboard %s", c.address, c.n_workers, c.dashboard)
            n_workers = max(1, c.n_workers)
            size = max(1, min(MAX_PIECE, math.ceil(len(to_open) / (PIECES_PER_WORKER * n_workers))))
            for i in range(0, len(to_open), size):
                queue.submit(("open", None), open_batch, to_open[i : i + size], settings)
            n_open = math.ceil(len(to_open) / size)

            def subset(refs: list[discovery.InstanceRef]) -> dict:
                return {r.name: opened[r.name] for r in refs if r.name in opened}

            def submit_chain(key: tuple[str, str, str, str], priority: int = 0) -> None:
                chain, _, level, start = key
                solver, refs = chains[key]
                refs = [r for r in refs if r.name in opened]
                if not refs:
                    return
                if start in ("hot", "paced"):
                    steps = sorted(
                        int(inst.ref.step)
                        for inst, _ in opened.values()
                        if _chain(inst.ref.scenario, inst.ref.name) == chain
                    )
                    resume: HotResume = (
                        {k: v for k, v in stored.get(start, {}).items() if k[:3] == key[:3]},
                        {k: v for k, v in stored_reopens.items() if k == key[:3]},
                    )
                    job = ChainJob(solver, level, start, tuple(refs), subset(refs),
                                   all_steps=tuple(steps), resume=resume)  # fmt: skip
                    queue.submit(("rows", key), run_job, job, local_config, priority=priority)
                    return
                for piece in _pieces(refs, n_workers):
                    inits = None
                    if start == "warm":
                        inits = tuple(
                            _warm_init(solver, opened[r.name][0], client_cache, cold, stored_cold,
                                       chain, level)
                            for r in piece
                        )  # fmt: skip
                    job = ChainJob(solver, level, start, tuple(piece), subset(piece), inits)
                    if start == "cold":
                        pending_cold[key[:3]] += 1
                    queue.submit(("rows", key), run_job, job, local_config, priority=priority)

            for done in queue:
                kind, key = done.key
                if done.error is not None:
                    raise RunError(
                        f"solve: a task was lost on the cluster ({type(done.error).__name__}: "
                        f"{done.error}); its rows were not stored, a rerun computes them"
                    )
                if kind == "open":
                    for res in done.result:
                        if res.invalid:
                            summary.invalid.append((res.name, res.invalid))
                            logger.warning("skipped %s: %s", res.name, res.invalid)
                            continue
                        opened[res.name] = (res.instance, res.reference)
                        if not res.reference.accepted:
                            summary.reference_failures += 1
                        if res.new_reference:
                            reference_cache.store_cached(
                                config.out, res.name, res.instance.sha256, res.reference
                            )
                    n_open -= 1
                    if n_open == 0:
                        noise_tasks(queue, config, n_workers, "before")
                        # longest first: a session chain runs in step order on one worker
                        order = sorted(
                            (k for k in chains if k[3] != "warm"),
                            key=lambda k: (k[3] == "cold", -len(chains[k][1])),
                        )
                        for rank, k in enumerate(order):
                            submit_chain(k, priority=len(order) - rank)
                        for k in chains:
                            if k[3] == "warm" and not pending_cold.get(k[:3]):
                                submit_chain(k)
                    continue
                if kind == "noise":
                    continue  # recorded by the task
                for row in done.result:
                    if store.has(tuple(str(row[k]) for k in KEY)):  # type: ignore[arg-type]
                        continue
                    store.append(row)
                    summary.new_rows[row["status"]] += 1
                    bar.update(1)
                    if row["start"] == "cold" and row["found"] and row["x"] is not None:
                        cold[(*key[:3], int(row["step"]))] = _previous(row)
                if key[3] == "cold":
                    pending_cold[key[:3]] -= 1
                    warm_key = (*key[:3], "warm")
                    if pending_cold[key[:3]] == 0 and warm_key in chains:
                        submit_chain(warm_key, priority=1)
                if time.monotonic() - last[0] > last[1]:
                    t0 = time.monotonic()
                    store.consolidate()
                    last[0] = time.monotonic()
                    last[1] = max(CONSOLIDATE_EVERY, 20 * (last[0] - t0))
                if len(queue) == 0:  # every chain is in
                    noise_tasks(queue, config, n_workers, "after")
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        store.close()
    summary.seconds = time.perf_counter() - started
    return summary


def noise_tasks(queue: Any, config: SolveConfig, n_workers: int, when: str) -> None:
    """One noise-floor calibration per worker, side by side (as the chains run)."""
    for _ in range(n_workers):
        queue.submit(
            ("noise", None), calibrate_task, str(config.out), "solve", when, n_workers, priority=99
        )


def _previous(row: dict[str, Any]) -> Previous:
    """``(x, y, z, z_box)`` of a finished row, as warm starts take them."""
    return (_vector(row["x"]), _vector(row["y"]), _vector(row["z"]), _vector(row["z_box"]))
