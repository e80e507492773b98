"""Cold qpsolvers calls vs hot sessions (shifted and unshifted) on consecutive steps.

Usage::

    qpbench dump experiment --steps 5000-5199 --stop 5.2 --every 100000 --out /tmp/exp
    python problems/bench_sessions.py /tmp/exp/experiment --level default
        [--solvers rnn osqp ...] [--first 5000] [--count 200] [--csv out.csv]

Prints one line per (solver, mode): median and p99 step time [ms], worst x error
against the reference, share of steps over τ, and the ratio of the median to
the cold median.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from qpbench.bench.hot_vs_cold import MODES, bench_window, load_window, summarize
from qpbench.solvers.settings import LEVELS, SOLVERS, runs_on


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario_dir", type=Path, help="DUMP/<scenario> directory")
    # the window holds the condensed QPs (10): every solver that runs on them
    condensed = [name for name in SOLVERS if runs_on(name, "condensed")]
    parser.add_argument("--solvers", nargs="+", default=condensed, choices=list(SOLVERS))
    parser.add_argument("--level", default="default", choices=list(LEVELS))
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    parser.add_argument("--first", type=int, default=None)
    parser.add_argument("--count", type=int, default=None)
    parser.add_argument("--time-limit", type=float, default=10.0)
    parser.add_argument("--csv", type=Path, default=None, help="per-step rows")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    window = load_window(args.scenario_dir, args.first, args.count)
    frame = bench_window(window, args.solvers, args.level, tuple(args.modes), args.time_limit)
    if args.csv is not None:
        frame.to_csv(args.csv, index=False)
    table = summarize(frame, window.tau)
    print(
        f"{args.scenario_dir.name}: steps {window.steps[0]}-{window.steps[-1]} "
        f"({len(window.steps)}), level {args.level}, tau {window.tau * 1e3:g} ms"
    )
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
