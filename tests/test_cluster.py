"""``--cluster``: the same rows on Dask as in one process, with real worker processes.

A local cluster of two workers (started here), a scheduler and a worker
started with the ``dask`` command line, a worker killed in the middle of a
task, a segfaulting solver inside a task, and a resumed run.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("dask.distributed")

from qpbench import cluster as dask_cluster
from qpbench.bench.results import KEY, load_results
from qpbench.bench.runner import SolveConfig, run_solve
from qpbench.errors import QPBenchError, RunError

pytestmark = pytest.mark.filterwarnings("ignore")

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "problems" / "samples" / "fig8"
N_INSTANCES = len(list(SAMPLE.glob("step_*.npz")))
#: The sample's first steps are 195, 196, ...: ``max_steps`` keeps the steps below it.
FIRST_STEP = 195
SOLVERS = ("osqp", "daqp")


@pytest.fixture(autouse=True)
def _worker_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers started from the tests import this checkout's qpbench."""
    path = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(REPO), path) if p))


@pytest.fixture(scope="module")
def local_cluster() -> Iterator[dask_cluster.Cluster]:
    """Two local worker processes, shared by the tests of this module that do not kill any."""
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), old) if p)
    try:
        with dask_cluster.open_cluster("local", 2) as c:
            c.client.wait_for_workers(2, timeout=120)
            yield c
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def _config(out: Path, **kw: object) -> SolveConfig:
    base: dict[str, object] = {
        "dirs": (SAMPLE,),
        "solvers": SOLVERS,
        "settings": ("default",),
        "repeats": 1,
        "out": out,
        "progress": False,
    }
    base.update(kw)
    return SolveConfig(**base)  # type: ignore[arg-type]


def _rows(out: Path) -> pd.DataFrame:
    df = load_results(out)
    cols = [*KEY, "status", "warm_started"]
    return df[cols].sort_values(list(KEY)).reset_index(drop=True)


def _journal_keys(out: Path) -> list[tuple[str, ...]]:
    """Every key in the Parquet file and the journal, duplicates kept."""
    import json

    import pyarrow.parquet as pq

    keys: list[tuple[str, ...]] = []
    if (out / "results.parquet").exists():
        t = pq.read_table(out / "results.parquet", columns=list(KEY))
        keys += list(zip(*(t.column(k).to_pylist() for k in KEY), strict=True))
    if (out / "journal.jsonl").exists():
        for line in (out / "journal.jsonl").read_text().splitlines():
            row = json.loads(line)
            keys.append(tuple(row[k] for k in KEY))
    return keys


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    """The sample solved in one process: what every cluster run must give."""
    out = tmp_path_factory.mktemp("serial")
    summary = run_solve(_config(out))
    assert summary.exit_status == 0
    return _rows(out)


@pytest.mark.slow
def test_local_cluster_gives_the_serial_rows(
    tmp_path: Path, local_cluster: dask_cluster.Cluster, serial_rows: pd.DataFrame
) -> None:
    summary = run_solve(_config(tmp_path, cluster=local_cluster.address))
    assert summary.exit_status == 0
    rows = _rows(tmp_path)
    assert len(rows) == len(serial_rows) == N_INSTANCES * len(SOLVERS) * 2
    pd.testing.assert_frame_equal(rows, serial_rows)
    assert sum(summary.new_rows.values()) == len(rows)
    keys = _journal_keys(tmp_path)
    assert len(keys) == len(set(keys))
    # the references were cached (by the workers, which see the folder), one per instance
    assert len(list((tmp_path / "references" / "fig8").glob("*.npz"))) == N_INSTANCES


@pytest.mark.slow
def test_resume_on_the_cluster_after_a_partial_serial_run(
    tmp_path: Path, local_cluster: dask_cluster.Cluster, serial_rows: pd.DataFrame
) -> None:
    first = run_solve(_config(tmp_path, max_steps=FIRST_STEP + 4))
    assert sum(first.new_rows.values()) == 4 * len(SOLVERS) * 2
    second = run_solve(_config(tmp_path, cluster=local_cluster.address))
    assert second.present_rows == 4 * len(SOLVERS) * 2
    assert sum(second.new_rows.values()) == (N_INSTANCES - 4) * len(SOLVERS) * 2
    # the first new warm row starts from a cold solution of the first run
    pd.testing.assert_frame_equal(_rows(tmp_path), serial_rows)
    keys = _journal_keys(tmp_path)
    assert len(keys) == len(set(keys))


