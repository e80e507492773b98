"""What made a result: package versions, the code's git commit, and run records.

Versions go into manifests and the report header. Each command that writes into a
results directory (``qpbench solve``, ``loop``, ``sweep``, ``beyond``) appends one
line to its ``runs.jsonl`` (:func:`record_run`): the command, when it started, the
qpbench version and the git commit of the code that ran. The report header lists
the commits found there, so a report made later, or by other code, still says which
code computed its numbers.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import platform
import subprocess
from collections.abc import Iterable, Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

#: File of run records in a results directory (JSON lines).
RUNS_FILE = "runs.jsonl"
#: What a run's results depend on in a checkout: the package and the problem files
#: (scenarios, sweeps, test sets). Changes elsewhere (reports, notes) do not count.
CODE_DIRS = (Path(__file__).resolve().parent, Path(__file__).resolve().parents[1] / "problems")

#: Packages whose versions go into manifests and reports.
VERSIONED_PACKAGES = (
    "qpbench",
    "numpy",
    "scipy",
    "qpsolvers",
    "osqp",
    "clarabel",
    "proxsuite",
    "piqp",
    "daqp",
    "quadprog",
    "cvxpy",
    "numba",
    # the optional ``mpc`` extra: HPIPM and qpOASES through casadi, QPALM, HiGHS
    "casadi",
    "qpalm",
    "highspy",
)


def package_versions(names: Iterable[str] = VERSIONED_PACKAGES) -> dict[str, str]:
    """Installed versions of ``names`` (``"not installed"`` where missing)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _changed_paths(porcelain: str) -> list[str]:
    """Paths of ``git status --porcelain -z`` output, relative to the repository root.

    A rename or copy entry lists the new and the old path; both are returned.
    """
    paths: list[str] = []
    fields = porcelain.split("\0")
    i = 0
    while i < len(fields):
        entry = fields[i]
        i += 1
        if len(entry) < 4:
            continue
        paths.append(entry[3:])
        if entry[0] in "RC" and i < len(fields):
            paths.append(fields[i])
            i += 1
    return paths


def _is_under(path: Path, folders: Sequence[Path]) -> bool:
    return any(path == folder or folder in path.parents for folder in folders)


def git_commit(where: Path | None = None, code: Sequence[Path] | None = None) -> str:
    """The commit of the qpbench checkout, and whether its code has uncommitted changes.

    This is the one git-state rule of the project: the report header and every run
    record use it. Only tracked files under the code folders count, so results,
    reports and notes that a run writes or a user edits never make the code "dirty".

    Parameters
    ----------
    where
        A folder of the checkout to describe (default: the qpbench source tree).
    code
        The folders whose changes count (default: :data:`CODE_DIRS` for the qpbench
        source tree, the whole checkout for another ``where``).

    Returns
    -------
    :
        ``"<sha>"``, ``"<sha> (with uncommitted changes)"`` or ``"unknown"``
        (not a git checkout, or git missing).
    """
    here = Path(__file__).resolve().parent if where is None else Path(where)
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD", "--show-toplevel"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
        if sha.returncode != 0:
            return "unknown"
        commit, top = sha.stdout.split("\n")[:2]
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "-z", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError, ValueError):
        return "unknown"
    if dirty.returncode != 0:
        return f"{commit} (uncommitted changes unknown: git status failed)"
    root = Path(top).resolve()
    if code is None:
        code = CODE_DIRS if where is None else (root,)
    keep = [Path(folder).resolve() for folder in code]
    changed = [p for p in _changed_paths(dirty.stdout) if _is_under(root / p, keep)]
    return f"{commit} (with uncommitted changes)" if changed else commit


def record_run(folder: Path | str, command: str) -> None:
    """Append this run's record to ``folder/runs.jsonl`` (``folder`` is created).

    Parameters
    ----------
    folder
        The results directory.
    command
        What runs, e.g. ``"qpbench solve"``.

    A record that cannot be written (a read-only folder) is logged, not raised:
    the results matter more than their provenance.
    """
    folder = Path(folder)
    record = {
        "started": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": command,
        "qpbench": package_versions(["qpbench"])["qpbench"],
        "commit": git_commit(),
    }
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / RUNS_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")
    except OSError as exc:
        logger.warning("%s: run record not written: %s", folder / RUNS_FILE, exc)


def read_runs(folder: Path | str) -> list[dict[str, Any]]:
    """The run records of ``folder`` (oldest first; unreadable lines skipped)."""
    try:
        text = (Path(folder) / RUNS_FILE).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    runs = []
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            runs.append(record)
    return runs


#: Result files of a results directory whose age says whether they predate its records.
RESULT_FILES = ("results.parquet", "loop/summary.csv")


def _unrecorded(folder: Path, runs: list[dict[str, Any]]) -> bool:
    """Whether ``folder`` holds results written before its first run record."""
    starts = []
    for run in runs:
        try:
            starts.append(dt.datetime.fromisoformat(str(run["started"])).timestamp())
        except (KeyError, ValueError):
            continue
    first = min(starts) if starts else None
    for name in RESULT_FILES:
        try:
            written = (folder / name).stat().st_mtime
        except OSError:
            continue
        if first is None or written < first - 1.0:
            return True
    return False


def describe_runs(folders: Sequence[Path | str]) -> str:
    """The commits that made the results in ``folders``, for the report header.

    ``"<sha> (solve, loop; 3 runs)"`` per commit; results written before a folder's
    first record (or without any) add ``"earlier results: not recorded"``.
    """
    by_commit: dict[str, list[str]] = {}
    unrecorded = False
    for folder in folders:
        runs = read_runs(folder)
        unrecorded |= _unrecorded(Path(folder), runs)
        for run in runs:
            commands = by_commit.setdefault(str(run.get("commit", "unknown")), [])
            commands.append(str(run.get("command", "?")).removeprefix("qpbench "))
    parts = []
    for commit, commands in by_commit.items():
        kinds = ", ".join(dict.fromkeys(commands))
        n = len(commands)
        parts.append(f"{commit} ({kinds}; {n} run{'s' if n != 1 else ''})")
    if unrecorded or not parts:
        parts.append("earlier results: not recorded" if parts else "not recorded")
    return "; ".join(parts)
