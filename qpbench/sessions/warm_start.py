"""The MPC warm start: the previous step's primal-dual solution, as it is or shifted.

At step ``k`` the solution of the RHC QP predicts the whole horizon; at step
``k+1`` the same plan, one step later, is a good first guess: every
horizon-indexed block of the variables and of the multipliers moves one step
towards its start, and its last entry is repeated (or set to zero). Which
entries form such blocks is problem-specific: it is described by a
:class:`HorizonLayout` (for the condensed QP (10),
:func:`qpbench.schemes.layout.condensed_layout` builds it). Entries outside
every block (e.g. the multipliers of the terminal constraint (9e)) are passed
on unshifted.

Two modes, :data:`MODES`:

``unshifted``
    the previous solution as it is (the default, :data:`DEFAULT_WARM_MODE`);
``shifted``
    shift every block by one step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from qpsolvers import Problem, Solution

from qpbench.sessions.base import WarmStart

logger = logging.getLogger(__name__)

#: Warm-start modes.
MODES = ("shifted", "unshifted")
#: The default. On the RHC QPs (10) the unshifted previous solution is the better
#: guess for rnn, osqp, proxqp, dnn and daqp (measured with
#: ``problems/bench_sessions.py``; the others take no initial point): with the
#: terminal constraint (9e) each plan is anchored at the end of the horizon, and
#: the active acceleration rows stay in the same horizon slots from step to step,
#: so the unshifted solution is about 20x closer to the next one than the shifted.
DEFAULT_WARM_MODE = "unshifted"
#: What the freed last entry of a shifted block becomes.
TAILS = ("repeat", "zero")


@dataclass(frozen=True)
class Block:
    """Horizon-indexed entries ``offset, offset+1, ..., offset+length-1`` (steps 0, 1, ...)."""

    offset: int
    length: int


@dataclass(frozen=True)
class HorizonLayout:
    """Which entries of ``x``, ``z``, ``y``, ``z_box`` are indexed by the horizon.

    Attributes
    ----------
    n, n_eq, n_ineq
        Sizes the layout describes (variables, equalities, rows of G).
    x, z, y, z_box
        Horizon blocks of each vector. Entries in no block keep their value.
    x_tail, dual_tail
        What the last entry of a shifted block becomes: ``"repeat"`` (its old
        value) or ``"zero"``; one choice for the primal, one for the duals.
    """

    n: int
    n_eq: int
    n_ineq: int
    x: tuple[Block, ...] = ()
    z: tuple[Block, ...] = ()
    y: tuple[Block, ...] = ()
    z_box: tuple[Block, ...] = ()
    x_tail: str = "zero"
    dual_tail: str = "repeat"

    def __post_init__(self) -> None:
        for name, size in (("x", self.n), ("z", self.n_ineq), ("y", self.n_eq)):
            _check_blocks(name, getattr(self, name), size)
        _check_blocks("z_box", self.z_box, self.n)
        for tail in (self.x_tail, self.dual_tail):
            if tail not in TAILS:
                raise ValueError(f"tail must be one of {TAILS}, got {tail!r}")

    def fits(self, problem: Problem) -> bool:
        """Whether ``problem`` has the sizes of this layout."""
        n_eq = 0 if problem.A is None else problem.A.shape[0]
        n_ineq = 0 if problem.G is None else problem.G.shape[0]
        return (np.shape(problem.q)[0], n_eq, n_ineq) == (self.n, self.n_eq, self.n_ineq)


def _check_blocks(name: str, blocks: tuple[Block, ...], size: int) -> None:
    covered = np.zeros(size, dtype=int)
    for b in blocks:
        if b.length < 1 or b.offset < 0 or b.offset + b.length > size:
            raise ValueError(f"{name} block {b} does not fit in {size} entries")
        covered[b.offset : b.offset + b.length] += 1
    if np.any(covered > 1):
        raise ValueError(f"{name} blocks overlap")


def shift_vector(v: np.ndarray, blocks: tuple[Block, ...], tail: str = "repeat") -> np.ndarray:
    """Move each block of ``v`` one step towards its start (a new array).

    ``new[o + i] = v[o + i + 1]`` for ``i < L - 1``; ``new[o + L - 1]`` is
    ``v[o + L - 1]`` (``tail="repeat"``) or 0 (``tail="zero"``).
    """
    out = np.array(v, dtype=float, copy=True).reshape(-1)
    for b in blocks:
        lo, hi = b.offset, b.offset + b.length
        out[lo : hi - 1] = v[lo + 1 : hi]
        if tail == "zero":
            out[hi - 1] = 0.0
        else:
            out[hi - 1] = v[hi - 1]
    return out


def all_finite(v: np.ndarray) -> bool:
    """Whether every entry of ``v`` is finite, by one sum (a NaN or ±inf makes it
    non-finite; a sum that overflows rejects a finite vector, which only drops a
    warm start). A few µs on the 588 multipliers of an experiment step, against
    about 8 for ``np.all(np.isfinite(v))``."""
    return bool(np.isfinite(np.add.reduce(v, axis=None)))


def _fit(v: np.ndarray | None, size: int) -> np.ndarray | None:
    if v is None:
        return None
    arr = np.asarray(v, dtype=float)
    if arr.ndim != 1:
        arr = arr.reshape(-1)  # a 1-D array stays the same object (sessions test identity)
    if arr.size != size or not all_finite(arr):
        return None
    return arr


def warm_from_solution(solution: Solution | None, problem: Problem) -> WarmStart | None:
    """The previous solution as a warm start for ``problem``, unshifted.

    Parts whose sizes do not fit the problem (e.g. ``y`` after a step solved
    without the terminal constraint) or that are not finite are left out.
    """
    if solution is None or solution.x is None:
        return None
    n = np.shape(problem.q)[0]
    n_eq = 0 if problem.b is None else np.shape(problem.b)[0]
    n_ineq = 0 if problem.h is None else np.shape(problem.h)[0]
    box = problem.lb is not None or problem.ub is not None
    x = _fit(solution.x, n)
    if x is None:
        return None
    y = _copy(_fit(solution.y, n_eq)) if n_eq else None
    z = _copy(_fit(solution.z, n_ineq)) if n_ineq else None
    z_box = _copy(_fit(getattr(solution, "z_box", None), n)) if box else None
    complete = (y is not None or not n_eq) and (z is not None or not n_ineq)
    complete = complete and (z_box is not None or not box)
    return WarmStart(
        x=x.copy(), y=y, z=z, z_box=z_box, checked=True,
        origin=solution if complete else None,
    )  # fmt: skip


def _copy(v: np.ndarray | None) -> np.ndarray | None:
    return None if v is None else v.copy()


def shift(warm: WarmStart, layout: HorizonLayout) -> WarmStart:
    """``warm`` shifted one step along the horizon of ``layout``."""
    return WarmStart(
        x=None if warm.x is None else shift_vector(warm.x, layout.x, layout.x_tail),
        y=None if warm.y is None else shift_vector(warm.y, layout.y, layout.dual_tail),
        z=None if warm.z is None else shift_vector(warm.z, layout.z, layout.dual_tail),
        z_box=(
            None if warm.z_box is None else shift_vector(warm.z_box, layout.z_box, layout.dual_tail)
        ),
        checked=warm.checked,  # the same sizes, entries moved: as finite as before
    )


@dataclass
class WarmStarter:
    """Turns the previous step's solution into the next step's warm start.

    Parameters
    ----------
    mode
        ``"shifted"`` or ``"unshifted"`` (see module docstring).
    layout
        The horizon layout; without one (or when the problem's sizes do not
        match it), ``shifted`` falls back to ``unshifted``.
    """

    mode: str = DEFAULT_WARM_MODE
    layout: HorizonLayout | None = None
    _warned: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"warm-start mode must be one of {MODES}, got {self.mode!r}")

    def __call__(self, previous: Solution | None, problem: Problem) -> WarmStart | None:
        """The warm start for ``problem`` from the previous step's ``previous``."""
        warm = warm_from_solution(previous, problem)
        if warm is None or self.mode == "unshifted":
            return warm
        if self.layout is None or not self.layout.fits(problem):
            if not self._warned:
                logger.info("no horizon layout for this problem: warm start unshifted")
                self._warned = True
            return warm
        return shift(warm, self.layout)
