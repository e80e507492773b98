"""Export dumped instances to QPS or ``.mat`` files, with a manifest.

``OUT/<scenario>/step_NNNNN.qps`` (or ``.mat``) for each valid
``<scenario>/step_NNNNN.npz`` of the input dump folders, and
``OUT/manifest.json``::

    {"format": "qpbench-export/1", "export_format": "qps", "created": ...,
     "versions": {...},
     "scenarios": {"fig1": {"source": "/abs/dumps/fig1", "scenario": {...}}},
     "files": [{"file": "fig1/step_00000.qps", "source": "fig1/step_00000.npz",
                "sha256": "<sha256 of the .npz>", "scenario": "fig1", "k": 0}],
     "skipped": [{"source": "fig1/step_00003.npz", "reason": "..."}],
     "complete": true}

An invalid instance (unreadable, NaN, sha256 differing from its dump
manifest, a dump manifest that cannot be read, ...) is skipped and listed under
``skipped``; the others are exported. Every file is written under a temporary
name and renamed, so no partial file is left behind. One command at a time
writes an output folder (``OUT/.lock``, as for ``qpbench solve``). The manifest
describes the files on disk: at the end of a complete run, the
``<scenario>/step_NNNNN.<format>`` files under ``OUT`` that this run did not
write (left by an earlier export, or of an instance now skipped) are removed;
an interrupted run lists them under ``stale`` instead.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from qpsolvers import Problem

# The instance reader and dump-folder discovery: the only imports from the
# instances layer (retarget here when modules move).
from qpbench.errors import InstanceError, QPBenchError
from qpbench.fileio import FolderLock, sha256_file, write_atomic
from qpbench.instances.discovery import InstanceRef, discover, manifest_hashes
from qpbench.instances.format import read_instance
from qpbench.procs import die_with_parent
from qpbench.versions import package_versions

from .mat import write_mat
from .qps import write_qps

logger = logging.getLogger(__name__)

Format = Literal["qps", "mat"]
FORMATS: tuple[Format, ...] = ("qps", "mat")
MANIFEST = "manifest.json"
EXPORT_FORMAT = "qpbench-export/1"
_VERSIONED = ("qpbench", "numpy", "scipy", "qpsolvers", "orjson")

_WRITERS: dict[str, Callable[[Path, Problem, str], None]] = {
    "qps": lambda path, problem, name: write_qps(path, problem, name=name),
    "mat": lambda path, problem, name: write_mat(path, problem),
}


class ExportError(QPBenchError):
    """The export cannot start (no input folder, no instance, clashing names)."""


@dataclass(frozen=True)
class ExportConfig:
    """What to export and where.

    Attributes
    ----------
    inputs
        Dump roots (holding ``<scenario>/`` folders) or scenario folders.
    format
        ``"qps"`` or ``"mat"``.
    out
        Output root; ``<scenario>/step_NNNNN.<format>`` files go below it.
    jobs
        Worker processes (0: one per core, at most 2; 1: in this process).
    """

    inputs: tuple[Path, ...]
    format: Format = "qps"
    out: Path = Path("exports")
    jobs: int = 1

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ExportError(f"unknown format {self.format!r}; expected one of {FORMATS}")
        if not self.inputs:
            raise ExportError("no input folder given")
        if self.jobs < 0:
            raise ExportError(f"jobs must be >= 0, got {self.jobs}")


@dataclass(frozen=True)
class Skipped:
    """An instance that was not exported, and why."""

    source: str
    reason: str


@dataclass
class ExportSummary:
    """What :func:`export_instances` did.

    Attributes
    ----------
    out
        Output root.
    format
        ``"qps"`` or ``"mat"``.
    exported
        Output files, relative to ``out`` (POSIX).
    skipped
        Invalid instances, by source name.
    seconds
        Wall time of the export.
    manifest
        Path of ``OUT/manifest.json``.
    """

    out: Path
    format: Format
    exported: list[str] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    seconds: float = 0.0
    manifest: Path | None = None

    @property
    def rate(self) -> float:
        """Exported files per second."""
        return len(self.exported) / self.seconds if self.seconds > 0 else 0.0


def output_name(ref: InstanceRef, fmt: Format) -> str:
    """``fig1/step_00012.npz`` → ``fig1/step_00012.qps``."""
    return ref.name.removesuffix(".npz") + "." + fmt


def problem_name(ref: InstanceRef) -> str:
    """``fig1/step_00012.npz`` → ``fig1_step_00012`` (the QPS ``NAME``)."""
    return ref.name.removesuffix(".npz").replace("/", "_")


def _scenario_metadata(folder: Path) -> dict[str, Any] | None:
    """The ``scenario`` entry of a dump folder's manifest, if there is one."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    scenario = manifest.get("scenario") if isinstance(manifest, dict) else None
    return scenario if isinstance(scenario, dict) else None


