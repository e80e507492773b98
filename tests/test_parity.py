"""One harness: a row's status cannot depend on the path that computed it.

Misbehaving custom solvers run serially, on a local Dask cluster with two workers
and through ``qpbench beyond``; each must get the same status on every path (and
the status the results table defines for what it did). Then the timing protocol
itself: no warm-up call, repeats as passes, the noise floor, an infrastructure
failure as an error of the run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from qpbench.bench.beyond import BeyondConfig, run_beyond
from qpbench.bench.beyond_results import read_results
from qpbench.bench.results import load_results
from qpbench.bench.runner import SolveConfig, run_solve
from qpbench.noise import read_noise

pytestmark = pytest.mark.filterwarnings("ignore")

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "problems" / "samples" / "fig8"
FIRST_STEP = 195  # the sample's first step

BAD = """
import os, signal, time
import numpy as np
import qpsolvers
from qpsolvers.solvers import solve_function

CALLS = {"n": 0}

def _solution(problem, x):
    solution = qpsolvers.Solution(problem)
    solution.x, solution.found = x, True
    return solution

def nan_x(problem, initvals=None, verbose=False, **options):
    return _solution(problem, np.full(problem.P.shape[0], np.nan))

def wrong_shape(problem, initvals=None, verbose=False, **options):
    return _solution(problem, np.zeros(problem.P.shape[0] + 1))

def raises(problem, initvals=None, verbose=False, **options):
    raise RuntimeError("boom")

def hangs(problem, initvals=None, verbose=False, **options):
    time.sleep(60)

def kills(problem, initvals=None, verbose=False, **options):
    os.kill(os.getpid(), signal.SIGKILL)

def slow(problem, initvals=None, verbose=False, **options):
    time.sleep(0.3)  # past a 0.2 s limit, but it returns
    return solve_function["quadprog"](problem)

def counts(problem, initvals=None, verbose=False, **options):
    CALLS["n"] += 1
    solution = solve_function["quadprog"](problem)
    solution.extras = {"iterations": CALLS["n"]}
    return solution
"""

EXPECTED = {
    "nan_x": "invalid_solution",
    "wrong_shape": "invalid_solution",
    "raises": "error",
    "hangs": "timeout",
    "kills": "crashed",
}


@pytest.fixture
def bad(tmp_path: Path) -> Path:
    path = tmp_path / "bad.py"
    path.write_text(textwrap.dedent(BAD))
    return path


@pytest.fixture(autouse=True)
def _worker_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers started from the tests import this checkout's qpbench."""
    path = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(REPO), path) if p))


def _specs(bad: Path) -> tuple[str, ...]:
    return tuple(f"{name}={bad}:{name}" for name in EXPECTED)


def _solve_statuses(out: Path, bad: Path, **kw: object) -> dict[str, set[str]]:
    config = SolveConfig(
        dirs=(SAMPLE,),
        solvers=_specs(bad),
        settings=("default",),
        starts=("cold", "hot"),
        repeats=1,
        out=out,
        time_limit=0.5,
        max_steps=FIRST_STEP + 2,
        progress=False,
        **kw,  # type: ignore[arg-type]
    )
    assert run_solve(config).exit_status == 0
    df = load_results(out)
    assert len(df) == 2 * 2 * len(EXPECTED)
    return {s: set(g.status) for s, g in df.groupby("solver")}


@pytest.mark.slow
def test_misbehaving_solvers_get_the_same_status_on_every_path(tmp_path: Path, bad: Path) -> None:
    pytest.importorskip("dask.distributed")
    serial = _solve_statuses(tmp_path / "serial", bad)
    cluster = _solve_statuses(tmp_path / "cluster", bad, cluster="local", workers=2)
    summary = run_beyond(
        BeyondConfig(
            out=tmp_path / "beyond",
            only=("HS21",),
            levels=("default",),
            solvers=_specs(bad),
            time_limit=0.5,
            progress=False,
        )
    )
    assert summary.exit_status == 0
    rows = read_results(tmp_path / "beyond" / "beyond")
    beyond = {name: set(rows[rows.solver == name].status) for name in EXPECTED}
    expected = {name: {status} for name, status in EXPECTED.items()}
    assert serial == expected
    assert cluster == expected
    assert beyond == expected


