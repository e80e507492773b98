"""Solves in a worker subprocess, so that a hang or a segfault is data.

The parent (:class:`Worker`) sends one task at a time over a pipe to a child
process started with the ``spawn`` method. Every timed call runs through one
protocol, :mod:`qpbench.bench.chains` (written out in ``reports/README.md``):
the child loads the task's instances, times each solver call with
:func:`time.perf_counter` around the call only, and streams finished steps back
in batches without ever waiting on the parent. The time limit of each call is
enforced through a watchdog in shared memory (:func:`arm`), not by messages.

Outcomes (``SolveOutcome.status``):

- ``solved``: the solver returned and said found;
- ``not_solved``: it returned and said not found;
- ``timeout``: a call went past the time limit (the child is killed if it does
  not return within the limit plus a grace period, and restarted for the next
  task);
- ``error``: the solver raised (the child lives on);
- ``crashed``: the child died (e.g. a segfault); it is restarted.

A solver is named either as a key of ``qpsolvers.solve_function`` (the eight
benchmark solvers; ``rnn`` and ``dnn`` once ``qpbench.solvers.register_solvers()``
has added them) or as ``[name=]module:function`` / ``[name=]file.py:function``
for a function with the signature of the qpsolvers solve functions,
``f(problem, initvals=None, verbose=False, **options) -> qpsolvers.Solution``.
The latter is how tests plug in solvers that crash or hang.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import logging
import multiprocessing as mp
import os
import signal
import statistics
import threading
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from qpbench.procs import start_solver_child

logger = logging.getLogger(__name__)

#: Seconds the parent waits past the time limit before killing the child.
GRACE = 0.5
#: Seconds allowed for the child to start and to load an instance. A start
#: includes the neural kernels' warm-up, which from an empty numba cache (a
#: fresh clone's first run) compiles them: about 100 s on this 2-core host when
#: it is loaded, so 120 s was too close.
STARTUP_TIMEOUT = 300.0


@dataclass
class SolveTask:
    """One (instance, solver, settings, start) to time.

    Attributes
    ----------
    path
        Instance file.
    solver
        Solver name or ``[name=]module:function`` spec (see module doc).
    options
        Keyword options for the solver.
    initvals
        Primal initial guess (warm start), or None (cold start).
    repeats
        Timed calls (passes), each on a fresh call; no untimed warm-up.
    sparse
        Convert P, G, A to CSC before the calls (not timed).
    time_limit
        Limit on each call, in s.
    """

    path: str
    solver: str
    options: dict[str, Any]
    initvals: np.ndarray | None
    repeats: int
    sparse: bool
    time_limit: float


@dataclass
class SolveOutcome:
    """What came back from a task.

    Attributes
    ----------
    status
        ``solved``, ``not_solved``, ``timeout``, ``error`` or ``crashed``.
    found
        What the solver said (False if it did not return).
    x, y, z, z_box
        Solution and multipliers of the last call (None if absent).
    runtimes
        Wall times of the timed calls, in s.
    extras
        ``Solution.extras`` of the last call, reduced to picklable
        ``solver_time`` (s) and ``iterations`` entries by the child.
    error
        Error message or traceback tail, if any.
    """

    status: str
    found: bool = False
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None
    runtimes: list[float] = field(default_factory=list)
    solver_times: list[float] = field(default_factory=list)
    iterations: float | None = None
    error: str | None = None

    @property
    def runtime(self) -> float | None:
        """Median of the timed calls, in s (None if there were none)."""
        return statistics.median(self.runtimes) if self.runtimes else None

    @property
    def solver_time(self) -> float | None:
        """Median of the solver-reported times, in s (None if not reported)."""
        return statistics.median(self.solver_times) if self.solver_times else None


def split_spec(spec: str) -> tuple[str, str | None]:
    """Split ``[name=]module:function`` into (name, target).

    A plain solver name gives ``(name, None)``. Without ``name=``, the name of
    a custom solver is the function name.
    """
    if ":" not in spec:
        return spec, None
    if "=" in spec.split(":", 1)[0]:
        name, target = spec.split("=", 1)
        return name, target
    return spec.rsplit(":", 1)[1], spec


def _load_function(target: str) -> Callable[..., Any]:
    """Import ``module:function`` or ``path/to/file.py:function``."""
    module_name, func_name = target.rsplit(":", 1)
    if module_name.endswith(".py"):
        path = Path(module_name)
        spec = importlib.util.spec_from_file_location(f"_qpbench_user_{path.stem}", path)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import {path}")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(module_name)
    return getattr(module, func_name)


# ---------------------------------------------------------------- child side


def _resolve(solver: str, cache: dict[str, Callable[..., Any]]) -> Callable[..., Any]:
    if solver not in cache:
        _, target = split_spec(solver)
        if target is None:
            from qpsolvers.solvers import available_solvers, solve_function

            if solver not in solve_function:
                raise LookupError(
                    f"solver '{solver}' is not installed "
                    f"(installed: {', '.join(available_solvers)})"
                )
            cache[solver] = solve_function[solver]
        else:
            cache[solver] = _load_function(target)
    return cache[solver]


def _as_array(v: object) -> np.ndarray | None:
    if v is None:
        return None
    try:
        arr = np.array(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    return arr.reshape(-1) if arr.ndim <= 1 else arr  # a matrix stays one, to be refused


def _child_reference(payload: tuple[str, float], watchdog: Any) -> dict[str, Any]:
    from qpbench.bench.chains import _load
    from qpbench.solvers.reference import solve_reference

    path, time_limit = payload
    problem = _load(path, sparse=False)[0]  # kept in memory for the chains that follow
    arm(watchdog, time_limit + GRACE, 0)
    ref = solve_reference(problem)
    sol = ref.solution
    return {
        "x": _as_array(sol.x),
        "y": _as_array(sol.y),
        "z": _as_array(sol.z),
        "z_box": _as_array(getattr(sol, "z_box", None)),
        "solver": ref.solver,
        "found": bool(sol.found),
    }


def _child_preload(paths: list[str], watchdog: Any) -> int:
    """Read instance files into the child's cache; a file that fails is left to the chain."""
    from qpbench.bench.chains import _load

    loaded = 0
    for i, path in enumerate(paths):
        arm(watchdog, STARTUP_TIMEOUT, i)
        try:
            _load(path, sparse=False)
            loaded += 1
        except Exception:
            continue
    return loaded


