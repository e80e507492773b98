"""``qpbench solve``: every instance × solver × settings level × start.

Usage::

    qpbench solve DIR... [--solvers S...] [--settings L...] [--start cold warm]
                  [--repeats R] [--out RESULTS] [--time-limit S]

For each instance file of each dump directory (``DIR/<scenario>/step_*.npz``)
and each requested solver and settings level, the QP is solved

- ``cold``: one ``qpsolvers`` call without initial values;
- ``warm``: for solvers that take initial values, one ``qpsolvers`` call
  started from the previous step's cold solution by the same solver at the
  same level: x, and the duals y, z where the solver's qpsolvers interface
  takes them (:mod:`qpbench.bench.initvals`);
- ``hot``: as an MPC loop runs the solver: each chain (scenario, solver, level)
  through one persistent session, in step order, warm-started from the
  session's previous solution shifted one step along the horizon
  (:mod:`qpbench.bench.chains`). ``runtime`` is the session's data update +
  solve, one call per step; ``setup_time`` the session's setup.

Each cold and warm entry is the median of ``R`` calls after one untimed
warm-up, measured in a worker process (:mod:`qpbench.bench.worker`) that is
restarted if a solver crashes it. Every row has the scenario's sampling
interval ``tau`` and ``deadline_miss`` (``runtime`` > τ, or no runtime).
The metrics (:mod:`qpbench.solvers.kkt`) are computed against a reference solution
computed once per instance and cached (:mod:`qpbench.bench.reference_cache`). Rows
go to ``RESULTS/results.parquet`` (:mod:`qpbench.bench.results`) as they finish;
rerunning the same command resumes.

Exit status:

- 0: every valid instance was run (solver failures are results, not errors);
- 1: nothing could be run (no instance file found, or no requested solver
  installed);
- 2: bad command line, or some instance files were invalid and skipped (each
  is named on stderr with the reason; the others were solved), or the
  results directory is unusable: another run holds it (``RESULTS/.lock``
  names its PID), its ``results.parquet`` is unreadable, or the disk is full;
- 130: interrupted (Ctrl-C or SIGTERM); the finished rows are kept.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from qpbench.bench import reference_cache, validity
from qpbench.bench.chains import ChainStep, ChainTask, run_chain
from qpbench.bench.initvals import dual_options
from qpbench.bench.results import RESULTS_FILE, ResultsStore
from qpbench.bench.worker import (
    SolveOutcome,
    SolveTask,
    TaskError,
    Worker,
    WorkerDiedError,
    _load_function,
    split_spec,
)
from qpbench.errors import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InstanceError,
    QPBenchError,
)
from qpbench.fileio import sha256_file
from qpbench.instances import discovery
from qpbench.instances.load import InstanceCache, load_instance
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
from qpbench.sessions.warm_start import MODES as WARM_MODES
from qpbench.solvers import is_installed, kkt, register_mpc_solvers, register_solvers
from qpbench.solvers.settings import (
    DEFAULT_SOLVERS,
    LEVELS,
    SOLVERS,
    SolverInfo,
    custom_solver_info,
)
from qpbench.versions import record_run

logger = logging.getLogger(__name__)

DEFAULT_REPEATS = 3
DEFAULT_TIME_LIMIT = 10.0  # s
DEFAULT_REFERENCE_TIME_LIMIT = 120.0  # s
CONSOLIDATE_EVERY = 30.0  # s, at least, and at least 20x the last consolidation


@dataclass(frozen=True)
class SolverChoice:
    """A solver to run: results name, worker spec and registry entry."""

    name: str
    spec: str
    info: SolverInfo


@dataclass
class RunSummary:
    """What a run did, and its exit status."""

    out: Path = Path("results")
    seconds: float = 0.0
    nothing_to_run: bool = False
    new_rows: Counter[str] = field(default_factory=Counter)
    present_rows: int = 0
    invalid: list[tuple[str, str]] = field(default_factory=list)
    skipped_solvers: list[tuple[str, str]] = field(default_factory=list)
    reference_failures: int = 0
    interrupted: bool = False

    @property
    def exit_status(self) -> int:
        """0 ok, 1 nothing could run, 2 invalid instance files skipped, 130 interrupted."""
        if self.interrupted:
            return EXIT_INTERRUPTED
        if self.nothing_to_run:
            return EXIT_FAILED
        return EXIT_BAD_INPUT if self.invalid else EXIT_OK

    def line(self) -> str:
        """One-line human summary."""
        out, seconds = self.out / RESULTS_FILE, self.seconds
        total = sum(self.new_rows.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(self.new_rows.items())) or "none"
        parts = [
            f"{total} new rows ({detail})",
            f"{self.present_rows} already present",
            f"{len(self.invalid)} invalid instance files skipped",
        ]
        if self.reference_failures:
            parts.append(f"{self.reference_failures} instances without accepted reference")
        status = "interrupted" if self.interrupted else "done"
        return f"qpbench solve {status} in {seconds:.1f} s: " + "; ".join(parts) + f" -> {out}"


def split_list(values: Sequence[str]) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]`` (empty items dropped)."""
    out: list[str] = []
    for value in values:
        out.extend(v.strip() for v in value.split(",") if v.strip())
    return out