SOLVER_FILE = """
import os
import signal
from pathlib import Path

from qpsolvers import solve_problem

MARK = Path(__file__).with_suffix(".killed")


def segfault(problem, initvals=None, verbose=False, **options):
    os.kill(os.getpid(), signal.SIGSEGV)


def kill_dask_worker_once(problem, initvals=None, verbose=False, **options):
    # The parent of the solver subprocess is the Dask worker process.
    if not MARK.exists():
        MARK.write_text(str(os.getppid()))
        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(5)
    return solve_problem(problem, solver="osqp", initvals=initvals)


def environ_probe(problem, initvals=None, verbose=False, **options):
    probe = Path(__file__).with_suffix(".environ")
    probe.write_text(os.environ.get("MALLOC_TRIM_THRESHOLD_", "unset"))
    return solve_problem(problem, solver="osqp", initvals=initvals)


def kill_dask_worker_always(problem, initvals=None, verbose=False, **options):
    with MARK.open("a") as f:
        f.write(f"{os.getppid()}\\n")
    os.kill(os.getppid(), signal.SIGKILL)
    time.sleep(5)
"""


@pytest.fixture
def solver_file(tmp_path: Path) -> Path:
    path = tmp_path / "bad_solvers.py"
    path.write_text("import time\n" + textwrap.dedent(SOLVER_FILE))
    return path


@pytest.mark.slow
def test_segfault_inside_a_task_spares_the_dask_worker(
    tmp_path: Path, local_cluster: dask_cluster.Cluster, solver_file: Path
) -> None:
    before = set(local_cluster.client.scheduler_info(n_workers=-1)["workers"])
    summary = run_solve(
        _config(
            tmp_path / "out",
            solvers=("osqp", f"segv={solver_file}:segfault"),
            starts=("cold",),
            max_steps=FIRST_STEP + 2,
            cluster=local_cluster.address,
        )
    )
    assert summary.exit_status == 0
    rows = load_results(tmp_path / "out")
    assert sorted(rows[rows.solver == "segv"].status) == ["crashed", "crashed"]
    assert set(rows[rows.solver == "osqp"].status) == {"solved"}
    after = set(local_cluster.client.scheduler_info(n_workers=-1)["workers"])
    assert after == before  # no Dask worker died


def test_solver_subprocesses_get_the_serial_environment(
    tmp_path: Path, local_cluster: dask_cluster.Cluster, solver_file: Path
) -> None:
    # Dask gives its workers MALLOC_TRIM_THRESHOLD_; their solver subprocesses must not
    # inherit it (it made every solve slower than in a serial run).
    summary = run_solve(
        _config(
            tmp_path / "out",
            solvers=(f"probe={solver_file}:environ_probe",),
            starts=("cold",),
            max_steps=FIRST_STEP + 1,
            cluster=local_cluster.address,
        )
    )
    assert summary.exit_status == 0
    assert solver_file.with_suffix(".environ").read_text() == "unset"


def test_beyond_on_the_cluster_gives_the_serial_rows(
    tmp_path: Path, local_cluster: dask_cluster.Cluster, solver_file: Path
) -> None:
    from qpbench.bench.beyond import BeyondConfig, run_beyond
    from qpbench.bench.beyond_results import read_results

    solvers = ("daqp", "osqp", f"segv={solver_file}:segfault")
    base = BeyondConfig(only=("HS21", "TAME"), levels=("high", "mid"), solvers=solvers)
    cols = ["problem", "solver", "level", "status", "success"]
    tables = []
    for name, cluster in (("serial", None), ("dask", local_cluster.address)):
        config = replace(base, out=tmp_path / name, cluster=cluster, progress=False)
        assert run_beyond(config).exit_status == 0
        df = read_results(tmp_path / name / "beyond")
        tables.append(df[cols].sort_values(cols[:3]).reset_index(drop=True))
    assert len(tables[0]) == 2 * 2 * 3
    pd.testing.assert_frame_equal(tables[0], tables[1])
    assert set(tables[1][tables[1].solver == "segv"].status) == {"crashed"}
    from qpbench.bench.beyond_results import read_meta

    # the local cluster's transient address is not written as the command's --cluster
    (command,) = read_meta(tmp_path / "dask" / "beyond")["commands"]
    assert "tcp://" not in command and "--only HS21 TAME" in command