def _previous_format(out: Path) -> str | None:
    """``export_format`` of an earlier export's manifest in ``out``, if any."""
    try:
        manifest = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    value = manifest.get("export_format") if isinstance(manifest, dict) else None
    return value if isinstance(value, str) else None


def collect(inputs: tuple[Path, ...]) -> list[InstanceRef]:
    """The instance files of the input folders, in scenario and step order.

    Raises
    ------
    ExportError
        If a folder is missing, holds no instance, or two inputs give the same
        ``<scenario>/step_NNNNN`` name.
    """
    refs: list[InstanceRef] = []
    seen: dict[str, Path] = {}
    for folder in inputs:
        if not Path(folder).is_dir():
            raise ExportError(f"{folder}: no such folder")
        found = discover(Path(folder))
        if not found:
            raise ExportError(f"{folder}: no step_*.npz instance (not a qpbench dump folder?)")
        for ref in found:
            if ref.name in seen and seen[ref.name] != ref.path:
                raise ExportError(
                    f"{ref.name} is in two inputs ({seen[ref.name]} and {ref.path}); "
                    "export them one at a time to different --out folders"
                )
            seen[ref.name] = ref.path
            refs.append(ref)
    return list({ref.name: ref for ref in refs}.values())


@dataclass(frozen=True)
class _Task:
    ref: InstanceRef
    target: Path
    expected_sha256: str | None
    #: Why the dump manifest cannot be read (the file is then skipped), or None.
    manifest_problem: str | None = None


def _export_one(task: _Task, fmt: Format) -> dict[str, Any]:
    """Read, check and write one instance; a record for the manifest or a skip."""
    ref = task.ref
    try:
        if task.manifest_problem is not None:
            raise InstanceError(ref.path, f"cannot check sha256: {task.manifest_problem}")
        try:
            problem = read_instance(ref.path).problem
        except InstanceError:
            raise
        except Exception as exc:  # a corrupt file the reader did not foresee
            raise InstanceError(ref.path, f"unreadable ({type(exc).__name__}: {exc})") from exc
        digest = sha256_file(ref.path)
        if task.expected_sha256 is not None and digest != task.expected_sha256:
            raise InstanceError(ref.path, "sha256 differs from manifest.json")
        task.target.parent.mkdir(parents=True, exist_ok=True)
        _WRITERS[fmt](task.target, problem, problem_name(ref))
    except InstanceError as exc:
        return {"source": ref.name, "reason": exc.reason}
    except ValueError as exc:  # valid instance that the format cannot hold
        return {"source": ref.name, "reason": f"cannot write {fmt}: {exc}"}
    return {"source": ref.name, "sha256": digest, "scenario": ref.scenario, "k": ref.step}


def _worker_init() -> None:
    """Pool worker: leave Ctrl-C to the parent; on terminate, clean up and exit.

    It dies with the parent (a ``kill -9`` of the export), quietly.
    """
    die_with_parent(ignore_signals=False)
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _exit(signum: int, frame: object) -> None:
        raise SystemExit(1)  # unwinds through the temporary-file cleanup

    signal.signal(signal.SIGTERM, _exit)


def _pool_export(args: tuple[_Task, Format]) -> dict[str, Any]:
    return _export_one(*args)


