"""Side-by-side timing of the RNN against QP solvers on stored RHC instances.

``qpbench bench DIR... [--eps 1e-6]`` loads every ``step_*.npz`` of each dump
directory (one family per directory), and times, through qpsolvers:

- cold start: each QP on its own;
- warm start: each QP started from the same solver's solution of the previous
  step (``initvals = x_prev``; the RNN also gets ``init_y``/``init_z``, which
  is how the closed loop calls it; ``rnn-x`` gets ``x_prev`` only).

All solvers run at matched accuracy: their absolute tolerance is ``--eps``
with relative tolerance 0 (DAQP and quadprog are active-set solvers without a
tolerance). A run succeeds when the solver says found and the three SPEC §6
residuals are ≤ eps; a failure counts at ``--time-limit``. Runtime is the
median of ``--repeats`` wall-time repeats after one warm-up.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from .errors import InstanceError, QPBenchError
from .solvers import register_solvers
from .store import read_instance

logger = logging.getLogger(__name__)

PEERS = ("daqp", "quadprog", "proxqp", "piqp", "osqp", "clarabel")
DEFAULT_SOLVERS = ("rnn", "rnn-x", *PEERS)
SHIFT = 10e-6  # shift of the shifted geometric mean, s


def tolerance_settings(solver: str, eps: float) -> dict[str, Any]:
    """Each solver's own absolute tolerance at ``eps``, relative tolerance 0."""
    if solver in ("rnn", "rnn-x", "dnn", "osqp", "proxqp", "piqp"):
        out: dict[str, Any] = {"eps_abs": eps, "eps_rel": 0.0}
        if solver == "osqp":
            out.update(max_iter=100_000, polishing=True)
        return out
    if solver == "clarabel":
        return {"tol_gap_abs": eps, "tol_gap_rel": 0.0, "tol_feas": eps}
    return {}


def load_family(directory: Path, limit: int | None) -> list[qpsolvers.Problem]:
    """The ``step_*.npz`` QPs of one dump directory, in step order."""
    paths = sorted(directory.glob("step_*.npz"))
    if limit is not None:
        paths = paths[:limit]
    problems = []
    for path in paths:
        try:
            problems.append(read_instance(path).problem)
        except InstanceError as exc:
            print(f"qpbench bench: skipped {exc}", file=sys.stderr)
    return problems


def _success(sol: qpsolvers.Solution, eps: float) -> bool:
    if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
        return False
    return max(sol.primal_residual(), sol.dual_residual(), sol.duality_gap()) <= eps


def _timed(call: Callable[[], qpsolvers.Solution], repeats: int) -> tuple[float, Any]:
    sol = call()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = call()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), sol


def run_solver(
    solver: str,
    problems: list[qpsolvers.Problem],
    eps: float,
    repeats: int,
    time_limit: float,
) -> dict[str, np.ndarray]:
    """Runtimes (s, failures at ``time_limit``) and success flags, cold and warm."""
    name = "rnn" if solver == "rnn-x" else solver
    settings = tolerance_settings(solver, eps)
    out: dict[str, np.ndarray] = {}
    for start in ("cold", "warm"):
        runtimes, ok = [], []
        prev = None
        for problem in problems:
            kwargs = dict(settings)
            if start == "warm" and prev is not None:
                kwargs["initvals"] = prev.x
                if solver == "rnn":
                    kwargs.update(init_y=prev.y, init_z=prev.z, init_z_box=prev.z_box)

            def call(kw: dict[str, Any] = kwargs, pb: qpsolvers.Problem = problem) -> Any:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    return qpsolvers.solve_problem(pb, solver=name, **kw)

            try:
                runtime, sol = _timed(call, repeats)
                good = _success(sol, eps)
            except Exception as exc:
                logger.warning("%s failed: %s", solver, exc)
                runtime, sol, good = time_limit, None, False
            runtimes.append(runtime if good else time_limit)
            ok.append(good)
            prev = sol if good else None
        out[start] = np.array(runtimes)
        out[start + "_ok"] = np.array(ok)
    return out


def shifted_geomean(t: np.ndarray, shift: float = SHIFT) -> float:
    """Shifted geometric mean ``exp(mean(log(t + shift))) - shift``."""
    return float(np.exp(np.mean(np.log(t + shift))) - shift)


def format_table(family: str, n: tuple[int, int, int], results: dict[str, dict]) -> str:
    """Markdown table of median, p99 and shifted geometric mean, with ratios."""
    lines = [
        f"### {family}: n={n[0]}, n_eq={n[1]}, n_ineq={n[2]}, "
        f"{len(next(iter(results.values()))['cold'])} QPs (shgeom shift {SHIFT * 1e6:.0f} µs)",
        "",
        "| solver | start | success | median µs | p99 µs | shgeom µs "
        "| median / fastest | p99 / fastest |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for start in ("cold", "warm"):
        med = {s: float(np.median(r[start])) for s, r in results.items()}
        p99 = {s: float(np.percentile(r[start], 99)) for s, r in results.items()}
        peers = [s for s in results if s in PEERS] or list(results)
        best_med = min(med[s] for s in peers)
        best_p99 = min(p99[s] for s in peers)
        for s, r in results.items():
            lines.append(
                f"| {s} | {start} | {r[start + '_ok'].mean():.0%} | {med[s] * 1e6:.1f} "
                f"| {p99[s] * 1e6:.1f} | {shifted_geomean(r[start]) * 1e6:.1f} "
                f"| {med[s] / best_med:.2f} | {p99[s] / best_p99:.2f} |"
            )
    lines.append("")
    lines.append("Ratios are to the fastest of the peers " + ", ".join(PEERS) + ".")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``qpbench bench``."""
    p = argparse.ArgumentParser(prog="qpbench bench", description=__doc__.split("\n")[0])
    p.add_argument("dirs", nargs="+", type=Path, help="dump directories with step_*.npz")
    p.add_argument("--eps", type=float, default=1e-6, help="matched absolute tolerance")
    p.add_argument("--solvers", default=",".join(DEFAULT_SOLVERS), help="comma-separated")
    p.add_argument("--limit", type=int, default=200, help="max instances per directory")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per solve")
    p.add_argument("--time-limit", type=float, default=0.01, help="failure runtime, s")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print one table per directory. Returns the exit code."""
    args = build_parser().parse_args(argv)
    register_solvers()
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    known = set(qpsolvers.available_solvers) | {"rnn-x"}
    missing = [s for s in solvers if s not in known]
    if missing:
        raise QPBenchError(f"bench: unknown solvers {missing}; available: {sorted(known)}")
    status = 0
    for directory in args.dirs:
        problems = load_family(directory, args.limit)
        if not problems:
            print(f"qpbench bench: {directory}: no valid step_*.npz files", file=sys.stderr)
            status = 2
            continue
        pb = problems[0]
        dims = (
            pb.q.shape[0],
            0 if pb.A is None else pb.A.shape[0],
            0 if pb.G is None else pb.G.shape[0],
        )
        results = {
            s: run_solver(s, problems, args.eps, args.repeats, args.time_limit) for s in solvers
        }
        print(format_table(directory.name, dims, results))
        print()
    return status


if __name__ == "__main__":
    raise SystemExit(main())
