"""Persistent solver sessions, as an MPC loop runs a QP solver.

A session is opened once on the first QP of a chain of steps, keeps the
solver's native workspace, and then, at every step, updates only the data and
solves from a warm start (see :mod:`qpbench.sessions.base`). The warm start is
the previous step's primal-dual solution, as it is or shifted one step along the horizon
(:mod:`qpbench.sessions.warm_start`).
"""

from qpbench.sessions._common import Shape
from qpbench.sessions.base import Session, SessionError, SessionSpec, SessionTiming, WarmStart
from qpbench.sessions.registry import OPENERS, is_native, open_session, register_session
from qpbench.sessions.warm_start import (
    MODES,
    Block,
    HorizonLayout,
    WarmStarter,
    shift,
    warm_from_solution,
)

__all__ = [
    "MODES",
    "OPENERS",
    "Block",
    "HorizonLayout",
    "Session",
    "SessionError",
    "SessionSpec",
    "SessionTiming",
    "Shape",
    "WarmStart",
    "WarmStarter",
    "is_native",
    "open_session",
    "register_session",
    "shift",
    "warm_from_solution",
]
