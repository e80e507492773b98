"""qpbench's hot session adapters against an expert's native loop per solver.

Each native loop below is written against the solver's own Python API, not
qpbench's adapters: set up once on the first QP of a window, solve it, then per
step update only what changes (in an RHC chain: P, q, the equality rows of
(9e) and the right-hand sides; G is constant) and solve, warm from the
previous result, as each solver's documentation does for a sequence of QPs.
The adapter loop opens qpbench's session (:func:`qpbench.sessions.open_session`)
on the same first QP and warm-starts each step from its previous solution,
unshifted, as ``qpbench solve --start hot`` does. Both time update + solve with
:func:`time.perf_counter`, in one process, side by side; each pass of a window
runs every solver once, and the median of a solver is the best of
``--passes`` pass medians.

Usage::

    qpbench dump experiment --steps 5000-5199 --stop 5.2 --every 100000 --sparse --out /tmp/exp
    qpbench dump experiment --steps 0-149 --stop 0.15 --every 100000 --sparse --out /tmp/exp0
    python problems/bench_native_loops.py /tmp/exp0/experiment:0-149 \\
        /tmp/exp/experiment:5001-5199 [--level high] [--solvers osqp ...] [--passes 3]

Prints per window and solver: the adapter's and the native loop's hot medians
[ms], their ratio, and the largest ∞-norm gap between their x.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as spa
from qpsolvers import Problem

from qpbench.instances.load import InstanceCache
from qpbench.sessions import WarmStarter, open_session
from qpbench.solvers.settings import LEVELS, SOLVERS

logger = logging.getLogger(__name__)

#: One timed step: (update + solve time [s], x).
Step = tuple[float, np.ndarray]
#: A native loop: (problems, options) -> one Step per problem after the first.
Loop = Callable[[list[Problem], dict[str, Any]], list[Step]]


# --------------------------------------------------------------------- helpers


def _csc_layout(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSC ``(indptr, indices, flat)`` of a boolean mask; ``flat`` indexes the C-order ravel."""
    cols, rows = np.nonzero(mask.T)  # column-major order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=mask.shape[1]))])
    return indptr, rows, rows * mask.shape[1] + cols


def _upper_positions(matrix: spa.csc_matrix) -> np.ndarray:
    """Positions in ``matrix.data`` of its entries on or above the diagonal."""
    cols = np.repeat(np.arange(matrix.shape[1]), np.diff(matrix.indptr))
    return np.flatnonzero(matrix.indices <= cols)


def _timed(step: Callable[[Problem], np.ndarray], problems: list[Problem]) -> list[Step]:
    out = []
    for problem in problems[1:]:
        start = time.perf_counter()
        x = step(problem)
        out.append((time.perf_counter() - start, np.array(x, dtype=float)))
    return out


# ---------------------------------------------------------------- native loops


def osqp_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """OSQP on the condensed QP: ``l ≤ [A; G] x ≤ u``, ``Ax_idx`` = the rows of A."""
    import osqp

    p0 = problems[0]
    n, me = p0.q.size, p0.A.shape[0]
    P_ptr, P_ind, P_flat = _csc_layout(np.triu(np.ones((n, n), bool)))
    C_mask = np.vstack([np.ones(p0.A.shape, bool), p0.G != 0])
    C_ptr, C_ind, C_flat = _csc_layout(C_mask)
    C0 = np.vstack([p0.A, p0.G])
    A_idx = np.flatnonzero(C_ind < me)  # data positions of A's entries
    A_flat = C_flat[A_idx]  # into A's ravel: its rows come first, same width
    lower = np.concatenate([p0.b, np.full(p0.h.size, -np.inf)])
    solver = osqp.OSQP()
    solver.setup(
        P=spa.csc_matrix((p0.P.ravel()[P_flat], P_ind, P_ptr), shape=(n, n)),
        q=p0.q,
        A=spa.csc_matrix((C0.ravel()[C_flat], C_ind, C_ptr), shape=C_mask.shape),
        l=lower,
        u=np.concatenate([p0.b, p0.h]),
        verbose=False,
        **options,
    )
    solver.solve(raise_error=False)
    rho = solver.settings.rho

    def step(p: Problem) -> np.ndarray:
        lower[:me] = p.b
        solver.update(
            q=p.q,
            l=lower,
            u=np.concatenate([p.b, p.h]),
            Px=p.P.ravel()[P_flat],
            Ax=p.A.ravel()[A_flat],
            Ax_idx=A_idx,
        )
        solver.update_settings(rho=rho)  # from the configured ρ, not the last adapted one
        return solver.solve(raise_error=False).x

    return _timed(step, problems)