def arm(watchdog: Any, seconds: float, index: int) -> None:
    """Tell the parent that the child is busy with step ``index`` for at most ``seconds``.

    The watchdog is shared memory, so arming it costs no system call and no wait:
    the parent reads it while it polls the pipe, and kills the child once the
    deadline has passed.
    """
    watchdog[1] = index
    watchdog[2] = seconds
    watchdog[0] = time.monotonic() + seconds


def _child_main(conn: Connection, watchdog: Any, warm: bool = True) -> None:
    """Entry point of the worker process (``warm``: load the neural kernels first)."""
    start_solver_child()  # dies with the parent, ignores SIGINT/SIGTERM, stdout to /dev/null
    warnings.simplefilter("ignore")
    logging.disable(logging.WARNING)

    from qpbench.solvers import register_mpc_solvers, register_solvers, warm_up

    register_solvers()
    register_mpc_solvers()  # hpipm, qpoases, if casadi is installed
    if warm:
        warm_up()  # compile rnn/dnn now, inside the startup limit, not in a timed call
    try:
        conn.send(("ready", list(qpsolvers.available_solvers)))
        _serve(conn, watchdog)
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the parent is gone
        os._exit(1)


def _serve(conn: Connection, watchdog: Any) -> None:
    """The worker's task loop, until ``stop`` or the end of the pipe."""
    functions: dict[str, Callable[..., Any]] = {}  # resolved solve functions
    while True:
        try:
            kind, payload = conn.recv()
        except EOFError:
            return
        if kind == "stop":
            return
        arm(watchdog, STARTUP_TIMEOUT, 0)  # loading the task's instances
        try:
            if kind == "chain":
                from qpbench.bench.chains import child_chain

                result: Any = child_chain(conn, watchdog, payload, functions)
            elif kind == "reference":
                result = _child_reference(payload, watchdog)
            elif kind == "preload":
                result = _child_preload(payload, watchdog)
            elif kind == "calibrate":
                from qpbench.noise import time_workload

                result = time_workload(payload, lambda i: arm(watchdog, 10.0, i))
            else:
                raise ValueError(f"unknown task kind {kind!r}")
        except Exception as exc:
            tail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            watchdog[0] = 0.0
            conn.send(("error", tail))
            continue
        watchdog[0] = 0.0
        conn.send(("result", result))


# --------------------------------------------------------------- parent side


