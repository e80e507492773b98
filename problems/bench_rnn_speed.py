"""The RNN's speed against its arithmetic and its peers, every figure in one run.

Usage::

    qpbench dump experiment --steps 5000-5199 --stop 5.2 --every 100000 --out /tmp/exp
    python problems/bench_rnn_speed.py /tmp/exp/experiment [--no-mm] [--passes 5]

Prints, all timed in this one process (ratios are the result; the machine is
shared). Every ratio to the floor pairs each measurement with a floor timed
right next to it (in rounds, or before each pass of a chain) and is the
median of those pairs, so that a change of the host's load between two
parts of the run does not move it:

- the *floor*: a numpy Cholesky of the experiment's 84×84 ``P`` plus
  ``G @ x`` (588×84) and ``P @ x``, the arithmetic of one Newton step;
- a 2×2 QP through ``qpsolvers.solve_problem``: rnn against daqp;
- a 0-iteration call at experiment size (``rnn_solve_problem`` started at the
  solution of step 5100), in floors;
- the hot chain: steps 5000-5199 back to back in one RNN session at ``high``,
  each warm-started from the previous step (``reuse_factors``), each step's
  median over ``--passes`` passes; median and p99 in floors and ms over the
  steps after the first (which has no previous step: a cold start), the
  number of steps over 0.5 ms, and the worst ``x`` error against the
  reference (every step);
- where the hot step's time goes beyond the floor: the *cold floor* (the
  floor's arithmetic on each step's own ``P`` and ``G`` in the chain's order,
  so that they come from memory as in the chain; median over the steps) and
  the hot chain again with each step's ``P`` and ``G`` read just before its
  timed solve (data in cache), both in floors; and one more pass with the
  compiled kernel's entry timed inside each step, which splits the step
  into the kernel (with numba's dispatch of its arguments, about 2 µs) and
  the Python around it (the session, input checks, start arrays, the
  ``Solution``; the timer around the kernel adds about 0.1 µs);
- the small MPC set (:mod:`small_mpc`, 16-400 variables) at 1e-6: solved
  count and shifted geometric mean (1 ms shift) of every solver, each problem
  timed as the median of ``--passes`` cold calls after one warm-up call of
  every solver on another problem;
- the dense Maros-Meszaros subset through qpsolvers with only ``eps_abs``
  (1e-6) and ``time_limit`` (10 s): rnn's solved count against PIQP's
  (:mod:`dense_testset`, a worker process per solver; skip with ``--no-mm``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import statistics
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

# qpbench before numpy: single-threaded BLAS, as in the benchmark's workers
import qpbench  # noqa: F401

# isort: split
import numpy as np
import qpsolvers
from small_mpc import small_mpc_set

import qpbench.solvers.rnn as rnn_module
from qpbench.bench.hot_vs_cold import load_window
from qpbench.report.stats import shifted_geometric_mean
from qpbench.sessions import WarmStarter, open_session
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
from qpbench.solvers import register_solvers, rnn_solve_problem, warm_up
from qpbench.solvers.reference import solve_reference
from qpbench.solvers.settings import LEVELS, SOLVERS

PEERS = ("rnn", "daqp", "piqp", "proxqp", "clarabel", "osqp", "quadprog")
FAILED = 10.0  # s, a failure's time in the shifted geometric mean
SHIFT = 1e-3  # s


def timed(fn: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall times [s] of ``repeats`` calls of ``fn``."""
    out = np.empty(repeats)
    for r in range(repeats):
        start = time.perf_counter()
        fn()
        out[r] = time.perf_counter() - start
    return out


def floor_time(problem: qpsolvers.Problem, repeats: int = 2000) -> float:
    """Median [s] of ``cholesky(P)`` + ``G @ x`` + ``P @ x`` at the problem's size."""
    P, G = problem.P, problem.G
    x = np.linspace(-1.0, 1.0, P.shape[0])

    def work() -> None:
        np.linalg.cholesky(P)
        G @ x
        P @ x

    return float(np.median(timed(work, repeats)))