def clarabel_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """Clarabel on the condensed QP, in-place ``update`` with ``(indices, values)`` of A."""
    import clarabel

    p0 = problems[0]
    n, me = p0.q.size, p0.A.shape[0]
    P_ptr, P_ind, P_flat = _csc_layout(np.triu(np.ones((n, n), bool)))
    C_mask = np.vstack([np.ones(p0.A.shape, bool), p0.G != 0])
    C_ptr, C_ind, C_flat = _csc_layout(C_mask)
    C0 = np.vstack([p0.A, p0.G])
    A_idx = np.flatnonzero(C_ind < me)
    A_flat = C_flat[A_idx]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False
    settings.input_sparse_dropzeros = False
    for key, value in options.items():
        setattr(settings, key, value)
    solver = clarabel.DefaultSolver(
        spa.csc_matrix((p0.P.ravel()[P_flat], P_ind, P_ptr), shape=(n, n)),
        p0.q,
        spa.csc_matrix((C0.ravel()[C_flat], C_ind, C_ptr), shape=C_mask.shape),
        np.concatenate([p0.b, p0.h]),
        [clarabel.ZeroConeT(me), clarabel.NonnegativeConeT(p0.h.size)],
        settings,
    )
    solver.solve()

    def step(p: Problem) -> np.ndarray:
        solver.update(
            P=p.P.ravel()[P_flat],
            q=p.q,
            A=(A_idx, p.A.ravel()[A_flat]),
            b=np.concatenate([p.b, p.h]),
        )
        return solver.solve().x

    return _timed(step, problems)


def proxqp_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """ProxQP dense, ``PrimalDualLDLT``, ``WARM_START_WITH_PREVIOUS_RESULT``, C kept."""
    from proxsuite import proxqp

    p0 = problems[0]
    qp = proxqp.dense.QP(
        p0.q.size,
        p0.A.shape[0],
        p0.G.shape[0],
        False,
        proxqp.dense.HessianType.Dense,
        proxqp.dense.DenseBackend.PrimalDualLDLT,
    )
    qp.settings.verbose = False
    for key, value in options.items():
        setattr(qp.settings, key, value)
    qp.init(p0.P, p0.q, p0.A, p0.b, p0.G, np.full(p0.h.size, -np.inf), p0.h)
    qp.solve()
    qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT

    def step(p: Problem) -> np.ndarray:
        qp.update(H=p.P, g=p.q, A=p.A, b=p.b, u=p.h)
        qp.solve()
        return qp.results.x

    return _timed(step, problems)


def piqp_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """PIQP dense, column-major arrays, preconditioner reused on update, G kept."""
    import piqp

    p0 = problems[0]
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    solver.settings.preconditioner_reuse_on_update = True
    for key, value in options.items():
        setattr(solver.settings, key, value)
    F = np.asfortranarray
    solver.setup(F(p0.P), p0.q, F(p0.A), p0.b, F(p0.G), None, p0.h, None, None)
    solver.solve()

    def step(p: Problem) -> np.ndarray:
        solver.update(P=F(p.P), c=p.q, A=F(p.A), b=p.b, h_u=p.h)
        solver.solve()
        return solver.result.x

    return _timed(step, problems)


