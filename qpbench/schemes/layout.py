"""Horizon layouts of the schemes' QPs, for the shifted MPC warm start.

For the condensed RHC QP (10) (:class:`qpbench.schemes.rhc.RHCBuilder`):

- ``x = vec(ΔŨ)`` is joint-major, ``x[j*Nu + i] = Δu_j(k+i|k)``: one block of
  ``Nu`` entries per joint;
- ``G = I_p ⊗ M'`` with ``M' = [A; -A; E; -E; I; -I]`` (A is N×Nu, E and I are
  Nu×Nu), so each joint owns ``2N + 4Nu`` consecutive rows: N angle-upper, N
  angle-lower, Nu velocity-upper, Nu velocity-lower, Nu acceleration-upper,
  Nu acceleration-lower; each of these six is a horizon block of ``z``;
- the 3 rows of the terminal constraint (9e) are not horizon-indexed (``y``
  has no block);
- there are no box bounds.

The MAN (15) and MVN (16) QPs decide one step only: they have no layout
(:func:`layout_from_metadata` returns None and the warm start is unshifted).

The uncondensed scheme (9) (:class:`qpbench.schemes.sparse.SparseRHCBuilder`)
has no layout either: its variables are ordered stage by stage
(``[Δu_0, s_1, Δu_1, …]``), so one joint's horizon is strided, not the
contiguous block a :class:`Block` describes; :func:`controller_layout` returns
None for it, and ``shifted`` falls back to ``unshifted`` (the default, and the
better guess on these QPs, below).

Measured on these QPs: the shift is the textbook MPC guess, but with the
terminal constraint (9e) at ``k+N`` the optimal plan is relative to the end of
the horizon rather than to time. On the experiment window (τ = 1 ms, N = 18,
Nu = 12) each joint's plan is "wait, then move at the acceleration limit over
the last Nu − 5 steps" at every step (about 33 acceleration rows active, the
same ones from step to step), so the unshifted previous solution is 20× closer
to the next one than the shifted one (‖x_k − x_{k+1}‖ 1.9e-3 against 3.9e-2,
median over 60 steps), and on fig8 1.5e-2 against 2.3e-2. See
``problems/bench_sessions.py`` for what each solver makes of both.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from qpbench.sessions.warm_start import Block, HorizonLayout

logger = logging.getLogger(__name__)

#: Names of the six row blocks of one joint in ``M'``, in order.
CONDENSED_ROW_BLOCKS = (
    "angle_upper",
    "angle_lower",
    "velocity_upper",
    "velocity_lower",
    "acceleration_upper",
    "acceleration_lower",
)


def condensed_rows(N: int, Nu: int, p: int = 7) -> dict[tuple[str, int], Block]:
    """Row blocks of ``G`` in the condensed QP (10), keyed ``(block name, joint)``.

    Parameters
    ----------
    N, Nu
        Prediction and control horizons [steps].
    p
        Number of joints.
    """
    lengths = (N, N, Nu, Nu, Nu, Nu)
    per_joint = 2 * N + 4 * Nu
    out: dict[tuple[str, int], Block] = {}
    for j in range(p):
        offset = j * per_joint
        for name, length in zip(CONDENSED_ROW_BLOCKS, lengths, strict=True):
            out[(name, j)] = Block(offset, length)
            offset += length
    return out


def condensed_layout(
    N: int,
    Nu: int,
    p: int = 7,
    n_eq: int = 3,
    x_tail: str = "zero",
    dual_tail: str = "repeat",
) -> HorizonLayout:
    """The horizon layout of the condensed RHC QP (10).

    Parameters
    ----------
    N, Nu
        Prediction and control horizons [steps].
    p
        Number of joints.
    n_eq
        Rows of the terminal constraint (9e) (3, or 0 for the relaxed QP).
    x_tail, dual_tail
        What the freed last entry of a shifted block becomes (``"zero"`` or
        ``"repeat"``): Δu = 0 (keep the last planned velocity) by default for
        the primal, the last multiplier for the duals.
    """
    rows = condensed_rows(N, Nu, p)
    return HorizonLayout(
        n=p * Nu,
        n_eq=n_eq,
        n_ineq=p * (2 * N + 4 * Nu),
        x=tuple(Block(j * Nu, Nu) for j in range(p)),
        z=tuple(rows[(name, j)] for j in range(p) for name in CONDENSED_ROW_BLOCKS),
        x_tail=x_tail,
        dual_tail=dual_tail,
    )


def layout_from_metadata(meta: Mapping[str, np.ndarray], p: int = 7) -> HorizonLayout | None:
    """The layout of an instance file's QP, from its metadata (None if it has none).

    Files without a ``scheme`` entry are RHC ones.
    """
    scheme = str(np.asarray(meta["scheme"])) if "scheme" in meta else "rhc"
    if scheme != "rhc" or "N" not in meta or "Nu" not in meta:
        return None
    return condensed_layout(int(meta["N"]), int(meta["Nu"]), p)


def controller_layout(controller: object) -> HorizonLayout | None:
    """The layout of a controller's QPs.

    None for schemes that decide one step only, and for the sparse form (9).
    """
    if getattr(controller, "scheme", None) != "rhc":
        return None
    if getattr(controller, "formulation", "condensed") != "condensed":
        return None
    builder = getattr(controller, "builder", None)
    if builder is None:
        return None
    s = builder.settings
    return condensed_layout(s.N, s.Nu, builder.p)


def with_equalities(layout: HorizonLayout, n_eq: int) -> HorizonLayout:
    """The same layout for a QP with ``n_eq`` equality rows (e.g. 0 once (9e) is dropped)."""
    if n_eq == layout.n_eq:
        return layout
    return replace(layout, n_eq=n_eq, y=())
