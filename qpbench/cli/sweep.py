"""``qpbench sweep SWEEP.toml``: a grid of scenarios, each in closed loop with each config."""

from __future__ import annotations

import argparse

from qpbench.cli.cluster_options import add_cluster_arguments, cluster_session
from qpbench.cli.common import add_closed_loop_options, add_results_options, unique
from qpbench.errors import EXIT_FAILED, EXIT_OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    from qpbench.loop.compare import CONFIGS

    p = sub.add_parser(
        "sweep",
        help="closed loop over a grid of scenario parameters",
        description=(
            "Run a sweep file (a scenario file whose fields may be lists; the grid is "
            "their product) in closed loop with each loop config; results go to "
            "OUT/sweep/<name>/summary.csv."
        ),
    )
    p.add_argument("sweep", help="sweep file, or the name of one in problems/sweeps/")
    p.add_argument(
        "--configs",
        nargs="+",
        metavar="C",
        help=f"loop configs (default: the file's [sweep] configs); known: {', '.join(CONFIGS)}",
    )
    add_results_options(p)
    add_closed_loop_options(p)
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the sweep; print where the summary is; status 1 if a run did not finish."""
    from qpbench.loop.sweep import (
        SUMMARY,
        SweepConfig,
        check_configs,
        load_sweep,
        run_sweep,
        sweep_folder,
    )

    sweep = load_sweep(args.sweep)  # bad input before a cluster is started
    if args.configs:
        args.configs = unique("--configs", args.configs, "qpbench sweep")
        check_configs(args.configs)
    configs = tuple(args.configs or sweep.configs)
    print(
        f"qpbench sweep {sweep.name}: {len(sweep.points)} grid points x {len(configs)} configs"
        + (f" ({len(sweep.dropped)} points with Nu > N dropped)" if sweep.dropped else ""),
        flush=True,
    )
    with cluster_session(args, "sweep") as address:
        table = run_sweep(
            SweepConfig(
                sweep=args.sweep,
                configs=configs,
                out=args.out,
                time_limit=args.time_limit,
                stop=args.stop,
                force=args.force,
                progress=not args.no_progress,
                cluster=address,
                workers=args.workers,
            )
        )
    shown = [c for c in (*sweep.columns, "config", "status", "msre", "time_p99", "deadline_misses")]
    print(table[[c for c in shown if c in table.columns]].to_string(index=False))
    print(f"summary: {sweep_folder(args.out, sweep.name) / SUMMARY}")
    return EXIT_OK if (table.status == "ok").all() else EXIT_FAILED