def daqp_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """DAQP: ``[G; A]`` written once, A's rows in place; the working set kept."""
    from ctypes import c_int

    import daqp

    p0 = problems[0]
    mi, me = p0.G.shape[0], p0.A.shape[0]
    Atot = np.vstack([p0.G, p0.A])
    upper = np.concatenate([p0.h, p0.b])
    lower = np.concatenate([np.full(mi, -1e30), p0.b])
    sense = np.zeros(mi + me, dtype=c_int)
    sense[mi:] = 5  # equality
    model = daqp.Model()
    model.setup(p0.P, p0.q, Atot, upper, lower, sense)
    model.settings = {**model.settings, **options}
    model.solve()

    def step(p: Problem) -> np.ndarray:
        Atot[mi:] = p.A
        upper[:mi] = p.h
        upper[mi:] = p.b
        lower[mi:] = p.b
        model.update(H=p.P, f=p.q, A=Atot, bupper=upper, blower=lower)
        return model.solve()[0]

    return _timed(step, problems)


def rnn_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """qpbench's RNN: its solve function, warm from the last x, λ, μ, factors reused."""
    from qpbench.solvers import rnn_solve_problem

    last = rnn_solve_problem(problems[0], reuse_factors=True, **options)

    def step(p: Problem) -> np.ndarray:
        nonlocal last
        last = rnn_solve_problem(
            p,
            initvals=last.x,
            init_y=last.y,
            init_z=last.z,
            reuse_factors=True,
            **options,
        )
        return last.x

    return _timed(step, problems)


def piqp_sparse_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """PIQP's ``SparseSolver`` on the sparse form (9), P and A values updated in place."""
    import piqp

    p0 = problems[0]
    n = p0.q.size
    solver = piqp.SparseSolver()
    solver.settings.verbose = False
    solver.settings.preconditioner_reuse_on_update = True
    for key, value in options.items():
        setattr(solver.settings, key, value)
    empty = spa.csc_matrix((0, n))
    solver.setup(p0.P, p0.q, p0.A, p0.b, empty, None, np.zeros(0), p0.lb, p0.ub)
    solver.solve()

    def step(p: Problem) -> np.ndarray:
        solver.update(P=p.P, c=p.q, A=p.A, b=p.b, x_l=p.lb, x_u=p.ub)
        solver.solve()
        return solver.result.x

    return _timed(step, problems)


