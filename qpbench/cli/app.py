"""The ``qpbench`` command: assembles the subcommands and turns errors into statuses.

Every subcommand module has ``add_parser(subparsers)`` and ``run(args) -> int``.
Bad input (a scenario or instance file, an unknown solver, a bad option, an
output folder another run holds, a full disk) ends with one line on stderr and
exit status 2; an interruption (Ctrl-C, SIGTERM, also sent to the whole
process group) with status 130, keeping what was written. Helper processes
end with their parent, however it ends (:mod:`qpbench.procs`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from collections.abc import Sequence

from qpbench.cli import all as all_cmd
from qpbench.cli import beyond, dump, loop, report, scenarios, signals, solve, sweep, tune
from qpbench.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, QPBenchError, one_line
from qpbench.export import cli as export

logger = logging.getLogger(__name__)

SUBCOMMANDS = (all_cmd, dump, solve, tune, loop, sweep, beyond, report, export, scenarios)


class _Parser(argparse.ArgumentParser):
    """argparse, with its usage errors as one line and status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(f"{self.prog}: error: {message}")


class _UsageError(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    parser = _Parser(
        prog="qpbench",
        description="RHC QPs of a Panda arm (Yang et al.) as a QP-solver benchmark.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in SUBCOMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qpbench`` console script; returns the exit status.

    Without ``argv`` (the process's own command line), the process ends here,
    with status 130 if SIGINT or SIGTERM came at any moment
    (:mod:`qpbench.cli.signals`); with ``argv`` (a call from Python), the
    signal handlers are given back as they were.
    """
    saved = None if argv is None else signals.save()
    try:
        try:
            status = _main(argv)
        finally:
            signals.note_only()
    except KeyboardInterrupt:
        signals.note_only()
        with contextlib.suppress(Exception):
            print("qpbench: interrupted; results written so far are kept", file=sys.stderr)
        status = EXIT_INTERRUPTED
    if signals.received:
        status = EXIT_INTERRUPTED
    if saved is None:
        signals.exit_process(status)
    signals.restore(saved)
    return status


def _main(argv: Sequence[str] | None) -> int:
    if signals.received:  # while the modules loaded
        print("qpbench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    signals.interrupting()
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("qpbench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except QPBenchError as exc:
        print(f"qpbench: error: {one_line(str(exc), 2000)}", file=sys.stderr)
        return exc.exit_status
    except OSError as exc:  # unwritable output folder, full disk, ...
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"qpbench: error: {one_line(f'{exc.strerror or exc}{where}', 2000)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("qpbench: interrupted; results written so far are kept", file=sys.stderr)
        return EXIT_INTERRUPTED
