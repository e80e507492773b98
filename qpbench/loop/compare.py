"""``qpbench loop``: each solver in the closed loop, side by side.

Every (scenario, config) runs in its own process with a wall-clock limit, so a
solver that hangs or crashes the interpreter is recorded as ``timeout`` or
``crashed`` and the comparison goes on. Results go to

- ``OUT/loop/<scenario>/<config>.csv``: the per-step record (as ``trajectory.csv``);
- ``OUT/loop/summary.csv``: one row per (scenario, config) with the closed-loop
  metrics, rewritten after every run, so an interrupted comparison keeps what it
  finished; a rerun skips the pairs already there (``--force`` redoes them).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench import noise
from qpbench.errors import QPBenchError
from qpbench.fileio import FolderLock, write_atomic
from qpbench.loop.metrics import LoopMetrics
from qpbench.loop.solver import LoopSolver
from qpbench.model.scenario import Scenario, load_scenario
from qpbench.procs import run_child, start_solver_child
from qpbench.solvers.settings import SOLVERS, SettingsLevel, runs_on
from qpbench.versions import record_run

logger = logging.getLogger(__name__)

SUMMARY = "summary.csv"
LOOP_DIR = "loop"
DEFAULT_SCENARIOS = ("fig1", "fig8")
#: Wall-clock limit on one closed-loop run (scenario, config), in s.
RUN_TIME_LIMIT = 600.0

#: Per-step wall-time cap for the neural solvers in converged mode [s]; a step
#: that hits it is a failed step (fallback), as it would be on a real controller.
NEURAL_STEP_LIMIT = 0.05


@dataclass(frozen=True)
class LoopConfig:
    """A solver setup for the closed loop.

    Attributes
    ----------
    name
        Config name used in file names and tables.
    solver
        qpsolvers solver name (or ``reference``).
    settings
        Builds the solver settings for a scenario (e.g. the real-time window = τ).
    description
        One sentence for the report's legend: what runs, and how.
    formulation
        What the solver is handed: ``"condensed"``, the QP (10), or
        ``"sparse"``, the uncondensed scheme (9) (RHC scenarios only).
    """

    name: str
    solver: str
    settings: Callable[[Scenario], dict[str, Any]] = field(default=lambda s: {})
    description: str = ""
    formulation: str = "condensed"

    def loop_solver(self, scenario: Scenario) -> LoopSolver:
        """The loop solver for ``scenario``."""
        return LoopSolver(self.solver, self.settings(scenario))


def _realtime(gamma: float, **extra: Any) -> Callable[[Scenario], dict[str, Any]]:
    def settings(scenario: Scenario) -> dict[str, Any]:
        return {"mode": "realtime", "window": scenario.tau, "gamma": gamma, **extra}

    return settings


def _converged(scenario: Scenario) -> dict[str, Any]:
    return {"time_limit": NEURAL_STEP_LIMIT}


#: Suffix of a config that hands its solver the sparse scheme (9), as in the report.
SPARSE_SUFFIX = "-sparse"
#: QP solvers in the closed loop at their defaults, each on every formulation the
#: settings table (:data:`qpbench.solvers.settings.SOLVERS`) allows it, in table order:
#: every entry with ``loop`` set (all but the neural solvers, which have their own).
LOOP_QP_SOLVERS = tuple(name for name, info in SOLVERS.items() if info.loop)


def _table_options(solver: str) -> Callable[[Scenario], dict[str, Any]]:
    """The table's options at every level for solvers that need them to work (hpipm's inf)."""
    options = dict(SOLVERS[solver].base_options) if solver == "hpipm" else {}
    return lambda scenario: dict(options)


def _solver_configs() -> list[LoopConfig]:
    """``<solver>`` on (10) and ``<solver>-sparse`` on (9), where the table allows each."""
    out = []
    for name in LOOP_QP_SOLVERS:
        for formulation in ("condensed", "sparse"):
            if not runs_on(name, formulation):
                continue
            sparse = formulation == "sparse"
            out.append(
                LoopConfig(
                    name + (SPARSE_SUFFIX if sparse else ""),
                    name,
                    _table_options(name),
                    f"{name} at its default settings"
                    + (" on the uncondensed scheme (9), warm-started unshifted" if sparse else ""),
                    formulation,
                )
            )
    return out


#: The configs of the comparison, in table order.
CONFIGS: dict[str, LoopConfig] = {
    c.name: c
    for c in (
        LoopConfig(
            "reference",
            "reference",
            description="a chain of QP solvers to KKT residuals <= 1e-9: the exact RHC solution",
        ),
        LoopConfig(
            "rnn-realtime",
            "rnn",
            _realtime(100.0),
            "the paper's use of the RNN (14): the network evolves for one sampling period "
            "τ of pseudo-time per step (γ = 100), from its previous state; about one Newton "
            "step per control step, like rnn-converged, plus the flow target and residuals "
            "evaluated outside the compiled kernel, so it can cost more than a converged solve",
        ),
        LoopConfig(
            "rnn-converged",
            "rnn",
            _converged,
            "the RNN run to convergence (semismooth Newton on its error function, "
            f"KKT residuals <= 1e-9), {NEURAL_STEP_LIMIT * 1e3:g} ms limit per step",
        ),
        LoopConfig(
            "dnn-realtime-g100",
            "dnn",
            _realtime(100.0),
            "the simplified dual network of [21], one sampling period of pseudo-time, γ = 100",
        ),
        LoopConfig(
            "dnn-realtime-g5e4",
            "dnn",
            _realtime(5e4),
            "the simplified dual network of [21], one sampling period of pseudo-time, γ = 5e4",
        ),
        *(
            LoopConfig(
                f"dnn-rows-realtime-{tag}",
                "dnn",
                _realtime(gamma, equality="rows"),
                "the simplified dual network of [21] with (9e) as a two-sided row l = u of "
                "its l <= Ex <= u, so the network evolves the terminal equality too (its full "
                f"state carried from step to step), one sampling period, γ = {tag[1:]}",
            )
            for tag, gamma in (("g100", 100.0), ("g5e4", 5e4))
        ),
        LoopConfig(
            "dnn-converged",
            "dnn",
            _converged,
            f"the dual network run to convergence, {NEURAL_STEP_LIMIT * 1e3:g} ms limit per step",
        ),
        *_solver_configs(),
    )
}


def missing_solver(config: LoopConfig) -> str | None:
    """Why ``config`` cannot run here (an optional solver not installed), or None.

    The same test as ``qpbench solve``'s (:func:`qpbench.solvers.registry.is_installed`).
    """
    info = SOLVERS.get(config.solver)
    if info is None or not info.optional:
        return None
    from qpbench.solvers.registry import is_installed

    return None if is_installed(config.solver) else f"solver {config.solver} not installed"


#: Suffix of a config at the ``tuned`` level of a settings file.
TUNED_SUFFIX = "-tuned"


def tuned_configs(level: SettingsLevel) -> list[LoopConfig]:
    """``<solver>-tuned`` for each QP solver of ``level`` (a ``qpbench tune`` file), on (10).

    Each runs at the file's tolerance with its tuned options on top (the
    ``<solver>`` configs run at the solver's plain defaults).
    """
    out = []
    for name in LOOP_QP_SOLVERS:
        if not level.solver_options.get(name):
            continue
        options = SOLVERS[name].settings(level)
        out.append(
            LoopConfig(
                name + TUNED_SUFFIX,
                name,
                lambda scenario, options=options: dict(options),
                f"{name} at ε = {level.eps_abs:g} with the tuned options "
                f"{dict(level.solver_options[name])}",
            )
        )
    return out


def register_configs(configs: Sequence[LoopConfig]) -> None:
    """Add ``configs`` to :data:`CONFIGS` in this process (e.g. :func:`tuned_configs`)."""
    for config in configs:
        CONFIGS[config.name] = config


def installed_configs(
    configs: Sequence[LoopConfig],
) -> tuple[list[LoopConfig], list[tuple[str, str]]]:
    """The configs that can run, and (name, reason) for each skipped one."""
    kept, skipped = [], []
    for config in configs:
        reason = missing_solver(config)
        if reason is None:
            kept.append(config)
        else:
            skipped.append((config.name, reason))
    return kept, skipped


SUMMARY_COLUMNS = [
    "scenario",
    "scheme",
    "config",
    "solver",
    "settings",
    "formulation",
    "status",
    "complete",
    *LoopMetrics.__dataclass_fields__,
    "disturbance_time",
    "wall_time",
    "record",
    "error",
]


def _run_one(
    scenario_path: str | Scenario, config: LoopConfig, record_path: str, stop: float | None
) -> None:
    """Child process: run one loop, write its record and a metrics JSON beside it."""
    start_solver_child()  # dies with the parent, ignores SIGINT/SIGTERM, stdout to /dev/null
    from qpbench.loop.simulate import simulate
    from qpbench.solvers import register_mpc_solvers, register_solvers, warm_up

    register_solvers()
    warm_up()
    scenario = (
        scenario_path if isinstance(scenario_path, Scenario) else load_scenario(scenario_path)
    )
    if config.solver in SOLVERS and SOLVERS[config.solver].optional:
        register_mpc_solvers()  # hpipm, qpoases: casadi's plugins
    form = config.formulation
    # One untimed step first, so that JIT compilation and imports are not counted
    # as the first step's solve time.
    simulate(scenario, config.loop_solver(scenario), stop=scenario.tau, formulation=form)
    result = simulate(scenario, config.loop_solver(scenario), stop=stop, formulation=form)
    result.record.to_csv(record_path, index=False)
    metrics = result.metrics.as_dict()
    metrics["complete"] = result.complete
    Path(record_path).with_suffix(".json").write_text(json.dumps(metrics))


def run_config(
    scenario: Scenario, config: LoopConfig, folder: Path, time_limit: float, stop: float | None
) -> dict[str, Any]:
    """Run one (scenario, config) in a child process; return its summary row."""
    folder.mkdir(parents=True, exist_ok=True)
    record = folder / f"{config.name}.csv"
    metrics_file = record.with_suffix(".json")
    for path in (record, metrics_file):
        path.unlink(missing_ok=True)
    row: dict[str, Any] = {
        "scenario": scenario.name,
        "scheme": scenario.scheme,
        "config": config.name,
        "solver": config.solver,
        "settings": json.dumps(config.settings(scenario), sort_keys=True),
        "formulation": config.formulation,
        "disturbance_time": scenario.disturbance.time if scenario.disturbance else math.nan,
        "record": f"{scenario.name}/{record.name}",
        "error": "",
    }
    start = time.perf_counter()
    context = multiprocessing.get_context("fork")
    errors, report = context.Pipe(duplex=False)  # the child's error, one line
    child = context.Process(
        target=run_child,  # no traceback of the child reaches the user (a full disk, ...)
        args=(
            _run_one,
            report,
            scenario if scenario.path is None else str(scenario.path),
            config,
            str(record),
            stop,
        ),
        daemon=True,
    )
    child.start()
    report.close()
    try:
        child.join(time_limit)
    finally:  # an interrupted parent takes its child along
        if child.is_alive() and child.exitcode is None:
            timed_out = True
            child.kill()
            child.join()
        else:
            timed_out = False
    if timed_out:
        row.update(status="timeout", complete=False, error=f"no result within {time_limit:g} s")
    elif child.exitcode != 0 or not metrics_file.exists():
        code = child.exitcode
        status = "crashed" if code is not None and code < 0 else "error"
        message = f"child exit code {code}"
        with contextlib.suppress(EOFError, OSError):
            if errors.poll():
                message = f"{errors.recv()} ({message})"
        row.update(status=status, complete=False, error=message)
    else:
        metrics = json.loads(metrics_file.read_text())
        metrics_file.unlink()
        row.update(metrics)
        row["status"] = "ok"
    errors.close()
    row["wall_time"] = time.perf_counter() - start
    if row["status"] != "ok":
        row["record"] = row["record"] if record.exists() else ""
    return row


def read_summary(out: Path) -> pd.DataFrame:
    """The loop summary under ``out`` (empty table if none)."""
    path = out / LOOP_DIR / SUMMARY
    if not path.exists():
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    try:
        return pd.read_csv(path, keep_default_na=True)
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise QPBenchError(f"{path}: unreadable loop summary: {exc}") from exc


def write_summary(out: Path, table: pd.DataFrame) -> None:
    """Write the summary atomically."""
    path = out / LOOP_DIR / SUMMARY
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, table.reindex(columns=SUMMARY_COLUMNS).to_csv(index=False).encode())


def compare(
    scenarios: Sequence[Scenario],
    configs: Sequence[LoopConfig],
    out: Path,
    time_limit: float = RUN_TIME_LIMIT,
    stop: float | None = None,
    force: bool = False,
    progress: bool = True,
    cluster: str | None = None,
    workers: int | None = None,
) -> pd.DataFrame:
    """Run every config on every scenario; return the summary table.

    Parameters
    ----------
    scenarios, configs
        What to run.
    out
        Results directory; files go to ``out/loop/``.
    time_limit
        Wall-clock limit per run [s].
    stop
        Run only the first ``stop`` seconds of each scenario.
    force
        Redo pairs already in the summary.
    progress
        Show a progress bar.
    cluster, workers
        ``local`` or a Dask scheduler address to run on
        (:mod:`qpbench.loop.distributed`), and the local worker processes.

    A config whose solver is optional and not installed is skipped with a
    warning (:func:`installed_configs`), never an error.

    Raises
    ------
    FolderBusyError
        If another process runs a comparison into the same ``out``.
    """
    configs, skipped = installed_configs(configs)
    for name, reason in skipped:
        logger.warning("loop config %s skipped: %s", name, reason)
    with FolderLock(out, "qpbench loop", shared=True), FolderLock(out / LOOP_DIR, "qpbench loop"):
        record_run(out, "qpbench loop")
        return _compare_locked(
            scenarios, configs, out, time_limit, stop, force, progress, cluster, workers
        )


def _compare_locked(
    scenarios: Sequence[Scenario],
    configs: Sequence[LoopConfig],
    out: Path,
    time_limit: float,
    stop: float | None,
    force: bool,
    progress: bool,
    cluster: str | None = None,
    workers: int | None = None,
) -> pd.DataFrame:
    """:func:`compare` once ``out/loop`` is locked against a second run."""
    table = read_summary(out)
    done = set(zip(table.scenario, table.config, strict=True)) if len(table) else set()
    todo = [(s, c) for s in scenarios for c in configs if force or (s.name, c.name) not in done]
    side = _side_by_side(cluster, workers, len(todo))
    if side:
        noise.calibrate_side_by_side(out, "loop", "before", side)
    if cluster is not None:
        from qpbench.loop.distributed import compare_on_cluster

        table = compare_on_cluster(table, todo, out, time_limit, stop, cluster, workers, progress)
    else:
        table = _compare_here(table, todo, out, time_limit, stop, progress)
    if side:
        noise.calibrate_side_by_side(out, "loop", "after", side)
    return table


def _side_by_side(cluster: str | None, workers: int | None, runs: int) -> int:
    """Closed-loop runs timed at once on this host (0: none, or not known here)."""
    if not runs:
        return 0
    if cluster is None:
        return 1
    if cluster == "local":
        return min(workers or 1, os.cpu_count() or 1, runs)
    return 0  # remote workers: their hosts' load is not seen from here


def _compare_here(
    table: pd.DataFrame,
    todo: list[tuple[Scenario, LoopConfig]],
    out: Path,
    time_limit: float,
    stop: float | None,
    progress: bool,
) -> pd.DataFrame:
    """The runs ``todo`` one after the other, each in a child of this process."""
    from qpbench.progress import progress_bar

    bar = progress_bar(todo, desc="closed loop", unit="run", disable=not progress)
    for scenario, config in bar:
        bar.set_postfix_str(f"{scenario.name} / {config.name}")
        row = run_config(scenario, config, out / LOOP_DIR / scenario.name, time_limit, stop)
        keep = ~((table.scenario == scenario.name) & (table.config == config.name))
        table = pd.concat([table[keep], pd.DataFrame([row])], ignore_index=True)
        write_summary(out, table)
        logger.info("%s / %s: %s", scenario.name, config.name, row["status"])
    return table


@dataclass(frozen=True)
class LoopRunConfig:
    """What ``qpbench loop`` runs.

    Attributes
    ----------
    scenarios
        Scenario names or paths.
    configs
        Loop config names (:data:`CONFIGS`).
    out
        Results directory; files go to ``out/loop/``.
    time_limit
        Wall-clock limit per run [s].
    stop
        Run only the first ``stop`` seconds of each scenario [s].
    force
        Redo pairs already in the summary.
    progress
        Show a progress bar.
    cluster
        ``local`` or a Dask scheduler address; None: in this process.
    workers
        Worker processes of a ``local`` cluster.
    """

    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    configs: tuple[str, ...] = tuple(CONFIGS)
    out: Path = Path("results")
    time_limit: float = RUN_TIME_LIMIT
    stop: float | None = None
    force: bool = False
    progress: bool = True
    cluster: str | None = None
    workers: int | None = None


def run_loops(config: LoopRunConfig) -> pd.DataFrame:
    """Validate the config, run every (scenario, config) pair, return the summary table."""
    unknown = [c for c in config.configs if c not in CONFIGS]
    if unknown:
        raise QPBenchError(
            f"unknown loop config(s) {', '.join(unknown)}; known: {', '.join(CONFIGS)}"
        )
    scenarios = [load_scenario(name) for name in config.scenarios]
    sparse = [c for c in config.configs if CONFIGS[c].formulation == "sparse"]
    not_rhc = [s.name for s in scenarios if s.scheme != "rhc"]
    if sparse and not_rhc:
        raise QPBenchError(
            f"loop config(s) {', '.join(sparse)} hand the solver the sparse scheme (9), "
            f"which only RHC scenarios have, not {', '.join(not_rhc)}"
        )
    return compare(
        scenarios,
        [CONFIGS[c] for c in config.configs],
        config.out,
        config.time_limit,
        config.stop,
        config.force,
        config.progress,
        config.cluster,
        config.workers,
    )
