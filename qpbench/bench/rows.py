"""The one row function of ``qpbench solve``: an outcome becomes a results row.

Every path (the serial runner, the Dask executor, a chain's crash row) builds its
rows here, so a row's validity check (:mod:`qpbench.bench.validity`), its KKT
metrics (:mod:`qpbench.solvers.kkt`), its success and its deadline cannot depend
on the path. The columns are defined in ``reports/README.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import qpsolvers

from qpbench.bench import reference_cache, validity
from qpbench.bench.worker import SolveOutcome
from qpbench.instances import discovery
from qpbench.loop.metrics import missed_deadlines
from qpbench.solvers import kkt
from qpbench.solvers.settings import get_level


@dataclass
class Instance:
    """An opened instance file: its name, hash, sizes and deadline.

    Attributes
    ----------
    ref
        Where it is and which step it is.
    sha256
        Of the file.
    n, n_eq, n_ineq
        Variables, equalities and inequalities.
    tau
        The step's deadline τ [s] (instance metadata, else ``--tau``), or None.
    """

    ref: discovery.InstanceRef
    sha256: str
    n: int
    n_eq: int
    n_ineq: int
    tau: float | None = None


def deadline_miss(runtime: float | None, tau: float | None) -> bool | None:
    """Whether a step missed its deadline τ (no runtime: a miss); None without τ
    (the rule: :func:`qpbench.loop.metrics.missed_deadlines`)."""
    if tau is None:
        return None
    return bool(missed_deadlines([runtime], tau)[0])


def make_row(
    problem: qpsolvers.Problem,
    inst: Instance,
    ref: reference_cache.CachedReference,
    solver_name: str,
    level: str,
    start: str,
    outcome: SolveOutcome,
    time_limit: float,
    repeats: int,
    warm_started: bool,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The results row of ``outcome`` (checked for validity first) on ``problem``.

    ``time_limit`` is the limit on each call [s], ``repeats`` the passes asked for.
    """
    outcome = validity.check_outcome(outcome, problem)
    metrics = kkt.kkt_metrics(problem, outcome.x, outcome.y, outcome.z, ref.x_ref, outcome.z_box)
    tol = get_level(level).success_tol
    success = outcome.status == "solved" and outcome.found and metrics.within(tol)
    return {
        "instance": inst.ref.name,
        "formulation": inst.ref.formulation,
        "scenario": inst.ref.scenario,
        "step": inst.ref.step,
        "n": inst.n,
        "n_eq": inst.n_eq,
        "n_ineq": inst.n_ineq,
        "solver": solver_name,
        "settings": level,
        "start": start,
        "found": outcome.found,
        "status": outcome.status,
        "runtime": outcome.runtime,
        "solver_time": outcome.solver_time,
        "iterations": outcome.iterations,
        **metrics.as_dict(),
        "x": outcome.x,
        "y": outcome.y,
        "z": outcome.z,
        "success": bool(success),
        "success_tol": tol,
        "time_limit": time_limit,
        "n_repeats": repeats,
        "runtime_min": min(outcome.runtimes) if outcome.runtimes else None,
        "runtime_max": max(outcome.runtimes) if outcome.runtimes else None,
        "warm_started": warm_started,
        "reference_solver": ref.solver if ref.accepted else None,
        "z_box": outcome.z_box if outcome.z_box is not None and outcome.z_box.size else None,
        "error": outcome.error,
        "dump_dir": str(inst.ref.dump_dir),
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "tau": inst.tau,
        "deadline_miss": deadline_miss(outcome.runtime, inst.tau),
        "sha256": inst.sha256,
        **(extra or {}),
    }
