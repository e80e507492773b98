"""The closed loop (`problems/README.md`) with the paper's scenarios (10 s each, ~1 s to run).

These check the paper's claims on the full-length scenarios.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpbench.instances.dump import dump_scenario
from qpbench.loop.simulate import simulate
from qpbench.loop.solver import LoopSolver
from qpbench.model.scenario import load_scenario

MARGIN_TOL = 1e-9  # rad, rad/s, rad/s²: solver round-off on an active limit


@pytest.fixture(scope="module")
def runs():
    names = ("fig1", "fig2", "fig3a", "fig3b", "fig8")
    return {name: simulate(load_scenario(name)) for name in names}


def test_fig1_tracks_within_a_millimetre_inside_all_limits(runs):
    m = runs["fig1"].metrics
    assert m.msre <= 1e-3
    assert m.failed_steps == 0
    assert min(m.margin_theta, m.margin_dtheta, m.margin_ddtheta) >= 0.0


def test_heavier_q_and_shorter_horizon_track_better(runs):
    assert runs["fig3a"].metrics.msre < runs["fig1"].metrics.msre
    assert runs["fig3b"].metrics.msre < runs["fig1"].metrics.msre


def test_without_velocity_penalty_joints_move_more_steeply(runs):
    def steepness(run):
        u = run.record[[f"u_{j}" for j in range(7)]].to_numpy()
        return np.abs(u).max()

    assert steepness(runs["fig2"]) > steepness(runs["fig1"])


def test_fig8_recovers_within_0_3_s(runs):
    m = runs["fig8"].metrics
    assert m.recovery_time <= 0.3
    assert m.failed_steps == 0
    assert min(m.margin_theta, m.margin_dtheta, m.margin_ddtheta) >= -MARGIN_TOL
    record = runs["fig8"].record
    jump = record.loc[record.t.between(1.995, 2.005), "error"].max()
    assert jump > 5e-3  # the disturbance really moved the arm


def test_infeasible_step_falls_back_and_run_finishes(tmp_path):
    result = dump_scenario(load_scenario("fig8-n5"), tmp_path, stop=2.5)
    record = result.loop.record
    assert len(record) == 250
    failed = record[~record.accepted]
    assert len(failed) >= 1
    assert failed.k.iloc[0] == 200  # t = 2 s, right after the disturbance
    assert set(failed.fallback) <= {"relaxed", "brake"}
    manifest = json.loads((result.folder / "manifest.json").read_text())
    assert manifest["fallbacks"]["failed_steps"] == len(failed)
    assert manifest["fallbacks"]["relaxed_steps"] + manifest["fallbacks"]["brake_steps"] == len(
        failed
    )
    assert result.loop.metrics.recovery_time < 0.5


def test_any_qpsolvers_solver_runs_the_loop():
    osqp = LoopSolver("osqp", {"eps_abs": 1e-8, "eps_rel": 0.0})
    result = simulate(load_scenario("fig1"), osqp, stop=1.0)
    assert result.metrics.failed_steps == 0
    assert result.metrics.msre < 1e-3


def test_brake_when_everything_fails():
    class Failing(LoopSolver):
        def solve(self, problem, previous):
            outcome = super().solve(problem, previous)
            outcome.accepted = False
            outcome.status = "failed"
            return outcome

    result = simulate(load_scenario("fig1"), Failing(), stop=0.1)
    assert (result.record.fallback == "brake").all()
    assert np.allclose(result.record[[f"u_{j}" for j in range(7)]], 0.0)


def test_interrupt_keeps_the_steps_done(monkeypatch):
    def hook(k, *args):
        if k == 7:
            raise KeyboardInterrupt

    result = simulate(load_scenario("fig1"), on_step=hook, stop=0.2)
    assert not result.complete
    assert len(result.record) == 7


def test_disturbance_at_time_zero_starts_the_arm_displaced():
    """t_d = 0 (allowed by the scenario format): θ(0) = θ0 + δ, the path still from θ0."""
    from dataclasses import replace

    from qpbench.model.robot import THETA0
    from qpbench.model.scenario import Disturbance

    base = load_scenario("fig1")
    delta = (0.03, -0.03, 0.03, -0.03, 0.03, -0.03, 0.03)
    moved = replace(base, disturbance=Disturbance(time=0.0, delta=delta))
    calm, pushed = simulate(base, stop=0.5), simulate(moved, stop=0.5)
    thetas = [f"theta_{j}" for j in range(7)]
    np.testing.assert_allclose(pushed.record[thetas].iloc[0], THETA0 + np.array(delta))
    path = ["r_d_x", "r_d_y", "r_d_z"]
    np.testing.assert_allclose(pushed.record[path], calm.record[path])
    assert pushed.record.error.iloc[0] > 10 * calm.record.error.iloc[0]
    assert pushed.record.error.iloc[-1] < 1e-3  # and it recovers
