"""Command line: one module per subcommand; each parses its arguments into a config
dataclass, calls the library function of its layer and prints the outcome."""

import sys as _sys
from pathlib import Path as _Path

from qpbench.cli import signals as _signals

if _Path(_sys.argv[0]).name in ("qpbench", "__main__.py"):  # the command line itself
    _signals.note_only()  # a signal while the modules load: status 130, no traceback

from qpbench.cli.app import main

__all__ = ["main"]