STARTS = ("cold", "warm", "hot")
#: Start modes run when none is given.
DEFAULT_STARTS = ("cold", "warm")
#: Warm-start modes of the ``hot`` rows.


@dataclass(frozen=True)
class SolveConfig:
    """What ``qpbench solve`` runs.

    Attributes
    ----------
    dirs
        Dump directories (a dump root or one scenario folder each).
    solvers
        Solver names, or ``[name=]module:function`` / ``[name=]file.py:function``.
    settings
        Settings levels (:data:`qpbench.solvers.settings.LEVELS`).
    starts
        Start modes (:data:`STARTS`).
    repeats
        Timed calls after one untimed warm-up; the runtime is their median.
    out
        Results directory.
    time_limit
        Limit on each solver call [s].
    reference_time_limit
        Limit on each reference solve [s].
    max_steps
        Only the first ``max_steps`` steps of each scenario.
    windows
        Per scenario, only the steps ``first..last`` (inclusive); other
        scenarios run every step.
    progress
        Show a progress bar.
    formulations
        Instance files to run: ``condensed`` (10) and/or ``sparse`` (9); each
        solver runs only on the formulations of its ``SOLVERS`` entry.
    warm_mode
        Warm start of the ``hot`` rows: ``shifted`` or ``unshifted``.
    cluster
        ``local`` or a Dask scheduler address ``tcp://HOST:PORT`` to run the
        rows on (:mod:`qpbench.bench.distributed`); None: in this process.
    workers
        Worker processes of a ``local`` cluster (None: one per core).
    """

    dirs: tuple[Path, ...]
    solvers: tuple[str, ...] = DEFAULT_SOLVERS
    settings: tuple[str, ...] = tuple(LEVELS)
    starts: tuple[str, ...] = DEFAULT_STARTS
    repeats: int = DEFAULT_REPEATS
    out: Path = Path("results")
    time_limit: float = DEFAULT_TIME_LIMIT
    reference_time_limit: float = DEFAULT_REFERENCE_TIME_LIMIT
    max_steps: int | None = None
    windows: tuple[tuple[str, int, int], ...] = ()
    progress: bool = True
    formulations: tuple[str, ...] = ("condensed",)
    warm_mode: str = DEFAULT_WARM_MODE
    cluster: str | None = None
    workers: int | None = None

    def validate(self) -> None:
        """Raise :class:`~qpbench.errors.QPBenchError` naming the first bad field."""
        for level in self.settings:
            if level not in LEVELS:
                _bad_usage(f"unknown settings level {level!r} (known: {', '.join(LEVELS)})")
        for start in self.starts:
            if start not in STARTS:
                _bad_usage(f"unknown start {start!r} (known: {', '.join(STARTS)})")
        if self.warm_mode not in WARM_MODES:
            _bad_usage(f"unknown warm mode {self.warm_mode!r} (known: {', '.join(WARM_MODES)})")
        if not self.solvers:
            _bad_usage("no solver given")
        if self.repeats < 1:
            _bad_usage("--repeats must be at least 1")
        for name, value in (
            ("--time-limit", self.time_limit),
            ("--reference-time-limit", self.reference_time_limit),
        ):
            if not (value > 0 and math.isfinite(value)):
                _bad_usage(f"{name} must be a positive number of seconds, got {value}")
        if self.max_steps is not None and self.max_steps < 1:
            _bad_usage("--max-steps must be at least 1")


