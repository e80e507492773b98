"""Settings levels and the per-solver registry used by ``qpbench solve``.

One table, :data:`SOLVERS`, says for each solver how an absolute tolerance is
spelled in its own options, whether it takes initial values (warm start),
whether it wants sparse matrices, and where it reports its own time and
iteration count. One adapter (:mod:`qpbench.bench.worker`) calls every solver the
same way through ``qpsolvers``' solve-function table.

Settings levels (`reports/README.md`, "Solver metrics"):

========== ============== ============================ ==================
level      tolerance ε    solver options               judged at
========== ============== ============================ ==================
default    none           solver's own defaults        1e-3
low        1e-3           absolute tol ε, relative 0   1e-3
mid        1e-6           absolute tol ε, relative 0   1e-6
high       1e-9           absolute tol ε, relative 0   1e-9
========== ============== ============================ ==================

Beyond these anchors, ``tuned`` is a level read from a settings file
(:mod:`qpbench.solvers.settings_file`, written by ``qpbench tune``): the
``high`` tolerance plus per-solver options (:attr:`SettingsLevel.solver_options`);
it and ``qpbench tune``'s candidates are registered per process
(:func:`register_level`). What is set beyond the rule is listed in
:mod:`qpbench.solvers.rule`.

Per-solver mapping of ε (names checked against qpsolvers 4.13 and each
solver's documentation; same choices as qpbenchmark's ``SolverSettings``):

- osqp: ``eps_abs=ε, eps_rel=0``.
- clarabel: ``tol_gap_abs=ε, tol_gap_rel=0, tol_feas=ε``. Clarabel has no
  purely absolute feasibility tolerance: ``tol_feas`` is scaled by the data
  norms, so at a given ε it may stop a little short of ε in our ∞-norm terms.
- proxqp: ``eps_abs=ε, eps_rel=0, check_duality_gap=True,
  eps_duality_gap_abs=ε, eps_duality_gap_rel=0``.
- piqp: ``eps_abs=ε, eps_rel=0, check_duality_gap=True,
  eps_duality_gap_abs=ε, eps_duality_gap_rel=0``.
- daqp: ``primal_tol=ε, dual_tol=ε`` (an active-set method: it has no
  relative tolerance).
- quadprog: no tolerance option at all. It runs with the same (default)
  settings at every level; only the tolerance it is judged at changes.
- rnn, dnn (qpbench's neural-dynamics solvers): ``eps_abs=ε, eps_rel=0``.
- highs: ``primal_feasibility_tolerance=ε, dual_feasibility_tolerance=ε,
  qp_regularization_value=ε/1000`` (HiGHS' QP solver is an active-set method
  that regularises P by 1e-7 I unless told otherwise; it takes no initial
  values through qpsolvers).
- qpalm: ``eps_abs=ε, eps_rel=0``.
- hpipm (casadi ``conic``, :mod:`qpbench.solvers.casadi_conic`):
  ``res_g_max=ε/2, res_b_max=ε, res_d_max=ε, res_m_max=ε`` (casadi hands
  HPIPM the problem halved, so its stationarity residual is half of ours);
  at every level ``inf=1e3`` (casadi's stand-in for an infinite bound).
- qpoases (casadi ``conic``): no tolerance option (an active-set method, like
  quadprog); its own ``CPUtime`` limit is set.

Which formulation each solver runs on (``formulations``): the condensed QP
(10) for the dense solvers (daqp, quadprog, rnn, dnn, qpoases), the sparse
scheme (9) for hpipm (it needs the stage layout), both for the sparse-capable
ones (osqp, clarabel, piqp, proxqp, highs, qpalm).

proxqp and piqp also get ``compute_timings=True`` at every level, so that
their own run time can be kept; it does not change their iterations. osqp,
clarabel, rnn and dnn also get their own ``time_limit`` option set to the
runner's ``--time-limit`` (as qpbenchmark does), so they stop by themselves;
the others are stopped by killing the worker process.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from qpsolvers import Solution

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SettingsLevel:
    """An accuracy level of the benchmark.

    Attributes
    ----------
    name
        ``default``, ``low``, ``mid`` or ``high``.
    eps_abs
        Absolute tolerance given to the solver, or None for its own defaults.
    success_tol
        Tolerance ε at which a solution is judged: success means the solver
        says found and all three KKT residuals are ≤ ε.
    """

    name: str
    eps_abs: float | None
    success_tol: float
    #: Per solver, options given on top of the tolerance (the ``tuned`` level's).
    solver_options: Mapping[str, Mapping[str, Any]] = field(
        default_factory=dict, hash=False, compare=False
    )


LEVELS: dict[str, SettingsLevel] = {
    "default": SettingsLevel("default", None, 1e-3),
    "low": SettingsLevel("low", 1e-3, 1e-3),
    "mid": SettingsLevel("mid", 1e-6, 1e-6),
    "high": SettingsLevel("high", 1e-9, 1e-9),
}

#: Name of the level read from a settings file written by ``qpbench tune``.
TUNED = "tuned"
#: Prefix of the candidate levels ``qpbench tune`` runs (``tune:<solver>:<params>``).
TUNE_PREFIX = "tune:"
#: Levels beyond the anchors, registered at run time (:func:`register_level`).
EXTRA_LEVELS: dict[str, SettingsLevel] = {}


def register_level(*levels: SettingsLevel) -> None:
    """Make ``levels`` known to :func:`get_level` in this process (idempotent)."""
    for level in levels:
        EXTRA_LEVELS[level.name] = level


def get_level(name: str) -> SettingsLevel:
    """The level called ``name``: an anchor of :data:`LEVELS` or a registered one.

    Raises
    ------
    KeyError
        If no such level is known in this process.
    """
    if name in LEVELS:
        return LEVELS[name]
    return EXTRA_LEVELS[name]


def is_level_name(name: str) -> bool:
    """Whether a results row may carry ``name`` as its level (anchors, tuned, candidates)."""
    return name in LEVELS or name in EXTRA_LEVELS or name == TUNED or name.startswith(TUNE_PREFIX)


def _eps_abs_rel(eps: float) -> dict[str, Any]:
    return {"eps_abs": eps, "eps_rel": 0.0}


def _with_gap(eps: float) -> dict[str, Any]:
    return {
        "eps_abs": eps,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": eps,
        "eps_duality_gap_rel": 0.0,
    }


def _clarabel(eps: float) -> dict[str, Any]:
    return {"tol_gap_abs": eps, "tol_gap_rel": 0.0, "tol_feas": eps}


def _daqp(eps: float) -> dict[str, Any]:
    return {"primal_tol": eps, "dual_tol": eps}


def _no_tolerance(eps: float) -> dict[str, Any]:
    return {}


def _number(value: object, scale: float = 1.0) -> float | None:
    if value is None:
        return None
    try:
        return float(value) * scale  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def _extras(solution: Solution) -> dict:
    extras = getattr(solution, "extras", None)
    return extras if isinstance(extras, dict) else {}


def _info_attr(name: str, scale: float = 1.0) -> Callable[[Solution], float | None]:
    """Read ``extras["info"].<name>`` times ``scale``, or None."""

    def read(solution: Solution) -> float | None:
        info = _extras(solution).get("info")
        value = getattr(info, name, None)
        if value is None:
            return None
        try:
            return float(value) * scale
        except (TypeError, ValueError):
            return None

    return read


def _extras_key(name: str) -> Callable[[Solution], float | None]:
    """Read ``extras[name]``, or None."""

    def read(solution: Solution) -> float | None:
        return _number(_extras(solution).get(name))

    return read


def _attribute(name: str) -> Callable[[Solution], float | None]:
    """Read ``solution.<name>``, or None."""

    def read(solution: Solution) -> float | None:
        return _number(getattr(solution, name, None))

    return read


def _quadprog_iterations(solution: Solution) -> float | None:
    value = _extras(solution).get("iterations")
    if value is None:
        return None
    try:
        return float(value[0])  # [iterations, constraints dropped]
    except (TypeError, IndexError, ValueError):
        return None


def _none(solution: Solution) -> float | None:
    return None


def _highs(eps: float) -> dict[str, Any]:
    return {
        "primal_feasibility_tolerance": eps,
        "dual_feasibility_tolerance": eps,
        # HiGHS' QP solver solves with P + 1e-7 I by default: a dual residual of
        # 1e-7 |x| that no tolerance removes (0/20 experiment steps at 1e-9).
        "qp_regularization_value": 1e-3 * eps,
    }


def _hpipm(eps: float) -> dict[str, Any]:
    return {"res_g_max": eps / 2, "res_b_max": eps, "res_d_max": eps, "res_m_max": eps}


def _solution_attr_or_extras(name: str) -> Callable[[Solution], float | None]:
    """Read ``solution.<name>``, else ``extras[name]``."""

    def read(solution: Solution) -> float | None:
        value = _number(getattr(solution, name, None))
        return value if value is not None else _number(_extras(solution).get(name))

    return read


#: Both formulations: the condensed QP (10) and the sparse scheme (9).
BOTH = ("condensed", "sparse")


@dataclass(frozen=True)
class SolverInfo:
    """How to call and read one solver.

    Attributes
    ----------
    name
        Name in ``qpsolvers.solve_function`` (and in the results).
    options
        Map from an absolute tolerance ε to the solver's keyword options.
    warm_start
        Whether the solver uses ``initvals`` (only those get ``warm`` rows).
    sparse
        Whether P, G, A are converted to CSC before the (timed) call, for
        solvers whose API takes sparse matrices only.
    solver_time
        Reads the solver's own run time, in s, from the returned Solution.
    iterations
        Reads the iteration count from the returned Solution.
    time_limit_option
        Name of the solver's own wall-time limit option, if it has one; the
        runner sets it to ``--time-limit`` so such a solver stops by itself
        rather than being killed.
    formulations
        The formulations it runs on: ``condensed`` (the dense QP (10)) and/or
        ``sparse`` (the uncondensed scheme (9)).
    optional
        Installed only with an optional extra (the ``mpc`` one): a solver
        missing from qpsolvers' registry is skipped with a note.
    base_options
        Options given at every level, ``default`` included. They only switch
        on the solver's own timers (proxqp and piqp measure nothing otherwise).
    solve
        ``"module:function"``, a qpsolvers-style solve function that
        :func:`qpbench.solvers.register_solvers` adds to qpsolvers under ``name``
        (None: qpsolvers has the solver already).
    session
        ``"module:Class"``, the session adapter of a native workspace (None: the
        adapter in :data:`qpbench.sessions.registry.OPENERS`, else a generic one).
    color, marker
        Matplotlib colour and marker in every figure (None: the palette's in
        :mod:`qpbench.report.figures.style`, else a grey by name).
    package
        Distribution whose version the manifests and the report record (None: the
        solver's package is listed there already).
    loop
        Whether ``qpbench loop`` gets the configs ``<name>`` (and ``<name>-sparse``)
        at the solver's defaults (the neural solvers have their own configs).
    """

    name: str
    options: Callable[[float], dict[str, Any]]
    warm_start: bool
    sparse: bool = False
    solver_time: Callable[[Solution], float | None] = field(default=_none)
    iterations: Callable[[Solution], float | None] = field(default=_none)
    base_options: dict[str, Any] = field(default_factory=dict)
    time_limit_option: str | None = None
    formulations: tuple[str, ...] = ("condensed",)
    optional: bool = False
    solve: str | None = None
    session: str | None = None
    color: str | None = None
    marker: str | None = None
    package: str | None = None
    loop: bool = True

    def settings(self, level: SettingsLevel, time_limit: float | None = None) -> dict[str, Any]:
        """Keyword options for this solver at a settings level.

        Parameters
        ----------
        level
            The settings level.
        time_limit
            Wall-time limit in s, passed to solvers that have such an option.
        """
        options = dict(self.base_options)
        if time_limit is not None and self.time_limit_option is not None:
            options[self.time_limit_option] = time_limit
        if level.eps_abs is not None:
            options.update(self.options(level.eps_abs))
        options.update(level.solver_options.get(self.name, {}))
        return options


#: The solvers of the benchmark, in report order.
SOLVERS: dict[str, SolverInfo] = {
    s.name: s
    for s in [
        SolverInfo(
            "rnn",
            _eps_abs_rel,
            warm_start=True,
            solver_time=_attribute("solve_time"),  # its own timer, without setup
            iterations=_extras_key("iterations"),
            time_limit_option="time_limit",
            solve="qpbench.solvers.rnn:rnn_solve_problem",
            loop=False,  # its loop configs: rnn-realtime, rnn-converged
        ),
        SolverInfo(
            "dnn",
            _eps_abs_rel,
            warm_start=True,
            solver_time=_attribute("solve_time"),  # its own timer, without setup
            iterations=_extras_key("iterations"),
            time_limit_option="time_limit",
            solve="qpbench.solvers.dnn:dnn_solve_problem",
            loop=False,  # its loop configs: dnn-realtime-*, dnn-converged
        ),
        SolverInfo(
            "osqp",
            _eps_abs_rel,
            warm_start=True,
            sparse=True,
            solver_time=_info_attr("run_time"),
            iterations=_info_attr("iter"),
            time_limit_option="time_limit",
            formulations=BOTH,
        ),
        SolverInfo(
            "clarabel",
            _clarabel,
            warm_start=False,
            sparse=True,
            solver_time=_extras_key("solve_time"),
            time_limit_option="time_limit",
            formulations=BOTH,
        ),
        SolverInfo(
            "proxqp",
            _with_gap,
            warm_start=True,
            # proxsuite reports its times in microseconds
            solver_time=_info_attr("run_time", 1e-6),
            iterations=_info_attr("iter"),
            base_options={"compute_timings": True},
            formulations=BOTH,
        ),
        SolverInfo(
            "piqp",
            _with_gap,
            warm_start=False,
            solver_time=_info_attr("run_time"),
            iterations=_info_attr("iter"),
            base_options={"compute_timings": True},
            formulations=BOTH,
        ),
        SolverInfo("daqp", _daqp, warm_start=True),
        SolverInfo(
            "quadprog",
            _no_tolerance,
            warm_start=False,
            iterations=_quadprog_iterations,
        ),
        SolverInfo(
            "highs",
            _highs,
            warm_start=False,
            sparse=True,
            solver_time=_solution_attr_or_extras("solve_time"),
            time_limit_option="time_limit",
            formulations=BOTH,
            optional=True,
        ),
        SolverInfo(
            "qpalm",
            _eps_abs_rel,
            warm_start=True,
            sparse=True,
            solver_time=_info_attr("solve_time"),
            iterations=_info_attr("iter"),
            time_limit_option="time_limit",
            formulations=BOTH,
            optional=True,
        ),
        SolverInfo(
            "hpipm",
            _hpipm,
            warm_start=False,
            # casadi replaces infinite bounds by ±inf (1e8 by default); with 1e8 on the
            # unbounded velocity states HPIPM stalls before 1e-9 (100 iterations), with
            # 1e3 (far above any joint speed of (9)) it converges in about 16.
            base_options={"inf": 1e3},
            sparse=True,
            solver_time=_extras_key("solve_time"),
            iterations=_extras_key("iterations"),
            formulations=("sparse",),
            optional=True,
        ),
        SolverInfo(
            "qpoases",
            _no_tolerance,
            warm_start=False,
            solver_time=_extras_key("solve_time"),
            iterations=_extras_key("iterations"),
            time_limit_option="CPUtime",
            optional=True,
        ),
    ]
}


#: Environment variable: comma-separated modules imported with this one, each adding
#: solvers with :func:`add_solver` (a solver kept outside the package, or a test's).
SOLVER_MODULES_ENV = "QPBENCH_SOLVER_MODULES"


def add_solver(info: SolverInfo) -> None:
    """Add (or replace) a solver: its settings, solve function, session, colour and
    loop config all come from ``info``. A permanent solver is an entry of
    :data:`SOLVERS` instead."""
    SOLVERS[info.name] = info


def _import_solver_modules() -> None:
    for module in filter(None, os.environ.get(SOLVER_MODULES_ENV, "").split(",")):
        importlib.import_module(module.strip())


_import_solver_modules()


#: What ``qpbench solve`` runs without ``--solvers``: the solvers that need no extra.
DEFAULT_SOLVERS: tuple[str, ...] = tuple(
    name for name, info in SOLVERS.items() if not info.optional
)


def solver_packages() -> list[str]:
    """The distributions of the solvers that name one (:attr:`SolverInfo.package`)."""
    return [info.package for info in SOLVERS.values() if info.package]


def load_target(target: str) -> Any:
    """The object named by ``"module:attribute"``."""
    module, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module), attribute)


def runs_on(name: str, formulation: str) -> bool:
    """Whether solver ``name`` runs on ``formulation`` (unknown solvers: condensed only)."""
    info = SOLVERS.get(name)
    formulations = info.formulations if info is not None else ("condensed",)
    return formulation in formulations


def custom_solver_info(name: str) -> SolverInfo:
    """Registry entry for a user (or test) solver given as ``module:function``.

    Such a solver gets ``eps_abs=ε, eps_rel=0`` and is warm-started.

    Parameters
    ----------
    name
        The name under which it appears in the results.
    """
    return SolverInfo(
        name,
        _eps_abs_rel,
        warm_start=True,
        solver_time=_extras_key("solve_time"),
        iterations=_extras_key("iterations"),
    )
