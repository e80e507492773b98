"""The settings rule, and every option qpbench sets beyond it, with the reason.

The rule: at ``default`` a solver runs with its own defaults; at ``low``,
``mid`` and ``high`` with its own defaults plus the level's tolerance ε (its
absolute tolerance, relative 0; :mod:`qpbench.solvers.settings`). ``tuned``
is the exception: the options of a settings file chosen by ``qpbench tune``
(:mod:`qpbench.bench.tune`). Nothing else is tuned. The options below are
set on top of that, none of them a tuning choice: the solver's own timer or
time limit, two fixes without which a solver cannot reach 1e-9 on these QPs
(HiGHS, HPIPM), and what its documentation asks for to update a workspace in
place over a sequence of QPs (hot sessions, :mod:`qpbench.sessions`).

This table is the one statement of those options; the report prints it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExtraOption:
    """An option qpbench sets beyond a solver's defaults and the level's tolerance.

    Attributes
    ----------
    solver
        Solver name.
    option
        The option and its value, as the solver spells it.
    where
        ``every call``, ``hot sessions`` or a level.
    why
        The reason.
    """

    solver: str
    option: str
    where: str
    why: str


#: Every option set beyond the rule, per solver.
EXTRA_OPTIONS: tuple[ExtraOption, ...] = (
    ExtraOption("all", "verbose = False", "every call", "no printing inside the timed call"),
    ExtraOption(
        "rnn, dnn, osqp, clarabel, highs, qpalm",
        "time_limit = --time-limit",
        "every call",
        "the solver stops by itself at the runner's limit instead of being killed",
    ),
    ExtraOption(
        "proxqp, piqp",
        "compute_timings = True",
        "every call",
        "switches on their own timer (solver_time); iterations unchanged",
    ),
    ExtraOption(
        "highs",
        "qp_regularization_value = ε/1000",
        "low, mid, high",
        "its default regularisation 1e-7·I leaves a dual residual no tolerance removes",
    ),
    ExtraOption(
        "hpipm",
        "inf = 1e3 (casadi's stand-in for ±∞)",
        "every call",
        "with casadi's 1e8 HPIPM stalls before 1e-9 on the unbounded velocity states",
    ),
    ExtraOption(
        "osqp",
        "update_settings(rho = its configured value) after each update",
        "hot sessions",
        "each step starts from the configured ρ, as a cold call does: a kept adapted ρ "
        "took 825 iterations per step on the sparse form (9) of experiment against 275",
    ),
    ExtraOption(
        "clarabel",
        "presolve_enable = False, input_sparse_dropzeros = False",
        "hot sessions",
        "required by Clarabel for in-place data updates (is_data_update_allowed)",
    ),
    ExtraOption(
        "proxqp",
        "dense_backend = PrimalDualLDLT",
        "hot sessions",
        "measured on the RHC QPs: 4 iterations against 6, ×1.6-1.8 faster than PrimalLDLT, "
        "which Automatic picks for them (sessions/proxqp.py)",
    ),
    ExtraOption(
        "proxqp",
        "initial_guess = WARM_START_WITH_PREVIOUS_RESULT",
        "hot sessions",
        "proxsuite's recipe for a sequence of QPs: keeps the last result and its "
        "proximal parameters across update()",
    ),
    ExtraOption(
        "piqp",
        "preconditioner_reuse_on_update = True",
        "hot sessions",
        "PIQP's recipe for a sequence of QPs: the setup's preconditioner is kept",
    ),
)


def settings_rule_markdown() -> str:
    """The rule and the table of :data:`EXTRA_OPTIONS`, as Markdown (no heading)."""
    lines = [
        "`default`, `low`, `mid` and `high` are each solver's own defaults plus, at "
        "`low`/`mid`/`high`, the level's tolerance ε as its absolute tolerance "
        "(relative 0). Nothing else is tuned; `tuned` rows, where present, use the "
        "options chosen by `qpbench tune` on training steps. Options set beyond that, "
        "none a tuning choice: timers and time limits, two fixes without which a solver "
        "cannot reach 1e-9 here, and what each solver's documentation asks for to "
        "update a workspace in place over a sequence of QPs (hot sessions):",
        "",
        "| solver | option | where | why |",
        "|---|---|---|---|",
    ]
    lines += [f"| {o.solver} | `{o.option}` | {o.where} | {o.why} |" for o in EXTRA_OPTIONS]
    lines.append("")
    lines.append(
        "On the sparse form (9), hot proxqp and piqp sessions use the libraries' sparse "
        "backends (`proxqp.sparse.QP`, `piqp.SparseSolver`), as their cold calls do."
    )
    return "\n".join(lines) + "\n"
