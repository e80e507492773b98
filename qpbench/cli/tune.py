"""``qpbench tune DIR... --out DIR``: grid search of 1-3 parameters per solver."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import MAX_REPEATS, add_time_limit_option, int_up_to


def _window(text: str) -> tuple[str, int, int]:
    """``SCENARIO:FIRST-LAST`` -> (scenario, first, last)."""
    scenario, _, span = text.rpartition(":")
    try:
        first, last = (int(v) for v in span.split("-"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not SCENARIO:FIRST-LAST") from exc
    if not scenario or first < 0 or last < first:
        raise argparse.ArgumentTypeError(f"{text!r} is not SCENARIO:FIRST-LAST")
    return scenario, first, last


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.bench.tune import SEARCH, TUNE_TIME_LIMIT

    p = sub.add_parser(
        "tune",
        help="choose a tuned level by grid search on training steps",
        description=(
            "Run each solver's grid of main parameters hot at the high tolerance on the "
            "training steps (resumable: rows in OUT/results.parquet are kept), choose "
            "per solver, write OUT/tuned.json for `solve --tuned` and `loop --tuned`."
        ),
    )
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="dump directories")
    p.add_argument("--solvers", nargs="+", default=list(SEARCH), choices=list(SEARCH), metavar="S")
    p.add_argument(
        "--window",
        nargs="+",
        type=_window,
        default=[],
        metavar="SCENARIO:A-B",
        help="training steps A..B of a scenario (others: every step)",
    )
    p.add_argument("--repeats", type=int_up_to(MAX_REPEATS), default=1, metavar="R")
    p.add_argument("--out", type=Path, default=Path("tune"), help="results directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_time_limit_option(p, TUNE_TIME_LIMIT, "solver call (a candidate that slow has lost)")
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the search and print the chosen options."""
    from qpbench.bench.runner import SolveConfig
    from qpbench.bench.tune import TuneConfig, run_tune

    solve = SolveConfig(
        dirs=tuple(args.dirs),
        repeats=args.repeats,
        time_limit=args.time_limit,
        out=args.out,
        windows=tuple(args.window),
        progress=not args.no_progress,
    )
    config = TuneConfig(solve=solve, solvers=tuple(args.solvers))
    config.validate()
    with cluster_session(args, "tune") as address:
        result = run_tune(
            replace(config, solve=replace(solve, cluster=address, workers=args.workers))
        )
    if result.path is None:  # interrupted: nothing chosen, nothing written
        return result.summaries[-1].exit_status if result.summaries else 130
    for solver in config.solvers:
        chosen = result.level.solver_options.get(solver) or "defaults"
        print(f"{solver}: {chosen}")
    print(f"wrote {result.path}")
    return 0
