"""Dense QP test set beyond RHC: the dense subset of Maros-Meszaros, random dense QPs.

A quick standalone runner, one tolerance at a time (``qpbench beyond`` is the
benchmark of record: every solver at every settings level, results table and
report section). The problems come from qpbench's one loader,
:mod:`qpbench.instances.dense_sets`: by default the 62 committed ``.mat`` files
of ``problems/maros_meszaros_dense/`` (see its README), or another folder of
Maros-Meszaros ``.mat`` files (the dense filter is applied to it), or
``random:200,500,1000`` for random dense QPs::

    python problems/dense_testset.py                       # the committed subset
    python problems/dense_testset.py random:200,500,1000

The runner solves each problem with each solver in a worker process, one
problem at a time, and kills the worker of a solve that exceeds the time
limit. A solve succeeds if the solver reports a solution whose primal
residual, dual residual and duality gap (qpsolvers' definitions) are all
below the tolerance. Runtimes are summarized by the shifted geometric mean
(shift 10 s, a failure counted as the time limit), as qpbenchmark does. The
solver options are those of ``qpbench beyond``
(:func:`qpbench.bench.beyond.solver_options`).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import multiprocessing as mp
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from qpbench.instances.dense_sets import (
    DENSE_DIR,
    count_constraints,
    load_dense_set,
    load_source,
    random_dense_set,
    read_mat_problem,
)

logger = logging.getLogger(__name__)

SHGEOM_SHIFT = 10.0  # s
SOLVERS = ("rnn", "dnn", "daqp", "piqp", "proxqp", "osqp", "clarabel", "quadprog")
__all__ = ["count_constraints", "load_dense_set", "load_source", "random_dense_set"]


def load_problem(path: str | Path) -> tuple[str, qpsolvers.Problem]:
    """``(file stem, problem)`` of one ``.mat`` file (:func:`read_mat_problem`)."""
    return Path(path).stem, read_mat_problem(path)


def solver_settings(solver: str, eps: float, time_limit: float) -> dict[str, Any]:
    """The options of ``qpbench beyond`` for an absolute tolerance ``eps``.

    ``rnn+scaled`` is ``rnn`` with ``scaling=10`` (Ruiz equilibration first).
    """
    from qpbench.bench.beyond import solver_options
    from qpbench.solvers.settings import SettingsLevel

    base, _, variant = solver.partition("+")
    settings = solver_options(base, SettingsLevel(f"eps={eps:g}", eps, eps), time_limit)
    if base == "rnn" and variant == "scaled":
        settings["scaling"] = 10  # Ruiz equilibration first
    return settings


@dataclass
class Result:
    """One solve of the benchmark.

    Attributes
    ----------
    problem, solver : names.
    found : the solver reported a solution.
    success : found, and all three residuals ≤ eps, within the time limit.
    runtime : wall time of ``qpsolvers.solve_problem``, s (the limit on a kill).
    primal, dual, gap : residuals of the returned solution (inf if none).
    status : solver's status where it gives one, ``timeout`` or ``error: ...``.
    """

    problem: str
    solver: str
    found: bool
    success: bool
    runtime: float
    primal: float
    dual: float
    gap: float
    status: str


def _solve_one(
    name: str, problem: qpsolvers.Problem, solver: str, eps: float, time_limit: float
) -> Result:
    settings = solver_settings(solver, eps, time_limit)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(problem, solver.partition("+")[0], **settings)
    except Exception as exc:
        return Result(name, solver, False, False, time.perf_counter() - start,
                      math.inf, math.inf, math.inf, f"error: {type(exc).__name__}")  # fmt: skip
    runtime = time.perf_counter() - start
    found = bool(sol.found) and sol.x is not None
    prim = dual = gap = math.inf
    if found:
        with np.errstate(all="ignore"):
            prim, dual, gap = sol.primal_residual(), sol.dual_residual(), sol.duality_gap()
    status = str((sol.extras or {}).get("status", "")) if isinstance(sol.extras, dict) else ""
    ok = found and max(prim, dual, gap) <= eps and runtime <= time_limit
    return Result(name, solver, found, bool(ok), runtime, prim, dual, gap, status)


def _worker(conn: Any, directory: str, solver: str, eps: float, time_limit: float) -> None:
    if solver.partition("+")[0] in ("rnn", "dnn"):
        from qpbench.solvers import register_solvers, warm_up

        register_solvers()
        warm_up()  # compile before anything is timed
    problems = dict(load_source(directory))
    conn.send("ready")
    while True:
        name = conn.recv()
        if name is None:
            return
        conn.send(asdict(_solve_one(name, problems[name], solver, eps, time_limit)))


def run_benchmark(
    directory: str | Path,
    solvers: tuple[str, ...] = SOLVERS,
    eps: float = 1e-6,
    time_limit: float = 10.0,
    names: list[str] | None = None,
) -> list[Result]:
    """Solve every problem of the dense subset with every solver.

    Parameters
    ----------
    directory :
        Directory holding the set's ``.mat`` files, or ``random:SIZES`` (see
        :func:`load_source`).
    solvers :
        qpsolvers names (``rnn`` and ``dnn`` are registered in the worker);
        ``rnn+scaled`` is ``rnn`` with ``scaling=10``.
    eps :
        Absolute tolerance on the primal residual, dual residual and gap.
    time_limit :
        Per-solve limit, s; a worker still busy after it (plus 2 s of grace
        for the answer) is killed and the solve counted as a failure.
    names :
        Restrict to these problems (default: the whole subset).

    Returns
    -------
    :
        One :class:`Result` per (problem, solver).
    """
    directory = str(directory)
    if names is None:
        names = [name for name, _ in load_source(directory)]
    ctx = mp.get_context("spawn")
    results: list[Result] = []
    for solver in solvers:
        proc = conn = None
        for name in names:
            if proc is None:
                conn, child = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker, args=(child, directory, solver, eps, time_limit), daemon=True
                )
                proc.start()
                if not conn.poll(600.0) or conn.recv() != "ready":
                    raise RuntimeError(f"{solver}: worker did not start")
            conn.send(name)
            if conn.poll(time_limit + 2.0):
                results.append(Result(**conn.recv()))
            else:
                proc.kill()
                proc.join()
                proc = None
                results.append(
                    Result(name, solver, False, False, time_limit, math.inf, math.inf, math.inf,
                           "timeout")
                )  # fmt: skip
            r = results[-1]
            logger.info("%-8s %-10s %-5s %.4f s %s", solver, name, r.success, r.runtime, r.status)
        if proc is not None:
            conn.send(None)
            proc.join(10.0)
    return results


def shgeom(values: np.ndarray, shift: float = SHGEOM_SHIFT) -> float:
    """Shifted geometric mean ``exp(mean(log(v + sh))) - sh`` [s] (qpbench's report's)."""
    from qpbench.report.stats import shifted_geometric_mean

    return shifted_geometric_mean(np.asarray(values, dtype=float), shift)


def summarize(results: list[Result], time_limit: float) -> dict[str, dict[str, float]]:
    """Success count and shifted geometric mean runtime (failures at the limit) per solver.

    Returns
    -------
    :
        ``{solver: {"success": count, "problems": count, "shgeom": s,
        "shgeom_ratio": shgeom / best shgeom}}``.
    """
    out: dict[str, dict[str, float]] = {}
    for solver in dict.fromkeys(r.solver for r in results):
        rs = [r for r in results if r.solver == solver]
        times = np.array([r.runtime if r.success else time_limit for r in rs])
        out[solver] = {
            "success": sum(r.success for r in rs),
            "problems": len(rs),
            "shgeom": shgeom(times),
        }
    best = min(v["shgeom"] for v in out.values())
    for v in out.values():
        v["shgeom_ratio"] = v["shgeom"] / best
    return out


def write_csv(results: list[Result], path: str | Path) -> None:
    """Write the results, one row per solve."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(results[0])))
        writer.writeheader()
        for r in results:
            writer.writerow(asdict(r))


def main(argv: list[str] | None = None) -> None:
    """Command line: run the benchmark on a directory and log the summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "directory",
        nargs="?",
        default=str(DENSE_DIR),
        help="folder of Maros-Meszaros .mat files (default: the committed dense subset), "
        "or random:200,500,1000",
    )
    parser.add_argument("--solvers", default=",".join(SOLVERS))
    parser.add_argument("--eps", type=float, default=1e-6)
    parser.add_argument("--time-limit", type=float, default=10.0, help="s per solve")
    parser.add_argument("--problems", default=None, help="comma-separated subset")
    parser.add_argument("--csv", default=None, help="write one row per solve here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    names = args.problems.split(",") if args.problems else None
    results = run_benchmark(
        args.directory, tuple(args.solvers.split(",")), args.eps, args.time_limit, names
    )
    if args.csv:
        write_csv(results, args.csv)
    for solver, row in summarize(results, args.time_limit).items():
        logger.info(
            "%-9s success %3d/%d  shgeom %.4f s  (x%.2f of the best)",
            solver, row["success"], row["problems"], row["shgeom"], row["shgeom_ratio"],
        )  # fmt: skip


if __name__ == "__main__":
    main()
