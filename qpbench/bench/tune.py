"""``qpbench tune``: choose 1-3 main parameters per solver on training steps.

The search is a grid (:data:`SEARCH`), small on purpose: each solver's main
parameters, as its documentation names them, around their defaults. Every
candidate is a settings level ``tune:<solver>:<k=v,...>`` at the ``high``
tolerance (ε = 1e-9) with those options on top, and the grid's baseline (the
solver's defaults, i.e. ``high`` itself) is a candidate too. All candidates
run through :func:`qpbench.bench.runner.run_solve` as ``qpbench solve
--start hot`` does: same plan, timing protocol and executor (in-process or
the Dask cluster), same results store. A rerun therefore resumes: rows
already in ``OUT/results.parquet`` are skipped.

The choice, per solver: among the candidates that succeed (found, all three
residuals ≤ 1e-9) on as many training steps as the best candidate does, the
one with the smallest median hot runtime over the training steps; the
defaults stay if they are among them and within :data:`MARGIN` of it. The chosen
options are written to ``OUT/tuned.json`` (:mod:`qpbench.solvers.settings_file`),
which ``qpbench solve --tuned FILE --settings tuned`` and ``qpbench loop
--tuned FILE`` read. DAQP is not tuned: its options are tolerances and limits,
none of which trades speed against the result.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd

from qpbench.bench.results import load_results
from qpbench.bench.runner import RunSummary, SolveConfig, find_instances, run_solve
from qpbench.errors import QPBenchError
from qpbench.fileio import FolderLock
from qpbench.solvers.settings import LEVELS, TUNE_PREFIX, TUNED, SettingsLevel
from qpbench.solvers.settings_file import write_settings_file

logger = logging.getLogger(__name__)

#: The grid per solver: option -> values (the solver's default among them).
SEARCH: dict[str, dict[str, tuple[Any, ...]]] = {
    # ADMM step size and its adaptation (OSQP's docs: the main tuning knob)
    "osqp": {"rho": (0.1, 0.3, 1.0, 3.0, 10.0), "adaptive_rho": (True, False)},
    # proximal parameters of the primal and of the equality multipliers
    "proxqp": {"rho": (1e-6, 1e-5, 1e-4, 1e-3), "mu_eq": (1e-4, 1e-3, 1e-2)},
    # PIQP's initial regularization (primal ρ, dual δ)
    "piqp": {"rho_init": (1e-8, 1e-6, 1e-4), "delta_init": (1e-6, 1e-4, 1e-2)},
    # interior-point step length
    "clarabel": {"max_step_fraction": (0.95, 0.99, 0.995)},
    # the RNN's NCP function parameter and its dual proximal weight
    "rnn": {"eta": (0.9, 0.95, 0.99), "sigma": (1e-9, 1e-8, 1e-7)},
}
#: Defaults of the searched options (a candidate equal to them is the baseline).
DEFAULTS: dict[str, dict[str, Any]] = {
    "osqp": {"rho": 0.1, "adaptive_rho": True},
    "proxqp": {"rho": 1e-6, "mu_eq": 1e-3},
    "piqp": {"rho_init": 1e-6, "delta_init": 1e-4},
    "clarabel": {"max_step_fraction": 0.99},
    "rnn": {"eta": 0.95, "sigma": 1e-8},
}
#: Limit on each call of a candidate [s] (``qpbench all``'s): a grid corner far from
#: the defaults (OSQP with a large fixed ρ: 47 ms per experiment step) is not run out.
TUNE_TIME_LIMIT = 0.05
#: A candidate replaces equally reliable defaults only if its median is this much
#: smaller (medians of one pass differ by a few % between identical runs here).
MARGIN = 0.05
#: The tolerance every candidate runs at and is judged at: that of ``high``.
BASE = LEVELS["high"]


@dataclass(frozen=True)
class Candidate:
    """One point of a solver's grid, as a settings level."""

    solver: str
    params: tuple[tuple[str, Any], ...]

    @property
    def name(self) -> str:
        """``tune:<solver>:k=v,...`` (the level name in the results)."""
        text = ",".join(f"{k}={v!r}" for k, v in self.params)
        return f"{TUNE_PREFIX}{self.solver}:{text}"

    @property
    def level(self) -> SettingsLevel:
        """The level: ``high``'s tolerance plus these options for this solver."""
        return SettingsLevel(
            self.name, BASE.eps_abs, BASE.success_tol, {self.solver: dict(self.params)}
        )


def candidates(solver: str) -> list[Candidate]:
    """Every point of ``solver``'s grid, in grid order."""
    grid = SEARCH[solver]
    keys = list(grid)
    return [
        Candidate(solver, tuple(zip(keys, values, strict=True)))
        for values in itertools.product(*(grid[k] for k in keys))
    ]