class WorkerDiedError(Exception):
    """The child process died or hung during a task.

    Attributes
    ----------
    status
        ``crashed`` or ``timeout``.
    index
        The step of the task the child was busy with (from the watchdog).
    """

    def __init__(self, status: str, message: str, index: int = 0) -> None:
        self.status = status
        self.message = message
        self.index = index
        super().__init__(message)


class TaskError(Exception):
    """The task raised inside the child (the child is still alive)."""


#: Longest sleep of the parent between two looks at the watchdog [s].
POLL = 0.1


class Worker:
    """A restartable solver subprocess.

    Use as a context manager, or call :meth:`close`.

    The parent never talks to the child while it times: a task goes out, the
    child streams its finished steps back in batches without waiting for an
    answer, and the parent enforces each call's time limit through a watchdog in
    shared memory (``[deadline, step, seconds]``, set by :func:`arm`).
    """

    def __init__(self, warm: bool = True) -> None:
        """``warm``: the child loads (or compiles) the neural kernels when it starts;
        False for a worker that only computes references."""
        self._warm = warm
        self._pending: str | None = None  # a task sent without waiting for its answer
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Connection | None = None
        self._watchdog: Any = None
        self.available: list[str] = []
        self.restarts = 0

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self) -> None:
        from qpbench.errors import RunError

        parent_conn, child_conn = self._ctx.Pipe()
        self._watchdog = self._ctx.RawArray("d", 3)
        proc = self._ctx.Process(
            target=_child_main, args=(child_conn, self._watchdog, self._warm), daemon=True
        )
        try:
            proc.start()
        except Exception as exc:  # e.g. a script without a __main__ guard under spawn
            raise RunError(f"the solver worker cannot start: {type(exc).__name__}: {exc}") from None
        child_conn.close()
        self._proc, self._conn = proc, parent_conn
        try:
            kind, payload = self._wait_message(time.monotonic() + STARTUP_TIMEOUT, "starting")
        except WorkerDiedError as exc:
            self._kill()
            raise RunError(f"the solver worker cannot start: {exc.message}") from None
        if kind != "ready":
            self._kill()
            raise RunError(f"the solver worker cannot start: it sent {kind!r}, not 'ready'")
        self.available = payload

    def _kill(self) -> None:
        self._pending = None
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join(timeout=5)
        if self._conn is not None:
            self._conn.close()
        self._proc, self._conn = None, None

    def close(self) -> None:
        """Stop the child process."""
        if self._conn is not None and self._proc is not None and self._proc.is_alive():
            with contextlib.suppress(OSError, BrokenPipeError):
                self._conn.send(("stop", None))
            self._proc.join(timeout=2)
        self._kill()

    def kill(self) -> None:
        """Kill the child now; safe from another thread (its task comes back ``crashed``)."""
        proc = self._proc
        if proc is not None and proc.is_alive():
            proc.kill()

    def ensure_started(self) -> list[str]:
        """Start the child if needed; return the solvers installed in it.

        Raises
        ------
        RunError
            If the child cannot start (an error of the run, not a row).
        """
        if self._proc is None or not self._proc.is_alive():
            if self._proc is not None:
                self._kill()
                self.restarts += 1
            self._start()
        return self.available

    def _died(self, what: str) -> WorkerDiedError:
        assert self._proc is not None
        index = int(self._watchdog[1]) if self._watchdog is not None else 0
        self._proc.join(timeout=5)
        code = self._proc.exitcode
        self._kill()
        if code is not None and code < 0:
            reason = f"killed by signal {signal.Signals(-code).name}"
        else:
            reason = f"exit code {code}"
        return WorkerDiedError("crashed", f"worker died while {what} ({reason})", index)

    def _wait_message(self, fallback: float, what: str) -> tuple[str, Any]:
        """The child's next message; the watchdog's deadline (else ``fallback``) binds."""
        assert self._conn is not None and self._proc is not None
        while True:
            now = time.monotonic()
            armed = self._watchdog[0]
            deadline = armed if armed > 0 else fallback
            if now > deadline:
                index = int(self._watchdog[1])
                seconds = self._watchdog[2] if armed > 0 else STARTUP_TIMEOUT
                self._kill()
                message = f"no answer within {seconds:.3g} s while {what}"
                raise WorkerDiedError("timeout", message, index)
            if self._conn.poll(min(POLL, max(deadline - now, 0.0) + 1e-3)):
                try:
                    return self._conn.recv()
                except (EOFError, OSError):
                    raise self._died(what) from None
            if not self._proc.is_alive() and not self._conn.poll(0):
                raise self._died(what)

    def _run(
        self,
        kind: str,
        payload: Any,
        what: str,
        on_steps: Callable[[list[Any]], None] | None = None,
    ) -> Any:
        self._finish_pending()
        self.ensure_started()
        assert self._conn is not None
        self._watchdog[0] = 0.0
        try:
            self._conn.send((kind, payload))
        except OSError:  # BrokenPipeError, ConnectionResetError: the child is gone
            raise self._died(what) from None
        fallback = time.monotonic() + STARTUP_TIMEOUT  # until the child arms the watchdog
        while True:
            tag, value = self._wait_message(fallback, what)
            if tag == "steps" and on_steps is not None:
                on_steps(value)
            elif tag == "error":
                raise TaskError(value)
            elif tag == "result":
                return value
            else:
                raise WorkerDiedError("crashed", f"unexpected message {tag!r}")

    def preload(self, paths: list[str]) -> None:
        """Start reading ``paths`` into the child's instance cache, and return at once.

        The parent opens the same files meanwhile; the next task waits for the end
        of the preload. Nothing is timed during it.
        """
        self._finish_pending()
        self.ensure_started()
        assert self._conn is not None
        self._watchdog[0] = 0.0
        try:
            self._conn.send(("preload", paths))
        except OSError:  # the child died meanwhile: the next task restarts it
            self._kill()
            return
        self._pending = "reading instance files"

    def _finish_pending(self) -> None:
        """Wait for the answer of a task sent by :meth:`preload`; a death is left to
        the next task, which restarts the child."""
        what, self._pending = self._pending, None
        if what is None or self._proc is None:
            return
        fallback = time.monotonic() + STARTUP_TIMEOUT
        try:
            while self._wait_message(fallback, what)[0] not in ("result", "error"):
                pass
        except WorkerDiedError as exc:
            logger.info("worker lost while %s: %s", what, exc.message)

    def run_chain_task(self, task: Any, on_steps: Callable[[list[Any]], None]) -> Any:
        """Run a :class:`~qpbench.bench.chains.ChainTask`; ``on_steps`` gets its batches.

        Raises
        ------
        WorkerDiedError, TaskError
            If the child died, hung or the task raised; the steps reported
            before that have been passed to ``on_steps``.
        """
        return self._run("chain", task, f"running a {task.solver} chain", on_steps)

    def calibrate(self, calls: int) -> list[float]:
        """Times of ``calls`` runs of the noise-floor workload (:mod:`qpbench.noise`) [s]."""
        return self._run("calibrate", calls, "timing the noise-floor workload")

    def solve(self, task: SolveTask) -> SolveOutcome:
        """Run one task as a chain of one step; failures come back as outcomes."""
        from qpbench.bench.chains import solve_one

        return solve_one(self, task)

    def reference(self, path: str, time_limit: float) -> dict[str, Any]:
        """Compute a reference solution with :func:`qpbench.solvers.reference.solve_reference`.

        Raises
        ------
        WorkerDiedError, TaskError
            If the reference solve crashed, hung or raised.
        """
        return self._run("reference", (path, time_limit), "computing a reference")


def drive_workers(
    workers: list[Worker], work: Callable[[Worker, threading.Event], None], kill: bool
) -> None:
    """Run ``work(worker, stop)`` for each worker, one thread each, until all return.

    The first exception of a thread (for example a full disk) sets ``stop`` for
    the others and is raised here once they have returned. On Ctrl-C, ``stop`` is
    set, the workers are killed if ``kill`` (a call in flight then comes back as
    ``crashed``, which ``work`` must not record once ``stop`` is set), the threads
    are joined and the KeyboardInterrupt is raised. The caller closes the workers.
    """
    stop = threading.Event()
    failures: list[BaseException] = []

    def run(worker: Worker) -> None:
        try:
            work(worker, stop)
        except BaseException as exc:
            failures.append(exc)
            stop.set()

    threads = [threading.Thread(target=run, args=(w,), daemon=True) for w in workers]
    try:
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            for t in threads:
                t.join(0.2)
    except KeyboardInterrupt:
        stop.set()
        if kill:
            for w in workers:
                w.kill()
        for t in threads:
            t.join(10.0)
        raise
    if failures:
        raise failures[0]
