"""RNN session: qpbench's RNN (14) with its state and its factor cache carried over.

The RNN's state is ``(x, λ, μ)``; the warm start sets all of it
(``initvals = x``, ``init_y``, ``init_z``, ``init_z_box``). Its workspace
(:class:`qpbench.solvers.rnn.RNNWorkspace`) holds the settings, checked once,
and its own factor cache (the Cholesky factor of P and the rows ``L⁻¹Gᵀ``,
used with ``reuse_factors=True``): the kernel reuses them as they are while P
and G are bitwise equal to the data they came from, and, while G is and P has
moved only a little (consecutive MPC steps), as the chord of each Newton step,
refined against the new P (the answer agrees with a fresh solve to the
tolerance); a P far from it is factored again. It also keeps the kernel's work array (info, step
direction, proximal centre) and unit scaling across steps, allocated once per
problem size.
"""

from __future__ import annotations

import logging

from qpsolvers import Problem, Solution

from qpbench.sessions._common import BaseSession, warm_parts
from qpbench.sessions.base import WarmStart
from qpbench.solvers.rnn import RNNWorkspace

logger = logging.getLogger(__name__)


class RNNSession(BaseSession):
    """The RNN, warm-started with x, y, z (and z_box), factors cached."""

    name = "rnn"
    native = True

    def _setup(self, problem: Problem) -> None:
        self._workspace = RNNWorkspace({**self.settings, "reuse_factors": True})

    def _update(self, problem: Problem) -> None:
        pass

    def _solve(self, problem: Problem, warm: WarmStart | None) -> Solution:
        x0, y0, z0, zb0 = warm_parts(warm, self.shape)
        return self._workspace.solve(problem, x0, (y0, z0, zb0))