def _run_tasks(tasks: list[_Task], fmt: Format, jobs: int) -> Iterator[dict[str, Any]]:
    if jobs <= 1 or len(tasks) < 2 * jobs:
        for task in tasks:
            yield _export_one(task, fmt)
        return
    context = multiprocessing.get_context("fork")
    pool = context.Pool(jobs, initializer=_worker_init)
    try:
        yield from pool.imap(_pool_export, [(t, fmt) for t in tasks], chunksize=16)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def effective_jobs(jobs: int) -> int:
    """Worker processes for ``jobs`` (0: one per core, at most 2)."""
    return jobs if jobs > 0 else max(1, min(2, os.cpu_count() or 1))


def export_instances(config: ExportConfig) -> ExportSummary:
    """Export every valid instance of the input folders.

    Parameters
    ----------
    config
        Inputs, format, output root and worker count.

    Returns
    -------
    :
        The files written and the instances skipped (with reasons).

    Raises
    ------
    ExportError
        If an input folder is missing or holds no instance, or ``out`` holds an
        export in the other format (its manifest would be overwritten).
    OSError
        If the output cannot be written.
    """
    start = time.perf_counter()
    refs = collect(config.inputs)
    out = Path(config.out)
    with FolderLock(out, "qpbench export", shared=True):  # one command at a time into out
        return _export_locked(config, refs, out, start)


def _stale_files(out: Path, fmt: Format, written: set[str]) -> list[str]:
    """``<scenario>/step_NNNNN.<fmt>`` files under ``out`` not in ``written`` (POSIX names)."""
    return sorted(
        name
        for path in out.glob(f"*/step_*.{fmt}")
        if (name := path.relative_to(out).as_posix()) not in written and path.is_file()
    )


def _export_locked(
    config: ExportConfig, refs: list[InstanceRef], out: Path, start: float
) -> ExportSummary:
    previous = _previous_format(out)
    if previous is not None and previous != config.format:
        raise ExportError(
            f"{out} holds a {previous} export (manifest.json); export {config.format} "
            "to another --out folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    hashes: dict[Path, dict[str, str]] = {}
    scenarios: dict[str, dict[str, Any]] = {}
    tasks: list[_Task] = []
    problems: dict[Path, str] = {}
    for ref in refs:
        folder = ref.path.parent
        if folder not in hashes:
            try:
                hashes[folder] = manifest_hashes(folder)
            except InstanceError as exc:
                hashes[folder] = {}
                problems[folder] = str(exc)
            scenarios[ref.scenario] = {
                "source": str(folder),
                "scenario": _scenario_metadata(folder),
            }
        target = out / output_name(ref, config.format)
        tasks.append(_Task(ref, target, hashes[folder].get(ref.path.name), problems.get(folder)))

    summary = ExportSummary(out=out, format=config.format)
    files: list[dict[str, Any]] = []
    skipped: list[dict[str, str]] = []
    complete = False
    try:
        for task, record in zip(
            tasks, _run_tasks(tasks, config.format, effective_jobs(config.jobs)), strict=True
        ):
            if "reason" in record:
                logger.info("skipping %s: %s", record["source"], record["reason"])
                skipped.append(record)
                summary.skipped.append(Skipped(record["source"], record["reason"]))
                continue
            name = task.target.relative_to(out).as_posix()
            files.append({"file": name, **record})
            summary.exported.append(name)
        complete = True
    finally:  # an interrupted export still indexes what it wrote
        stale = _stale_files(out, config.format, {f["file"] for f in files})
        if complete:
            for name in stale:
                logger.info("removing stale %s", name)
                (out / name).unlink(missing_ok=True)
            stale = []
        manifest = {
            "format": EXPORT_FORMAT,
            "export_format": config.format,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "inputs": [str(Path(p).resolve()) for p in config.inputs],
            "versions": package_versions(_VERSIONED),
            "scenarios": scenarios,
            "files": files,
            "skipped": skipped,
            "stale": stale,
            "complete": complete,
        }
        summary.manifest = out / MANIFEST
        write_atomic(summary.manifest, (json.dumps(manifest, indent=1) + "\n").encode())
        summary.seconds = time.perf_counter() - start
    return summary
