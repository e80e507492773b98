"""Helpers shared by the subcommand modules: options, settings parsing, solver checks."""

from __future__ import annotations

import argparse
import ast
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qpbench.errors import QPBenchError


class UsageError(QPBenchError):
    """A command-line argument is invalid."""


def parse_settings(items: Sequence[str] | None) -> dict[str, Any]:
    """``["eps_abs=1e-6", "mode=realtime"]`` -> ``{"eps_abs": 1e-6, "mode": "realtime"}``."""
    settings: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            value: Any = ast.literal_eval(text)
        except (ValueError, SyntaxError, MemoryError, RecursionError):
            value = text
        settings[key.strip()] = value
    return settings


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def add_results_options(p: argparse.ArgumentParser, bars: str = "bar") -> None:
    """``--out`` (the results directory) and ``--no-progress``."""
    p.add_argument("--out", type=Path, default=Path("results"), help="results directory")
    p.add_argument("--no-progress", action="store_true", help=f"no progress {bars}")


def add_time_limit_option(p: argparse.ArgumentParser, default: float, what: str) -> None:
    """``--time-limit S``: a limit in s on each ``what`` (e.g. "solver call")."""
    p.add_argument(
        "--time-limit",
        type=positive_seconds,
        default=default,
        metavar="S",
        help=f"limit on each {what}, in s (default {default:g})",
    )


def add_closed_loop_options(p: argparse.ArgumentParser) -> None:
    """Closed-loop run options (``loop``, ``sweep``): ``--stop``, ``--time-limit``, ``--force``."""
    from qpbench.loop.compare import RUN_TIME_LIMIT

    p.add_argument(
        "--stop", type=positive_seconds, help="run only the first SECONDS of each scenario"
    )
    add_time_limit_option(p, RUN_TIME_LIMIT, "closed-loop run (wall clock)")
    p.add_argument("--force", action="store_true", help="redo runs already in the summary")


def loop_solver(name: str, settings: dict[str, Any], warm_start: bool = True):
    """A :class:`~qpbench.loop.solver.LoopSolver`, checking that the solver exists."""
    import qpsolvers

    from qpbench.loop.solver import REFERENCE, LoopSolver
    from qpbench.solvers import register_solvers

    register_solvers()
    if name != REFERENCE and name not in qpsolvers.available_solvers:
        known = ", ".join([REFERENCE, *sorted(qpsolvers.available_solvers)])
        raise UsageError(f"unknown or uninstalled solver {name!r}; available: {known}")
    return LoopSolver(name=name, settings=settings, warm_start=warm_start)