@pytest.mark.slow
def test_dask_worker_killed_mid_task_loses_and_duplicates_nothing(
    tmp_path: Path, solver_file: Path
) -> None:
    out = tmp_path / "out"
    config = _config(
        out,
        solvers=("osqp", f"killer={solver_file}:kill_dask_worker_once"),
        max_steps=FIRST_STEP + 6,
        cluster="local",
        workers=2,
    )
    summary = run_solve(config)
    assert solver_file.with_suffix(".killed").exists()  # a worker was killed
    assert summary.exit_status == 0
    rows = load_results(out)
    # osqp and killer are warm-startable: 6 instances x 2 solvers x (cold, warm)
    assert len(rows) == 6 * 2 * 2
    assert sum(summary.new_rows.values()) == len(rows)
    assert set(rows.status) == {"solved"}  # the killed task was rerun elsewhere
    keys = _journal_keys(out)
    assert len(keys) == len(set(keys))


@pytest.mark.slow
def test_task_whose_workers_keep_dying_stops_the_run_and_stores_nothing_of_it(
    tmp_path: Path, solver_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An infrastructure failure is an error of the run (exit 1), not a solver's row."""
    monkeypatch.setattr(dask_cluster, "ALLOWED_FAILURES", 0)  # the first death is final
    out = tmp_path / "out"
    with pytest.raises(RunError, match="lost on the cluster"):
        run_solve(
            _config(
                out,
                solvers=(f"killer={solver_file}:kill_dask_worker_always",),
                starts=("cold",),
                max_steps=FIRST_STEP + 2,
                cluster="local",
                workers=2,
            )
        )
    assert RunError.exit_status == 1
    assert load_results(out).empty  # a rerun computes them


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask_command() -> list[str]:
    exe = shutil.which("dask")
    return [exe] if exe else [sys.executable, "-m", "dask"]


@pytest.mark.slow
def test_scheduler_and_worker_from_the_dask_cli(tmp_path: Path, serial_rows: pd.DataFrame) -> None:
    # The scheduler picks a free port and writes its address to a file the worker reads.
    scheduler_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    logs = [open(tmp_path / name, "w") for name in ("scheduler.log", "worker.log")]  # noqa: SIM115
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(
            subprocess.Popen(
                [
                    *_dask_command(),
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--dashboard-address",
                    "127.0.0.1:0",
                    "--scheduler-file",
                    str(scheduler_file),
                ],
                stdout=logs[0],
                stderr=subprocess.STDOUT,
                env=env,
            )
        )
        procs.append(
            subprocess.Popen(
                [
                    *_dask_command(),
                    "worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--death-timeout",
                    "150",
                ],
                stdout=logs[1],
                stderr=subprocess.STDOUT,
                env=env,
            )
        )
        import json

        from dask.distributed import Client

        deadline = time.monotonic() + 150
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert time.monotonic() < deadline, (tmp_path / "scheduler.log").read_text()
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        with Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=max(1, deadline - time.monotonic()))
        out = tmp_path / "out"
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "qpbench",
                "solve",
                str(SAMPLE),
                "--solvers",
                *SOLVERS,
                "--settings",
                "default",
                "--repeats",
                "1",
                "--out",
                str(out),
                "--no-progress",
                "--cluster",
                address,
            ],
            capture_output=True,
            text=True,
            timeout=240,
            env=os.environ.copy(),
        )
        assert result.returncode == 0, result.stderr
        assert f"cluster {address}, 1 workers, dashboard http" in result.stderr
        assert f"{N_INSTANCES * len(SOLVERS) * 2} new rows" in result.stdout
        pd.testing.assert_frame_equal(_rows(out), serial_rows)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        for f in logs:
            f.close()


def test_cluster_spec_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(QPBenchError, match="must be 'local' or tcp://HOST:PORT"):
        dask_cluster.resolve("localhost", None)
    assert dask_cluster.resolve(None, None) is None
    assert dask_cluster.resolve(None, 1) is None
    assert dask_cluster.resolve(None, 2) == "local"
    port = _free_port()  # nothing listens there
    monkey_timeout = dask_cluster.CONNECT_TIMEOUT
    try:
        dask_cluster.CONNECT_TIMEOUT = 2.0
        with (
            pytest.raises(QPBenchError, match="cannot reach the Dask scheduler"),
            dask_cluster.open_cluster(f"tcp://127.0.0.1:{port}"),
        ):
            pass
    finally:
        dask_cluster.CONNECT_TIMEOUT = monkey_timeout


