"""Fig. 7's two readings of the dual network [21] in a short closed loop on fig1.

With (9e) eliminated in closed form, no inequality is active on fig1 and the
DNN's output at any state is the RHC solution: the run is the reference run.
With (9e) as two inequality rows the network evolves the equality itself, one
window τ per step, so it lags behind: far off at γ = 100, closer at γ = 5e4.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from qpbench.loop.compare import CONFIGS
from qpbench.loop.simulate import simulate
from qpbench.model.scenario import load_scenario
from qpbench.sessions import WarmStarter, open_session
from qpbench.solvers import dnn_solve_problem, register_solvers

from .solver_fixtures import random_qp

STOP = 1.0  # s of fig1
#: Closed-form reading: the same path as the reference run [m].
SAME = 1e-9
#: Rows reading at γ = 100: at least this far from the reference run's path [m]
#: (measured 3.6e-3 m over the first second).
FAR = 1e-3
#: Rows reading at γ = 5e4: at least this factor closer than at γ = 100
#: (measured about 12), yet not on the reference path (measured 3.0e-4 m).
CLOSER = 3.0


def test_session_carries_the_full_rows_state() -> None:
    """Three windows through the session are one window three times as long.

    The state of the rows reading holds both rows ``(z₊, z₋)`` of each equality;
    ``y = z₊ - z₋`` alone would lose their common part (on this QP the
    restart from ``y`` ends 8e-5 away).
    """
    problem = random_qp(8, 2, 6, box=True, seed=2, pd=1.0)
    settings = {"mode": "realtime", "gamma": 100.0, "equality": "rows", "window": 0.01}
    session = open_session("dnn", problem, settings)
    warm = WarmStarter("unshifted")
    carried = from_y = None
    for _ in range(3):
        carried = session.solve(problem, warm(carried, problem))
        parts = {}
        if from_y is not None:
            parts = {"init_y": from_y.y, "init_z": from_y.z, "init_z_box": from_y.z_box}
        from_y = dnn_solve_problem(problem, **settings, **parts)
    once = dnn_solve_problem(problem, **{**settings, "window": 0.03})
    assert carried is not None and from_y is not None
    assert np.max(np.abs(carried.x - once.x)) <= 1e-7
    assert np.max(np.abs(from_y.x - once.x)) > 1e-6  # the test can tell the two apart


def _distance(record: pd.DataFrame, reference: pd.DataFrame) -> float:
    """Largest end-effector distance between two runs [m]."""
    cols = ["f_x", "f_y", "f_z"]
    assert len(record) == len(reference)
    return float(np.linalg.norm(record[cols].to_numpy() - reference[cols].to_numpy(), axis=1).max())


@pytest.mark.slow
def test_only_the_rows_reading_departs_from_the_reference() -> None:
    register_solvers()
    scenario = load_scenario("fig1")
    runs = {}
    for name in (
        "reference",
        "dnn-realtime-g100",
        "dnn-rows-realtime-g100",
        "dnn-rows-realtime-g5e4",
    ):
        result = simulate(scenario, CONFIGS[name].loop_solver(scenario), stop=STOP)
        assert result.metrics.failed_steps == 0, name
        runs[name] = result.record
    ref = runs["reference"]
    closed = _distance(runs["dnn-realtime-g100"], ref)
    rows_slow = _distance(runs["dnn-rows-realtime-g100"], ref)
    rows_fast = _distance(runs["dnn-rows-realtime-g5e4"], ref)
    assert closed <= SAME
    assert rows_slow >= FAR
    assert SAME < rows_fast <= rows_slow / CLOSER


def test_qpbench_all_runs_both_readings_on_fig1() -> None:
    from qpbench.pipeline import FULL

    on_fig1 = {c for scenarios, configs in FULL.loops if "fig1" in scenarios for c in configs}
    assert {"dnn-realtime-g100", "dnn-realtime-g5e4"} <= on_fig1
    assert {"dnn-rows-realtime-g100", "dnn-rows-realtime-g5e4"} <= on_fig1
