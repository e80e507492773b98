"""``qpbench dump``: run a scenario's closed loop and store every step's QP."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from qpsolvers import Problem

from qpbench.errors import QPBenchError
from qpbench.fileio import FolderLock, write_atomic
from qpbench.instances.format import RECORD, step_filename
from qpbench.instances.manifest import new_manifest, write_manifest
from qpbench.instances.resume import prepare_folder
from qpbench.instances.sparse_file import sparse_filename, write_sparse_from_meta
from qpbench.instances.writer import InstanceWriter
from qpbench.loop.simulate import ClosedLoopResult, simulate
from qpbench.loop.solver import LoopSolver
from qpbench.model.scenario import Scenario
from qpbench.schemes.controllers import Controller

logger = logging.getLogger(__name__)

StepFilter = Callable[[int], bool]

#: Steps between rewrites of the partial manifest (``"complete": false``) [steps].
MANIFEST_EVERY = 100
#: ... and at least this long between two of them [s] (a manifest of 10,000 files is 1 MB).
MANIFEST_SECONDS = 1.0


@dataclass
class DumpResult:
    """A finished dump.

    Attributes
    ----------
    folder
        ``OUT/<scenario name>``.
    loop
        The closed-loop run that produced the states.
    files
        ``[{name, k, sha256}]`` of the instance files written.
    sparse_files
        The same for the sparse (9) files, with ``"formulation": "sparse"``
        (empty unless the dump was asked for them).
    """

    folder: Path
    loop: ClosedLoopResult
    files: list[dict]
    sparse_files: list[dict] = field(default_factory=list)


def parse_step_filter(every: int = 1, window: str | None = None) -> StepFilter:
    """Which steps to write: every ``every``-th one, plus the ``"a-b"`` window if given."""
    lo = hi = None
    if window:
        try:
            a, b = window.split("-", 1)
            lo, hi = int(a), int(b)
        except ValueError:
            raise ValueError(f"--steps must look like 195-215, got {window!r}") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"--steps A-B needs 0 <= A <= B, got {window!r}")
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")

    def keep(k: int) -> bool:
        if lo is not None and hi is not None:
            return lo <= k <= hi or (every > 1 and k % every == 0)
        return k % every == 0

    return keep


def write_sparse_step(folder: Path, k: int, meta: dict[str, np.ndarray]) -> dict | None:
    """Write step ``k``'s sparse file from its metadata; its manifest entry.

    Runs in the writer process (:class:`InstanceWriter`'s ``also``); steps of
    other schemes than RHC have no sparse form (None).
    """
    if str(np.asarray(meta.get("scheme", "rhc"))) != "rhc":
        return None
    name = sparse_filename(k)
    digest = write_sparse_from_meta(folder / name, meta)
    return {"name": name, "k": k, "sha256": digest, "formulation": "sparse"}


def dump_scenario(
    scenario: Scenario,
    out: Path,
    solver: LoopSolver | None = None,
    keep: StepFilter | None = None,
    progress: bool = False,
    stop: float | None = None,
    sparse: bool = False,
) -> DumpResult:
    """Run ``scenario`` in closed loop and write its instances, manifest and record.

    Parameters
    ----------
    scenario
        The scenario to run.
    out
        Output root; files go to ``out/<scenario.name>/``.
    solver
        Solver in the loop (default: the high-accuracy reference).
    keep
        Step filter (default: every step).
    progress
        Show a progress bar.
    stop
        Run only the first ``stop`` seconds [s] (recorded in the manifest).
    sparse
        Also write each RHC step's uncondensed QP (9) as ``step_NNNNN.sparse.npz``
        (:mod:`qpbench.instances.sparse_file`), listed in the manifest with
        ``"formulation": "sparse"``.

    Raises
    ------
    QPBenchError
        If ``stop`` leaves no step, or another process dumps into the same folder.
    OSError
        If a file cannot be written (a full disk); the manifest then lists
        the files written so far, and a rerun resumes.

    Notes
    -----
    The manifest is written before the first step, every :data:`MANIFEST_EVERY`
    steps (at most once per :data:`MANIFEST_SECONDS`) and at the end, also when
    the run is interrupted (``"complete": false``); it lists only the files
    actually written. A rerun into the same
    folder resumes (:mod:`qpbench.instances.resume`): it keeps the step files
    the manifest lists, re-simulates the deterministic loop and writes only
    the missing steps, so its files are those of an uninterrupted run.
    """
    solver = solver or LoopSolver()
    n_steps = scenario.n_steps
    if stop is not None:
        n_steps = min(n_steps, round(stop / scenario.tau))
    if n_steps < 1:
        raise QPBenchError(
            f"dump: --stop {stop} s is shorter than one step (tau = {scenario.tau} s)"
        )
    folder = out / scenario.name
    with FolderLock(out, "qpbench dump", shared=True), FolderLock(folder, "qpbench dump"):
        return _dump_locked(scenario, folder, solver, keep, progress, stop, n_steps, sparse)


def _dump_locked(
    scenario: Scenario,
    folder: Path,
    solver: LoopSolver,
    keep: StepFilter | None,
    progress: bool,
    stop: float | None,
    n_steps: int,
    sparse: bool,
) -> DumpResult:
    """:func:`dump_scenario` once the folder is locked."""
    manifest = new_manifest(scenario.to_dict(), solver.label)

    def wanted(k: int) -> bool:
        return k < n_steps and (keep is None or keep(k))

    resume = prepare_folder(
        folder,
        manifest["scenario"],
        solver.label,
        manifest["versions"],
        wanted,
        options={"sparse": sparse},
    )
    kept = resume.kept
    writer = InstanceWriter(folder, also=write_sparse_step if sparse else None)
    manifest["stop"] = stop
    manifest["sparse"] = sparse
    manifest["complete"] = False
    manifest["files"] = _merge(kept)
    write_manifest(folder, manifest)  # before the first solve, which may abort the process
    last_manifest = [time.monotonic()]

    def on_step(
        k: int,
        problem: Problem,
        controller: Controller,
        theta: np.ndarray,
        u_prev: np.ndarray,
    ) -> None:
        if (keep is None or keep(k)) and not _step_kept(k, controller.scheme, kept, sparse):
            meta = {"k": np.int64(k), "t": np.float64(k * scenario.tau)}
            meta["scheme"] = np.str_(controller.scheme)
            meta.update(controller.metadata(k, theta, u_prev))
            writer.submit(k, problem, meta)
        due = time.monotonic() - last_manifest[0] >= MANIFEST_SECONDS
        if k % MANIFEST_EVERY == 0 and k > 0 and due:  # survives even a crash of the process
            manifest["files"] = _merge(kept, writer.written(), list(writer.extra_files))
            write_manifest(folder, manifest)
            last_manifest[0] = time.monotonic()

    loop: ClosedLoopResult | None = None
    errors: list[OSError] = []
    try:
        loop = simulate(scenario, solver, on_step=on_step, progress=progress, stop=stop)
    finally:
        files, sparse_files = _split(_merge(kept, writer.close(), list(writer.extra_files)))
        manifest["files"] = files + sparse_files
        manifest["complete"] = bool(loop is not None and loop.complete)
        if loop is not None:
            try:
                write_atomic(folder / RECORD, loop.record.to_csv(index=False).encode())
            except OSError as exc:  # the manifest still goes out
                errors.append(exc)
            manifest["steps"] = len(loop.record)
            manifest["metrics"] = loop.metrics.as_dict()
            manifest["fallbacks"] = {
                "failed_steps": loop.metrics.failed_steps,
                "relaxed_steps": loop.metrics.relaxed_steps,
                "brake_steps": loop.metrics.brake_steps,
                "failed": [
                    {"k": int(r.k), "status": r.status, "fallback": r.fallback}
                    for r in loop.record.itertuples()
                    if not r.accepted
                ],
            }
        try:
            write_manifest(folder, manifest)
        except OSError as exc:
            if loop is None:  # an exception is on its way already
                logger.error("could not write the manifest: %s", exc)
            else:
                errors.append(exc)
    if errors:
        raise errors[0]
    assert loop is not None
    return DumpResult(folder=folder, loop=loop, files=files, sparse_files=sparse_files)


def _step_kept(k: int, scheme: str, kept: dict[str, dict], sparse: bool) -> bool:
    """Whether every file of step ``k`` is kept from an interrupted run."""
    if step_filename(k) not in kept:
        return False
    return not sparse or scheme != "rhc" or sparse_filename(k) in kept


def _merge(kept: dict[str, dict], *written: list[dict]) -> list[dict]:
    """Manifest entries of the kept and the new files (a new one wins), step-form files
    first, then the sparse ones, each in step order."""
    entries = dict(kept)
    for group in written:
        entries.update({entry["name"]: entry for entry in group})
    files, sparse_files = _split(list(entries.values()))
    return files + sparse_files


def _split(entries: list[dict]) -> tuple[list[dict], list[dict]]:
    """(dense step files, sparse files), each sorted by step."""
    dense = [e for e in entries if e.get("formulation") != "sparse"]
    sparse = [e for e in entries if e.get("formulation") == "sparse"]
    return sorted(dense, key=lambda f: f["k"]), sorted(sparse, key=lambda f: f["k"])