def test_cli_bad_cluster_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    from qpbench.cli.app import main

    code = main(["solve", str(SAMPLE), "--cluster", "nowhere", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "--cluster must be 'local'" in err[0]


@pytest.mark.slow
def test_client_killed_then_rerun_without_the_cluster_resumes(tmp_path: Path) -> None:
    solver = tmp_path / "slow_solver.py"
    solver.write_text(
        "import time\nfrom qpsolvers import solve_problem\n\n\n"
        "def slow(problem, initvals=None, verbose=False, **options):\n"
        "    time.sleep(0.03)\n"
        "    return solve_problem(problem, solver='osqp', initvals=initvals)\n"
    )
    out = tmp_path / "out"
    argv = [str(SAMPLE), "--solvers", "osqp", f"slow={solver}:slow", "--settings", "default"]
    argv += ["--repeats", "1", "--out", str(out), "--no-progress"]
    n_rows = N_INSTANCES * 2 * 2
    proc = subprocess.Popen(
        [sys.executable, "-m", "qpbench", "solve", *argv, "--cluster", "local", "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        journal = out / "journal.jsonl"
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if journal.exists() and journal.read_text().count("\n") >= 8:
                break
            assert proc.poll() is None, "run finished before it could be killed"
            time.sleep(0.05)
        os.killpg(proc.pid, 9)  # the client and its local cluster, at once
    finally:
        proc.wait(timeout=30)
    kept = load_results(out)
    assert 8 <= len(kept) < n_rows
    stamps = kept.set_index(list(KEY))["finished_at"]

    result = subprocess.run(
        [sys.executable, "-m", "qpbench", "solve", *argv],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stderr
    assert f"{len(kept)} already present" in result.stdout
    df = load_results(out)
    assert len(df) == n_rows
    assert (df.set_index(list(KEY))["finished_at"].loc[stamps.index] == stamps).all()
    keys = _journal_keys(out)
    assert len(keys) == len(set(keys))


@pytest.mark.slow
def test_hot_rows_with_a_cluster_give_the_serial_rows(
    tmp_path: Path, local_cluster: dask_cluster.Cluster
) -> None:
    """Each hot chain is one task on the cluster, after its scenario's references."""
    kw = {"solvers": ("osqp",), "starts": ("cold", "warm", "hot"), "max_steps": FIRST_STEP + 5}
    serial = run_solve(_config(tmp_path / "serial", **kw))
    on_cluster = run_solve(_config(tmp_path / "cluster", cluster=local_cluster.address, **kw))
    assert serial.exit_status == on_cluster.exit_status == 0
    rows = _rows(tmp_path / "cluster")
    assert sorted(set(rows.start)) == ["cold", "hot", "warm"]
    assert len(rows) == 5 * 3
    pd.testing.assert_frame_equal(rows, _rows(tmp_path / "serial"))
    keys = _journal_keys(tmp_path / "cluster")
    assert len(keys) == len(set(keys))


def _hot_rows(out: Path) -> pd.DataFrame:
    df = load_results(out)
    df = df[df.start == "hot"]
    cols = [*KEY, "status", "warm_started", "session_reopens"]
    return df[cols].sort_values(list(KEY)).reset_index(drop=True)


@pytest.mark.slow
def test_hot_only_resumed_on_the_cluster_gives_the_serial_rows(
    tmp_path: Path, local_cluster: dask_cluster.Cluster
) -> None:
    """Hot rows alone (the references come from row-less batch tasks), resumed.

    The first steps of each chain are solved in one process; the cluster then
    finishes the chains, warm-started from the stored solutions with one
    reopening, as a serial rerun does.
    """
    kw = {"solvers": ("osqp", "daqp"), "starts": ("hot",)}
    full = run_solve(_config(tmp_path / "serial", max_steps=FIRST_STEP + 6, **kw))
    assert full.exit_status == 0
    partial = tmp_path / "partial"
    assert run_solve(_config(partial, max_steps=FIRST_STEP + 3, **kw)).exit_status == 0
    serial_rerun = tmp_path / "serial-rerun"
    shutil.copytree(partial, serial_rerun)
    resumed = run_solve(
        _config(partial, max_steps=FIRST_STEP + 6, cluster=local_cluster.address, **kw)
    )
    assert resumed.exit_status == 0
    assert sum(resumed.new_rows.values()) == 2 * 3
    assert run_solve(_config(serial_rerun, max_steps=FIRST_STEP + 6, **kw)).exit_status == 0
    rows = _hot_rows(partial)
    assert len(rows) == 2 * 6
    pd.testing.assert_frame_equal(rows, _hot_rows(serial_rerun))
    assert set(rows.session_reopens) == {0, 1}
    keys = _journal_keys(partial)
    assert len(keys) == len(set(keys))