def proxqp_sparse_loop(problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """ProxQP's sparse ``QP`` on the sparse form (9), the box as rows ``C = I``."""
    from proxsuite import proxqp

    p0 = problems[0]
    n = p0.q.size
    qp = proxqp.sparse.QP(n, p0.A.shape[0], n)
    qp.settings.verbose = False
    for key, value in options.items():
        setattr(qp.settings, key, value)
    qp.init(p0.P, p0.q, p0.A, p0.b, spa.eye(n, format="csc"), p0.lb, p0.ub)
    qp.solve()
    qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT

    def step(p: Problem) -> np.ndarray:
        qp.update(H=p.P, g=p.q, A=p.A, b=p.b, l=p.lb, u=p.ub)
        qp.solve()
        return qp.results.x

    return _timed(step, problems)


@dataclass(frozen=True)
class Native:
    """A solver's native loop: ``solver`` its qpbench name, ``sparse`` on the form (9)."""

    solver: str
    loop: Loop
    sparse: bool = False

    @property
    def label(self) -> str:
        """Name in the printed table (``-sparse`` on the form (9))."""
        return self.solver + ("-sparse" if self.sparse else "")


#: The native loops, by label.
NATIVES: dict[str, Native] = {
    n.label: n
    for n in (
        Native("osqp", osqp_loop),
        Native("clarabel", clarabel_loop),
        Native("proxqp", proxqp_loop),
        Native("piqp", piqp_loop),
        Native("daqp", daqp_loop),
        Native("rnn", rnn_loop),
        Native("piqp", piqp_sparse_loop, sparse=True),
        Native("proxqp", proxqp_sparse_loop, sparse=True),
    )
}


def adapter_loop(solver: str, problems: list[Problem], options: dict[str, Any]) -> list[Step]:
    """qpbench's session of ``solver``, warm from its previous solution (unshifted)."""
    session = open_session(solver, problems[0], options)
    starter = WarmStarter("unshifted")
    previous = session.solve(problems[0])
    out = []
    try:
        for problem in problems[1:]:
            warm = starter(previous if previous.found else None, problem)
            solution = session.solve(problem, warm)
            out.append((session.timing.step, np.array(solution.x, dtype=float)))
            previous = solution
    finally:
        session.close()
    return out


def options_for(solver: str, level: str) -> dict[str, Any]:
    """The solver's options at ``level``, as ``qpbench solve`` gives them."""
    return SOLVERS[solver].settings(LEVELS[level])


def load_steps(directory: Path, first: int, last: int, sparse: bool) -> list[Problem]:
    """Steps ``first..last`` of a dumped scenario, dense (10) or sparse (9) files."""
    suffix = ".sparse.npz" if sparse else ".npz"
    cache = InstanceCache()  # as ``qpbench solve`` reads them: one shared array for G
    return [cache.get(directory / f"step_{k:05d}{suffix}")[0] for k in range(first, last + 1)]


def compare(
    windows: list[tuple[str, dict[bool, list[Problem]]]],
    labels: list[str],
    level: str,
    passes: int,
) -> list[dict[str, Any]]:
    """Adapter and native hot medians per (window, solver), best of ``passes``."""
    rows = []
    for name, forms in windows:
        best: dict[tuple[str, str], float] = {}
        gaps: dict[str, float] = {}
        for _ in range(passes):
            for label in labels:
                native = NATIVES[label]
                problems = forms[native.sparse]
                options = options_for(native.solver, level)
                for kind in ("adapter", "native"):
                    if kind == "adapter":
                        steps = adapter_loop(native.solver, problems, options)
                        xa = [x for _, x in steps]
                    else:
                        steps = native.loop(problems, options)
                        gap = max(
                            float(np.max(np.abs(a - b)))
                            for a, (_, b) in zip(xa, steps, strict=True)
                        )
                        gaps[label] = max(gaps.get(label, 0.0), gap)
                    median = float(np.median([t for t, _ in steps]))
                    best[(label, kind)] = min(best.get((label, kind), np.inf), median)
        for label in labels:
            a, n = best[(label, "adapter")], best[(label, "native")]
            rows.append(
                {
                    "window": name,
                    "solver": label,
                    "adapter_ms": 1e3 * a,
                    "native_ms": 1e3 * n,
                    "ratio": a / n,
                    "max_x_gap": gaps[label],
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print the table; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("windows", nargs="+", help="DUMP/<scenario>:FIRST-LAST")
    parser.add_argument("--solvers", nargs="+", default=list(NATIVES), choices=list(NATIVES))
    parser.add_argument("--level", default="high", choices=list(LEVELS))
    parser.add_argument("--passes", type=int, default=3)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    windows = []
    need_sparse = any(NATIVES[s].sparse for s in args.solvers)
    for spec in args.windows:
        path, _, span = spec.rpartition(":")
        first, last = (int(v) for v in span.split("-"))
        forms = {False: load_steps(Path(path), first, last, False)}
        if need_sparse:
            forms[True] = load_steps(Path(path), first, last, True)
        windows.append((f"{Path(path).name} {first}-{last}", forms))
    rows = compare(windows, args.solvers, args.level, args.passes)
    print(f"level {args.level}, best of {args.passes} passes, hot medians [ms]")
    print(f"{'window':<22} {'solver':<16} {'adapter':>8} {'native':>8} {'ratio':>6} {'x gap':>8}")
    for r in rows:
        print(
            f"{r['window']:<22} {r['solver']:<16} {r['adapter_ms']:8.3f} "
            f"{r['native_ms']:8.3f} {r['ratio']:6.2f} {r['max_x_gap']:8.1e}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