def two_by_two(repeats: int = 3000) -> dict[str, float]:
    """Median [s] of a 2×2 QP through qpsolvers, rnn and daqp interleaved."""
    problem = qpsolvers.Problem(
        np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([1.0, -1.0]),
        np.array([[1.0, 1.0]]), np.array([0.5]),
    )  # fmt: skip
    times: dict[str, list[float]] = {"rnn": [], "daqp": []}
    for _ in range(repeats):
        for solver in times:
            start = time.perf_counter()
            qpsolvers.solve_problem(problem, solver)
            times[solver].append(time.perf_counter() - start)
    return {s: float(np.median(t)) for s, t in times.items()}


def zero_iterations(
    problem: qpsolvers.Problem, rounds: int = 10, repeats: int = 200
) -> tuple[float, float, int]:
    """A 0-iteration call: median [s], median ratio to the floor, iterations.

    ``rnn_solve_problem`` started at its own solution, timed in ``rounds``
    rounds of ``repeats`` calls, each after a floor of as many repeats; the
    ratio is the median over the rounds of the call's median to the floor's.
    """
    sol = rnn_solve_problem(problem, eps_abs=1e-9)
    start = {"initvals": sol.x, "init_y": sol.y, "init_z": sol.z, "eps_abs": 1e-9}
    check = rnn_solve_problem(problem, **start)
    times, ratios = [], []
    for _ in range(rounds):
        floor = floor_time(problem, repeats)
        t = float(np.median(timed(lambda: rnn_solve_problem(problem, **start), repeats)))
        times.append(t)
        ratios.append(t / floor)
    return float(np.median(times)), float(np.median(ratios)), int(check.extras["iterations"])


