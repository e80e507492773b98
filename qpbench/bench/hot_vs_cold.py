"""Cold qpsolvers calls against hot sessions, on a contiguous window of steps.

For each solver, every step of the window is solved, in step order and side by
side in one process:

- ``cold``: one ``qpsolvers.solve_problem`` call without initial values (P, G,
  A given as CSC to the solvers that want sparse matrices, converted before the
  clock starts, as ``qpbench solve`` does);
- ``shifted`` / ``unshifted``: one session per mode, opened on the first step
  (its setup is not in the per-step time), then update + solve at every step,
  warm-started from the session's own previous solution, shifted one step along
  the horizon or not.

Per step it records the wall time [s] and the ∞-norm error of x against the
reference solution (:func:`qpbench.solvers.reference.solve_reference`, KKT
residuals ≤ 1e-9). :func:`summarize` gives median, p99, worst x error and the
hot/cold ratio of the medians.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import qpsolvers
from qpsolvers import Problem

from qpbench.instances import discovery
from qpbench.instances.format import read_instance
from qpbench.instances.load import csc_problem
from qpbench.schemes.layout import layout_from_metadata
from qpbench.sessions import WarmStarter, open_session
from qpbench.sessions.warm_start import HorizonLayout
from qpbench.solvers.reference import solve_reference
from qpbench.solvers.registry import is_installed
from qpbench.solvers.settings import LEVELS, SOLVERS, runs_on

logger = logging.getLogger(__name__)

#: Start modes compared.
MODES = ("cold", "shifted", "unshifted")


@dataclass
class Window:
    """Consecutive steps of one scenario.

    Attributes
    ----------
    steps
        Step indices, consecutive.
    problems
        The QPs, in step order.
    layout
        Horizon layout of the QPs (None for schemes without one).
    tau
        Sampling interval of the scenario [s].
    """

    steps: list[int]
    problems: list[Problem]
    layout: HorizonLayout | None
    tau: float


def load_window(scenario_dir: Path, first: int | None = None, count: int | None = None) -> Window:
    """The longest run of consecutive steps of a dumped scenario (from ``first`` on).

    Parameters
    ----------
    scenario_dir
        ``DUMP/<scenario>`` with ``step_*.npz`` files.
    first
        First step to take (default: the first step of the longest run).
    count
        At most this many steps.
    """
    refs = discovery.discover(scenario_dir.parent)
    refs = [r for r in refs if r.scenario == scenario_dir.name]
    if first is not None:
        refs = [r for r in refs if r.step >= first]
    runs: list[list[discovery.InstanceRef]] = []
    for r in sorted(refs, key=lambda r: r.step):
        if runs and r.step == runs[-1][-1].step + 1:
            runs[-1].append(r)
        else:
            runs.append([r])
    if not runs:
        raise FileNotFoundError(f"no instance files in {scenario_dir}")
    run = runs[0] if first is not None else max(runs, key=len)
    if count is not None:
        run = run[:count]
    loaded = [read_instance(r.path) for r in run]
    meta = loaded[0].meta
    return Window(
        steps=[r.step for r in run],
        problems=[li.problem for li in loaded],
        layout=layout_from_metadata(meta),
        tau=float(meta["tau"]),
    )


def bench_window(
    window: Window,
    solvers: list[str],
    level: str = "default",
    modes: tuple[str, ...] = MODES,
    time_limit: float | None = None,
) -> pd.DataFrame:
    """Time every solver cold and hot on a window; one row per (solver, mode, step).

    Columns: ``solver``, ``mode``, ``step``, ``time`` [s] (update + solve for
    the hot modes), ``setup`` [s] (hot modes: the session's setup, on the
    first step's row only), ``found``, ``x_error`` (∞-norm against the
    reference), ``native``. A solver that does not run on the condensed QP (10)
    (hpipm) or is not installed is skipped with a warning.
    """
    from qpbench.solvers import register_solvers, warm_up

    register_solvers()
    warm_up()
    refs = [solve_reference(p).solution.x for p in window.problems]
    rows: list[dict] = []
    for solver in solvers:
        info = SOLVERS[solver]
        if not runs_on(solver, "condensed"):
            # the window holds the condensed QPs (10); hpipm needs the stage structure of (9)
            logger.warning("%s: runs on %s only, not on (10): skipped", solver, info.formulations)
            continue
        if not is_installed(solver):  # registers hpipm and qpoases if casadi is there
            logger.warning("%s: not installed (the mpc extra): skipped", solver)
            continue
        settings = info.settings(LEVELS[level], time_limit)
        cold_problems = [csc_problem(p) if info.sparse else p for p in window.problems]
        sessions = {
            m: open_session(solver, window.problems[0], settings) for m in modes if m != "cold"
        }
        starters = {m: WarmStarter(m, window.layout) for m in sessions}
        previous: dict[str, qpsolvers.Solution | None] = dict.fromkeys(sessions)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            qpsolvers.solve_problem(cold_problems[0], solver, **settings)  # warm-up, untimed
            for k, step in enumerate(window.steps):
                problem = window.problems[k]
                for mode in modes:
                    if mode == "cold":
                        start = time.perf_counter()
                        sol = qpsolvers.solve_problem(cold_problems[k], solver, **settings)
                        elapsed = time.perf_counter() - start
                        setup, native = None, False
                    else:
                        session = sessions[mode]
                        warm = starters[mode](previous[mode], problem)
                        sol = session.solve(problem, warm)
                        elapsed = session.timing.step
                        setup = session.timing.setup if k == 0 else None
                        native = session.native
                        previous[mode] = sol if sol.found else None
                    err = np.inf
                    if sol.found and sol.x is not None and refs[k] is not None:
                        err = float(np.max(np.abs(sol.x - refs[k])))
                    rows.append(
                        {
                            "solver": solver,
                            "mode": mode,
                            "step": step,
                            "time": elapsed,
                            "setup": setup,
                            "found": bool(sol.found),
                            "x_error": err,
                            "native": native,
                        }
                    )
        for session in sessions.values():
            session.close()
    return pd.DataFrame(rows)


def summarize(frame: pd.DataFrame, tau: float | None = None) -> pd.DataFrame:
    """Per (solver, mode): median and p99 time [ms], worst x error, ratio to cold.

    ``ratio`` is the median time over the cold median of the same solver;
    ``miss`` the share of steps slower than ``tau`` (if given).
    """
    rows = []
    for (solver, mode), g in frame.groupby(["solver", "mode"], sort=False):
        t = g["time"].to_numpy()
        row = {
            "solver": solver,
            "mode": mode,
            "native": bool(g["native"].iloc[0]),
            "median_ms": 1e3 * float(np.median(t)),
            "p99_ms": 1e3 * float(np.quantile(t, 0.99)),
            "max_x_error": float(g["x_error"].max()),
            "found": float(g["found"].mean()),
            "setup_ms": 1e3 * float(g["setup"].dropna().sum())
            if g["setup"].notna().any()
            else None,
        }
        if tau is not None:
            row["miss"] = float(np.mean(t > tau))
        rows.append(row)
    out = pd.DataFrame(rows)
    cold = out[out["mode"] == "cold"].set_index("solver")["median_ms"]
    out["ratio"] = out.apply(
        lambda r: r["median_ms"] / cold[r["solver"]] if r["solver"] in cold else np.nan, axis=1
    )
    return out
