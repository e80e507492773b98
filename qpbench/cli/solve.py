"""``qpbench solve DIR...``: every instance × solver × settings level × start."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import (
    MAX_REPEATS,
    add_results_options,
    add_time_limit_option,
    int_up_to,
    positive_int,
    positive_seconds,
    unique,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.bench.runner import (
        DEFAULT_REFERENCE_TIME_LIMIT,
        DEFAULT_REPEATS,
        DEFAULT_STARTS,
        DEFAULT_TIME_LIMIT,
        STARTS,
        WARM_MODES,
    )
    from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
    from qpbench.solvers.settings import DEFAULT_SOLVERS, LEVELS, SOLVERS

    p = sub.add_parser(
        "solve",
        help="solve stored instances with many solvers",
        description="Benchmark QP solvers on dumped RHC instances.",
    )
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="dump directories")
    p.add_argument(
        "--solvers",
        nargs="+",
        default=list(DEFAULT_SOLVERS),
        metavar="S",
        help=(
            f"solvers (default: {' '.join(DEFAULT_SOLVERS)}; on request: "
            f"{' '.join(n for n in SOLVERS if n not in DEFAULT_SOLVERS)}, the mpc extra); "
            "also [name=]module:function "
            "or [name=]file.py:function for a qpsolvers-style solve function"
        ),
    )
    p.add_argument(
        "--settings",
        nargs="+",
        default=list(LEVELS),
        metavar="L",
        help=f"settings levels (default: {' '.join(LEVELS)})",
    )
    p.add_argument(
        "--start",
        nargs="+",
        default=list(DEFAULT_STARTS),
        metavar="START",
        help=(
            f"start modes among {' '.join(STARTS)} (default: {' '.join(DEFAULT_STARTS)}); "
            "hot runs each scenario's steps in order through one solver session, "
            "paced does the same with each step started at the next tick of its deadline τ"
        ),
    )
    p.add_argument(
        "--warm-mode",
        choices=WARM_MODES,
        default=DEFAULT_WARM_MODE,
        help="warm start of the hot rows: the previous solution shifted one step along "
        f"the horizon, or as it is (default: {DEFAULT_WARM_MODE})",
    )
    p.add_argument(
        "--repeats",
        type=int_up_to(MAX_REPEATS),
        default=DEFAULT_REPEATS,
        metavar="R",
        help="passes over each chain of steps, no warm-up; a row's runtime is the median "
        f"of its step over the passes (default {DEFAULT_REPEATS})",
    )
    p.add_argument(
        "--time-limit-taus",
        type=positive_seconds,
        metavar="K",
        help="also limit each call to K deadlines τ of its chain (a step that late has "
        "failed the loop); the rows record the limit that applied",
    )
    p.add_argument(
        "--tau",
        type=positive_seconds,
        metavar="SECONDS",
        help="deadline τ of the steps whose files carry none (your own QPs), in s; "
        "without any τ the deadline columns say n/a",
    )
    add_results_options(p)
    add_time_limit_option(p, DEFAULT_TIME_LIMIT, "solver call")
    p.add_argument(
        "--reference-time-limit",
        type=positive_seconds,
        default=DEFAULT_REFERENCE_TIME_LIMIT,
        metavar="S",
        help=f"limit on each reference solve, in s (default {DEFAULT_REFERENCE_TIME_LIMIT:g})",
    )
    p.add_argument(
        "--max-steps",
        type=positive_int,
        metavar="K",
        help="first K steps only",
    )
    p.add_argument(
        "--formulations",
        nargs="+",
        default=["condensed"],
        choices=["condensed", "sparse"],
        metavar="F",
        help="instance files: condensed (10, step_N.npz) and/or sparse (9, step_N.sparse.npz)"
        " (default: condensed)",
    )
    p.add_argument(
        "--tuned",
        type=Path,
        metavar="FILE",
        help="settings file of the tuned level (written by qpbench tune); with "
        "--settings ... tuned and no FILE: problems/tuned.json",
    )
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Parse into a :class:`~qpbench.bench.runner.SolveConfig`, run, print the summary."""
    from qpbench.bench.runner import SolveConfig, run_solve, split_list
    from qpbench.solvers.settings import TUNED
    from qpbench.solvers.settings_file import DEFAULT_TUNED_FILE, read_settings_file

    cmd = "qpbench solve"
    settings = tuple(unique("--settings", split_list(args.settings), cmd))
    extra = ()
    if args.tuned is not None or TUNED in settings:
        extra = (read_settings_file(args.tuned or DEFAULT_TUNED_FILE),)
    config = SolveConfig(
        dirs=tuple(unique("DIR", args.dirs, cmd)),
        solvers=tuple(unique("--solvers", split_list(args.solvers), cmd)),
        settings=settings,
        starts=tuple(unique("--start", split_list(args.start), cmd)),
        repeats=args.repeats,
        out=args.out,
        time_limit=args.time_limit,
        reference_time_limit=args.reference_time_limit,
        max_steps=args.max_steps,
        progress=not args.no_progress,
        formulations=tuple(unique("--formulations", args.formulations, cmd)),
        warm_mode=args.warm_mode,
        tau=args.tau,
        time_limit_taus=args.time_limit_taus,
        extra_levels=extra,
    )
    config.validate()  # before a cluster is started
    with cluster_session(args, "solve") as address:
        summary = run_solve(replace(config, cluster=address, workers=args.workers))
    for name, reason in summary.skipped_solvers:
        print(f"qpbench solve: skipping solver {name}: {reason}", file=sys.stderr)
    if summary.nothing_to_run:
        print("qpbench solve: no requested solver is installed", file=sys.stderr)
    else:
        for name, reason in summary.invalid:
            print(f"qpbench solve: skipped {name}: {reason}", file=sys.stderr)
        print(summary.line())
    return summary.exit_status