def test_no_warm_up_and_repeats_are_passes(tmp_path: Path, bad: Path) -> None:
    """R passes over the chain give R timed calls per step and nothing more."""
    out = tmp_path / "res"
    config = SolveConfig(
        dirs=(SAMPLE,),
        solvers=(f"counts={bad}:counts",),
        settings=("default",),
        starts=("cold",),
        repeats=3,
        out=out,
        max_steps=FIRST_STEP + 3,
        progress=False,
    )
    assert run_solve(config).exit_status == 0
    df = load_results(out).sort_values("step")
    # one worker process, 3 steps, 3 passes in step order: the last pass makes
    # calls 7, 8, 9; a warm-up call per step would have made it 12
    assert df.iterations.tolist() == [7, 8, 9]
    assert (df.n_repeats == 3).all()
    assert (df.runtime_min <= df.runtime).all() and (df.runtime <= df.runtime_max).all()
    noise = read_noise(out)
    assert [e["when"] for e in noise] == ["before", "after"]
    assert all(0 < e["median"] <= e["p99"] for e in noise)


def test_a_step_past_the_limit_is_not_repeated_but_keeps_its_row(tmp_path: Path, bad: Path) -> None:
    """Every step of every start has its row, also when it is skipped in later passes."""
    out = tmp_path / "res"
    config = SolveConfig(
        dirs=(SAMPLE,),
        solvers=(f"slow={bad}:slow",),
        settings=("default",),
        starts=("cold", "warm"),
        repeats=2,
        time_limit=0.2,
        out=out,
        max_steps=FIRST_STEP + 2,
        progress=False,
    )
    summary = run_solve(config)
    df = load_results(out)
    assert len(df) == sum(summary.new_rows.values()) == 2 * 2  # 2 steps x (cold, warm)
    assert set(df.status) == {"timeout"} and (df.n_repeats == 2).all()
    assert df.runtime.notna().all()  # the one timed call of the first pass


def test_a_worker_that_cannot_start_stops_the_run_with_status_1(tmp_path: Path) -> None:
    """A script without a ``__main__`` guard re-executes in the spawned worker."""
    script = tmp_path / "unguarded.py"
    out = tmp_path / "res"
    script.write_text(
        "import sys\n"
        "from qpbench.cli.app import main\n"
        f"sys.exit(main(['solve', {str(SAMPLE)!r}, '--solvers', 'daqp', '--settings', "
        f"'default', '--start', 'cold', '--max-steps', '197', '--no-progress', "
        f"'--out', {str(out)!r}]))\n"
    )
    result = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 1, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("qpbench: error: the solver worker cannot start")
    assert load_results(out).empty  # nothing stored: a rerun computes it


def test_exported_mat_files_are_an_instance_folder(tmp_path: Path) -> None:
    """The exports' ``.mat`` files run through ``solve`` like any QP folder."""
    exported = tmp_path / "mat"
    code = subprocess.run(
        [sys.executable, "-m", "qpbench", "export", str(SAMPLE), "--format", "mat",
         "--out", str(exported)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert code.returncode == 0, code.stderr
    folder = next(p.parent for p in exported.rglob("step_*.mat"))
    out = tmp_path / "res"
    config = SolveConfig(
        dirs=(folder,), solvers=("daqp",), settings=("mid",), starts=("cold", "hot"),
        repeats=1, out=out, progress=False, tau=0.01,
    )  # fmt: skip
    summary = run_solve(config)
    assert summary.exit_status == 0, summary.invalid
    df = load_results(out)
    n_files = len(list(folder.glob("step_*.mat")))
    assert len(df) == 2 * n_files and df.success.all()
    assert (df.tau == 0.01).all() and df.deadline_miss.notna().all()
