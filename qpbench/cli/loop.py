"""``qpbench loop [SCENARIO...]``: each solver config in the closed loop, side by side."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import add_closed_loop_options, add_results_options, unique
from qpbench.errors import EXIT_FAILED, EXIT_OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.loop.compare import CONFIGS, DEFAULT_SCENARIOS

    p = sub.add_parser("loop", help="each solver in the closed loop")
    p.add_argument(
        "scenarios", nargs="*", default=list(DEFAULT_SCENARIOS), help="scenario names or paths"
    )
    p.add_argument(
        "--configs",
        nargs="+",
        default=list(CONFIGS),
        help=f"loop configs (default: all of {', '.join(CONFIGS)})",
    )
    p.add_argument(
        "--tuned",
        type=Path,
        metavar="FILE",
        help="also run <solver>-tuned configs with the options of this settings file "
        "(written by qpbench tune, e.g. problems/tuned.json)",
    )
    add_results_options(p)
    add_closed_loop_options(p)
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the loops; print the summary; status 1 if a run did not finish."""
    from qpbench.loop.compare import CONFIGS, LoopRunConfig, installed_configs, run_loops
    from qpbench.model.scenario import load_scenario

    args.scenarios = unique("SCENARIO", args.scenarios, "qpbench loop")
    args.configs = unique("--configs", args.configs, "qpbench loop")
    for name in args.scenarios:  # bad input before a cluster is started
        load_scenario(name)
    configs = list(args.configs)
    if args.tuned is not None:
        from qpbench.loop.compare import register_configs, tuned_configs
        from qpbench.solvers.settings_file import read_settings_file

        extra = tuned_configs(read_settings_file(args.tuned))
        register_configs(extra)
        configs += [c.name for c in extra if c.name not in configs]
    args.configs = configs
    known = [CONFIGS[c] for c in args.configs if c in CONFIGS]  # unknown: run_loops says so
    for name, reason in installed_configs(known)[1]:
        print(f"qpbench loop: skipping config {name}: {reason}", file=sys.stderr)
    with cluster_session(args, "loop") as address:
        table = run_loops(
            LoopRunConfig(
                scenarios=tuple(args.scenarios),
                configs=tuple(args.configs),
                out=args.out,
                time_limit=args.time_limit,
                stop=args.stop,
                force=args.force,
                progress=not args.no_progress,
                cluster=address,
                workers=args.workers,
            )
        )
    shown = table[["scenario", "config", "status", "msre", "recovery_time", "failed_steps"]]
    print(shown.to_string(index=False))
    return EXIT_OK if (table.status == "ok").all() else EXIT_FAILED