def resolve_solvers(names: Sequence[str], summary: RunSummary) -> list[SolverChoice]:
    """Map solver names to choices; unknown names are a usage error."""
    register_solvers()
    register_mpc_solvers()  # hpipm, qpoases, if casadi is installed
    choices: list[SolverChoice] = []
    for spec in split_list(names):
        name, target = split_spec(spec)
        if target is not None:
            try:
                _load_function(target)
            except (Exception, SystemExit) as exc:  # a user's module may raise anything
                _bad_usage(f"cannot load solver {spec!r}: {type(exc).__name__}: {exc}")
            choices.append(SolverChoice(name, spec, custom_solver_info(name)))
        elif name not in SOLVERS:
            _bad_usage(f"unknown solver {name!r} (known: {', '.join(SOLVERS)})")
        elif not is_installed(name):
            summary.skipped_solvers.append((name, "not installed"))
        else:
            choices.append(SolverChoice(name, name, SOLVERS[name]))
    return choices


@dataclass
class _Instance:
    ref: discovery.InstanceRef
    sha256: str
    n: int
    n_eq: int
    n_ineq: int
    tau: float | None = None


#: A previous step's solution: x, y, z, z_box (qpsolvers conventions).
Previous = tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]
#: The ``hot`` chains of a run: (chain, solver, level) -> (solver, instance files).
HotChains = dict[tuple[str, str, str], tuple[SolverChoice, list[discovery.InstanceRef]]]
#: What a resumed hot chain starts from: stored solutions, keyed (chain, solver,
#: level, step), and the stored ``session_reopens`` per (chain, solver, level).
HotResume = tuple[dict[tuple[str, str, str, int], Previous], dict[tuple[str, str, str], int]]


def _wanted_keys(
    solvers: list[SolverChoice],
    levels: list[str],
    starts: list[str],
) -> list[tuple[SolverChoice, str, str]]:
    return [
        (s, level, start)
        for s in solvers
        for level in levels
        for start in starts
        if start != "warm" or s.info.warm_start
    ]


def _chain(scenario: str, instance: str) -> str:
    """Warm-start chain of an instance: its scenario, apart for the sparse form (9)."""
    return f"{scenario}#sparse" if instance.endswith(".sparse.npz") else scenario


def _vector(v: Any) -> np.ndarray | None:
    return None if v is None else np.asarray(v, dtype=float)


def _initvals_from_store(
    store: ResultsStore, start: str = "cold"
) -> dict[tuple[str, str, str, int], Previous]:
    """Solutions already stored for ``start``, keyed (chain, solver, settings, step)."""
    columns = [
        *("instance", "scenario", "step", "solver", "settings", "start", "found"),
        *("x", "y", "z", "z_box"),
    ]
    df = store.existing(columns)
    df = df[(df["start"] == start) & df["found"].fillna(False).astype(bool)]
    return {
        (_chain(r.scenario, r.instance), r.solver, r.settings, int(r.step)): (
            _vector(r.x),
            _vector(r.y),
            _vector(r.z),
            _vector(r.z_box),
        )
        for r in df.itertuples()
        if r.x is not None
    }


def _reopens_from_store(store: ResultsStore) -> dict[tuple[str, str, str], int]:
    """The largest ``session_reopens`` stored per hot chain (chain, solver, settings)."""
    df = store.existing(["instance", "scenario", "solver", "settings", "start", "session_reopens"])
    df = df[df["start"] == "hot"].dropna(subset=["session_reopens"])
    df = df.assign(
        chain=[_chain(s, i) for s, i in zip(df["scenario"], df["instance"], strict=True)]
    )
    grouped = df.groupby(["chain", "solver", "settings"])["session_reopens"].max()
    return {key: int(value) for key, value in grouped.items()}


