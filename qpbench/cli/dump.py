"""``qpbench dump SCENARIO...``: run scenarios in closed loop and write every step's QP."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from qpbench.cli.common import (
    UsageError,
    loop_solver,
    parse_settings,
    positive_int,
    positive_seconds,
    unique,
)
from qpbench.errors import EXIT_INTERRUPTED, EXIT_OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = sub.add_parser(
        "dump",
        help="run scenarios in closed loop and write every step's QP",
        description=(
            "Run scenarios in closed loop and write every step's QP. A rerun into the "
            "same folder resumes: the step files its manifest lists are kept."
        ),
    )
    p.add_argument("scenario", nargs="+", help="scenario name (fig1, ...) or path to a .toml")
    p.add_argument("--out", type=Path, default=Path("dumps"), help="output root (default: dumps)")
    p.add_argument(
        "--solver",
        default="reference",
        help="solver in the loop (default: reference = KKT residuals <= 1e-9)",
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="solver setting")
    p.add_argument("--cold", action="store_true", help="do not warm-start the loop solver")
    p.add_argument("--every", type=positive_int, default=1, help="write every K-th step only")
    p.add_argument("--steps", help="also write the steps A-B (e.g. 195-215)")
    p.add_argument(
        "--stop",
        type=positive_seconds,
        metavar="SECONDS",
        help="run only the first SECONDS of the scenario",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--sparse",
        action="store_true",
        help="also write each RHC step's uncondensed QP (9) as step_NNNNN.sparse.npz",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Dump each scenario; print one line per scenario."""
    from qpbench.instances.dump import dump_scenario, parse_step_filter
    from qpbench.model.scenario import load_scenario

    names = unique("SCENARIO", args.scenario, "qpbench dump")
    scenarios = [load_scenario(name) for name in names]  # validate all first
    solver = loop_solver(args.solver, parse_settings(args.set), not args.cold)
    try:
        keep = parse_step_filter(args.every, args.steps)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    for scenario in scenarios:
        start = time.perf_counter()
        result = dump_scenario(
            scenario,
            args.out,
            solver,
            keep,
            progress=not args.no_progress,
            stop=args.stop,
            sparse=args.sparse,
        )
        m = result.loop.metrics
        print(
            f"{scenario.name}: {len(result.files)} instances"
            + (f" (+{len(result.sparse_files)} sparse)" if args.sparse else "")
            + f" in {result.folder} "
            f"({time.perf_counter() - start:.1f} s); MSRE {m.msre:.3e} m, "
            f"failed {m.failed_steps}, relaxed {m.relaxed_steps}, brake {m.brake_steps}"
            + ("" if result.loop.complete else " [INTERRUPTED]")
        )
        if not result.loop.complete:
            return EXIT_INTERRUPTED
    return EXIT_OK