@dataclass(frozen=True)
class TuneConfig:
    """What ``qpbench tune`` runs.

    Attributes
    ----------
    solve
        The training run: dump directories, windows, repeats, executor and
        ``out`` (its results store, which makes the search resumable).
        Its ``solvers``, ``settings`` and ``starts`` are set by the search.
    solvers
        Solvers to tune (those of :data:`SEARCH`).
    """

    solve: SolveConfig
    solvers: tuple[str, ...] = tuple(SEARCH)

    def validate(self) -> None:
        """Raise :class:`~qpbench.errors.QPBenchError` naming the first bad field."""
        from qpbench.errors import QPBenchError

        for solver in self.solvers:
            if solver not in SEARCH:
                raise QPBenchError(
                    f"tune: solver {solver!r} has no search grid (known: {', '.join(SEARCH)})"
                )


@dataclass
class TuneResult:
    """The outcome: the chosen level, the per-candidate table, the runs' summaries."""

    level: SettingsLevel
    table: pd.DataFrame
    summaries: list[RunSummary] = field(default_factory=list)
    path: Path | None = None


def score(rows: pd.DataFrame) -> pd.DataFrame:
    """Per (solver, candidate level): training steps, successes, median runtime [s]."""
    hot = rows[rows["start"] == "hot"]
    grouped = hot.groupby(["solver", "settings"])
    return grouped.agg(
        steps=("runtime", "size"),
        successes=("success", "sum"),
        median_runtime=("runtime", "median"),
    ).reset_index()


def choose(table: pd.DataFrame, solver: str) -> dict[str, Any]:
    """The chosen options of ``solver`` (see the module docstring); {} for its defaults."""
    rows = table[table["solver"] == solver]
    if rows.empty:
        return {}
    best = rows[rows["successes"] == rows["successes"].max()]
    pick = best.sort_values(["median_runtime", "settings"]).iloc[0]
    params = _params_of(solver, str(pick["settings"]))
    default = best[[_params_of(solver, str(n)) == DEFAULTS.get(solver) for n in best["settings"]]]
    if len(default) and pick["median_runtime"] >= (1 - MARGIN) * default["median_runtime"].iloc[0]:
        return {}  # the defaults are as reliable and within the noise of the fastest
    return {} if params == DEFAULTS.get(solver) else params


def _params_of(solver: str, name: str) -> dict[str, Any]:
    for cand in candidates(solver):
        if cand.name == name:
            return dict(cand.params)
    raise KeyError(name)


def run_tune(config: TuneConfig) -> TuneResult:
    """Run every candidate on the training steps, choose, write ``OUT/tuned.json``.

    The whole search holds the ``--out`` folder (one command at a time into it). A
    candidate run that is interrupted stops the search: nothing is chosen and no
    file is written (``path`` is None, ``summaries[-1]`` says why); a rerun resumes.
    Only the rows of this run's training instances are scored, not those of an
    earlier search into the same folder on other steps.

    Raises
    ------
    QPBenchError
        When no candidate row of these instances exists (no solver could run).
    """
    config.validate()
    out = config.solve.out
    summaries: list[RunSummary] = []
    with FolderLock(Path(out), "qpbench tune", shared=True):
        for solver in config.solvers:
            cands = candidates(solver)
            run = replace(
                config.solve,
                solvers=(solver,),
                settings=tuple(c.name for c in cands),
                starts=("hot",),
                extra_levels=tuple(c.level for c in cands),
            )
            logger.info("tune: %s, %d candidates", solver, len(cands))
            summary = run_solve(run)
            summaries.append(summary)
            if summary.interrupted:
                return TuneResult(SettingsLevel(TUNED, BASE.eps_abs, BASE.success_tol, {}),
                                  pd.DataFrame(), summaries, None)  # fmt: skip
        names = {r.name for r in find_instances(config.solve, RunSummary(out=Path(out)))}
        rows = load_results(out)
        rows = rows[
            rows["settings"].astype(str).str.startswith(TUNE_PREFIX)
            & rows["instance"].isin(names)
            & rows["solver"].isin(config.solvers)
        ]
        if rows.empty:
            raise QPBenchError(
                f"qpbench tune: no candidate row on the training steps in {out}: nothing to choose"
            )
        table = score(rows)
        chosen = {s: p for s in config.solvers if (p := choose(table, s))}
        level = SettingsLevel(TUNED, BASE.eps_abs, BASE.success_tol, chosen)
        search = {
            "command": "qpbench tune",
            "objective": "median hot runtime over the training steps, among the candidates "
            "with the most successes at 1e-9",
            "training": {
                "dirs": [str(d) for d in config.solve.dirs],
                "windows": [list(w) for w in config.solve.windows],
                "max_steps": config.solve.max_steps,
                "repeats": config.solve.repeats,
            },
            "grid": {s: {k: list(v) for k, v in SEARCH[s].items()} for s in config.solvers},
            "candidates": [
                {
                    "solver": r.solver,
                    "params": _params_of(r.solver, r.settings),
                    "steps": int(r.steps),
                    "successes": int(r.successes),
                    "median_runtime_ms": round(1e3 * float(r.median_runtime), 4),
                }
                for r in table.itertuples()
            ],
        }
        path = Path(out) / "tuned.json"
        write_settings_file(path, level, search)
        return TuneResult(level, table, summaries, path)
