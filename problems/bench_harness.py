"""Check the harness: ``qpbench solve`` against the same calls timed in one plain loop.

Usage::

    qpbench dump experiment --steps 5000-5199 --stop 5.2 --every 100000 --out /tmp/exp
    python problems/bench_harness.py /tmp/exp/experiment --first 5000 --count 150 \\
        --level high [--solvers rnn daqp ...] [--passes 3]

For each solver, on the same consecutive steps and in the same process run:

- *product*: ``qpbench solve --start cold hot --repeats R`` on those steps (the
  whole harness: worker process, timing protocol, rows, journal);
- *plain*: the same calls in this process, back to back, ``R`` passes: ``cold``
  one ``qpsolvers.solve_problem`` per step, ``hot`` one session
  (:func:`qpbench.sessions.open_session`) through the steps, each step
  warm-started from the previous solution, shifted along the horizon.

Both take each step's median over the R passes, then the median over the steps.
It prints per solver and start the two medians [ms] and their ratio
(product / plain: 1.0 means the harness adds nothing to the solver's time), and
each solver's hot/cold ratio both ways. Ratios, not absolute times, are the
result: the machine is shared.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

# qpbench is imported before numpy: it makes BLAS single-threaded, as in the
# worker processes (numpy fixes its thread count when it is first imported)
from qpbench.bench.hot_vs_cold import load_window
from qpbench.bench.results import load_results
from qpbench.bench.runner import SolveConfig, run_solve
from qpbench.sessions import WarmStarter, open_session
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
from qpbench.solvers import register_mpc_solvers, register_solvers, warm_up
from qpbench.solvers.settings import DEFAULT_SOLVERS, LEVELS, SOLVERS


def plain_loop(window, solver: str, level: str, passes: int) -> dict[str, float]:
    """Median over steps of each step's median over ``passes`` [s], cold and hot."""
    import numpy as np
    import qpsolvers

    info = SOLVERS[solver]
    settings = info.settings(LEVELS[level], 10.0)
    cold_problems = window.problems
    if info.sparse:
        from qpbench.instances.load import csc_problem

        cold_problems = [csc_problem(p) for p in window.problems]
    n = len(window.problems)
    cold = np.empty((passes, n))
    hot = np.empty((passes, n))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for p in range(passes):
            for k, problem in enumerate(cold_problems):
                start = time.perf_counter()
                qpsolvers.solve_problem(problem, solver, **settings)
                cold[p, k] = time.perf_counter() - start
            session = open_session(solver, window.problems[0], settings)
            starter = WarmStarter(DEFAULT_WARM_MODE, window.layout)
            previous = None
            for k, problem in enumerate(window.problems):
                solution = session.solve(problem, starter(previous, problem))
                hot[p, k] = session.timing.step
                previous = solution if solution.found else None
            session.close()
    return {
        "cold": float(np.median(np.median(cold, axis=0))),
        "hot": float(np.median(np.median(hot, axis=0))),
    }


def product(scenario_dir: Path, steps: list[int], solver: str, level: str, passes: int) -> dict:
    """The same medians from ``qpbench solve`` (its rows' ``runtime``) [s]."""
    with tempfile.TemporaryDirectory() as out:
        config = SolveConfig(
            dirs=(scenario_dir.parent,),
            solvers=(solver,),
            settings=(level,),
            starts=("cold", "hot"),
            repeats=passes,
            out=Path(out),
            windows=((scenario_dir.name, steps[0], steps[-1]),),
            progress=False,
        )
        summary = run_solve(config)
        if summary.exit_status != 0:
            raise SystemExit(f"qpbench solve failed: {summary.line()}")
        df = load_results(out)
    df = df[df.scenario == scenario_dir.name]
    return {s: float(statistics.median(df[df.start == s].runtime)) for s in ("cold", "hot")}


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario_dir", type=Path, help="DUMP/<scenario> directory")
    parser.add_argument("--solvers", nargs="+", default=list(DEFAULT_SOLVERS))
    parser.add_argument("--level", default="high", choices=list(LEVELS))
    parser.add_argument("--first", type=int, default=None)
    parser.add_argument("--count", type=int, default=150)
    parser.add_argument("--passes", type=int, default=3)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    register_solvers()
    register_mpc_solvers()
    warm_up()
    window = load_window(args.scenario_dir, args.first, args.count)
    print(
        f"steps {window.steps[0]}-{window.steps[-1]} of {args.scenario_dir.name}, "
        f"level {args.level}, {args.passes} passes; medians in ms"
    )
    print(
        f"{'solver':<10} {'start':<5} {'product':>9} {'plain':>9} {'ratio':>6}   "
        f"{'hot/cold product':>16} {'hot/cold plain':>14}"
    )
    for solver in args.solvers:
        mine = product(args.scenario_dir, window.steps, solver, args.level, args.passes)
        plain = plain_loop(window, solver, args.level, args.passes)
        for start in ("cold", "hot"):
            tail = ""
            if start == "hot":
                tail = (
                    f"   {mine['hot'] / mine['cold']:>16.2f} {plain['hot'] / plain['cold']:>14.2f}"
                )
            print(
                f"{solver:<10} {start:<5} {1e3 * mine[start]:>9.3f} {1e3 * plain[start]:>9.3f} "
                f"{mine[start] / plain[start]:>6.2f}{tail}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
