"""Finding the instance files of dump directories.

A dump directory holds ``<scenario>/step_NNNNN.npz`` files and a
``<scenario>/manifest.json``. This module finds the files and names them
(``fig1/step_00012.npz``, relative to the dump directory); reading and
validating one file is :func:`qpbench.instances.format.read_instance`.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import qpsolvers

from qpbench.errors import InstanceError

logger = logging.getLogger(__name__)

#: Condensed (10) step files: the instance format, qpsolvers' ``Problem.save``
#: (``step_00012.npz``), or the Maros-Meszaros ``.mat`` layout of the exports
#: (``step_00012.mat``).
STEP_PATTERN = re.compile(r"step_(\d+)\.(?:npz|mat)$")
#: Sparse (9) files beside the dense ones: ``step_00012.sparse.npz``.
SPARSE_PATTERN = re.compile(r"step_(\d+)\.sparse\.npz$")
_PATTERNS = {"condensed": STEP_PATTERN, "sparse": SPARSE_PATTERN}
#: The largest step number a results table stores (int64).
MAX_STEP = 2**63 - 1


@dataclass(frozen=True)
class InstanceRef:
    """Where an instance file is and what the results call it.

    Attributes
    ----------
    path
        Absolute path of the ``.npz`` file.
    name
        Path relative to the dump directory, POSIX style, e.g.
        ``fig1/step_00012.npz`` (the ``instance`` column).
    scenario
        Name of the scenario directory.
    step
        Step index from the file name.
    dump_dir
        The dump directory it came from.
    formulation
        ``condensed`` (the QP (10), ``step_NNNNN.npz``) or ``sparse`` (the
        scheme (9), ``step_NNNNN.sparse.npz``).
    """

    path: Path
    name: str
    scenario: str
    step: int
    dump_dir: Path
    formulation: str = "condensed"


def discover(dump_dir: Path, formulations: tuple[str, ...] = ("condensed",)) -> list[InstanceRef]:
    """List the step files of a dump directory, sorted by scenario and step.

    ``dump_dir`` may also be one scenario directory (holding the step files
    directly); names are then still ``<scenario>/step_NNNNN.npz``.

    Parameters
    ----------
    dump_dir
        A directory written by ``qpbench dump``.
    formulations
        Which files to list: ``condensed`` (default), ``sparse``, or both.

    Returns
    -------
    :
        The instance files found (possibly none).
    """
    dump_dir = Path(dump_dir).resolve()
    patterns = [_PATTERNS[f] for f in formulations]
    if any(pat.search(p.name) for p in dump_dir.glob("step_*") for pat in patterns):
        scenario_dirs = [dump_dir]
        root = dump_dir.parent
    else:
        scenario_dirs = sorted(p for p in dump_dir.iterdir() if p.is_dir())
        root = dump_dir
    refs: list[InstanceRef] = []
    for sdir in scenario_dirs:
        for path in sorted(sdir.glob("step_*")):
            for formulation in formulations:
                match = _PATTERNS[formulation].search(path.name)
                if match is None:
                    continue
                refs.append(
                    InstanceRef(
                        path=path,
                        name=path.relative_to(root).as_posix(),
                        scenario=sdir.name,
                        step=int(match.group(1)),
                        dump_dir=root,
                        formulation=formulation,
                    )
                )
    refs.sort(key=lambda r: (r.scenario, r.step, r.formulation))
    return refs


def manifest_hashes(scenario_dir: Path) -> dict[str, str]:
    """File name → sha256 from a scenario's ``manifest.json``, if it lists them.

    Accepts ``"files"`` as a list of ``{"name", "sha256"}`` objects or as a
    ``{name: sha256}`` mapping. No ``manifest.json`` (a folder of one's own QPs),
    or one without ``"files"``, gives an empty dict: nothing to check against.

    Raises
    ------
    InstanceError
        Naming ``manifest.json``, if it is unreadable, not JSON, not a JSON
        object, or its ``"files"`` is neither a list nor an object: the files
        beside it cannot be checked, and are skipped rather than run unchecked.
    """
    path = Path(scenario_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_bytes())
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise InstanceError(path, f"unreadable: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise InstanceError(path, f"not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise InstanceError(path, f"not a JSON object (a {type(manifest).__name__})")
    files = manifest.get("files")
    if files is not None and not isinstance(files, dict | list):
        raise InstanceError(path, "'files' is neither a list nor an object")
    out: dict[str, str] = {}
    if isinstance(files, dict):
        out = {str(k): str(v) for k, v in files.items() if isinstance(v, str)}
    elif isinstance(files, list):
        for item in files:
            if isinstance(item, dict) and "name" in item and "sha256" in item:
                out[Path(str(item["name"])).name] = str(item["sha256"])
    return out


def sizes(problem: qpsolvers.Problem) -> tuple[int, int, int]:
    """Number of variables, equality and inequality constraints."""
    n = int(problem.q.shape[0])
    n_eq = 0 if problem.A is None else int(problem.A.shape[0])
    n_ineq = 0 if problem.G is None else int(problem.G.shape[0])
    return n, n_eq, n_ineq
