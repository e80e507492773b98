"""The timing protocol: every timed solver call of qpbench runs through here.

A *chain* is a list of instance files in step order, solved by one solver at one
settings level with one start mode, inside one worker process
(:mod:`qpbench.bench.worker`):

- ``cold``: one qpsolvers call per step, without initial values;
- ``warm``: one qpsolvers call per step, started from initial values the parent
  gives per step (the previous step's cold solution);
- ``hot``: one persistent session (:func:`qpbench.sessions.open_session`) for the
  whole chain, each step warm-started from the session's previous solution, as it
  is by default (:data:`~qpbench.sessions.warm_start.DEFAULT_WARM_MODE`;
  :class:`qpbench.sessions.WarmStarter`).

The same rules hold for every start and every path that runs a chain (serial
``qpbench solve``, its Dask executor, ``qpbench beyond``):

- the timed region is the solver call only (``hot``: the session's data update +
  solve), measured with :func:`time.perf_counter` in the process that runs it;
- between two timed calls the child only takes the next QP from memory (the
  files are read ahead, :data:`READ_AHEAD` at a time) and builds the warm start.
  It never waits on the parent: each finished step goes into the pipe at once,
  without an answer expected (so a crash in the last pass loses no finished
  step), the parent computes the metrics and writes the rows while the child
  goes on, and the time limit is enforced through a watchdog in
  shared memory (:func:`qpbench.bench.worker.arm`);
- there is no untimed warm-up call: ``passes`` = R means R passes over the
  chain, each step's runtime the median over the passes (``runtime_min`` its
  minimum). A ``hot`` pass reopens the session from the chain's start state, so
  every pass solves the same sequence;
- with ``pace`` (τ per step), each step starts at the next τ tick after the
  previous step ended (the child sleeps until the tick), as a real-time loop
  runs; otherwise the steps run back to back.

A crash or a hang at a step is that step's row (``crashed`` / ``timeout``); the
worker is restarted, steps of the chain that finished but were not reported yet
are run again from the last reported state, and the chain goes on after the
failed step with a fresh session, started cold. The child also reopens a
session when the problem's structure changes
(:class:`~qpbench.sessions.SessionError`) or when opening it raised.
``session_reopens`` counts the reopenings of the chain so far.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from qpbench.bench.worker import (
    GRACE,
    STARTUP_TIMEOUT,
    SolveOutcome,
    SolveTask,
    TaskError,
    Worker,
    WorkerDiedError,
    _as_array,
    _load_function,
    _resolve,
    arm,
    split_spec,
)
from qpbench.instances.load import InstanceCache, csc_problem
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE

logger = logging.getLogger(__name__)

#: Instance files read ahead into memory before their timed calls.
READ_AHEAD = 64

#: Initial values of one ``warm`` step: ``x0`` and extra solver options (duals).
StepInit = tuple[np.ndarray | None, dict[str, Any]]


@dataclass
class ChainTask:
    """Consecutive steps of one chain to time.

    Attributes
    ----------
    paths
        Instance files, in step order.
    solver
        Solver name or ``[name=]module:function`` spec.
    options
        The solver's options for every step.
    time_limit
        Limit on each call (``hot``: update + solve, and the setup at an
        opening) [s].
    start
        ``cold``, ``warm`` or ``hot``.
    passes
        Passes over the chain (``--repeats``).
    sparse
        ``cold``/``warm``: give the solver CSC matrices (converted untimed).
    inits
        ``warm``: per step, the initial values (None: not warm-started).
    pace
        Per step, the deadline τ [s] whose ticks start the steps; None: back
        to back.
    warm_mode
        ``hot``: ``shifted`` or ``unshifted``.
    warm
        ``hot``: ``(x, y, z, z_box)`` of the step before the first one (a
        resumed chain), or None.
    reopens
        ``hot``: reopenings of the chain before this task.
    steps
        Step indices of ``paths``; a ``hot`` step that does not follow its
        predecessor (a dump of every k-th step) is solved in the same session
        without a warm start. None: all consecutive.
    """

    paths: list[str]
    solver: str
    options: dict[str, Any]
    time_limit: float
    start: str = "hot"
    passes: int = 1
    sparse: bool = False
    inits: list[StepInit | None] | None = None
    pace: list[float] | None = None
    warm_mode: str = DEFAULT_WARM_MODE
    warm: tuple[np.ndarray | None, ...] | None = None
    reopens: int = 0
    steps: list[int] | None = None

    def part(self, indices: list[int], warm: Any, reopens: int) -> ChainTask:
        """The same task on ``paths[indices]``, from ``warm`` after ``reopens``."""

        def pick(values: list[Any] | None) -> list[Any] | None:
            return None if values is None else [values[i] for i in indices]

        return replace(
            self,
            paths=[self.paths[i] for i in indices],
            steps=pick(self.steps),
            inits=pick(self.inits),
            pace=pick(self.pace),
            warm=warm,
            reopens=reopens,
        )


@dataclass
class ChainStep:
    """The outcome of one step of a chain.

    Attributes
    ----------
    index
        Position in the task's ``paths``.
    outcome
        Status, solution and the step's times over the passes [s].
    setup
        ``hot``: the session's setup time if it was opened at this step [s].
    native
        ``hot``: whether the session keeps the solver's native workspace.
    warm_started
        Whether initial values were given.
    reopens
        ``hot``: reopenings of the chain up to and including this step.
    """

    index: int
    outcome: SolveOutcome
    setup: float | None = None
    native: bool | None = None
    warm_started: bool = False
    reopens: int = 0
    extras: dict[str, Any] = field(default_factory=dict)


def _solution_from(warm: tuple[np.ndarray | None, ...], problem: qpsolvers.Problem) -> Any:
    solution = qpsolvers.Solution(problem)
    solution.x, solution.y, solution.z, solution.z_box = warm
    solution.found = True
    return solution


# ---------------------------------------------------------------- child side


#: The worker process's instances, kept over the chains it runs (each chain of a
#: scenario reads the same files).
_CHILD_CACHE = InstanceCache()


#: CSC copies of dense instances for the solvers that take sparse matrices, kept
#: (least recently used out) so that each pass of a chain does not convert again.
_CSC_CACHE: OrderedDict[str, qpsolvers.Problem] = OrderedDict()
CSC_CACHE_SIZE = 4096


def _load(path: str, sparse: bool) -> tuple[qpsolvers.Problem, dict[str, Any]]:
    """The instance at ``path`` (an instance file or a Maros-Meszaros ``.mat``)."""
    import scipy.sparse as spa

    if path.endswith(".mat"):
        from qpbench.instances.dense_sets import read_mat_problem

        problem, meta = read_mat_problem(Path(path)), {}
        problem.check_constraints()
    else:
        problem, meta, _ = _CHILD_CACHE.get(Path(path))
    if sparse and not spa.issparse(problem.P):
        hit = _CSC_CACHE.get(path)
        if hit is None:
            hit = _CSC_CACHE[path] = csc_problem(problem)
            while len(_CSC_CACHE) > CSC_CACHE_SIZE:
                _CSC_CACHE.popitem(last=False)
        else:
            _CSC_CACHE.move_to_end(path)
        problem = hit
    return problem, meta


class _Pacer:
    """Starts each step at the next τ tick (sleeping until it), or at once."""

    def __init__(self, pace: list[float] | None) -> None:
        self.pace = pace
        self.next_tick = time.perf_counter()

    def wait(self, i: int) -> None:
        if self.pace is None:
            return
        tau = self.pace[i]
        now = time.perf_counter()
        if self.next_tick < now:  # an overrun: the next tick after now
            self.next_tick += tau * (1 + int((now - self.next_tick) // tau))
        time.sleep(max(0.0, self.next_tick - now))
        self.next_tick += tau


def _fill(outcome: SolveOutcome, solution: Any) -> None:
    outcome.x = _as_array(solution.x)
    outcome.y = _as_array(solution.y)
    outcome.z = _as_array(solution.z)
    outcome.z_box = _as_array(getattr(solution, "z_box", None))


def _error_tail(exc: BaseException) -> str:
    return "".join(traceback.format_exception_only(type(exc), exc)).strip()


class _Calls:
    """``cold`` and ``warm`` steps: one qpsolvers call each."""

    def __init__(self, task: ChainTask, functions: dict[str, Callable[..., Any]]) -> None:
        self.task = task
        self.solve = _resolve(task.solver, functions)

    def start_pass(self) -> None:
        pass

    def step(self, i: int, problem: qpsolvers.Problem, meta: dict, watchdog: Any) -> tuple:
        """One timed call: ``(elapsed or None, solution or None, error, setup, native, warm)``."""
        task = self.task
        init = task.inits[i] if task.inits is not None else None
        x0, extra = (None, {}) if init is None else (init[0], init[1])
        options = {**task.options, **extra} if extra else task.options
        initvals = None if x0 is None else np.array(x0, dtype=float)
        arm(watchdog, task.time_limit + GRACE, i)
        start = time.perf_counter()
        try:
            solution = self.solve(problem, initvals=initvals, verbose=False, **options)
        except Exception as exc:  # no call returned: no runtime (an ``error`` row)
            arm(watchdog, STARTUP_TIMEOUT, i)
            return None, None, _error_tail(exc), None, None, initvals is not None
        elapsed = time.perf_counter() - start
        arm(watchdog, STARTUP_TIMEOUT, i)
        return elapsed, solution, None, None, None, initvals is not None

    def close(self) -> None:
        pass


class _Session:
    """``hot`` steps: one persistent session, warm from its previous solution."""

    def __init__(self, task: ChainTask, functions: dict[str, Callable[..., Any]]) -> None:
        self.task = task
        name, target = split_spec(task.solver)
        self.name = name
        self.function = None
        if target is not None:
            if target not in functions:
                functions[target] = _load_function(target)
            self.function = functions[target]
        self.session: Any = None
        self.starter: Any = None
        self.previous: Any = None
        self.reopens = task.reopens
        self.first = True

    def start_pass(self) -> None:
        self.close()
        self.previous = None
        self.reopens = self.task.reopens
        self.first = True

    def step(self, i: int, problem: qpsolvers.Problem, meta: dict, watchdog: Any) -> tuple:
        from qpbench.schemes.layout import layout_from_metadata
        from qpbench.sessions import SessionError, WarmStarter, open_session

        task = self.task
        if self.starter is None:  # the sparse form (9) has no horizon layout: unshifted
            self.starter = WarmStarter(task.warm_mode, layout_from_metadata(meta))
        new_window = False
        if i == 0 and task.warm is not None:
            self.previous = _solution_from(task.warm, problem)
        elif i > 0 and task.steps is not None and task.steps[i] != task.steps[i - 1] + 1:
            # not the step after (another stored window, or a dump of every k-th
            # step): an MPC loop never jumps, so this step starts a chain of its own,
            # with a fresh session and no warm start. A session kept across the gap
            # would start from a far step's state (DAQP's working set, ProxQP's last
            # result), which no loop has: 30 slow DAQP steps after experiment's 0 -> 5000.
            self.previous = None
            self.close()
            new_window = True
        warm = self.starter(self.previous, problem)
        setup = None
        arm(watchdog, task.time_limit + GRACE, i)
        start = time.perf_counter()
        try:
            if self.session is None:
                if i > 0 and not new_window:  # a new window is no reopening
                    self.reopens += 1
                self.session = open_session(
                    self.name, problem, task.options, function=self.function
                )
                setup = self.session.timing.setup
            try:
                solution = self.session.solve(problem, warm)
            except SessionError as exc:
                logger.info("%s: %s; reopening", self.name, exc)
                self.session.close()
                self.session = open_session(
                    self.name, problem, task.options, function=self.function
                )
                self.reopens += 1
                setup = (setup or 0.0) + self.session.timing.setup
                solution = self.session.solve(problem, warm)
        except Exception as exc:  # opening raised: an error row, reopen next step
            elapsed = time.perf_counter() - start
            arm(watchdog, STARTUP_TIMEOUT, i)
            self.session = None
            self.previous = None
            return elapsed, None, _error_tail(exc), setup, None, warm is not None
        arm(watchdog, STARTUP_TIMEOUT, i)
        elapsed = self.session.timing.step
        self.previous = solution if solution.found else None
        return elapsed, solution, None, setup, bool(self.session.native), warm is not None

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
        self.session = None


def child_chain(
    conn: Connection, watchdog: Any, task: ChainTask, functions: dict[str, Callable[..., Any]]
) -> dict[str, int]:
    """Time a chain in the worker process (see the module docstring)."""
    from qpbench.solvers.settings import SOLVERS, custom_solver_info

    name, target = split_spec(task.solver)
    info = (SOLVERS.get(name) if target is None else None) or custom_solver_info(name)
    runner: _Calls | _Session = (
        _Session(task, functions) if task.start == "hot" else _Calls(task, functions)
    )
    sparse = task.sparse and task.start != "hot"
    n = len(task.paths)
    times: list[list[float]] = [[] for _ in range(n)]
    solver_times: list[list[float]] = [[] for _ in range(n)]
    over: set[int] = set()  # steps past the time limit in an earlier pass: not repeated
    held: dict[int, tuple] = {}  # what a step gave in the pass where it went over

    def report(i: int, solution: Any, error: Any, setup: Any, native: Any, warm: Any) -> None:
        """Send step ``i``'s outcome over its passes to the parent (last pass only)."""
        outcome = SolveOutcome(status="error", runtimes=times[i], error=error)
        outcome.solver_times = solver_times[i]
        if solution is not None:
            extras = solution.extras if isinstance(solution.extras, dict) else {}
            outcome.found = bool(solution.found)
            outcome.status = "solved" if outcome.found else "not_solved"
            if extras.get("status") == "error" and "error" in extras:
                outcome.status, outcome.error = "error", str(extras["error"])
            outcome.iterations = info.iterations(solution)
            _fill(outcome, solution)
        if i in over:
            outcome.status = "timeout"
        reopens = getattr(runner, "reopens", 0)
        conn.send(("steps", [ChainStep(i, outcome, setup, native, warm, reopens)]))

    try:
        for p in range(task.passes):
            last = p == task.passes - 1
            runner.start_pass()
            pacer = _Pacer(task.pace)
            for chunk in range(0, n, READ_AHEAD):
                loaded = []
                for i in range(chunk, min(n, chunk + READ_AHEAD)):
                    arm(watchdog, STARTUP_TIMEOUT, i)
                    loaded.append(_load(task.paths[i], sparse))
                for j, (problem, meta) in enumerate(loaded):
                    i = chunk + j
                    if i in over and task.start != "hot":
                        # past the limit in an earlier pass: not run again, but its
                        # row is still reported in the last pass, from that pass
                        if last:
                            report(i, *held[i])
                        continue
                    pacer.wait(i)
                    elapsed, solution, error, setup, native, warm = runner.step(
                        i, problem, meta, watchdog
                    )
                    if elapsed is not None:
                        times[i].append(elapsed)
                    if solution is not None:
                        solver_time = info.solver_time(solution)
                        if solver_time is not None:
                            solver_times[i].append(solver_time)
                    if elapsed is not None and elapsed > task.time_limit:
                        over.add(i)
                        held[i] = (solution, error, setup, native, warm)
                    if last:
                        report(i, solution, error, setup, native, warm)
    finally:
        runner.close()
    return {"reopens": getattr(runner, "reopens", 0)}


