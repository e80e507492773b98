"""The one registry of session adapters: solver name -> opener.

``open_session("osqp", first_problem, settings)`` opens OSQP's native session;
a solver without an adapter (any other qpsolvers solver, or a user's solve
function) gets a :class:`~qpbench.sessions.generic.GenericSession`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from qpsolvers import Problem, Solution

from qpbench.sessions.base import Session, SessionSpec
from qpbench.sessions.clarabel import ClarabelSession
from qpbench.sessions.daqp import DAQPSession
from qpbench.sessions.dnn import DNNSession
from qpbench.sessions.generic import GenericSession
from qpbench.sessions.osqp import OSQPSession
from qpbench.sessions.piqp import PIQPSession
from qpbench.sessions.proxqp import ProxQPSession
from qpbench.sessions.quadprog import QuadprogSession
from qpbench.sessions.rnn import RNNSession
from qpbench.solvers.settings import SOLVERS, load_target

logger = logging.getLogger(__name__)

Opener = Callable[..., Session]

#: Solver name -> opener ``(first_problem, settings, **extras) -> Session``. Other
#: modules (e.g. the sparse formulation's HPIPM and qpOASES adapters) register here;
#: ``extras`` are a :class:`SessionSpec`'s adapter-specific data (e.g. stage sizes).
OPENERS: dict[str, Opener] = {
    "osqp": OSQPSession,
    "proxqp": ProxQPSession,
    "piqp": PIQPSession,
    "daqp": DAQPSession,
    "clarabel": ClarabelSession,
    "quadprog": QuadprogSession,
    "rnn": RNNSession,
    "dnn": DNNSession,
}


def _hpipm(*args: Any, **kwargs: Any) -> Session:
    from qpbench.sessions.hpipm import HpipmSession  # casadi: the mpc extra

    return HpipmSession(*args, **kwargs)


def _qpoases(*args: Any, **kwargs: Any) -> Session:
    from qpbench.sessions.qpoases import QpoasesSession  # casadi: the mpc extra

    return QpoasesSession(*args, **kwargs)


# the lazy openers say what their class says (casadi's conic sessions keep their workspace)
_hpipm.native = _qpoases.native = True  # type: ignore[attr-defined]
OPENERS.update(hpipm=_hpipm, qpoases=_qpoases)


def register_session(solver: str, opener: Opener) -> None:
    """Add (or replace) the session adapter of ``solver``."""
    OPENERS[solver] = opener


def open_session(
    solver: str | SessionSpec,
    first_problem: Problem,
    settings: dict[str, Any] | None = None,
    function: Callable[..., Solution] | None = None,
) -> Session:
    """Open a session of ``solver``, set up on the chain's first problem.

    Parameters
    ----------
    solver
        Solver name, or a :class:`SessionSpec` (name, settings, and extras passed
        to the opener as keyword arguments).
    first_problem
        The first QP of the chain (sizes and sparsity pattern of all others).
    settings
        The solver's own options for every solve (e.g.
        ``SOLVERS[name].settings(level, time_limit)``).
    function
        For a solver without an adapter: a qpsolvers-style solve function to
        call instead of ``qpsolvers.solve_problem``.
    """
    extras: dict[str, Any] = {}
    if isinstance(solver, SessionSpec):
        settings = {**solver.settings, **(settings or {})}
        extras = dict(solver.extras)
        solver = solver.solver
    settings = dict(settings or {})
    opener = _opener(solver) if function is None else None
    if opener is None:
        return GenericSession(solver, first_problem, settings, function=function)
    return opener(first_problem, settings, **extras)


def _opener(solver: str) -> Opener | None:
    """The adapter of ``solver``: :data:`OPENERS`, else the settings registry's
    ``session`` (imported on first use), else None (a generic session)."""
    opener = OPENERS.get(solver)
    if opener is None:
        info = SOLVERS.get(solver)
        if info is not None and info.session is not None:
            opener = load_target(info.session)
    return opener


def is_native(solver: str) -> bool:
    """Whether ``solver``'s adapter keeps a native workspace (class default; the lazy
    casadi openers carry their class's value, so this needs no casadi)."""
    opener = _opener(solver)
    return bool(getattr(opener, "native", False))
