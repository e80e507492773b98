"""``qpbench export DIR... --format qps|mat [--out OUT]``.

Register with :func:`add_parser` on the main CLI's subparsers. Exit status 0
when every instance was exported, 2 when some were skipped as invalid (one
line each on stderr) or the input is unusable.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from qpbench.errors import EXIT_BAD_INPUT

from .run import FORMATS, ExportConfig, export_instances


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``export`` subcommand (``set_defaults(func=run)``)."""
    p = subparsers.add_parser(
        "export",
        help="write dumped instances as QPS or Maros-Meszaros .mat files",
        description=(
            "Write each <scenario>/step_NNNNN.npz of the dump folders as "
            "OUT/<scenario>/step_NNNNN.qps or .mat, with OUT/manifest.json."
        ),
    )
    p.add_argument(
        "dirs",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="dump root (holding <scenario>/ folders) or one scenario folder",
    )
    p.add_argument("--format", choices=FORMATS, required=True, help="output format")
    p.add_argument(
        "--out", type=Path, default=Path("exports"), help="output root (default: exports)"
    )
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=0,
        help="worker processes (default 0: one per core, at most 2)",
    )
    p.set_defaults(func=run)


def _jobs(text: str) -> int:
    """argparse type of ``--jobs``: a whole number, 0 <= K <= 1024."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= 1024:
        raise argparse.ArgumentTypeError(f"expected a whole number in 0..1024, got {value}")
    return value


def run(args: argparse.Namespace) -> int:
    """Export, print a summary line (and one line per skipped file on stderr)."""
    dirs = []
    for d in args.dirs:
        if any(d.resolve() == e.resolve() for e in dirs):
            print(f"qpbench export: note: DIR: duplicate {str(d)!r} removed", file=sys.stderr)
        else:
            dirs.append(d)
    config = ExportConfig(inputs=tuple(dirs), format=args.format, out=args.out, jobs=args.jobs)
    summary = export_instances(config)
    for item in summary.skipped:
        print(f"qpbench export: skipped {item.source}: {item.reason}", file=sys.stderr)
    print(
        f"exported {len(summary.exported)} instances as {summary.format} to {summary.out} "
        f"in {summary.seconds:.2f} s ({summary.rate:.0f} files/s); "
        f"skipped {len(summary.skipped)}; manifest {summary.manifest}"
    )
    return EXIT_BAD_INPUT if summary.skipped else 0