def cold_floor(problems: list[qpsolvers.Problem], passes: int) -> tuple[float, float]:
    """The floor's work on each step's own data, in order: median [s] over the
    steps, and the median over the passes of its ratio to a floor timed just
    before the pass."""
    x = np.linspace(-1.0, 1.0, problems[0].P.shape[0])
    steps = np.empty((passes, len(problems)))
    mid = problems[len(problems) // 2]
    ratios = []
    for p in range(passes):
        floor = floor_time(mid, 500)
        for k, problem in enumerate(problems):
            P, G = problem.P, problem.G
            start = time.perf_counter()
            np.linalg.cholesky(P)
            G @ x
            P @ x
            steps[p, k] = time.perf_counter() - start
        ratios.append(float(np.median(steps[p])) / floor)
    return float(np.median(np.median(steps, axis=0))), float(np.median(ratios))


def hot_pass(window, in_cache: bool = False) -> Iterator[tuple[float, qpsolvers.Solution]]:
    """One pass of the hot RNN chain at ``high``: ``(step time [s], solution)`` a step.

    Each step is warm-started from the previous one in one session.
    ``in_cache``: each step's ``P`` and ``G`` are read (summed) just before its
    timed solve, so the solve finds them in the cache.
    """
    settings = SOLVERS["rnn"].settings(LEVELS["high"], 10.0)
    session = open_session("rnn", window.problems[0], settings)
    starter = WarmStarter(DEFAULT_WARM_MODE, window.layout)
    previous = None
    try:
        for problem in window.problems:
            warm = starter(previous, problem)
            if in_cache:
                problem.P.sum()
                problem.G.sum()
            solution = session.solve(problem, warm)
            previous = solution if solution.found else None
            yield session.timing.step, solution
    finally:
        session.close()


def hot_chain(window, passes: int, in_cache: bool = False) -> tuple[np.ndarray, float, float]:
    """The hot RNN chain: per-step median [s] over ``passes``, worst x error, ratio.

    ``in_cache``: as in :func:`hot_pass`. The ratio is the median over the
    passes of the pass's median step (after the first) to a floor timed just
    before that pass.
    """
    refs = [solve_reference(p).solution.x for p in window.problems]
    steps = np.empty((passes, len(window.problems)))
    worst = 0.0
    mid = window.problems[len(window.problems) // 2]
    ratios = []
    for p in range(passes):
        floor = floor_time(mid, 500)
        for k, (step, solution) in enumerate(hot_pass(window, in_cache)):
            steps[p, k] = step
            err = np.inf if solution.x is None else float(np.max(np.abs(solution.x - refs[k])))
            worst = max(worst, err)
        ratios.append(float(np.median(steps[p, 1:])) / floor)
    return np.median(steps, axis=0), worst, float(np.median(ratios))


@contextlib.contextmanager
def kernel_timer() -> Iterator[list[float]]:
    """Time every call of the compiled kernel's entry [s] into the yielded list."""
    kernel = rnn_module.rnn_converged_call
    calls: list[float] = []

    def timed_kernel(*args: object) -> None:
        start = time.perf_counter()
        kernel(*args)
        calls.append(time.perf_counter() - start)

    rnn_module.rnn_converged_call = timed_kernel
    try:
        yield calls
    finally:
        rnn_module.rnn_converged_call = kernel


def kernel_share(window) -> tuple[float, float, float]:
    """One hot pass split: median [s] over the steps after the first of the
    kernel's time in the step and of the rest (the Python around it), and a
    floor [s] timed just before the pass."""
    floor = floor_time(window.problems[len(window.problems) // 2], 500)
    kernel, rest = [], []
    with kernel_timer() as calls:
        for k, (step, _) in enumerate(hot_pass(window)):
            if k > 0:
                kernel.append(sum(calls))
                rest.append(step - sum(calls))
            calls.clear()
    return float(np.median(kernel)), float(np.median(rest)), floor


def small_mpc(passes: int) -> dict[str, tuple[int, int, float]]:
    """Per solver: ``(solved, total, shifted geometric mean [s])`` on the small MPC set."""
    problems = list(small_mpc_set())
    eps = 1e-6
    solvers = [s for s in PEERS if s in qpsolvers.available_solvers]
    options = {s: SOLVERS[s].settings(LEVELS["mid"], FAILED) for s in solvers}
    _, first = problems[0]
    for s in solvers:
        qpsolvers.solve_problem(first, s, **options[s])  # warm-up, not on a timed QP
    times = {s: np.empty(len(problems)) for s in solvers}
    ok = {s: np.zeros(len(problems), dtype=bool) for s in solvers}
    for i, (_, problem) in enumerate(problems):
        samples: dict[str, list[float]] = {s: [] for s in solvers}
        for _ in range(passes):
            for s in solvers:
                start = time.perf_counter()
                qpsolvers.solve_problem(problem, s, **options[s])
                samples[s].append(time.perf_counter() - start)
        for s in solvers:
            good = sol_ok(qpsolvers.solve_problem(problem, s, **options[s]), eps)
            ok[s][i] = good
            times[s][i] = statistics.median(samples[s]) if good else FAILED
    n = len(problems)
    return {s: (int(ok[s].sum()), n, shifted_geometric_mean(times[s], SHIFT)) for s in solvers}


def sol_ok(sol: qpsolvers.Solution, eps: float) -> bool:
    """Found, and the three residuals ≤ ``eps``."""
    if not sol.found or sol.x is None:
        return False
    return max(sol.primal_residual(), sol.dual_residual(), sol.duality_gap()) <= eps


def dense_mm() -> dict[str, tuple[int, int]]:
    """Solved count of rnn and piqp on the dense Maros-Meszaros subset (eps_abs 1e-6, 10 s)."""
    from dense_testset import run_benchmark

    from qpbench.instances.dense_sets import DENSE_DIR

    results = run_benchmark(DENSE_DIR, ("rnn", "piqp"), 1e-6, 10.0)
    out: dict[str, tuple[int, int]] = {}
    for s in ("rnn", "piqp"):
        rs = [r for r in results if r.solver == s]
        out[s] = (sum(r.success for r in rs), len(rs))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run every measurement and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario_dir", type=Path, help="DUMP/experiment directory")
    parser.add_argument("--first", type=int, default=5000)
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--no-mm", action="store_true", help="skip the Maros-Meszaros count")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    warnings.simplefilter("ignore")
    register_solvers()
    warm_up()
    window = load_window(args.scenario_dir, args.first, args.count)
    mid = window.problems[len(window.problems) // 2]
    floors = [floor_time(mid)]
    print(f"floor (chol 84x84 + G@x + P@x): {floors[0] * 1e6:.1f} us")
    call = two_by_two()
    print(
        f"2x2 call: rnn {call['rnn'] * 1e6:.1f} us, daqp {call['daqp'] * 1e6:.1f} us "
        f"(rnn/daqp {call['rnn'] / call['daqp']:.2f}; target <= 1)"
    )
    zero, zero_ratio, iters = zero_iterations(mid)
    print(
        f"0-iteration call (n={mid.q.size}, m={mid.h.size}, {iters} iterations): "
        f"{zero * 1e6:.1f} us = {zero_ratio:.2f} floors (target <= 1)"
    )
    steps, worst, hot_ratio = hot_chain(window, args.passes)
    floors.append(floor_time(mid))
    warm = steps[1:]
    med, p99 = float(np.median(warm)), float(np.percentile(warm, 99))
    floor = statistics.median(floors)
    print(
        f"hot chain {window.steps[1]}-{window.steps[-1]} at high (after a cold "
        f"{window.steps[0]}: {steps[0] * 1e3:.2f} ms), {args.passes} passes: "
        f"median {med * 1e3:.3f} ms = {hot_ratio:.2f} floors (target <= 2.5), "
        f"p99 {p99 * 1e3:.3f} ms = {p99 / floor:.1f} floors (target < 0.5 ms), "
        f"{int(np.sum(warm > 5e-4))}/{warm.size} steps over 0.5 ms, "
        f"worst x error {worst:.1e} (target <= 1e-9)"
    )
    cold, cold_ratio = cold_floor(window.problems, args.passes)
    cached, _, cached_ratio = hot_chain(window, args.passes, in_cache=True)
    floors.append(floor_time(mid))
    cached_med = float(np.median(cached[1:]))
    print(
        f"beyond the floor: cold floor (the floor's work on each step's own P and G, "
        f"in order) {cold * 1e6:.1f} us = {cold_ratio:.2f} floors; hot median "
        f"= {hot_ratio / cold_ratio:.2f} cold floors; with each step's P and G in cache: "
        f"{cached_med * 1e3:.3f} ms = {cached_ratio:.2f} floors"
    )
    in_kernel, outside, split_floor = kernel_share(window)
    print(
        f"the hot step split (one more pass): kernel {in_kernel * 1e6:.1f} us = "
        f"{in_kernel / split_floor:.2f} floors, Python around it {outside * 1e6:.1f} us "
        f"= {outside / split_floor:.2f} floors (a floor timed just before the pass)"
    )
    print(
        f"floor (median of the {len(floors)} taken between the parts): "
        f"{statistics.median(floors) * 1e6:.1f} us, range "
        f"{min(floors) * 1e6:.1f}-{max(floors) * 1e6:.1f} us"
    )
    table = small_mpc(args.passes)
    best = min(v[2] for s, v in table.items() if s != "rnn")
    print(f"small MPC set at 1e-6 (shifted geometric mean, {SHIFT * 1e3:g} ms shift):")
    for s, (solved, n, sgm) in sorted(table.items(), key=lambda kv: kv[1][2]):
        print(f"  {s:9s} {solved:3d}/{n}  {sgm * 1e3:8.3f} ms  x{sgm / best:5.2f} of the best peer")
    if not args.no_mm:
        mm = dense_mm()
        print(
            "dense Maros-Meszaros (eps_abs 1e-6, time_limit 10 s only): "
            f"rnn {mm['rnn'][0]}/{mm['rnn'][1]}, piqp {mm['piqp'][0]}/{mm['piqp'][1]}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
