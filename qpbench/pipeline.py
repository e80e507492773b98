"""``qpbench all``: dump, solve, closed-loop comparison and report, in one command.

Each stage is resumable: a dump whose manifest is complete is kept, ``qpbench
solve`` skips the rows it already has, and ``qpbench loop`` the runs in its
summary. ``--quick`` runs short versions of everything (a first look, and the
tests); the full plan's size is chosen so that it finishes on a 2-core machine
in the time the README states.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qpbench import report
from qpbench.bench import runner
from qpbench.bench.beyond import BeyondConfig, run_beyond
from qpbench.errors import EXIT_INTERRUPTED, QPBenchError
from qpbench.fileio import FolderLock
from qpbench.instances.dense_sets import DENSE_DIR
from qpbench.instances.dump import dump_scenario, parse_step_filter
from qpbench.instances.format import MANIFEST
from qpbench.instances.load import FORMULATIONS
from qpbench.instances.manifest import write_manifest
from qpbench.loop import compare as loop_compare
from qpbench.loop.solver import LoopSolver
from qpbench.model.scenario import load_scenario
from qpbench.solvers import warm_up
from qpbench.solvers.settings import LEVELS, SOLVERS

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DumpPlan:
    """Which instances of a scenario the instance benchmark uses.

    Attributes
    ----------
    scenario
        Scenario name.
    every
        Keep every ``every``-th step.
    window
        Also keep the steps ``"a-b"``.
    stop
        Run only the first ``stop`` seconds [s].
    sparse
        Also write the uncondensed scheme (9) of each step.
    """

    scenario: str
    every: int = 1
    window: str | None = None
    stop: float | None = None
    sparse: bool = False


@dataclass(frozen=True)
class Plan:
    """Everything ``qpbench all`` runs.

    The hot rows (each solver's session through every dumped step, in order) run
    on every step of the dumps; the cold and warm rows, which repeat each solve,
    only on the ``windows`` (scenario, first step, last step) of contiguous steps.
    """

    dumps: tuple[DumpPlan, ...]
    #: (scenarios, loop configs) pairs for the closed-loop comparison.
    loops: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]
    repeats: int
    time_limit: float  # per solver call in the instance benchmark [s]
    loop_stop: float | None  # [s]
    loop_time_limit: float  # per closed-loop run [s]
    #: Steps of the cold and warm rows, per scenario (others: every dumped step).
    windows: tuple[tuple[str, int, int], ...] = ()
    #: Settings levels of the hot rows: ``high`` (1e-9) by default, where the RNN's
    #: exactness and every peer's cost per step show; ``qpbench solve --start hot
    #: --settings ...`` runs the others (each level is ~40,000 rows here).
    hot_levels: tuple[str, ...] = ("high",)
    #: The dense Maros-Meszaros benchmark (``qpbench beyond``) run here, or None.
    beyond: BeyondPlan | None = None
    #: Steps of the ``paced`` rows (hot chains started at the τ ticks), per scenario,
    #: shown beside the back-to-back hot rows; only these scenarios run paced, on (10).
    paced_windows: tuple[tuple[str, int, int], ...] = ()
    #: The hot and paced rows also limit each call to this many deadlines τ (a step
    #: 20 τ late has failed the loop; the experiment's τ = 1 ms gives 20 ms).
    hot_time_limit_taus: float | None = None
    #: Timed processes at once (capped at the host's cores) in the closed-loop and
    #: beyond stages, when no cluster is given: each run is one process, so two
    #: side by side halve those stages on 2 cores. The solve stage's chains run one
    #: at a time (its parent builds the rows on the other core). The noise floor of
    #: each stage records how many ran side by side.
    side_by_side: int = 1
    #: Held-out steps of the ``tuned`` hot rows (the committed settings file of
    #: ``qpbench tune``, chosen on other steps), beside the ``high`` hot rows there.
    tuned_windows: tuple[tuple[str, int, int], ...] = ()


@dataclass(frozen=True)
class BeyondPlan:
    """Which part of ``qpbench beyond`` ``qpbench all`` runs (its time limit: 10 s).

    Attributes
    ----------
    levels
        Settings levels.
    max_size
        Only the problems with ``n`` + constraints ≤ this (None: all 62).
    """

    levels: tuple[str, ...] = tuple(LEVELS)
    max_size: int | None = None


#: Size (n + constraints) of the largest problem of the cheap part: the 16 problems up
#: to it take 84 s at ``high`` with one worker on a loaded 2-core machine (those up to
#: 300, 29 problems, would take minutes: dnn and rnn run into the 10 s limit there).
BEYOND_CHEAP_SIZE = 100
#: ``qpbench all --full``: every problem at every level.
BEYOND_FULL = BeyondPlan()
#: ``qpbench all``: the cheap part, a subset of the full run's rows (which resumes from it).
BEYOND_CHEAP = BeyondPlan(levels=("high",), max_size=BEYOND_CHEAP_SIZE)


#: Every loop config: both readings of the DNN [21] of Fig. 7 (the two
#: ``dnn-rows-realtime-*`` runs add about 12 s on fig1 and 23 s on fig8 here), and
#: each QP solver on each formulation the settings table allows it (``<solver>`` on
#: (10), ``<solver>-sparse`` on (9)), the optional ones (highs, qpalm, hpipm,
#: qpoases) skipped with a note when not installed. The sparse forms and the
#: optional solvers add about 4 min to fig1 + fig8 (most of it highs).
ALL_CONFIGS = tuple(loop_compare.CONFIGS)
PAPER_LOOP_CONFIGS = ("reference", "rnn-realtime")

#: Every step of fig1 and fig8, 1000 contiguous steps of experiment mid-path (its
#: most constrained part, 25-33 active rows, with its sparse form (9) too), and
#: fig8-n5's infeasible steps. Cold and warm rows sample contiguous windows (fig1
#: mid-path, fig8 from the disturbance through the recovery), so that a warm start
#: comes from the step before.
FULL = Plan(
    dumps=(
        DumpPlan("fig1"),
        DumpPlan("fig8"),
        DumpPlan("fig8-n5", every=1000, window="198-210", stop=2.2),
        DumpPlan("experiment", every=100_000, window="5000-5999", stop=6.0, sparse=True),
    ),
    loops=(
        (("fig1", "fig8"), ALL_CONFIGS),
        (("fig2", "fig3a", "fig3b", "fig8-n5"), PAPER_LOOP_CONFIGS),
        (("fig1-man", "fig1-mvn", "fig8-man", "fig8-mvn"), ("reference",)),
    ),
    repeats=3,
    time_limit=0.05,
    loop_stop=None,
    loop_time_limit=900.0,
    windows=(("fig1", 400, 459), ("fig8", 195, 254), ("experiment", 5000, 5029)),
    beyond=BEYOND_CHEAP,
    paced_windows=(("experiment", 5000, 5099),),
    hot_time_limit_taus=20.0,
    side_by_side=2,
    tuned_windows=(("experiment", 5000, 5199), ("fig8", 195, 394)),
)

QUICK = Plan(
    dumps=(
        DumpPlan("fig1", every=1000, window="50-59", stop=0.6),
        DumpPlan("fig8-n5", every=1000, window="199-201", stop=2.05),
        DumpPlan("experiment", every=1000, window="50-54", stop=0.06, sparse=True),
    ),
    loops=(
        (("fig1",), ("reference", "rnn-realtime", "dnn-realtime-g100", "osqp", "osqp-sparse")),
        (("fig8-man", "fig8-mvn"), ("reference",)),
    ),
    repeats=1,
    time_limit=0.1,
    loop_stop=2.5,
    loop_time_limit=300.0,
)


def default_out(quick: bool) -> Path:
    """``qpbench all``'s results directory: ``results/`` (untracked), ``results/quick``
    with ``--quick``, so that a first look never mixes into a full run's results."""
    return Path("results") / "quick" if quick else Path("results")


def _dump_is_current(folder: Path, plan: DumpPlan) -> bool:
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return bool(manifest.get("complete")) and manifest.get("plan") == plan.__dict__


Say = Callable[[str], None]


def _quiet(_: str) -> None:
    """Default progress sink: nothing."""


@dataclass(frozen=True)
class AllConfig:
    """What ``qpbench all`` runs.

    Attributes
    ----------
    plan
        :data:`FULL` or :data:`QUICK`.
    out
        Results directory (dumps go to ``out/dumps``).
    report_dir
        Report directory (``reports/`` holds the committed example report).
    progress
        Show progress bars.
    say
        Called with one line per stage (the CLI prints them).
    cluster, workers
        ``local`` or a Dask scheduler address for the solve and loop stages
        (None: this process), and the local worker processes.
    full
        Run the whole dense Maros-Meszaros benchmark (:data:`BEYOND_FULL`)
        rather than the plan's part of it.
    figures
        Draw the report's figures (False: tables only, about half the report's time).
    """

    plan: Plan
    out: Path = Path("results")
    report_dir: Path = Path("results") / "report"
    progress: bool = True
    say: Say = _quiet
    cluster: str | None = None
    workers: int | None = None
    full: bool = False
    figures: bool = True


def run_dumps(plan: Plan, dumps: Path, progress: bool, say: Say = _quiet) -> list[Path]:
    """Stage 1: the instance dumps (kept if already complete with the same plan)."""
    folders = []
    for item in plan.dumps:
        folder = dumps / item.scenario
        folders.append(folder)
        if _dump_is_current(folder, item):
            logger.info("dump %s is current, kept", folder)
            continue
        result = dump_scenario(
            load_scenario(item.scenario),
            dumps,
            LoopSolver(),
            parse_step_filter(item.every, item.window),
            progress=progress,
            stop=item.stop,
            sparse=item.sparse,
        )
        if not result.loop.complete:  # interrupted: stop here (130); a rerun resumes the dump
            raise KeyboardInterrupt
        manifest = json.loads((result.folder / MANIFEST).read_text())
        manifest["plan"] = item.__dict__
        write_manifest(result.folder, manifest)
        say(f"  dumped {item.scenario}: {len(result.files)} instances")
    return folders


def _compile_in_background() -> subprocess.Popen:
    """A process that compiles (or loads) the RNN and DNN kernels into numba's cache.

    It imports this very qpbench (numba's cache is keyed by the source files), not
    one that happens to lie in the working directory.
    """
    root = str(Path(__file__).resolve().parents[1])
    code = (
        f"import sys; sys.path.insert(0, {root!r}); from qpbench.solvers import warm_up; warm_up()"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _run_tuned(plan: Plan, folders: list[Path], common: dict[str, Any]) -> runner.RunSummary | None:
    """Hot rows of the committed ``tuned`` level on the held-out windows (None: no file)."""
    from qpbench.solvers.settings_file import DEFAULT_TUNED_FILE, read_settings_file

    if not DEFAULT_TUNED_FILE.is_file():
        logger.info("no %s: no tuned rows", DEFAULT_TUNED_FILE)
        return None
    level = read_settings_file(DEFAULT_TUNED_FILE)
    names = {name for name, _, _ in plan.tuned_windows}
    solvers = tuple(s for s in common["solvers"] if level.solver_options.get(s))
    dirs = tuple(f for f in folders if f.name in names)
    if not dirs or not solvers:
        return None
    return runner.run_solve(
        runner.SolveConfig(
            **{**common, "dirs": dirs, "formulations": ("condensed",), "solvers": solvers},
            starts=("hot",),
            repeats=1,
            settings=(level.name,),
            windows=plan.tuned_windows,
            time_limit_taus=plan.hot_time_limit_taus,
            extra_levels=(level,),
        )
    )


def run_all(config: AllConfig) -> int:
    """Run every stage; return the exit status (0, or the first stage's failure).

    The whole run holds the results folder (one command at a time into it; the
    stages' own stores join that lock).
    """
    if config.out.exists() and not config.out.is_dir():
        raise QPBenchError(f"{config.out}: not a directory")
    with FolderLock(config.out, "qpbench all", shared=True):
        return _run_all_locked(config)


def _run_all_locked(config: AllConfig) -> int:
    """:func:`run_all` once the results folder is held."""
    plan, out, report_dir, progress, say = (
        config.plan,
        config.out,
        config.report_dir,
        config.progress,
        config.say,
    )
    timings: dict[str, float] = {}
    status = 0
    # numba compiles the RNN and DNN kernels (40-80 s on a fresh install, then cached)
    # in a process of its own while the dumps run on the other core: nothing is
    # timed before both are done
    say("[0/4] compiling or loading the neural solvers, beside the dumps")
    compiling = _compile_in_background()

    start = time.perf_counter()
    say("[1/4] dumping instances")
    solvers = tuple(SOLVERS)  # those not installed (the mpc extra) are skipped, with a note
    try:
        folders = run_dumps(plan, out / "dumps", progress, say)
        timings["dump"] = time.perf_counter() - start
        common = {
            "dirs": tuple(folders),
            "out": out,
            "solvers": solvers,
            "formulations": FORMULATIONS,
            "time_limit": plan.time_limit,
            "progress": progress,
            "cluster": config.cluster,
            "workers": config.workers,
        }
        # untimed, so beside the compile: the reference of every instance (cached
        # for the solve stage, which then times from its first row)
        opened = runner.precompute_references(runner.SolveConfig(**common))
        timings["references"] = time.perf_counter() - start - timings["dump"]
        say(f"  references of {opened} instances ready")
        compiling.wait()
    finally:
        if compiling.poll() is None:
            compiling.kill()
    compiled = time.perf_counter() - start
    loaded = warm_up()  # from the cache now (about 1 s); compiles here if that failed
    # only what the compile added past the dumps and references, so that the stage
    # times add up
    past = compiled - timings["dump"] - timings["references"]
    timings["compile after those"] = max(past, 0.0) + loaded
    say(f"  neural solvers ready ({compiled:.0f} s beside the dumps, {loaded:.0f} s load)")

    start = time.perf_counter()
    say("[2/4] solving instances")
    solved = runner.run_solve(
        runner.SolveConfig(
            **common, starts=("cold", "warm"), repeats=plan.repeats, windows=plan.windows
        )
    )
    say("  cold and warm: " + solved.line())
    if solved.exit_status != EXIT_INTERRUPTED:
        # each chain through one session, every step in order: what an MPC loop pays
        hot = runner.run_solve(
            runner.SolveConfig(
                **common,
                starts=("hot",),
                repeats=1,
                settings=plan.hot_levels,
                time_limit_taus=plan.hot_time_limit_taus,
            )
        )
        say("  hot: " + hot.line())
        solved = hot if hot.exit_status else solved
        paced_names = {name for name, _, _ in plan.paced_windows}
        paced_dirs = tuple(f for f in folders if f.name in paced_names)
        if paced_dirs and hot.exit_status != EXIT_INTERRUPTED:
            # the same chains started at the τ ticks, as a real-time loop runs them
            paced = runner.run_solve(
                runner.SolveConfig(
                    **{**common, "dirs": paced_dirs, "formulations": ("condensed",)},
                    starts=("paced",),
                    repeats=1,
                    settings=plan.hot_levels,
                    windows=plan.paced_windows,
                    time_limit_taus=plan.hot_time_limit_taus,
                )
            )
            say("  paced: " + paced.line())
            solved = paced if paced.exit_status else solved
        if plan.tuned_windows and solved.exit_status != EXIT_INTERRUPTED:
            tuned = _run_tuned(plan, folders, common)
            if tuned is not None:
                say("  tuned (held-out steps): " + tuned.line())
                solved = tuned if tuned.exit_status else solved
    code = solved.exit_status
    if code == EXIT_INTERRUPTED:
        return code
    if code != 0:
        logger.warning("qpbench solve exited with status %d", code)
        status = status or code
    timings["solve"] = time.perf_counter() - start

    start = time.perf_counter()
    say("[3/4] closed-loop comparison")
    planned = {c for _, configs in plan.loops for c in configs}
    for name, reason in loop_compare.installed_configs(
        [loop_compare.CONFIGS[c] for c in sorted(planned)]
    )[1]:
        say(f"  skipping loop config {name}: {reason}")
    cluster, workers = config.cluster, config.workers
    side = min(plan.side_by_side, os.cpu_count() or 1)
    if cluster is None and workers is None and side > 1:
        cluster, workers = "local", side
    for names, configs in plan.loops:
        loop_compare.compare(
            [load_scenario(n) for n in names],
            [loop_compare.CONFIGS[c] for c in configs],
            out,
            time_limit=plan.loop_time_limit,
            stop=plan.loop_stop,
            progress=progress,
            cluster=cluster,
            workers=workers,
        )
    timings["loop"] = time.perf_counter() - start

    beyond = BEYOND_FULL if config.full else plan.beyond
    if beyond is not None and not DENSE_DIR.is_dir():
        say(f"[+] beyond RHC skipped: no {DENSE_DIR} (a source checkout has it)")
    elif beyond is not None:
        start = time.perf_counter()
        say("[+] beyond RHC: the dense Maros-Meszaros subset")
        done = run_beyond(
            BeyondConfig(
                out=out,
                levels=beyond.levels,
                max_size=beyond.max_size,
                workers=config.workers or side,
                cluster=config.cluster,
                progress=progress,
            )
        )
        say("  " + done.line())
        if done.exit_status == EXIT_INTERRUPTED:
            return done.exit_status
        timings["beyond"] = time.perf_counter() - start

    start = time.perf_counter()
    say("[4/4] writing the report")
    report.build_report(report.ReportConfig(results=(out,), out=report_dir, figures=config.figures))
    timings["report"] = time.perf_counter() - start

    summary = loop_compare.read_summary(out)
    bad = summary[summary.status != "ok"]
    say(
        "done in "
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        + f" (total {sum(timings.values()):.0f} s); report in {report_dir}/"
    )
    if len(bad):
        say(f"  {len(bad)} closed-loop runs did not finish: see the report")
    return status
