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


def test_a_config_built_in_python_runs_in_the_child(tmp_path):
    """Loop children get the config itself, never look it up by name."""
    mine = LoopConfig("my-quadprog", "quadprog")
    assert mine.name not in CONFIGS
    table = compare([load_scenario("fig1")], [mine], tmp_path, stop=0.05, progress=False)
    assert table.set_index("config").loc["my-quadprog", "status"] == "ok"
