"""Neural-dynamics QP solvers of the paper (RNN (14), DNN of [21]) for qpsolvers."""

from .dnn import dnn_solve_problem
from .registry import is_installed, register_mpc_solvers, register_solvers, warm_up
from .rnn import rnn_solve_problem

__all__ = [
    "dnn_solve_problem",
    "is_installed",
    "register_mpc_solvers",
    "register_solvers",
    "rnn_solve_problem",
    "warm_up",
]
