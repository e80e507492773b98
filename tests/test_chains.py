"""``hot`` rows of ``qpbench solve``: chains through one session, crashes, resume."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qpbench.bench.results import check_schema, load_results
from qpbench.bench.runner import SolveConfig, run_solve
from qpbench.sessions.warm_start import DEFAULT_WARM_MODE
from tests.test_runner import make_dump

pytestmark = pytest.mark.filterwarnings("ignore")

# Each fails at its second call in a process: a restarted worker passes once.
FLAKY = """
import os, signal, time
from qpsolvers.solvers import solve_function

CALLS = {"n": 0}

def crash_second(problem, initvals=None, verbose=False, **options):
    CALLS["n"] += 1
    if CALLS["n"] == 2:
        os.kill(os.getpid(), signal.SIGSEGV)
    return solve_function["quadprog"](problem)

def hang_second(problem, initvals=None, verbose=False, **options):
    CALLS["n"] += 1
    if CALLS["n"] == 2:
        time.sleep(60)
    return solve_function["quadprog"](problem)
"""


@pytest.fixture
def flaky(tmp_path: Path) -> Path:
    path = tmp_path / "flaky.py"
    path.write_text(textwrap.dedent(FLAKY))
    return path


def _run(dump: Path, out: Path, solvers: tuple[str, ...], **kw) -> pd.DataFrame:
    config = SolveConfig(
        dirs=(dump,),
        solvers=solvers,
        settings=("high",),
        starts=kw.pop("starts", ("hot",)),
        repeats=1,
        out=out,
        progress=False,
        **kw,
    )
    summary = run_solve(config)
    assert summary.exit_status == 0
    df = load_results(out)
    check_schema(df)
    return df


def test_hot_chain_rows(tmp_path: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=4)
    df = _run(dump, tmp_path / "res", ("osqp", "quadprog"), starts=("cold", "hot"))
    hot = df[df.start == "hot"].sort_values(["solver", "step"])
    assert len(hot) == 8 and (hot.status == "solved").all()
    for _, chain in hot.groupby("solver"):
        # one session per chain: set up at the first step only, never reopened
        assert chain.setup_time.iloc[0] > 0 and chain.setup_time.iloc[1:].isna().all()
        assert (chain.session_reopens == 0).all()
        assert chain.warm_started.tolist() == [False, True, True, True]
        assert (chain.n_repeats == 1).all() and (chain.runtime > 0).all()
    assert hot.set_index("solver").session_native.to_dict() == {"osqp": True, "quadprog": False}
    assert (hot.warm_mode == DEFAULT_WARM_MODE).all()
    # the same answers as the cold rows, to the level's tolerance
    cold = df[df.start == "cold"].set_index(["solver", "step"])
    for row in hot.itertuples():
        assert np.max(np.abs(row.x - cold.loc[(row.solver, row.step), "x"])) <= 1e-7
    # τ from the metadata, and the miss flag follows from it
    assert (df.tau == 0.01).all()
    assert (df.deadline_miss == (df.runtime > df.tau)).all()


@pytest.mark.parametrize("kind, status", [("crash_second", "crashed"), ("hang_second", "timeout")])
def test_failure_mid_chain_reopens_at_next_step(
    tmp_path: Path, flaky: Path, kind: str, status: str
) -> None:
    dump = make_dump(tmp_path / "dump", steps=3)
    df = _run(dump, tmp_path / "res", (f"flaky={flaky}:{kind}",), time_limit=1.0)
    hot = df.sort_values("step")
    assert hot.status.tolist() == ["solved", status, "solved"]
    assert hot.session_reopens.tolist() == [0, 0, 1]
    assert hot.setup_time.notna().tolist() == [True, False, True]
    assert hot.deadline_miss.tolist() == [False, True, False]
    assert not hot.warm_started.iloc[2]  # a fresh session starts cold


def test_resume_continues_the_chain(tmp_path: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=4)
    out = tmp_path / "res"
    first = _run(dump, out, ("osqp",), max_steps=2)
    assert sorted(first.step) == [0, 1]
    df = _run(dump, out, ("osqp",)).sort_values("step")
    assert df.step.tolist() == [0, 1, 2, 3]
    kept = first.set_index("step").finished_at
    assert (df.set_index("step").finished_at.loc[[0, 1]] == kept).all()  # not redone
    # a fresh session at the first missing step, warm from the stored step 1
    assert df.setup_time.notna().tolist() == [True, False, True, False]
    assert df.session_reopens.tolist() == [0, 0, 1, 1]
    assert df.warm_started.tolist() == [False, True, True, True]


def test_warm_rows_pass_the_duals(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A warm row gets the previous cold solution's x and, where qpsolvers takes them, y, z."""
    from qpbench.bench import runner
    from qpbench.bench.initvals import dual_options

    opts = dual_options("proxqp", np.ones(1), np.ones(3), np.ones(2), 1, 3, 2)
    assert opts["y"].tolist() == [1.0] and opts["z"].size == 5  # box rows after G's
    assert dual_options("osqp", np.ones(1), np.ones(3), None, 1, 3, 0) == {}
    opts = dual_options("rnn", np.ones(1), np.ones(2), None, 1, 3, 0)
    assert set(opts) == {"init_y"}  # a z of the wrong size is left out

    tasks = []
    run_task = runner.Worker.run_chain_task

    def spy(self, task, on_steps):
        tasks.append(task)
        return run_task(self, task, on_steps)

    monkeypatch.setattr(runner.Worker, "run_chain_task", spy)
    dump = make_dump(tmp_path / "dump", steps=2)
    df = _run(dump, tmp_path / "res", ("proxqp",), starts=("cold", "warm"))
    cold = df[(df.start == "cold") & (df.step == 0)].iloc[0]
    warm = [t for t in tasks if t.start == "warm"]
    assert len(warm) == 1 and warm[0].inits is not None
    assert warm[0].inits[0] is None  # step 0 has no previous step
    x0, duals = warm[0].inits[1]
    np.testing.assert_array_equal(x0, cold.x)
    np.testing.assert_array_equal(duals["y"], cold.y)
    np.testing.assert_array_equal(duals["z"], cold.z)


def test_a_gap_in_the_stored_steps_starts_a_chain_of_its_own(tmp_path: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=6)
    for k in (2, 3):  # stored: 0, 1, then 4, 5 (another window)
        (dump / "toy" / f"step_{k:05d}.npz").unlink()
    df = _run(dump, tmp_path / "res", ("daqp", "rnn"))
    for solver, hot in df.sort_values("step").groupby("solver"):
        assert hot.step.tolist() == [0, 1, 4, 5], solver
        # a fresh session at 4: its setup recorded, no warm start, and no reopening
        assert hot.setup_time.notna().tolist() == [True, False, True, False], solver
        assert hot.warm_started.tolist() == [False, True, False, True], solver
        assert hot.session_reopens.tolist() == [0, 0, 0, 0], solver
        assert hot.success.all(), solver