def _deadline_miss(runtime: float | None, tau: float | None) -> bool | None:
    """Whether a step missed its deadline τ (no runtime: a miss); None without τ."""
    if tau is None:
        return None
    return runtime is None or not math.isfinite(runtime) or runtime > tau


def _make_row(
    inst: _Instance,
    solver: SolverChoice,
    level: str,
    start: str,
    outcome: SolveOutcome,
    metrics: kkt.KKTMetrics,
    ref: reference_cache.CachedReference,
    task: SolveTask,
    warm_started: bool,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    tol = LEVELS[level].success_tol
    success = outcome.status == "solved" and outcome.found and metrics.within(tol)
    return {
        "instance": inst.ref.name,
        "formulation": inst.ref.formulation,
        "scenario": inst.ref.scenario,
        "step": inst.ref.step,
        "n": inst.n,
        "n_eq": inst.n_eq,
        "n_ineq": inst.n_ineq,
        "solver": solver.name,
        "settings": level,
        "start": start,
        "found": outcome.found,
        "status": outcome.status,
        "runtime": outcome.runtime,
        "solver_time": outcome.solver_time,
        "iterations": outcome.iterations,
        **metrics.as_dict(),
        "x": outcome.x,
        "y": outcome.y,
        "z": outcome.z,
        "success": bool(success),
        "success_tol": tol,
        "time_limit": task.time_limit,
        "n_repeats": task.repeats,
        "runtime_min": min(outcome.runtimes) if outcome.runtimes else None,
        "runtime_max": max(outcome.runtimes) if outcome.runtimes else None,
        "warm_started": warm_started,
        "reference_solver": ref.solver if ref.accepted else None,
        "z_box": outcome.z_box if outcome.z_box is not None and outcome.z_box.size else None,
        "error": outcome.error,
        "dump_dir": str(inst.ref.dump_dir),
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "tau": inst.tau,
        "deadline_miss": _deadline_miss(outcome.runtime, inst.tau),
        **(extra or {}),
    }


def _open(
    r: discovery.InstanceRef,
    manifests: dict[Path, dict[str, str]],
    cache: InstanceCache | None = None,
) -> tuple[_Instance, Any]:
    """Read and validate an instance file (also against its manifest's sha256).

    With ``cache``, the problem is read through it (and kept there for the hot
    chains, which solve it again).

    Raises
    ------
    InstanceError
        If the file is invalid.
    """
    problem, meta, _ = load_instance(r.path) if cache is None else cache.get(r.path)
    tau = float(meta["tau"]) if "tau" in meta else None
    if r.path.parent not in manifests:
        manifests[r.path.parent] = discovery.manifest_hashes(r.path.parent)
    expected = manifests[r.path.parent].get(r.path.name)
    sha = sha256_file(r.path)
    if expected is not None and expected != sha:
        raise InstanceError(r.path, "sha256 differs from manifest.json")
    n, n_eq, n_ineq = discovery.sizes(problem)
    return _Instance(r, sha, n, n_eq, n_ineq, tau), problem


def _reference(
    worker: Worker, inst: _Instance, problem: Any, out: Path, time_limit: float
) -> reference_cache.CachedReference:
    cached = reference_cache.load_cached(out, inst.ref.name, inst.sha256, time_limit)
    if cached is not None:
        return cached
    try:
        raw = worker.reference(str(inst.ref.path), time_limit)
        ref = reference_cache.judge(problem, raw)
    except (WorkerDiedError, TaskError) as exc:
        ref = reference_cache.judge(problem, None, note=f"reference failed: {exc}")
    ref.time_limit = time_limit
    if not ref.accepted:
        logger.info("%s: no accepted reference (%s)", inst.ref.name, ref.note)
    reference_cache.store_cached(out, inst.ref.name, inst.sha256, ref)
    return ref


def run_solve(config: SolveConfig) -> RunSummary:
    """Run the instance benchmark; rows go to ``config.out/results.parquet``.

    Raises
    ------
    QPBenchError
        On a bad config or when no instance file is found.
    """
    from tqdm import tqdm

    config.validate()
    started = time.perf_counter()
    summary = RunSummary(out=config.out)
    levels = list(config.settings)
    starts = list(config.starts)
    solvers = resolve_solvers(config.solvers, summary)
    if not solvers:
        summary.nothing_to_run = True
        return summary

    # Find instances; a duplicate relative name across dump dirs is skipped.
    refs: list[discovery.InstanceRef] = []
    seen: set[str] = set()
    for d in config.dirs:
        if not Path(d).is_dir():
            summary.invalid.append((str(d), "not a directory"))
            continue
        found = discovery.discover(d, config.formulations)
        if config.max_steps is not None:
            found = [r for r in found if r.step < config.max_steps]
        windows = {name: (first, last) for name, first, last in config.windows}
        found = [
            r
            for r in found
            if r.scenario not in windows
            or windows[r.scenario][0] <= r.step <= windows[r.scenario][1]
        ]
        for r in found:
            if r.name in seen:
                summary.invalid.append((str(r.path), f"duplicate instance name {r.name}"))
                continue
            seen.add(r.name)
            refs.append(r)
    if not refs:
        reasons = "; ".join(f"{path}: {reason}" for path, reason in summary.invalid)
        raise QPBenchError(f"solve: no instance files found ({reasons or 'empty'})")

    out: Path = config.out
    store = ResultsStore(out)
    record_run(out, "qpbench solve")
    plan: list[tuple[discovery.InstanceRef, list[tuple[SolverChoice, str, str]]]] = []
    # hot rows to run, per chain (scenario or its sparse form, solver, level), in step order
    chains: HotChains = {}
    for r in sorted(refs, key=lambda r: (_chain(r.scenario, r.name), r.step)):
        wanted = [
            w
            for w in _wanted_keys(solvers, levels, starts)
            if r.formulation in w[0].info.formulations
        ]
        todo = [w for w in wanted if not store.has((r.name, w[0].name, w[1], w[2]))]
        summary.present_rows += len(wanted) - len(todo)
        for solver, level, _ in (w for w in todo if w[2] == "hot"):
            chains.setdefault((_chain(r.scenario, r.name), solver.name, level), (solver, []))[
                1
            ].append(r)
        todo = [w for w in todo if w[2] != "hot"]
        if todo or any(w[2] == "hot" for w in wanted):
            plan.append((r, todo))  # hot rows need the instance's reference too
    n_tasks = sum(len(todo) for _, todo in plan) + sum(len(c[1]) for c in chains.values())
    if config.cluster is not None:
        from qpbench.bench.distributed import solve_on_cluster

        return solve_on_cluster(config, plan, store, summary, started, hot=chains)
    manifests: dict[Path, dict[str, str]] = {}

    resume_x = _initvals_from_store(store) if store.n_existing and "warm" in starts else {}
    resume_hot = _initvals_from_store(store, "hot") if store.n_existing and chains else {}
    stored_reopens = _reopens_from_store(store) if store.n_existing and chains else {}
    # cold-start solutions of this run, keyed (scenario, solver, settings, step)
    prev: dict[tuple[str, str, str, int], Previous] = {}
    # opened instances and their references, for the hot chains
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]] = {}
    last_consolidation = time.monotonic()
    consolidate_every = CONSOLIDATE_EVERY
    worker = Worker()
    # smoothing=0: the ETA from the average rate of the whole run; the solves differ
    # by orders of magnitude between families, so a recent-rate ETA misleads.
    bar = tqdm(
        total=n_tasks,
        desc="qpbench solve",
        unit="solve",
        smoothing=0,
        disable=None if config.progress else True,
    )
    # the hot chains' instances, read once for the plan and the chains
    hot_cache = InstanceCache()
    hot_names = {r.name for _, chain_refs in chains.values() for r in chain_refs}
    try:
        for r, todo in plan:
            try:
                inst, problem = _open(r, manifests, hot_cache if r.name in hot_names else None)
            except InstanceError as exc:
                summary.invalid.append((r.name, exc.reason))
                logger.warning("skipped %s: %s", r.name, exc.reason)
                bar.update(len(todo))
                continue
            ref = _reference(worker, inst, problem, out, config.reference_time_limit)
            if not ref.accepted:
                summary.reference_failures += 1
            if chains:
                opened[r.name] = (inst, ref)
            # Cold rows first, so that warm rows of the next step can use them.
            todo.sort(key=lambda w: (w[0].name, w[1], w[2] != "cold"))
            for solver, level, start in todo:
                chain = (_chain(inst.ref.scenario, inst.ref.name), solver.name, level)
                initvals = None
                options = solver.info.settings(LEVELS[level], config.time_limit)
                if start == "warm":
                    key_prev = (*chain, inst.ref.step - 1)
                    previous = prev.get(key_prev, resume_x.get(key_prev))
                    if previous is not None:
                        initvals = previous[0]
                        n_box = inst.n if (problem.lb is not None or problem.ub is not None) else 0
                        options.update(
                            dual_options(solver.name, *previous[1:], inst.n_eq, inst.n_ineq, n_box)
                        )
                task = SolveTask(
                    path=str(inst.ref.path),
                    solver=solver.spec,
                    options=options,
                    initvals=initvals,
                    repeats=config.repeats,
                    sparse=solver.info.sparse,
                    time_limit=config.time_limit,
                )
                outcome = validity.check_outcome(worker.solve(task), problem)
                metrics = kkt.kkt_metrics(
                    problem, outcome.x, outcome.y, outcome.z, ref.x_ref, outcome.z_box
                )
                row = _make_row(
                    inst,
                    solver,
                    level,
                    start,
                    outcome,
                    metrics,
                    ref,
                    task,
                    initvals is not None,
                )
                store.append(row)
                summary.new_rows[outcome.status] += 1
                if start == "cold" and outcome.found and outcome.x is not None:
                    prev[(*chain, inst.ref.step)] = (outcome.x, outcome.y, outcome.z, outcome.z_box)
                if outcome.status in ("error", "crashed", "timeout"):
                    logger.info(
                        "%s %s %s %s: %s (%s)",
                        inst.ref.name,
                        solver.name,
                        level,
                        start,
                        outcome.status,
                        outcome.error,
                    )
                bar.update(1)
            if time.monotonic() - last_consolidation > consolidate_every:
                t0 = time.monotonic()
                store.consolidate()
                last_consolidation = time.monotonic()
                consolidate_every = max(CONSOLIDATE_EVERY, 20 * (last_consolidation - t0))
            # solutions of older steps are no longer needed
            for cache in (prev, resume_x):
                here = _chain(inst.ref.scenario, inst.ref.name)
                stale = [k for k in cache if k[0] == here and k[3] < inst.ref.step]
                for key in stale:
                    del cache[key]
        run_hot_chains(
            worker,
            config,
            store,
            summary,
            chains,
            opened,
            (resume_hot, stored_reopens),
            bar,
            hot_cache,
        )
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        worker.close()
        store.close()
    summary.seconds = time.perf_counter() - started
    return summary


