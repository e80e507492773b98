"""``qpbench beyond``: every solver and level on the dense Maros-Meszaros subset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import (
    add_results_options,
    add_time_limit_option,
    positive_int,
    unique,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.bench.beyond import DEFAULT_TIME_LIMIT
    from qpbench.instances.dense_sets import DENSE_DIR
    from qpbench.solvers.settings import LEVELS, SOLVERS

    p = sub.add_parser(
        "beyond",
        help="the solvers beyond RHC: the dense Maros-Meszaros subset",
        description="Run every solver at every settings level on the dense subset of "
        "Maros-Meszaros (62 problems); rows go to OUT/beyond/results.parquet.",
    )
    add_results_options(p)
    p.add_argument(
        "--problems",
        type=Path,
        default=DENSE_DIR,
        metavar="DIR",
        help="folder of Maros-Meszaros .mat files (default: problems/maros_meszaros_dense)",
    )
    p.add_argument("--levels", nargs="+", default=list(LEVELS), metavar="L", help="settings levels")
    p.add_argument(
        "--solvers",
        nargs="+",
        default=list(SOLVERS),
        metavar="S",
        help="solvers (default: the settings table; not installed ones are skipped)",
    )
    add_time_limit_option(p, DEFAULT_TIME_LIMIT, "solve")
    p.add_argument("--only", nargs="+", default=[], metavar="NAME", help="these problems only")
    p.add_argument(
        "--max-size",
        type=positive_int,
        metavar="K",
        help="only the problems with n + constraints <= K",
    )
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Parse into a :class:`~qpbench.bench.beyond.BeyondConfig`, run, print the summary."""
    from qpbench.bench.beyond import BeyondConfig, run_beyond
    from qpbench.bench.runner import split_list

    cmd = "qpbench beyond"

    with cluster_session(args, "beyond") as address:
        summary = run_beyond(
            BeyondConfig(
                problems=args.problems,
                out=args.out,
                levels=tuple(unique("--levels", split_list(args.levels), cmd)),
                solvers=tuple(unique("--solvers", split_list(args.solvers), cmd)),
                time_limit=args.time_limit,
                workers=args.workers or 1,
                cluster=address,
                only=tuple(unique("--only", split_list(args.only), cmd)),
                max_size=args.max_size,
                progress=not args.no_progress,
            )
        )
    for name, reason in summary.skipped_solvers:
        print(f"qpbench beyond: skipping solver {name}: {reason}", file=sys.stderr)
    if summary.nothing_to_run:
        print("qpbench beyond: no requested solver is installed", file=sys.stderr)
    else:
        print(summary.line())
    return summary.exit_status
