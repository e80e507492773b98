"""``qpbench solve --cluster``: the rows of a run as Dask tasks; only the client writes.

Units of work (:func:`solve_batch` tasks, except the hot chains):

- **batch**: the rows of a few consecutive instance files of one scenario,
  instance by instance as in a serial run (the reference, the cold rows, then
  the warm rows, which start from the previous step's cold solution by the
  same solver and level, computed earlier in the same task);
- **warm**: the warm rows of a batch's first instance, whose previous step is
  in the batch before: submitted as soon as that batch is in (warm rows start
  from a *cold* solution, so they never wait for one another);
- **chain**: the rows of one (scenario, solver, level), in step order, for the
  start modes in :data:`CHAIN_STARTS`; submitted once the scenario's batches
  are in, longest first.

- **hot**: the ``hot`` rows of one (scenario, solver, level), in step order,
  through one solver session (:func:`solve_hot_chain`, the loop of a serial
  run); submitted once the references of the scenario's instances are in,
  longest first.

Inside a task every solve runs, as in a serial run, in the
:class:`~qpbench.bench.worker.Worker` subprocess with its time limit, so a
solver that segfaults or hangs is a ``crashed``/``timeout`` row and the Dask
worker lives on. One such subprocess is kept per Dask worker thread across
tasks (it is restarted after a crash).

Tasks return their rows; the client appends each row to the journal of
:class:`~qpbench.bench.results.ResultsStore` as the task completes, so an
interrupted client keeps every row of every finished task and a rerun (with or
without a cluster) resumes. A task whose Dask worker dies is rerun by the
scheduler on another worker (its rows were never written, so nothing is
duplicated); after :data:`qpbench.cluster.ALLOWED_FAILURES` deaths its rows are
written as ``crashed`` with the reason, never dropped.

Instance files are read by the workers at the path the client found them:
the dump directories must be visible at the same path on every worker. The
reference cache ``RESULTS/references/`` is read by the workers if they see it
(a reference found there is not recomputed); a new reference is written by the
worker that computed it if it sees the results folder, else by the client.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from qpbench import cluster as dask_cluster
from qpbench.bench import reference_cache
from qpbench.bench.initvals import dual_options
from qpbench.bench.results import KEY, ResultsStore
from qpbench.bench.runner import (
    CONSOLIDATE_EVERY,
    HotChains,
    HotResume,
    Previous,
    RunSummary,
    SolveConfig,
    SolverChoice,
    _chain,
    _initvals_from_store,
    _Instance,
    _make_row,
    _open,
    _reopens_from_store,
    _vector,
    run_hot_chain,
)
from qpbench.bench.worker import SolveOutcome, SolveTask, TaskError, Worker, WorkerDiedError
from qpbench.errors import InstanceError, QPBenchError
from qpbench.instances import discovery
from qpbench.instances.load import InstanceCache
from qpbench.solvers import kkt
from qpbench.solvers.settings import LEVELS

logger = logging.getLogger(__name__)

#: Instance files per cold batch, at most.
MAX_BATCH = 8
#: Batches per worker and scenario, at least (when there are enough files).
BATCHES_PER_WORKER = 4
#: Start modes whose rows of one (scenario, solver, level) run as one task, in
#: step order, once the scenario's cold rows are in: those whose rows depend on
#: the previous row of the same chain (persistent solver sessions). Warm rows
#: depend only on the previous step's *cold* solution, so they run in batches
#: of instances beside the cold ones.
CHAIN_STARTS: frozenset[str] = frozenset()

Item = tuple[SolverChoice, str, str]  # (solver, settings level, start)


@dataclass(frozen=True)
class TaskSettings:
    """What every task needs from the :class:`~qpbench.bench.runner.SolveConfig`.

    Attributes
    ----------
    out
        Results directory (its reference cache is read if visible).
    repeats
        Timed calls per solve.
    time_limit, reference_time_limit
        Limits on each solver call and each reference solve [s].
    """

    out: str
    repeats: int
    time_limit: float
    reference_time_limit: float


@dataclass
class InstanceResult:
    """What a task found out about one instance file.

    Attributes
    ----------
    name
        The ``instance`` name.
    invalid
        Why the file was skipped, or "".
    sha256
        Of the file as the task read it.
    reference
        The reference used, and whether it was computed in this task (the
        client then caches it).
    rows
        The finished rows of this instance in the task.
    seconds
        Wall time the task spent on this instance [s].
    """

    name: str
    invalid: str = ""
    sha256: str = ""
    reference: reference_cache.CachedReference | None = None
    new_reference: bool = False
    rows: list[dict[str, Any]] | None = None
    seconds: float = 0.0


_local = threading.local()
#: Opened instances kept per Dask worker process (a chain opens every step of a
#: scenario, and several chains run on the same worker).
OPEN_CACHE_SIZE = 512
_open_cache: OrderedDict[tuple[str, int, int], tuple[_Instance, Any]] = OrderedDict()
_open_lock = threading.Lock()


def _open_cached(ref: discovery.InstanceRef) -> tuple[_Instance, Any]:
    """:func:`~qpbench.bench.runner._open`, remembered while the file is unchanged.

    Raises
    ------
    InstanceError
        If the file is invalid (not remembered: a fixed file is read again).
    """
    try:
        st = ref.path.stat()
    except OSError:
        return _open(ref, {})  # raises the InstanceError that names the problem
    key = (str(ref.path), st.st_mtime_ns, st.st_size)
    with _open_lock:
        hit = _open_cache.get(key)
        if hit is not None:
            _open_cache.move_to_end(key)
            inst, problem = hit
            return replace(inst, ref=ref), problem
    inst, problem = _open(ref, {})
    with _open_lock:
        _open_cache[key] = (inst, problem)
        while len(_open_cache) > OPEN_CACHE_SIZE:
            _open_cache.popitem(last=False)
    return inst, problem


def task_worker() -> Worker:
    """The solver subprocess of this Dask worker thread (started on first use)."""
    dask_cluster.allow_children()
    worker = getattr(_local, "worker", None)
    if worker is None:
        worker = _local.worker = Worker()
    return worker


def _task_reference(
    worker: Worker,
    inst: _Instance,
    problem: Any,
    settings: TaskSettings,
    known: reference_cache.CachedReference | None,
) -> tuple[reference_cache.CachedReference, bool]:
    """The reference from the client, the cache, or a new solve.

    A new reference is written to the cache here when this worker sees the
    results folder (a local cluster, a shared file system: the writes are
    atomic, so workers never see each other's half-written files); the second
    value is then False. Otherwise it is True, and the client writes it.
    """
    if known is not None:
        return known, False
    cached = reference_cache.load_cached(settings.out, inst.ref.name, inst.sha256)
    if cached is not None:
        return cached, False
    # As runner._reference; the cache is written here or by the client.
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


def _solve_row(
    worker: Worker,
    inst: _Instance,
    problem: Any,
    ref: reference_cache.CachedReference,
    item: Item,
    previous: Previous | None,
    settings: TaskSettings,
) -> dict[str, Any]:
    """One row, as the serial loop of :func:`~qpbench.bench.runner.run_solve` makes it.

    ``previous`` is the cold solution ``(x, y, z, z_box)`` of the step before,
    for a warm row: ``x`` as initial values, the multipliers through
    :func:`~qpbench.bench.initvals.dual_options` where the solver takes them.
    """
    solver, level, start = item
    options = solver.info.settings(LEVELS[level], settings.time_limit)
    initvals = None
    if previous is not None:
        initvals = previous[0]
        n_box = inst.n if (problem.lb is not None or problem.ub is not None) else 0
        options.update(dual_options(solver.name, *previous[1:], inst.n_eq, inst.n_ineq, n_box))
    task = SolveTask(
        path=str(inst.ref.path),
        solver=solver.spec,
        options=options,
        initvals=initvals,
        repeats=settings.repeats,
        sparse=solver.info.sparse,
        time_limit=settings.time_limit,
    )
    outcome = worker.solve(task)
    metrics = kkt.kkt_metrics(problem, outcome.x, outcome.y, outcome.z, ref.x_ref, outcome.z_box)
    return _make_row(inst, solver, level, start, outcome, metrics, ref, task, initvals is not None)


InitKey = tuple[str, str, int]  # (solver, settings level, step)


def _previous(row: dict[str, Any]) -> Previous:
    """``(x, y, z, z_box)`` of a finished row, as warm starts take them."""
    return (_vector(row["x"]), _vector(row["y"]), _vector(row["z"]), _vector(row["z_box"]))


def solve_batch(
    refs: Sequence[discovery.InstanceRef],
    items: Sequence[Sequence[Item]],
    initvals: dict[InitKey, Previous],
    references: dict[str, reference_cache.CachedReference],
    settings: TaskSettings,
) -> list[InstanceResult]:
    """Dask task: the rows ``items[i]`` of each instance ``refs[i]``, in step order.

    A batch, a warm batch and a chain are all this task: what differs is which
    rows it holds. An instance's rows run one after the other, cold ones first
    (so the solver subprocess loads it once, as in a serial run). A warm row of
    step ``k`` starts from the cold solution of step ``k - 1`` by the same
    solver and level: from this task if it solved that row, else from
    ``initvals[(solver, level, k - 1)]`` (absent: not warm-started, as in a
    serial run). ``references`` are the reference solutions the client already
    has; the others are read from the cache or computed (and returned).
    """
    worker = task_worker()
    results = []
    x_here: dict[InitKey, Previous] = {}
    for ref, todo in sorted(zip(refs, items, strict=True), key=lambda pair: pair[0].step):
        t0 = time.perf_counter()
        try:
            inst, problem = _open_cached(ref)
        except InstanceError as exc:
            results.append(InstanceResult(ref.name, invalid=exc.reason))
            continue
        reference, new = _task_reference(worker, inst, problem, settings, references.get(ref.name))
        rows = []
        for w in sorted(todo, key=lambda w: w[2] != "cold"):
            x0 = None
            if w[2] != "cold":
                key = (w[0].name, w[1], ref.step - 1)
                x0 = x_here.get(key, initvals.get(key))
            row = _solve_row(worker, inst, problem, reference, w, x0, settings)
            if w[2] == "cold" and row["found"] and row["x"] is not None:
                x_here[(w[0].name, w[1], ref.step)] = _previous(row)
            rows.append(row)
        seconds = time.perf_counter() - t0
        results.append(InstanceResult(ref.name, "", inst.sha256, reference, new, rows, seconds))
    return results


def solve_hot_chain(
    solver: SolverChoice,
    level: str,
    refs: Sequence[discovery.InstanceRef],
    all_steps: list[int],
    resume: HotResume,
    references: dict[str, reference_cache.CachedReference],
    settings: TaskSettings,
    config: SolveConfig,
) -> list[InstanceResult]:
    """Dask task: the ``hot`` rows of one chain, as a serial run makes them.

    ``refs`` are the chain's instances with a missing hot row, ``all_steps`` every
    step of the chain in the run (stored ones included), ``resume`` the stored
    solutions and reopenings of the chain (:data:`~qpbench.bench.runner.HotResume`).
    The rows come back grouped by instance, with the references computed here.
    """
    worker = task_worker()
    t0 = time.perf_counter()
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]] = {}
    results: dict[str, InstanceResult] = {}
    invalid_steps: set[int] = set()
    cache = getattr(_local, "hot_cache", None)
    if cache is None:  # this worker thread's instances, kept over its chains
        cache = _local.hot_cache = InstanceCache()
    for ref in sorted(refs, key=lambda r: r.step):
        try:
            inst, problem = _open(ref, {}, cache)
        except InstanceError as exc:
            results[ref.name] = InstanceResult(ref.name, invalid=exc.reason)
            invalid_steps.add(int(ref.step))
            continue
        reference, new = _task_reference(worker, inst, problem, settings, references.get(ref.name))
        opened[ref.name] = (inst, reference)
        results[ref.name] = InstanceResult(ref.name, "", inst.sha256, reference, new, [])

    def emit(row: dict[str, Any]) -> None:
        rows = results[row["instance"]].rows
        assert rows is not None
        rows.append(row)

    steps = [s for s in all_steps if s not in invalid_steps]  # as a serial run skips them
    run_hot_chain(worker, config, solver, level, list(refs), opened, steps, resume, emit, cache)
    seconds = (time.perf_counter() - t0) / max(1, len(results))
    for res in results.values():
        res.seconds = seconds
    return list(results.values())


def _lost_rows(
    refs: Sequence[discovery.InstanceRef],
    items: Sequence[Sequence[Item]],
    reason: str,
    settings: TaskSettings,
) -> list[InstanceResult]:
    """``crashed`` rows for a task that never came back (its workers kept dying)."""
    results = []
    for ref, todo in zip(refs, items, strict=True):
        try:
            inst, problem = _open(ref, {})
        except InstanceError as exc:
            results.append(InstanceResult(ref.name, invalid=exc.reason))
            continue
        reference = reference_cache.load_cached(
            settings.out, ref.name, inst.sha256
        ) or reference_cache.judge(problem, None, note="not computed: task lost")
        outcome = SolveOutcome(status="crashed", error=reason)
        metrics = kkt.kkt_metrics(problem, None, None, None, reference.x_ref, None)
        rows = []
        for solver, level, start in todo:
            task = SolveTask(
                path=str(ref.path),
                solver=solver.spec,
                options={},
                initvals=None,
                repeats=settings.repeats,
                sparse=solver.info.sparse,
                time_limit=settings.time_limit,
            )
            rows.append(
                _make_row(inst, solver, level, start, outcome, metrics, reference, task, False)
            )
        results.append(InstanceResult(ref.name, "", inst.sha256, None, False, rows))
    return results


def _batches(refs: list[discovery.InstanceRef], n_workers: int) -> list[list[int]]:
    """Indices of ``refs`` in consecutive batches (enough of them for every worker)."""
    size = max(1, min(MAX_BATCH, math.ceil(len(refs) / (BATCHES_PER_WORKER * max(1, n_workers)))))
    return [list(range(i, min(i + size, len(refs)))) for i in range(0, len(refs), size)]


@dataclass
class _Batch:
    """The rows of a few consecutive instances of one scenario, split by task.

    ``main`` rows run in the batch task, submitted at once: the cold rows, and
    the warm rows whose previous step's cold row is in the same batch or not in
    this run. ``warm`` rows (the first instance's, usually) need a cold
    solution from another batch: they run in a warm task once the batches
    ``needs`` are in.
    """

    refs: list[discovery.InstanceRef]
    main: list[list[Item]]
    warm: list[list[Item]]
    needs: set[int]
    warm_sent: bool = False


def solve_on_cluster(
    config: SolveConfig,
    plan: list[tuple[discovery.InstanceRef, list[Item]]],
    store: ResultsStore,
    summary: RunSummary,
    started: float,
    hot: HotChains | None = None,
) -> RunSummary:
    """Run ``plan`` (from :func:`~qpbench.bench.runner.run_solve`) on ``config.cluster``.

    Parameters
    ----------
    config
        The run; ``config.cluster`` is ``local`` or a scheduler address.
    plan
        Instance files and their missing (solver, level, start) rows.
    store
        The open results store (closed here).
    summary
        Filled in and returned.
    started
        :func:`time.perf_counter` at the start of the run [s].
    hot
        The run's ``hot`` chains, ``(chain, solver, level) -> (solver, refs)``: each
        carries one solver session from step to step, so each is one task,
        submitted once the references of its scenario are in.

    Raises
    ------
    QPBenchError
        If the plan holds a start mode that has no cluster support yet.
    """
    from tqdm import tqdm

    unsupported = sorted(
        {w[2] for _, todo in plan for w in todo} - {"cold", "warm", "hot"} - set(CHAIN_STARTS)
    )
    if unsupported:
        store.close()
        raise QPBenchError(
            f"solve: --cluster runs cold and warm rows; start {', '.join(unsupported)} "
            "runs without --cluster for now"
        )
    settings = TaskSettings(
        str(config.out), config.repeats, config.time_limit, config.reference_time_limit
    )
    n_rows = sum(len(todo) for _, todo in plan)
    hot = hot or {}
    n_hot = sum(len(chain_refs) for _, chain_refs in hot.values())
    # instances whose reference a hot chain needs, and every step of each chain
    hot_names = {r.name for _, chain_refs in hot.values() for r in chain_refs}
    hot_steps: dict[str, list[int]] = defaultdict(list)
    for ref, _ in plan:
        hot_steps[_chain(ref.scenario, ref.name)].append(int(ref.step))
    resume_hot = _initvals_from_store(store, "hot") if store.n_existing and hot else {}
    stored_reopens = _reopens_from_store(store) if store.n_existing and hot else {}
    resume_x = _initvals_from_store(store) if store.n_existing else {}
    by_scenario: dict[str, list[tuple[discovery.InstanceRef, list[Item]]]] = defaultdict(list)
    chains: dict[tuple[str, str, str, str], list[discovery.InstanceRef]] = defaultdict(list)
    chain_items: dict[tuple[str, str, str, str], Item] = {}
    for ref, todo in plan:
        by_scenario[_chain(ref.scenario, ref.name)].append(
            (ref, [w for w in todo if w[2] not in CHAIN_STARTS])
        )
        for w in todo:
            if w[2] in CHAIN_STARTS:
                key = (_chain(ref.scenario, ref.name), w[0].name, w[1], w[2])
                chains[key].append(ref)
                chain_items[key] = w
    scenarios = sorted(by_scenario)
    x_cold: dict[tuple[str, str, str, int], Previous] = {}
    references: dict[str, reference_cache.CachedReference] = {}
    invalid: set[str] = set()
    last_consolidation = time.monotonic()
    consolidate_every = CONSOLIDATE_EVERY
    costs: dict[str, list[float]] = {"batch": [], "warm": [], "chain": [], "hot": []}
    cold_cost: dict[tuple[str, str, str], float] = {}  # solver-call seconds per chain key
    client_seconds = 0.0

    bar = tqdm(
        total=n_rows + n_hot,
        desc="qpbench solve",
        unit="solve",
        disable=None if config.progress else True,
    )
    try:
        with (
            dask_cluster.open_cluster(config.cluster or dask_cluster.LOCAL, config.workers) as c,
            dask_cluster.TaskQueue(c, "qpbench-solve") as queue,
        ):
            logger.info("cluster %s: %d workers, dashboard %s", c.address, c.n_workers, c.dashboard)
            n_workers = max(1, c.n_workers)

            # Batches of consecutive instances per scenario, and what their warm rows need.
            planned_cold = {
                (_chain(ref.scenario, ref.name), w[0].name, w[1], ref.step)
                for ref, todo in plan
                for w in todo
                if w[2] == "cold"
            }
            batches: dict[str, list[_Batch]] = {}
            cold_pending: dict[str, set[int]] = {}
            for scenario in scenarios:
                group = sorted(by_scenario[scenario], key=lambda pair: pair[0].step)
                own: list[_Batch] = []
                step_batch: dict[int, int] = {}
                for b, idx in enumerate(_batches([r for r, _ in group], n_workers)):
                    refs = [group[i][0] for i in idx]
                    own.append(_Batch(refs, [[] for _ in idx], [[] for _ in idx], set()))
                    step_batch.update((r.step, b) for r in refs)
                todo_of = dict(group)
                for b, batch in enumerate(own):
                    steps = {r.step for r in batch.refs}
                    for i, ref in enumerate(batch.refs):
                        for w in todo_of[ref]:
                            prev = (scenario, w[0].name, w[1], ref.step - 1)
                            if w[2] == "cold" or prev not in planned_cold or ref.step - 1 in steps:
                                batch.main[i].append(w)
                            else:
                                batch.warm[i].append(w)
                                batch.needs.add(step_batch[ref.step - 1])
                    if any(batch.warm):
                        batch.needs.add(b)  # the references of its instances come from there
                batches[scenario] = own
                cold_pending[scenario] = {
                    b
                    for b, batch in enumerate(own)
                    if any(w[2] == "cold" for todo in batch.main for w in todo)
                    or any(r.name in hot_names for r in batch.refs)
                }
                for batch in own:
                    batch.needs &= cold_pending[scenario]

            def submit(
                kind: str,
                scenario: str,
                b: int,
                all_refs: list[discovery.InstanceRef],
                all_todo: list[list[Item]],
                priority: int = 0,
            ) -> None:
                """One task for the non-empty rows of ``all_todo``, with what they need.

                A batch also takes the instances whose reference a hot chain needs.
                """
                keep = [
                    bool(t) or (kind == "batch" and r.name in hot_names)
                    for r, t in zip(all_refs, all_todo, strict=True)
                ]
                refs = [r for r, k in zip(all_refs, keep, strict=True) if k]
                todo = [t for t, k in zip(all_todo, keep, strict=True) if k]
                if not todo:
                    return
                init: dict[InitKey, Previous] = {}
                for r, items in zip(refs, todo, strict=True):
                    for solver, level, start in items:
                        x_key = (scenario, solver.name, level, r.step - 1)
                        x = x_cold.get(x_key, resume_x.get(x_key))
                        if start != "cold" and x is not None:
                            init[(solver.name, level, r.step - 1)] = x
                known = {r.name: references[r.name] for r in refs if r.name in references}
                queue.submit(
                    (kind, scenario, b, refs, todo),
                    solve_batch,
                    refs,
                    todo,
                    init,
                    known,
                    settings,
                    priority=priority,
                )

            def submit_ready_warm(scenario: str) -> None:
                for b, batch in enumerate(batches[scenario]):
                    if batch.warm_sent or not any(batch.warm):
                        continue
                    if batch.needs & cold_pending[scenario]:
                        continue
                    batch.warm_sent = True
                    submit("warm", scenario, b, batch.refs, batch.warm, priority=1)

            def submit_chains(scenario: str) -> None:
                # Longest first (estimated from this run's cold rows of the same
                # solver and level), so that no long chain starts last.
                mine = [key for key in chains if key[0] == scenario]
                mine.sort(key=lambda key: -cold_cost.get(key[:3], 0.0))
                for rank, key in enumerate(mine):
                    refs = sorted(chains[key], key=lambda r: r.step)
                    todo = [[chain_items[key]] for _ in refs]
                    submit("chain", scenario, -1, refs, todo, priority=2 + len(mine) - rank)

            def submit_hot(scenario: str) -> None:
                # Longest first: a chain runs in step order on one worker.
                mine = [key for key in hot if key[0] == scenario]
                mine.sort(key=lambda key: -len(hot[key][1]) * (1 + cold_cost.get(key, 0.0)))
                for rank, key in enumerate(mine):
                    solver, chain_refs = hot[key]
                    refs = sorted(chain_refs, key=lambda r: r.step)
                    level = key[2]
                    todo = [[(solver, level, "hot")] for _ in refs]
                    resume: HotResume = (
                        {k: v for k, v in resume_hot.items() if k[:3] == key},
                        {k: v for k, v in stored_reopens.items() if k == key},
                    )
                    known = {r.name: references[r.name] for r in refs if r.name in references}
                    queue.submit(
                        ("hot", scenario, -1, refs, todo),
                        solve_hot_chain,
                        solver,
                        level,
                        refs,
                        sorted(hot_steps[scenario]),
                        resume,
                        known,
                        settings,
                        config,
                        priority=2 + len(mine) - rank,
                    )

            for scenario in scenarios:
                for b, batch in enumerate(batches[scenario]):
                    submit("batch", scenario, b, batch.refs, batch.main)
                submit_ready_warm(scenario)
                if not cold_pending[scenario]:
                    submit_chains(scenario)
                    submit_hot(scenario)

            for done in queue:
                t_client = time.perf_counter()
                kind, scenario, b, refs, todo = done.key
                if done.error is not None:
                    reason = f"task lost on the cluster ({type(done.error).__name__}: {done.error})"
                    results = _lost_rows(refs, todo, reason, settings)
                else:
                    results = done.result
                for res in results:
                    if res.invalid:
                        if res.name not in invalid:
                            invalid.add(res.name)
                            summary.invalid.append((res.name, res.invalid))
                            logger.warning("skipped %s: %s", res.name, res.invalid)
                        continue
                    if res.reference is not None and res.name not in references:
                        references[res.name] = res.reference
                        if not res.reference.accepted:
                            summary.reference_failures += 1
                        if res.new_reference:
                            reference_cache.store_cached(
                                config.out, res.name, res.sha256, res.reference
                            )
                    for row in res.rows or []:
                        key = tuple(str(row[k]) for k in KEY)
                        if store.has(key):  # type: ignore[arg-type]
                            continue
                        store.append(row)
                        summary.new_rows[row["status"]] += 1
                        if row["start"] == "cold":
                            cost = (row["runtime"] or settings.time_limit) * (row["n_repeats"] + 1)
                            ckey = (
                                _chain(row["scenario"], row["instance"]),
                                row["solver"],
                                row["settings"],
                            )
                            cold_cost[ckey] = cold_cost.get(ckey, 0.0) + cost
                        if row["start"] == "cold" and row["found"] and row["x"] is not None:
                            step = int(row["step"])
                            chain_of = _chain(row["scenario"], row["instance"])
                            x_cold[(chain_of, row["solver"], row["settings"], step)] = _previous(
                                row
                            )
                bar.update(sum(len(t) for t in todo))
                costs[kind].append(sum(r.seconds for r in results))
                if kind == "batch":
                    cold_pending[scenario].discard(b)
                    submit_ready_warm(scenario)
                    if not cold_pending[scenario]:
                        submit_chains(scenario)
                        submit_hot(scenario)
                if time.monotonic() - last_consolidation > consolidate_every:
                    t0 = time.monotonic()
                    store.consolidate()
                    last_consolidation = time.monotonic()
                    consolidate_every = max(CONSOLIDATE_EVERY, 20 * (last_consolidation - t0))
                client_seconds += time.perf_counter() - t_client
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        store.close()
    summary.seconds = time.perf_counter() - started
    for kind, values in costs.items():
        if values:
            logger.info(
                "%d %s tasks: %.1f s of work in all, %.2f s mean, %.2f s longest",
                len(values),
                kind,
                sum(values),
                sum(values) / len(values),
                max(values),
            )
    logger.info("client: %.2f s handling results (rows, journal, consolidation)", client_seconds)
    return summary