def _runs(refs: list[discovery.InstanceRef], all_steps: list[int]) -> list[list[int]]:
    """Indices into ``refs`` grouped into runs with no stored step between them."""
    position = {step: i for i, step in enumerate(all_steps)}
    runs: list[list[int]] = []
    for i, r in enumerate(refs):
        if runs and position[r.step] == position[refs[runs[-1][-1]].step] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    return runs


def chain_steps(
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]],
) -> dict[str, list[int]]:
    """Every step of each chain among ``opened``, sorted: stored steps included."""
    steps: dict[str, list[int]] = {}
    for inst, _ in opened.values():
        steps.setdefault(_chain(inst.ref.scenario, inst.ref.name), []).append(int(inst.ref.step))
    return {chain: sorted(values) for chain, values in steps.items()}


def run_hot_chains(
    worker: Worker,
    config: SolveConfig,
    store: ResultsStore,
    summary: RunSummary,
    chains: HotChains,
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]],
    resume: HotResume,
    bar: Any,
    cache: InstanceCache | None = None,
) -> None:
    """Every hot chain, in order; the chains share an instance ``cache`` (a new one if None)."""
    cache = InstanceCache() if cache is None else cache
    steps = chain_steps(opened)

    def emit(row: dict[str, Any]) -> None:
        store.append(row)
        summary.new_rows[row["status"]] += 1
        bar.update(1)

    for (chain, _, level), (solver, chain_refs) in chains.items():
        run_hot_chain(
            worker,
            config,
            solver,
            level,
            chain_refs,
            opened,
            steps.get(chain, []),
            resume,
            emit,
            cache,
        )