# --------------------------------------------------------------- parent side


def run_chain(worker: Worker, task: ChainTask, on_step: Callable[[ChainStep], None]) -> int:
    """Run a chain to its end, whatever happens; return its reopenings.

    ``on_step`` gets every step once, with ``index`` into ``task.paths``: the
    finished ones, and a ``crashed``/``timeout``/``error`` outcome for the step
    during which the worker died, hung or the task raised. Steps that finished
    but were not reported before such a failure are run again.
    """
    pending: list[tuple[list[int], Any, int]] = [
        (list(range(len(task.paths))), task.warm, task.reopens)
    ]
    reopens = task.reopens
    while pending:
        indices, warm, reopens = pending.pop(0)
        sub = task.part(indices, warm, reopens)
        reported: list[ChainStep] = []

        def got(
            batch: list[ChainStep], indices: list[int] = indices, seen: list = reported
        ) -> None:
            for step in batch:
                step.index = indices[step.index]
                seen.append(step)
                on_step(step)

        try:
            result = worker.run_chain_task(sub, got)
            reopens = int(result["reopens"])
            continue
        except (WorkerDiedError, TaskError) as exc:
            status = exc.status if isinstance(exc, WorkerDiedError) else "error"
            done = len(reported)
            failed = max(done, exc.index if isinstance(exc, WorkerDiedError) else done)
            failed = min(failed, len(indices) - 1)
            if reported:
                reopens = reported[-1].reopens
            logger.info("%s chain: step %d %s (%s)", task.solver, indices[failed], status, exc)
            outcome = SolveOutcome(status=status, error=str(exc))
            on_step(ChainStep(indices[failed], outcome, reopens=reopens))
            if done < failed:  # finished but unreported: again, from the last reported state
                last = reported[-1].outcome if reported else None
                again = warm if last is None else None
                if last is not None and last.found:
                    again = (last.x, last.y, last.z, last.z_box)
                pending.append((indices[done:failed], again, reopens + 1))
                reopens += 1
            rest = indices[failed + 1 :]
            if rest:
                pending.append((rest, None, reopens + 1))  # a fresh session at the next step
    return reopens


def solve_one(worker: Worker, task: SolveTask) -> SolveOutcome:
    """One (instance, solver, start) as a chain of one step; failures are outcomes."""
    inits = None if task.initvals is None else [(task.initvals, {})]
    chain = ChainTask(
        paths=[task.path],
        solver=task.solver,
        options=task.options,
        time_limit=task.time_limit,
        start="cold" if task.initvals is None else "warm",
        passes=task.repeats,
        sparse=task.sparse,
        inits=inits,
    )
    steps: list[ChainStep] = []
    run_chain(worker, chain, steps.append)
    return steps[0].outcome
