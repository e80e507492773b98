"""Settings files: a level's per-solver options, as ``qpbench tune`` writes them.

Format (JSON)::

    {
      "format": "qpbench-settings/1",
      "level": "tuned",
      "tolerance": 1e-09,
      "solvers": {"osqp": {"rho": 1.0}, "proxqp": {"rho": 1e-05}},
      "search": {...}
    }

``tolerance`` is ε, applied as at the anchor levels (the solver's absolute
tolerance, relative 0) and judged at; ``solvers`` gives the options set on
top of it; ``search`` records how they were chosen (free-form, not read).
``qpbench solve --tuned FILE`` and ``qpbench loop --tuned FILE`` read it.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

from qpbench.errors import QPBenchError
from qpbench.fileio import write_atomic
from qpbench.solvers.settings import LEVELS, SOLVERS, TUNED, SettingsLevel

logger = logging.getLogger(__name__)

FORMAT = "qpbench-settings/1"
#: The committed file of the ``tuned`` level, in the repository's ``problems/``.
DEFAULT_TUNED_FILE = Path(__file__).resolve().parents[2] / "problems" / "tuned.json"


class SettingsFileError(QPBenchError):
    """A settings file cannot be read: names the file and the field."""


def read_settings_file(path: Path) -> SettingsLevel:
    """The level of the settings file at ``path``.

    Raises
    ------
    SettingsFileError
        If the file is missing, not JSON, or a field is wrong.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise SettingsFileError(f"{path}: no such settings file") from exc
    except (OSError, ValueError) as exc:
        raise SettingsFileError(f"{path}: not a JSON settings file ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SettingsFileError(f"{path}: field 'format' must be {FORMAT!r}")
    name = data.get("level", TUNED)
    if not isinstance(name, str) or not name:
        raise SettingsFileError(f"{path}: field 'level' must be a non-empty string")
    if name in LEVELS:  # its options would be silently ignored for the anchor's
        raise SettingsFileError(
            f"{path}: field 'level' must not be an anchor level ({', '.join(LEVELS)})"
        )
    tol = data.get("tolerance")
    if not isinstance(tol, int | float) or not (0 < tol < 1 and math.isfinite(tol)):
        raise SettingsFileError(f"{path}: field 'tolerance' must be a number in (0, 1)")
    solvers = data.get("solvers")
    if not isinstance(solvers, dict):
        raise SettingsFileError(f"{path}: field 'solvers' must be a table")
    options: dict[str, dict[str, Any]] = {}
    for solver, params in solvers.items():
        if solver not in SOLVERS:
            raise SettingsFileError(f"{path}: field 'solvers.{solver}': unknown solver")
        if not isinstance(params, dict) or not all(
            isinstance(v, bool | int | float | str) for v in params.values()
        ):
            raise SettingsFileError(
                f"{path}: field 'solvers.{solver}' must map option names to scalars"
            )
        options[solver] = dict(params)
    return SettingsLevel(name, float(tol), float(tol), options)


def write_settings_file(path: Path, level: SettingsLevel, search: dict[str, Any]) -> None:
    """Write ``level`` (and how it was chosen, ``search``) to ``path`` atomically."""
    data = {
        "format": FORMAT,
        "level": level.name,
        "tolerance": level.eps_abs,
        "solvers": {k: dict(v) for k, v in level.solver_options.items()},
        "search": search,
    }
    write_atomic(Path(path), (json.dumps(data, indent=2, sort_keys=False) + "\n").encode())
