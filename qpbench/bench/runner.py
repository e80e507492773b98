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
  session's previous solution, as it is (unshifted, the default of
  :data:`qpbench.sessions.warm_start.DEFAULT_WARM_MODE`; :mod:`qpbench.bench.chains`).
  ``runtime`` is the session's data update + solve, one call per step;
  ``setup_time`` the session's setup.

Every start runs as a chain of steps in step order, timed by one protocol
(:mod:`qpbench.bench.chains`) in a worker process (:mod:`qpbench.bench.worker`)
that is restarted if a solver crashes it: ``--repeats R`` is R passes over the
chain, a row's runtime the median of its step over the passes, with no untimed
warm-up. ``paced`` rows are ``hot`` chains whose steps start at the τ ticks.
A noise-floor workload is timed the same way before and after the chains
(:mod:`qpbench.noise`). Every row has the scenario's sampling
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
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from qpbench import noise
from qpbench.bench import reference_cache
from qpbench.bench.chains import ChainStep, ChainTask, StepInit, run_chain
from qpbench.bench.initvals import dual_options
from qpbench.bench.results import RESULTS_FILE, STARTS, ResultsStore
from qpbench.bench.rows import Instance as _Instance
from qpbench.bench.rows import make_row
from qpbench.bench.worker import (
    TaskError,
    Worker,
    WorkerDiedError,
    _load_function,
    drive_workers,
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
from qpbench.solvers import is_installed, register_mpc_solvers, register_solvers
from qpbench.solvers.settings import (
    DEFAULT_SOLVERS,
    LEVELS,
    SOLVERS,
    TUNED,
    SettingsLevel,
    SolverInfo,
    custom_solver_info,
    get_level,
    register_level,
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
    stale_rows: int = 0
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
        if self.stale_rows:
            parts.insert(2, f"{self.stale_rows} stale rows dropped (instance file changed)")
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
        Passes over each chain (no untimed warm-up); a row's runtime is the
        median of its step over the passes.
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
    tau
        Deadline τ of the steps whose files carry none [s]; None: no deadline.
    extra_levels
        Levels beyond the anchors (``tuned``, ``qpbench tune``'s candidates),
        registered in every process that builds rows (:func:`register_level`).
    time_limit_taus
        Also limit each call to this many deadlines τ of its chain (None: only
        ``time_limit``); the row's ``time_limit`` is the limit that applied.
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
    tau: float | None = None
    time_limit_taus: float | None = None
    extra_levels: tuple[SettingsLevel, ...] = ()

    def effective_time_limit(self, taus: Sequence[float | None]) -> float:
        """The limit on each call of a chain whose steps have deadlines ``taus`` [s].

        ``time_limit``, capped at ``time_limit_taus`` × the chain's largest τ when
        that is set (a step that many deadlines late has failed the loop anyway).
        """
        known = [t for t in taus if t is not None]
        if self.time_limit_taus is None or not known:
            return self.time_limit
        return min(self.time_limit, self.time_limit_taus * max(known))

    def validate(self) -> None:
        """Raise :class:`~qpbench.errors.QPBenchError` naming the first bad field."""
        extra = {lv.name for lv in self.extra_levels}
        for level in self.settings:
            if level not in LEVELS and level not in extra:
                hint = " (give --tuned FILE)" if level == TUNED else ""
                known = ", ".join([*LEVELS, *sorted(extra)])
                _bad_usage(f"unknown settings level {level!r}{hint} (known: {known})")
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
        if self.time_limit_taus is not None and not (
            self.time_limit_taus > 0 and math.isfinite(self.time_limit_taus)
        ):
            _bad_usage(f"--time-limit-taus must be a positive number, got {self.time_limit_taus}")
        if self.tau is not None and not (self.tau > 0 and math.isfinite(self.tau)):
            _bad_usage(f"--tau must be a positive number of seconds, got {self.tau}")
        if self.max_steps is not None and self.max_steps < 1:
            _bad_usage("--max-steps must be at least 1")


def resolve_solvers(names: Sequence[str], summary: RunSummary) -> list[SolverChoice]:
    """Map solver names to choices; unknown names are a usage error."""
    register_solvers()
    register_mpc_solvers()  # hpipm, qpoases, if casadi is installed
    choices: list[SolverChoice] = []
    for spec in dict.fromkeys(split_list(names)):  # a name given twice runs once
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


#: A previous step's solution: x, y, z, z_box (qpsolvers conventions).
Previous = tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]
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


def _open(
    r: discovery.InstanceRef,
    manifests: dict[Path, dict[str, str] | InstanceError],
    cache: InstanceCache | None = None,
    tau_default: float | None = None,
) -> tuple[_Instance, Any]:
    """Read and validate an instance file (also against its manifest's sha256).

    With ``cache``, the problem is read through it (and kept there for the
    chains, which solve it again). ``tau_default`` is the deadline τ [s] of a
    file whose metadata has none (``--tau``).

    Raises
    ------
    InstanceError
        If the file is invalid.
    """
    problem, meta, _ = load_instance(r.path) if cache is None else cache.get(r.path)
    tau = float(meta["tau"]) if "tau" in meta else tau_default  # checked when loaded
    if r.path.parent not in manifests:
        try:
            manifests[r.path.parent] = discovery.manifest_hashes(r.path.parent)
        except InstanceError as exc:
            manifests[r.path.parent] = exc
    hashes = manifests[r.path.parent]
    if isinstance(hashes, InstanceError):
        raise InstanceError(r.path, f"cannot check sha256: {hashes}")
    expected = hashes.get(r.path.name)
    sha = sha256_file(r.path)
    if expected is not None and expected != sha:
        raise InstanceError(r.path, "sha256 differs from manifest.json")
    n, n_eq, n_ineq = discovery.sizes(problem)
    return _Instance(r, sha, n, n_eq, n_ineq, tau), problem


def drop_stale_rows(
    refs: list[discovery.InstanceRef], store: ResultsStore, summary: RunSummary
) -> None:
    """Drop the stored rows of every instance file whose content (sha256) changed."""
    current: dict[str, str] = {}
    for r in refs:
        try:
            current[r.name] = sha256_file(r.path)
        except OSError as exc:
            logger.warning("cannot hash %s: %s", r.path, exc)
    summary.stale_rows += store.drop_stale(current)
    if summary.stale_rows:
        logger.warning(
            "%d stored rows were computed on instance files that changed since; "
            "they are dropped and computed again",
            summary.stale_rows,
        )


def _reference(
    worker: Worker,
    inst: _Instance,
    problem: Any,
    out: Path,
    time_limit: float,
    stop: threading.Event | None = None,
) -> reference_cache.CachedReference:
    """The instance's reference, solved and cached if it is not cached yet.

    A solve cut short because the run is stopping (``stop`` set: the worker was
    closed under it) raises KeyboardInterrupt and caches nothing, so a rerun solves
    it again rather than reusing a failure that was never the solver's.
    """
    cached = reference_cache.load_cached(out, inst.ref.name, inst.sha256, time_limit)
    if cached is not None:
        return cached
    try:
        raw = worker.reference(str(inst.ref.path), time_limit)
        ref = reference_cache.judge(problem, raw)
    except (WorkerDiedError, TaskError) as exc:
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt from None
        ref = reference_cache.judge(problem, None, note=f"reference failed: {exc}")
    ref.time_limit = time_limit
    if not ref.accepted:
        logger.info("%s: no accepted reference (%s)", inst.ref.name, ref.note)
    reference_cache.store_cached(out, inst.ref.name, inst.sha256, ref)
    return ref


def find_instances(config: SolveConfig, summary: RunSummary) -> list[discovery.InstanceRef]:
    """The instance files of the run; a duplicate relative name across dump dirs is skipped."""
    refs: list[discovery.InstanceRef] = []
    seen: set[str] = set()
    windows = {name: (first, last) for name, first, last in config.windows}
    for d in config.dirs:
        if not Path(d).is_dir():
            summary.invalid.append((str(d), "not a directory"))
            continue
        found = discovery.discover(d, config.formulations)
        if config.max_steps is not None:
            found = [r for r in found if r.step < config.max_steps]
        found = [
            r
            for r in found
            if r.scenario not in windows
            or windows[r.scenario][0] <= r.step <= windows[r.scenario][1]
        ]
        for r in found:
            if r.step > discovery.MAX_STEP:
                summary.invalid.append((str(r.path), f"step number {r.step} too large"))
                continue
            if r.name in seen:
                summary.invalid.append((str(r.path), f"duplicate instance name {r.name}"))
                continue
            seen.add(r.name)
            refs.append(r)
    if not refs:
        reasons = "; ".join(f"{path}: {reason}" for path, reason in summary.invalid)
        raise QPBenchError(f"solve: no instance files found ({reasons or 'empty'})")
    return refs


#: The chains of a run: (chain, solver, level, start) -> (solver, instance files in step order).
Chains = dict[tuple[str, str, str, str], tuple[SolverChoice, list[discovery.InstanceRef]]]


def plan_chains(
    refs: list[discovery.InstanceRef],
    solvers: list[SolverChoice],
    levels: list[str],
    starts: list[str],
    store: ResultsStore,
    summary: RunSummary,
) -> tuple[list[discovery.InstanceRef], Chains]:
    """The instances to open and the missing rows of the run, as chains in step order.

    Every start is a chain (:mod:`qpbench.bench.chains`); ``cold`` chains come
    before the ``warm`` ones of the same (chain, solver, level), which start from
    their solutions, and ``hot`` and ``paced`` chains come last.
    """
    to_open: list[discovery.InstanceRef] = []
    chains: Chains = {}
    for r in sorted(refs, key=lambda r: (_chain(r.scenario, r.name), r.step)):
        wanted = [
            w
            for w in _wanted_keys(solvers, levels, starts)
            if r.formulation in w[0].info.formulations
        ]
        todo = [w for w in wanted if not store.has((r.name, w[0].name, w[1], w[2]))]
        summary.present_rows += len(wanted) - len(todo)
        for solver, level, start in todo:
            key = (_chain(r.scenario, r.name), solver.name, level, start)
            chains.setdefault(key, (solver, []))[1].append(r)
        if wanted:
            to_open.append(r)  # warm and hot rows need the steps stored before, too
    order = {start: i for i, start in enumerate(STARTS)}
    ordered = dict(sorted(chains.items(), key=lambda kv: (order[kv[0][3]] >= 2, order[kv[0][3]])))
    return to_open, ordered


def run_solve(config: SolveConfig) -> RunSummary:
    """Run the instance benchmark; rows go to ``config.out/results.parquet``.

    Raises
    ------
    QPBenchError
        On a bad config or when no instance file is found.
    RunError
        When the solver worker cannot start (nothing of the run is stored).
    """
    from qpbench.progress import progress_bar

    config.validate()
    register_level(*config.extra_levels)
    started = time.perf_counter()
    summary = RunSummary(out=config.out)
    levels = list(dict.fromkeys(config.settings))  # each given once
    starts = list(dict.fromkeys(config.starts))
    solvers = resolve_solvers(config.solvers, summary)
    if not solvers:
        summary.nothing_to_run = True
        return summary
    refs = find_instances(config, summary)
    out: Path = config.out
    store = ResultsStore(out)
    record_run(out, "qpbench solve")
    drop_stale_rows(refs, store, summary)
    to_open, chains = plan_chains(refs, solvers, levels, starts, store, summary)
    if config.cluster is not None:
        from qpbench.bench.distributed import solve_on_cluster

        return solve_on_cluster(config, to_open, chains, store, summary, started)
    n_tasks = sum(len(c[1]) for c in chains.values())
    worker = Worker()
    # smoothing=0: the ETA from the average rate of the whole run; the solves differ
    # by orders of magnitude between families, so a recent-rate ETA misleads.
    bar = progress_bar(
        total=n_tasks,
        desc="qpbench solve",
        unit="solve",
        smoothing=0,
        disable=None if config.progress else True,
    )
    cache = InstanceCache()
    last = [time.monotonic(), CONSOLIDATE_EVERY]

    def emit(row: dict[str, Any]) -> None:
        store.append(row)
        summary.new_rows[row["status"]] += 1
        bar.update(1)
        if time.monotonic() - last[0] > last[1]:
            t0 = time.monotonic()
            store.consolidate()
            last[0] = time.monotonic()
            last[1] = max(CONSOLIDATE_EVERY, 20 * (last[0] - t0))

    try:
        worker.ensure_started()
        if chains:  # the child reads the files while this process opens them
            worker.preload([str(r.path) for r in to_open])
        opened = open_instances(worker, config, to_open, cache, summary)
        if chains:
            noise.calibrate(worker, out, "solve", "before")
        # the clock of the ETA starts with the first timed solve, not before the
        # references and the calibration (minutes on a fresh run)
        bar.reset(total=n_tasks)
        run_chains(worker, config, store, chains, opened, emit, cache)
        if chains:
            noise.calibrate(worker, out, "solve", "after")
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        worker.close()
        store.close()
    summary.seconds = time.perf_counter() - started
    return summary


Opened = dict[str, tuple[_Instance, reference_cache.CachedReference]]


def precompute_references(config: SolveConfig) -> int:
    """Solve and cache the reference of every instance of ``config``; time nothing.

    ``qpbench all`` calls it while numba still compiles the neural kernels, so its
    workers do not load them. Returns the number of instances opened.
    """
    config.validate()
    summary = RunSummary(out=config.out)
    refs = find_instances(config, summary)
    found, _ = _open_all(refs, None, config.tau)  # bad files: named by the run using them
    with Worker(warm=False) as worker:
        compute_references(worker, found, config, warm=False)
    return len(found)


def _open_all(
    refs: list[discovery.InstanceRef], cache: InstanceCache | None, tau: float | None
) -> tuple[list[tuple[_Instance, Any]], list[tuple[str, str]]]:
    """Each instance of ``refs`` opened (:func:`_open`), and the (name, reason) of
    those that could not be."""
    manifests: dict[Path, dict[str, str] | InstanceError] = {}
    found: list[tuple[_Instance, Any]] = []
    invalid: list[tuple[str, str]] = []
    for r in refs:
        try:
            found.append(_open(r, manifests, cache, tau))
        except InstanceError as exc:
            invalid.append((r.name, exc.reason))
    return found, invalid


def open_instances(
    worker: Worker,
    config: SolveConfig,
    refs: list[discovery.InstanceRef],
    cache: InstanceCache,
    summary: RunSummary,
) -> Opened:
    """Read, validate and find the reference of each instance; invalid files are named."""
    found, invalid = _open_all(refs, cache, config.tau)
    for name, reason in invalid:
        summary.invalid.append((name, reason))
        logger.warning("skipped %s: %s", name, reason)
    references = compute_references(worker, found, config)
    opened: Opened = {}
    for inst, _ in found:
        ref = references[inst.ref.name]
        if not ref.accepted:
            summary.reference_failures += 1
        opened[inst.ref.name] = (inst, ref)
    return opened


def compute_references(
    worker: Worker,
    found: list[tuple[_Instance, Any]],
    config: SolveConfig,
    warm: bool = True,
) -> dict[str, reference_cache.CachedReference]:
    """The reference of each instance: from the cache, else solved and cached.

    Nothing is timed yet, so the missing ones are solved on every core: ``worker``
    and one more worker process per further core, each driven by a thread
    (``warm``: those load the neural kernels as they start, as ``worker`` did).
    """
    import os

    references: dict[str, reference_cache.CachedReference] = {}
    missing: list[tuple[_Instance, Any]] = []
    for inst, problem in found:
        cached = reference_cache.load_cached(
            config.out, inst.ref.name, inst.sha256, config.reference_time_limit
        )
        if cached is None:
            missing.append((inst, problem))
        else:
            references[inst.ref.name] = cached
    if not missing:
        return references
    n_workers = max(1, min(os.cpu_count() or 1, len(missing) // 8, 4))
    lock = threading.Lock()

    def drain(w: Worker, stop: threading.Event) -> None:
        while True:
            with lock:
                if not missing or stop.is_set():
                    return
                inst, problem = missing.pop()
            ref = _reference(w, inst, problem, config.out, config.reference_time_limit, stop)
            with lock:
                references[inst.ref.name] = ref

    extra = [Worker(warm=warm) for _ in range(n_workers - 1)]
    try:  # on Ctrl-C a solve cut short is not cached (see _reference)
        drive_workers([worker, *extra], drain, kill=True)
    finally:
        for w in extra:
            w.close()
    return references


def run_chains(
    worker: Worker,
    config: SolveConfig,
    store: ResultsStore,
    chains: Chains,
    opened: Opened,
    emit: Callable[[dict[str, Any]], None],
    cache: InstanceCache,
) -> None:
    """Every chain of the plan, in order, through one worker; each row to ``emit``.

    A ``warm`` chain starts each step from the previous step's ``cold`` solution
    by the same solver and level: from this run, else from the stored rows.
    """
    cold: dict[tuple[str, str, str, int], Previous] = {}
    stored_cold = _initvals_from_store(store) if store.n_existing else {}
    stored_hot = _initvals_from_store(store, "hot") if store.n_existing else {}
    stored_paced = _initvals_from_store(store, "paced") if store.n_existing else {}
    reopens = _reopens_from_store(store) if store.n_existing else {}
    steps = chain_steps(opened)

    for (chain, name, level, start), (solver, refs) in chains.items():
        refs = [r for r in refs if r.name in opened]  # invalid files were skipped
        if not refs:
            continue

        def keep(row: dict[str, Any], key: tuple[str, str, str] = (chain, name, level)) -> None:
            emit(row)
            if row["start"] == "cold" and row["found"] and row["x"] is not None:
                cold[(*key, int(row["step"]))] = (row["x"], row["y"], row["z"], row["z_box"])

        if start in ("cold", "warm"):
            inits = None
            if start == "warm":
                inits = [
                    _warm_init(solver, opened[r.name][0], cache, cold, stored_cold, chain, level)
                    for r in refs
                ]
            run_chain_rows(worker, config, solver, level, start, refs, opened, keep, cache, inits)
        else:
            resume = (stored_hot if start == "hot" else stored_paced, reopens)
            run_session_chain(
                worker, config, solver, level, start, refs, opened, steps.get(chain, []),
                resume, emit, cache,
            )  # fmt: skip


def _warm_init(
    solver: SolverChoice,
    inst: _Instance,
    cache: InstanceCache,
    cold: dict[tuple[str, str, str, int], Previous],
    stored: dict[tuple[str, str, str, int], Previous],
    chain: str,
    level: str,
) -> StepInit | None:
    """A warm step's initial values: the previous step's cold solution, or None."""
    key = (chain, solver.name, level, inst.ref.step - 1)
    previous = cold.get(key, stored.get(key))
    if previous is None:
        return None
    problem = cache.get(inst.ref.path)[0]
    n_box = inst.n if (problem.lb is not None or problem.ub is not None) else 0
    x, y, z, z_box = (_vector(v) for v in previous)
    return x, dual_options(solver.name, y, z, z_box, inst.n_eq, inst.n_ineq, n_box)


def _pace(config: SolveConfig, start: str, refs: list[_Instance]) -> list[float] | None:
    if start != "paced":
        return None
    taus = [inst.tau for inst in refs]
    if any(t is None for t in taus):
        _bad_usage("--start paced needs a deadline τ: give --tau SECONDS for files without one")
    return [float(t) for t in taus]  # type: ignore[arg-type]


def run_chain_rows(
    worker: Worker,
    config: SolveConfig,
    solver: SolverChoice,
    level: str,
    start: str,
    refs: list[discovery.InstanceRef],
    opened: Opened,
    emit: Callable[[dict[str, Any]], None],
    cache: InstanceCache,
    inits: list[StepInit | None] | None = None,
    warm: Previous | None = None,
    reopens: int = 0,
) -> int:
    """The rows of one chain of ``refs`` (in step order): time it, then build each row.

    Returns the chain's reopenings (``hot`` and ``paced``).
    """
    session = start in ("hot", "paced")
    time_limit = config.effective_time_limit([opened[r.name][0].tau for r in refs])
    register_level(*config.extra_levels)  # a Dask worker knows only the anchors
    options = solver.info.settings(get_level(level), time_limit)
    task = ChainTask(
        paths=[str(r.path) for r in refs],
        steps=[int(r.step) for r in refs],
        solver=solver.spec,
        options=options,
        time_limit=time_limit,
        start="hot" if session else start,
        passes=config.repeats,
        sparse=solver.info.sparse,
        inits=inits,
        pace=_pace(config, start, [opened[r.name][0] for r in refs]),
        warm_mode=config.warm_mode,
        warm=warm,
        reopens=reopens,
    )

    def record(step: ChainStep) -> None:
        r = refs[step.index]
        inst, ref = opened[r.name]
        extra = None
        if session:
            extra = {
                "setup_time": step.setup,
                "session_reopens": step.reopens,
                "session_native": step.native,
                "warm_mode": config.warm_mode,
            }
        problem = cache.get(r.path)[0]
        row = make_row(
            problem, inst, ref, solver.name, level, start, step.outcome,
            time_limit, config.repeats, step.warm_started, extra,
        )  # fmt: skip
        emit(row)
        if row["status"] in ("error", "crashed", "timeout"):
            logger.info(
                "%s %s %s %s: %s (%s)", r.name, solver.name, level, start, row["status"],
                row["error"],
            )  # fmt: skip

    return run_chain(worker, task, record)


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


def chain_steps(opened: Opened) -> dict[str, list[int]]:
    """Every step of each chain among ``opened``, sorted: stored steps included."""
    steps: dict[str, list[int]] = {}
    for inst, _ in opened.values():
        steps.setdefault(_chain(inst.ref.scenario, inst.ref.name), []).append(int(inst.ref.step))
    return {chain: sorted(values) for chain, values in steps.items()}


def run_session_chain(
    worker: Worker,
    config: SolveConfig,
    solver: SolverChoice,
    level: str,
    start: str,
    refs: list[discovery.InstanceRef],
    opened: Opened,
    all_steps: list[int],
    resume: HotResume,
    emit: Callable[[dict[str, Any]], None],
    cache: InstanceCache,
) -> None:
    """The ``hot`` (or ``paced``) rows of one chain: each run of missing steps, one session.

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
    reopens = stored_reopens.get((chain, solver.name, level), 0)
    for n_run, run in enumerate(_runs(refs, all_steps)):
        run_refs = [refs[i] for i in run]
        first = run_refs[0].step
        if n_run or first != all_steps[0]:
            reopens += 1  # a resumed chain opens a fresh session
        warm = solutions.get((chain, solver.name, level, first - 1))
        reopens = run_chain_rows(
            worker, config, solver, level, start, run_refs, opened, emit, cache,
            warm=warm, reopens=reopens,
        )  # fmt: skip


def _bad_usage(message: str) -> NoReturn:
    """A bad command-line value: one line and exit status 2 (through the CLI)."""
    raise QPBenchError(f"solve: {message}")
