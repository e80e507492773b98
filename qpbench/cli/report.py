"""``qpbench report [RESULTS...] [--out DIR]``: the Markdown report with figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from qpbench.cli.common import positive_number, unique
from qpbench.errors import EXIT_OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.report.stats import SHIFT

    p = sub.add_parser("report", help="write the Markdown report with figures")
    p.add_argument(
        "results",
        nargs="*",
        type=Path,
        default=[Path("results")],
        metavar="RESULTS",
        help="results directories (default: results)",
    )
    p.add_argument(
        "--out",
        type=Path,
        help="output directory (default: the first RESULTS/report; the committed example "
        "report is regenerated with --out reports)",
    )
    p.add_argument(
        "--shift",
        type=positive_number,
        default=SHIFT,
        metavar="S",
        help=f"shift of the shifted geometric mean, in s (default {SHIFT:g})",
    )
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report; print its path."""
    from qpbench.report import ReportConfig, build_report

    results = tuple(unique("RESULTS", args.results, "qpbench report"))
    path = build_report(
        ReportConfig(
            results=results,
            out=args.out if args.out is not None else results[0] / "report",
            shift=args.shift,
            figures=not args.no_figures,
        )
    )
    print(f"qpbench report: wrote {path}")
    return EXIT_OK
