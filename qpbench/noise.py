"""The noise floor of a run: a fixed workload timed under the timing protocol.

Before and after each timed stage (the chains of ``qpbench solve``, the problems
of ``qpbench beyond``, the runs of ``qpbench loop``), each process that runs the
solvers (or one like it, for the closed-loop runs) times
:data:`CALLS` back-to-back calls of one fixed workload: a dense Cholesky
factorization of an 84×84 positive definite matrix plus a 588×84 matrix-vector
product, the arithmetic of one Newton step of the RNN at experiment size. Its
times depend only on the machine and its load, not on any solver, so their
spread is the run's noise floor: the report's header gives the median and p99
and flags a stage whose p99/median is above :data:`NOISY_RATIO`.

Each calibration is one JSON line of ``RESULTS/noise.jsonl``: ``stage``,
``when`` (``before``/``after``), ``calls``, ``median``, ``p99``, ``min``,
``max`` [s], ``cpus`` (cores seen by the process), ``side_by_side`` (timed
solver processes running at once on the host) and ``at`` (UTC, ISO 8601).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

NOISE_FILE = "noise.jsonl"
#: Calls of the workload per calibration.
CALLS = 400
#: Sizes of the workload: the experiment's QP (10) (variables, inequalities).
N_VARIABLES, N_ROWS = 84, 588
#: A stage whose workload p99/median is above this is flagged as noisy.
NOISY_RATIO = 2.0
#: A stage whose calibrations' medians differ by more than this factor is flagged:
#: the machine's load changed between them, so runtimes measured at different
#: moments of the stage (paced or tuned rows beside hot ones) differ by it too.
DRIFT_RATIO = 1.3


def _workload_data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((N_VARIABLES, N_VARIABLES))
    p = a @ a.T + N_VARIABLES * np.eye(N_VARIABLES)
    g = rng.standard_normal((N_ROWS, N_VARIABLES))
    return p, g, rng.standard_normal(N_VARIABLES)


def time_workload(calls: int, before_call: Callable[[int], None] | None = None) -> list[float]:
    """Times of ``calls`` back-to-back runs of the workload [s]; ``before_call(i)``
    runs untimed before call ``i`` (a worker arms its watchdog there)."""
    p, g, x = _workload_data()
    times = []
    for i in range(calls):
        if before_call is not None:
            before_call(i)
        start = time.perf_counter()
        np.linalg.cholesky(p)
        g @ x
        times.append(time.perf_counter() - start)
    return times


def summarize(times: list[float]) -> dict[str, float]:
    """``median``, ``p99``, ``min``, ``max`` of ``times`` [s]."""
    arr = np.asarray(times, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p99": float(np.percentile(arr, 99)),
        "min": float(arr.min()),
        "max": float(arr.max()),
    }


def record(out: Path | str, stage: str, when: str, times: list[float], side_by_side: int) -> dict:
    """Append one calibration to ``out/noise.jsonl``; return it."""
    entry: dict[str, Any] = {
        "stage": stage,
        "when": when,
        "calls": len(times),
        **summarize(times),
        "cpus": os.cpu_count(),
        "side_by_side": side_by_side,
        "at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    path = Path(out) / NOISE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(entry) + "\n")
    return entry


def calibrate(worker: Any, out: Path | str, stage: str, when: str, side_by_side: int = 1) -> dict:
    """Time the workload in ``worker``'s process and record it (see module docstring)."""
    entry = record(out, stage, when, worker.calibrate(CALLS), side_by_side)
    logger.info(
        "noise floor %s %s: median %.1f us, p99 %.1f us",
        stage,
        when,
        1e6 * entry["median"],
        1e6 * entry["p99"],
    )
    return entry


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _forked_workload(conn: Any, calls: int) -> None:
    """Child of :func:`calibrate_side_by_side`: time the workload, send the times.

    Forked with SIGINT and SIGTERM blocked (the parent's handlers would raise there):
    it leaves Ctrl-C to the parent, dies quietly on SIGTERM, then unblocks them.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    try:
        conn.send(time_workload(calls))
    except (BrokenPipeError, OSError):
        os._exit(1)  # the parent is gone
    finally:
        conn.close()
    os._exit(0)  # no exit handlers inherited from the parent


def calibrate_side_by_side(out: Path | str, stage: str, when: str, processes: int) -> None:
    """Time the workload in ``processes`` forked children at once and record each.

    For a stage whose timed processes are children of this one, run side by side
    (the closed-loop runs): the children start together, as those runs do.
    """
    import multiprocessing

    context = multiprocessing.get_context("fork")
    children = []
    try:
        saved = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            for _ in range(processes):
                parent_end, child_end = context.Pipe(duplex=False)
                child = context.Process(
                    target=_forked_workload, args=(child_end, CALLS), daemon=True
                )
                child.start()
                child_end.close()
                children.append((child, parent_end))
        finally:  # a signal that came meanwhile is delivered here
            signal.pthread_sigmask(signal.SIG_SETMASK, saved)
        for child, conn in children:
            if conn.poll(60.0):
                entry = record(out, stage, when, conn.recv(), processes)
                logger.info("noise floor %s %s: median %.1f us", stage, when, 1e6 * entry["median"])
            child.join(5.0)
    except (EOFError, OSError) as exc:  # a child that died: no calibration, not a failure
        logger.warning("noise floor %s %s not measured: %s", stage, when, exc)
    finally:
        for child, conn in children:
            if child.is_alive():
                child.kill()
            child.join()
            conn.close()


def read_noise(out: Path | str) -> list[dict[str, Any]]:
    """The calibrations recorded in ``out`` (unreadable lines skipped)."""
    path = Path(out) / NOISE_FILE
    if not path.is_file():
        return []
    entries = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            continue
        if (
            isinstance(entry, dict)
            and all(isinstance(entry.get(k), int | float) for k in ("median", "p99"))
            and float(entry["median"]) > 0
        ):
            entries.append(entry)
    return entries


def is_noisy(entry: dict[str, Any]) -> bool:
    """Whether a calibration's p99/median is above :data:`NOISY_RATIO`."""
    return float(entry["p99"]) > NOISY_RATIO * float(entry["median"])
