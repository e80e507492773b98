"""``qpbench all``: dump, solve, closed loop and report in one command."""

from __future__ import annotations

import argparse
from pathlib import Path

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import add_results_options


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = sub.add_parser("all", help="dump, solve, loop and report in one go")
    p.add_argument("--quick", action="store_true", help="short runs: a first look")
    p.add_argument(
        "--full",
        action="store_true",
        help="the whole dense Maros-Meszaros benchmark (qpbench beyond: every problem "
        "and level, the longest stage: about 20 min with --workers 2), not only its small "
        "problems at high",
    )
    add_results_options(p, bars="bars")
    p.set_defaults(out=None)  # results/, or results/quick with --quick
    p.add_argument(
        "--report",
        type=Path,
        help="report directory (default: OUT/report; the committed example report is "
        "regenerated with --report reports)",
    )
    p.add_argument(
        "--no-figures", action="store_true", help="report tables only (about half its time)"
    )
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the whole pipeline, printing one line per stage."""
    from qpbench.pipeline import FULL, QUICK, AllConfig, default_out, run_all

    out = args.out if args.out is not None else default_out(args.quick)
    report_dir = args.report if args.report is not None else out / "report"

    print("qpbench all: loading the solvers (the first run compiles the RNN kernel)", flush=True)
    with cluster_session(args, "all") as address:
        return run_all(
            AllConfig(
                plan=QUICK if args.quick else FULL,
                out=out,
                report_dir=report_dir,
                progress=not args.no_progress,
                say=lambda line: print(line, flush=True),
                cluster=address,
                workers=args.workers,
                full=args.full,
                figures=not args.no_figures,
            )
        )