def run_hot_chain(
    worker: Worker,
    config: SolveConfig,
    solver: SolverChoice,
    level: str,
    refs: list[discovery.InstanceRef],
    opened: dict[str, tuple[_Instance, reference_cache.CachedReference]],
    all_steps: list[int],
    resume: HotResume,
    emit: Callable[[dict[str, Any]], None],
    cache: InstanceCache,
) -> None:
    """The ``hot`` rows of one chain: each run of missing steps through one session.

    ``all_steps`` are the chain's steps in this run, stored ones included: a run
    of missing steps ends where a stored step lies between two. A run starts at a
    step whose predecessor is already stored (a resumed chain) or at the chain's
    first step; it is warm-started from the stored solution of the step before
    it, if that is the immediately preceding step. A run after stored steps opens
    a fresh session: a reopening. Each finished row goes to ``emit``.
    """
    solutions, stored_reopens = resume
    refs = [r for r in refs if r.name in opened]  # invalid files were skipped
    if not refs:
        return
    chain = _chain(refs[0].scenario, refs[0].name)
    options = solver.info.settings(LEVELS[level], config.time_limit)
    reopens = stored_reopens.get((chain, solver.name, level), 0)
    for n_run, run in enumerate(_runs(refs, all_steps)):
        run_refs = [refs[i] for i in run]
        first = run_refs[0].step
        if n_run or first != all_steps[0]:
            reopens += 1  # a resumed chain opens a fresh session
        warm = solutions.get((chain, solver.name, level, first - 1))
        task = ChainTask(
            paths=[str(r.path) for r in run_refs],
            steps=[int(r.step) for r in run_refs],
            solver=solver.spec,
            options=options,
            time_limit=config.time_limit,
            warm_mode=config.warm_mode,
            warm=warm,
            reopens=reopens,
        )

        def record(step: ChainStep, run_refs: list[discovery.InstanceRef] = run_refs) -> None:
            r = run_refs[step.index]
            inst, ref = opened[r.name]
            problem = cache.get(r.path)[0]
            outcome = validity.check_outcome(step.outcome, problem)
            metrics = kkt.kkt_metrics(
                problem, outcome.x, outcome.y, outcome.z, ref.x_ref, outcome.z_box
            )
            row_task = SolveTask(
                path=str(r.path),
                solver=solver.spec,
                options=options,
                initvals=None,
                repeats=1,
                sparse=False,
                time_limit=config.time_limit,
            )
            extra = {
                "setup_time": step.setup,
                "session_reopens": step.reopens,
                "session_native": step.native,
                "warm_mode": config.warm_mode,
            }
            row = _make_row(
                inst,
                solver,
                level,
                "hot",
                outcome,
                metrics,
                ref,
                row_task,
                step.warm_started,
                extra,
            )
            emit(row)
            if outcome.status in ("error", "crashed", "timeout"):
                logger.info(
                    "%s %s %s hot: %s (%s)",
                    r.name,
                    solver.name,
                    level,
                    outcome.status,
                    outcome.error,
                )

        reopens = run_chain(worker, task, record)


def _bad_usage(message: str) -> NoReturn:
    """A bad command-line value: one line and exit status 2 (through the CLI)."""
    raise QPBenchError(f"solve: {message}")
