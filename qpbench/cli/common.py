"""Helpers shared by the subcommand modules: options, settings parsing, solver checks."""

from __future__ import annotations

import argparse
import ast
import math
import re
from collections.abc import Callable, Sequence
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
        key = key.strip()
        if _NUMERIC_SETTING.search(key) and not _is_number_or_flag(value):
            raise UsageError(
                f"--set {key}: expected a finite number >= 0 (or true/false), got {text!r}"
            )
        settings[key] = value
    return settings


#: Setting names that take a number: tolerances, iteration counts, time limits,
#: step sizes (``eps_abs``, ``max_iter``, ``time_limit``, ``rho``, ...).
_NUMERIC_SETTING = re.compile(r"(eps|tol|iter|time|limit|rho|sigma|alpha|gamma|lambda|step)", re.I)


def _is_number_or_flag(value: Any) -> bool:
    """A finite number >= 0, or a boolean (``adaptive_rho=false`` is an on/off switch)."""
    if isinstance(value, bool):
        return True
    return isinstance(value, int | float) and math.isfinite(value) and value >= 0


#: The largest number of seconds an option takes (about 11.6 days): beyond, a
#: time limit or a run length is a typo, and Python's timers overflow.
MAX_SECONDS = 1e6
#: The largest count an option takes (repeats, workers, steps, ...).
MAX_COUNT = 10**9


def positive_seconds(text: str, maximum: float = MAX_SECONDS) -> float:
    """argparse type: a finite number of seconds, 0 < value <= ``maximum``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text}")
    if value > maximum:
        raise argparse.ArgumentTypeError(f"expected at most {maximum:g} s, got {text}")
    return value


def positive_number(text: str) -> float:
    """argparse type: a finite number > 0 and <= :data:`MAX_SECONDS` (a factor, a shift)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(
            f"expected a finite number in (0, {MAX_SECONDS:g}], got {text}"
        )
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer, 1 <= value <= :data:`MAX_COUNT`."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 1 <= value <= MAX_COUNT:
        raise argparse.ArgumentTypeError(f"expected a whole number in 1..{MAX_COUNT}, got {value}")
    return value


def int_up_to(maximum: int) -> Callable[[str], int]:
    """argparse type: an integer, 1 <= value <= ``maximum`` (workers, repeats)."""

    def parse(text: str) -> int:
        value = positive_int(text)
        if value > maximum:
            raise argparse.ArgumentTypeError(
                f"expected a whole number in 1..{maximum}, got {value}"
            )
        return value

    return parse


#: The most worker processes ``--workers`` starts.
MAX_WORKERS = 256
#: The most passes ``--repeats`` makes over each chain.
MAX_REPEATS = 1000


def unique(option: str, values: Sequence[Any], command: str = "qpbench") -> list[Any]:
    """``values`` without repeats (first kept); a note on stderr names each one removed.

    Paths are compared resolved, so ``d`` and ``./d`` are one folder.
    """
    import sys

    out: list[Any] = []
    seen: set[Any] = set()
    for v in values:
        key = v.resolve() if isinstance(v, Path) else v
        if key in seen:
            print(f"{command}: note: {option}: duplicate {str(v)!r} removed", file=sys.stderr)
        else:
            seen.add(key)
            out.append(v)
    return out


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
