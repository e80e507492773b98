"""``qpbench loop``: a crashing or hanging solver is a failed run, not a failed comparison."""

from __future__ import annotations

import faulthandler
import os
import signal
import time

import pandas as pd
import pytest
import qpsolvers.solvers

from qpbench.loop.compare import CONFIGS, LoopConfig, compare, read_summary
from qpbench.model.scenario import load_scenario
from qpbench.noise import read_noise


def segfault_solver(problem, initvals=None, verbose=False, **kwargs):
    faulthandler.disable()  # a deliberate crash: no traceback dump in the test log
    os.kill(os.getpid(), signal.SIGSEGV)


def sleeping_solver(problem, initvals=None, verbose=False, **kwargs):
    time.sleep(60)


@pytest.fixture
def test_solvers(monkeypatch):
    """Register the two misbehaving solvers and their loop configs (inherited by fork)."""
    for name, func in (("segv", segfault_solver), ("sleepy", sleeping_solver)):
        monkeypatch.setitem(qpsolvers.solvers.solve_function, name, func)
        monkeypatch.setitem(CONFIGS, name, LoopConfig(name, name))


@pytest.mark.slow
def test_crash_and_hang_are_recorded_and_the_rest_runs(tmp_path, test_solvers):
    scenario = load_scenario("fig1")
    configs = [CONFIGS["segv"], CONFIGS["sleepy"], CONFIGS["quadprog"]]
    table = compare([scenario], configs, tmp_path, time_limit=8.0, stop=0.2, progress=False)
    status = dict(zip(table.config, table.status, strict=True))
    assert status == {"segv": "crashed", "sleepy": "timeout", "quadprog": "ok"}
    ok = table[table.config == "quadprog"].iloc[0]
    assert ok.steps == 20 and ok.failed_steps == 0
    record = pd.read_csv(tmp_path / "loop" / ok.record)
    assert len(record) == 20


def test_rerun_skips_finished_runs(tmp_path):
    scenario = load_scenario("fig1")
    first = compare([scenario], [CONFIGS["quadprog"]], tmp_path, stop=0.1, progress=False)
    stamp = (tmp_path / "loop" / "fig1" / "quadprog.csv").stat().st_mtime_ns
    again = compare([scenario], [CONFIGS["quadprog"]], tmp_path, stop=0.1, progress=False)
    assert (tmp_path / "loop" / "fig1" / "quadprog.csv").stat().st_mtime_ns == stamp
    assert len(again) == len(first) == 1
    assert len(read_summary(tmp_path)) == 1
    # the noise floor of the stage that ran (one process at a time), none for the rerun
    floors = [(e["stage"], e["when"], e["side_by_side"]) for e in read_noise(tmp_path)]
    assert floors == [("loop", "before", 1), ("loop", "after", 1)]


def test_a_config_built_in_python_runs_in_the_child(tmp_path):
    """Loop children get the config itself, never look it up by name."""
    mine = LoopConfig("my-quadprog", "quadprog")
    assert mine.name not in CONFIGS
    table = compare([load_scenario("fig1")], [mine], tmp_path, stop=0.05, progress=False)
    assert table.set_index("config").loc["my-quadprog", "status"] == "ok"


def test_a_run_lost_on_the_cluster_stops_the_comparison(tmp_path, monkeypatch):
    """A run whose Dask workers kept dying is an error of the run (exit 1), not a row."""
    from qpbench import cluster as dask_cluster
    from qpbench.errors import RunError
    from qpbench.loop import distributed

    def lost(spec, workers, name, function, tasks):
        for key, _ in tasks:
            yield dask_cluster.Done(key, error=RuntimeError("KilledWorker"))

    monkeypatch.setattr(distributed.dask_cluster, "map_tasks", lost)
    monkeypatch.setattr("qpbench.noise.calibrate_side_by_side", lambda *a, **k: None)
    with pytest.raises(RunError, match="lost on the cluster"):
        compare(
            [load_scenario("fig1")], [CONFIGS["quadprog"]], tmp_path, stop=0.05,
            progress=False, cluster="local", workers=2,
        )  # fmt: skip
    assert len(read_summary(tmp_path)) == 0  # nothing of it stored: a rerun computes it
