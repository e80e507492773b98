"""Registration of qpbench's solvers (rnn, dnn, hpipm, qpoases, added ones) in qpsolvers."""

from __future__ import annotations

import logging

import qpsolvers
import qpsolvers.solvers as qps

from .dnn import dnn_solve_problem
from .rnn import rnn_solve_problem
from .settings import SOLVERS, load_target

logger = logging.getLogger(__name__)


def register_solvers() -> list[str]:
    """Add every solver of the registry (:data:`qpbench.solvers.settings.SOLVERS`) that
    has a ``solve`` function, ``"rnn"`` and ``"dnn"`` first, to qpsolvers (idempotent).

    After this, ``qpsolvers.solve_problem(problem, solver="rnn")`` works, and so
    does ``qpsolvers.solve_qp(..., solver="dnn")``.

    Returns
    -------
    :
        The names registered.
    """
    functions = {
        name: load_target(info.solve) for name, info in SOLVERS.items() if info.solve is not None
    }
    for name, func in functions.items():
        qps.solve_function[name] = func
        sparse = SOLVERS[name].sparse
        for registry in (
            qps.available_solvers,
            qps.sparse_solvers if sparse else qps.dense_solvers,
            qpsolvers.available_solvers,
        ):
            if name not in registry:
                registry.append(name)
    logger.debug("registered %s with qpsolvers", sorted(functions))
    return list(functions)


def register_mpc_solvers() -> list[str]:
    """Add ``"hpipm"`` and ``"qpoases"`` (casadi ``conic`` plugins) to qpsolvers' registry.

    Only the plugins that load are registered; without casadi (the ``mpc``
    extra) nothing is, and the caller skips them with a note. Idempotent.
    HiGHS and QPALM need no registration: qpsolvers has them already.

    Returns
    -------
    :
        The names registered.
    """
    from .casadi_conic import available_plugins, hpipm_solve_problem, qpoases_solve_problem

    functions = {"hpipm": hpipm_solve_problem, "qpoases": qpoases_solve_problem}
    names = [name for name in available_plugins() if name in functions]
    for name in names:
        if qps.solve_function.get(name) not in (None, functions[name]):
            logger.info("%s: qpsolvers' own interface replaced by casadi's conic plugin", name)
        qps.solve_function[name] = functions[name]
        registries = [qps.available_solvers, qpsolvers.available_solvers]
        registries.append(qps.sparse_solvers if name == "hpipm" else qps.dense_solvers)
        for registry in registries:
            if name not in registry:
                registry.append(name)
    missing = sorted(set(functions) - set(names))
    if missing:
        logger.info("not registered (casadi or its plugin missing): %s", ", ".join(missing))
    return names


def is_installed(name: str) -> bool:
    """Whether qpsolvers can run ``name`` here, once qpbench's own solvers are registered.

    ``qpbench solve`` and ``qpbench loop`` skip, with a note, the solvers for which
    this is False (an optional one whose extra is not installed).
    """
    register_solvers()
    register_mpc_solvers()  # hpipm, qpoases, if casadi is installed
    return name in qpsolvers.available_solvers


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel of ``rnn`` and ``dnn``.

    The first call in a fresh environment compiles for about 20 s; later
    processes load the cache in about 1 s. Call this before anything timed, so
    that compilation is never counted as, or cut short as, a solve.

    Returns
    -------
    :
        Seconds spent [s].
    """
    import time

    import numpy as np

    start = time.perf_counter()
    problem = qpsolvers.Problem(
        P=np.array([[2.0, 0.5], [0.5, 1.0]]),
        q=np.array([1.0, -1.0]),
        G=np.array([[1.0, 1.0], [-1.0, 0.0]]),
        h=np.array([1.0, 0.5]),
        A=np.array([[1.0, -1.0]]),
        b=np.array([0.2]),
        lb=np.array([-1.0, -1.0]),
        ub=np.array([1.0, 1.0]),
    )
    # and without boxes or equalities: the dense solvers' fast input path, whose
    # kernels would otherwise load on the first such solve (a few ms)
    plain = qpsolvers.Problem(P=problem.P, q=problem.q, G=problem.G, h=problem.h)
    # the same QPs with each row repeated: too many rows for the RNN's tiny
    # path (which solves the two above), so they compile its general kernel
    many = np.repeat(problem.G, 100, axis=0), np.repeat(problem.h, 100)
    boxed_many = qpsolvers.Problem(problem.P, problem.q, *many, problem.A, problem.b,
                                   problem.lb, problem.ub)  # fmt: skip
    plain_many = qpsolvers.Problem(P=problem.P, q=problem.q, G=many[0], h=many[1])
    for func in (rnn_solve_problem, dnn_solve_problem):
        for settings in ({}, {"mode": "realtime"}, {"time_limit": 10.0}):
            for qp in (problem, plain, boxed_many, plain_many):
                func(qp, **settings)
    seconds = time.perf_counter() - start
    logger.debug("rnn/dnn warm-up took %.1f s", seconds)
    return seconds
