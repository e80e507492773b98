"""Registration of the neural solvers in qpsolvers' solver registry."""

from __future__ import annotations

import logging
from collections.abc import Callable

import qpsolvers
import qpsolvers.solvers as qps

from .dnn import dnn_solve_problem
from .rnn import rnn_solve_problem

logger = logging.getLogger(__name__)

SOLVERS: dict[str, Callable[..., qpsolvers.Solution]] = {
    "rnn": rnn_solve_problem,
    "dnn": dnn_solve_problem,
}


def register_solvers() -> list[str]:
    """Add ``"rnn"`` and ``"dnn"`` to qpsolvers' registry (idempotent).

    After this, ``qpsolvers.solve_problem(problem, solver="rnn")`` works, and so
    does ``qpsolvers.solve_qp(..., solver="dnn")``.

    Returns
    -------
    :
        The names registered.
    """
    for name, func in SOLVERS.items():
        qps.solve_function[name] = func
        for registry in (
            qps.available_solvers,
            qps.dense_solvers,
            qpsolvers.available_solvers,
        ):
            if name not in registry:
                registry.append(name)
    logger.debug("registered %s with qpsolvers", sorted(SOLVERS))
    return list(SOLVERS)
