"""What an adversarial user can do to qpbench, and what qpbench must do then.

Bad input: one line on stderr, exit status 2, nothing written. An interrupted or
killed run keeps what it wrote, leaves no process behind, and a rerun resumes.
Concurrent runs on one output folder lose nothing. A solver's nonsense is a
result (``invalid_solution``), not a success.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import qpsolvers

from qpbench.bench import reference_cache, validity
from qpbench.bench.results import JOURNAL_FILE, RESULTS_FILE, STATUSES, ResultsStore, load_results
from qpbench.cli import app
from qpbench.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, InstanceError
from qpbench.fileio import FolderBusyError, FolderLock, sha256_file, temporary_name
from qpbench.instances import dump as dump_module
from qpbench.instances import writer as writer_module
from qpbench.instances.dump import dump_scenario
from qpbench.instances.format import MANIFEST, RECORD, list_instances, read_instance
from qpbench.loop.solver import LoopSolver
from qpbench.model.scenario import load_scenario

pytestmark = pytest.mark.filterwarnings("ignore")

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "problems" / "samples"
N_VARS = 6


# ----------------------------------------------------------------- helpers


def cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """``python -m qpbench ARGS`` in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "qpbench", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(),
    )


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def popen(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """``python -m qpbench ARGS`` in its own session (its PID is the session id).

    Its output goes to files, not pipes: a pipe held open by an orphaned child
    would make waiting for the output wait for the orphan too.
    """
    logs = Path(tempfile.mkdtemp(prefix="qpbench-test-"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "qpbench", *args],
        stdout=(logs / "out").open("w"),
        stderr=(logs / "err").open("w"),
        text=True,
        env={**_env(), **(env or {})},
        start_new_session=True,
    )
    proc.logs = logs  # type: ignore[attr-defined]
    return proc


def finish(proc: subprocess.Popen[str], timeout: float = 240) -> tuple[str, str]:
    """Wait for the process itself (not its children); its (stdout, stderr)."""
    proc.wait(timeout=timeout)
    logs: Path = proc.logs  # type: ignore[attr-defined]
    return (logs / "out").read_text(), (logs / "err").read_text()


def session_members(sid: int) -> list[int]:
    """Live (non-zombie) processes of session ``sid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        state, session = fields[0], int(fields[3])
        if session == sid and state != "Z":
            found.append(int(entry.name))
    return found


def wait_for(predicate, timeout: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            _, err = finish(proc)
            pytest.fail(f"finished too early ({proc.returncode}): {err[-2000:]}")
        time.sleep(0.05)
    pytest.fail("timed out waiting")


def assert_one_line(result: subprocess.CompletedProcess[str], status: int = EXIT_BAD_INPUT) -> str:
    assert result.returncode == status, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``qpbench ARGV`` in this process (faster than a subprocess)."""
    previous = signal.getsignal(signal.SIGTERM)
    try:
        code = app.main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def write_qp(path: Path, step: int, **override: object) -> None:
    """A small feasible QP as an instance file."""
    rng = np.random.default_rng(step)
    M = rng.standard_normal((N_VARS, N_VARS))
    arrays: dict[str, object] = {
        "P": M @ M.T + np.eye(N_VARS),
        "q": rng.standard_normal(N_VARS),
        "G": np.vstack([np.eye(N_VARS), -np.eye(N_VARS)]),
        "h": np.full(2 * N_VARS, 0.3),
        "A": np.ones((1, N_VARS)),
        "b": np.array([0.1]),
        "lb": np.array(None),
        "ub": np.array(None),
        "k": np.array(step),
    }
    arrays.update(override)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez(f, **{k: v for k, v in arrays.items() if v is not None})


def make_dump(root: Path, steps: int = 3, scenario: str = "toy") -> Path:
    for k in range(steps):
        write_qp(root / scenario / f"step_{k:05d}.npz", k)
    return root


SOLVERS_PY = """
import os, time
import numpy as np
from qpsolvers import Solution
from qpsolvers.solvers import solve_function

def _answer(problem, x):
    s = Solution(problem)
    s.found = True
    s.x = x
    return s

def nan_x(problem, initvals=None, verbose=False, **options):
    return _answer(problem, np.full(problem.q.shape, np.nan))

def short_x(problem, initvals=None, verbose=False, **options):
    return _answer(problem, np.zeros(problem.q.shape[0] - 1))

def matrix_x(problem, initvals=None, verbose=False, **options):
    n = problem.q.shape[0]
    return _answer(problem, np.zeros((2, n // 2)))

def string_x(problem, initvals=None, verbose=False, **options):
    return _answer(problem, "abc")

def huge_x(problem, initvals=None, verbose=False, **options):
    return _answer(problem, np.full(problem.q.shape, 1e308))

def slow(problem, initvals=None, verbose=False, **options):
    time.sleep(float(os.environ.get("QPBENCH_TEST_SLEEP", "0.05")))
    return solve_function["quadprog"](problem, verbose=verbose)

def hang(problem, initvals=None, verbose=False, **options):
    marker = os.environ.get("QPBENCH_TEST_MARKER")
    if marker:
        open(marker, "w").write(str(os.getpid()))
    time.sleep(600)
"""


@pytest.fixture
def solvers_py(tmp_path: Path) -> Path:
    path = tmp_path / "fuzzy_solvers.py"
    path.write_text(textwrap.dedent(SOLVERS_PY))
    return path


SHORT = """
name = "short"
tau = 0.01
duration = 1.0
N = 5
Nu = 5
"""


@pytest.fixture
def short_toml(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


def step_hashes(folder: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in list_instances(folder)}


def record_without_times(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / RECORD).drop(columns=["solve_time"])


# ------------------------------------------------ concurrent runs, one --out


def test_lock_names_its_holder_and_a_dead_holder_does_not_block(tmp_path: Path) -> None:
    folder = tmp_path / "out"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from qpbench.fileio import FolderLock; "
            f"lock = FolderLock({str(folder)!r}, 'test'); print('ok', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "ok"
        with pytest.raises(FolderBusyError, match=f"PID {holder.pid}"):
            FolderLock(folder)
    finally:
        holder.kill()
        holder.wait(timeout=10)
    assert (folder / ".lock").exists()  # the stale file of a killed holder
    with FolderLock(folder) as lock:
        assert f"PID {os.getpid()}" in lock.path.read_text()


def test_temporary_names_are_unique_per_process(tmp_path: Path) -> None:
    target = tmp_path / "step_00000.npz"
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.write(write, str(temporary_name(target)).encode())
        os._exit(0)
    os.waitpid(pid, 0)
    theirs = os.read(read, 4096).decode()
    assert theirs != str(temporary_name(target))
    assert str(os.getpid()) in temporary_name(target).name


def test_a_forked_child_does_not_keep_the_lock(tmp_path: Path) -> None:
    lock = FolderLock(tmp_path / "out")
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child, past its fork hooks
        os.write(write, b"up")
        time.sleep(30)
        os._exit(0)
    try:
        assert os.read(read, 2) == b"up"
        assert lock._fd is not None
        os.close(lock._fd)  # the parent's end goes as in a kill -9: no unlock
        lock._fd = None
        FolderLock(tmp_path / "out").release()  # would fail if the child held it
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)


@pytest.mark.slow
def test_two_solves_on_one_out_lose_no_rows(tmp_path: Path, solvers_py: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=6)
    out = tmp_path / "res"
    argv = [
        "solve",
        str(dump),
        "--solvers",
        f"slow={solvers_py}:slow",
        "quadprog",
        "--settings",
        "default",
        "low",
        "--repeats",
        "1",
        "--no-progress",
        "--out",
        str(out),
    ]
    slow_env = {"QPBENCH_TEST_SLEEP": "0.1"}
    first, second = popen(*argv, env=slow_env), popen(*argv, env=slow_env)
    results = [(p, *finish(p)) for p in (first, second)]
    statuses = sorted(p.returncode for p, _, _ in results)
    # They start together and the winner holds the folder for seconds: the other is refused.
    assert statuses == [EXIT_OK, EXIT_BAD_INPUT], results
    for p, _, err in results:
        assert "Traceback" not in err
        if p.returncode == EXIT_BAD_INPUT:
            assert len(err.strip().splitlines()) == 1 and "in use by PID" in err, err
    table = pd.read_parquet(out / RESULTS_FILE)
    # slow: cold and warm; quadprog: cold (it takes no initial values)
    assert len(table) == 6 * 2 * (2 + 1)
    again = cli(*argv)  # a third run finds every row present: none was lost
    assert again.returncode == EXIT_OK, again.stderr
    assert f"0 new rows (none); {len(table)} already present" in again.stdout
    assert not table.duplicated(["instance", "solver", "settings", "start"]).any()
    assert (out / JOURNAL_FILE).read_text() == ""
    assert not list(out.rglob("*.tmp"))


# ------------------------------------------------- children die with parents


def listed_files(folder: Path) -> list[str]:
    """Names in a dump folder's manifest (none while it is absent or being replaced)."""
    try:
        return [f["name"] for f in json.loads((folder / MANIFEST).read_text())["files"]]
    except (OSError, ValueError, KeyError):
        return []


@pytest.mark.slow
def test_dump_killed_leaves_no_process_and_resumes(tmp_path: Path) -> None:
    scenario = tmp_path / "long.toml"
    scenario.write_text('name = "long"\ntau = 0.001\nduration = 10.0\nN = 5\nNu = 5\n')
    out = tmp_path / "dumps"
    proc = popen("dump", str(scenario), "--out", str(out), "--no-progress")
    folder = out / "long"
    wait_for(lambda: len(listed_files(folder)) >= 100, 120, proc)
    assert len(session_members(proc.pid)) >= 2  # the dump and its writer
    os.kill(proc.pid, signal.SIGKILL)
    finish(proc, timeout=30)
    time.sleep(5)
    assert session_members(proc.pid) == []

    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["complete"] is False
    listed = {f["name"] for f in manifest["files"]}
    assert listed and listed <= set(step_hashes(folder))
    resumed = cli("dump", str(scenario), "--out", str(out), "--stop", "0.3", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    fresh = cli(
        "dump", str(scenario), "--out", str(tmp_path / "fresh"), "--stop", "0.3", "--no-progress"
    )
    assert fresh.returncode == 0, fresh.stderr
    assert step_hashes(folder) == step_hashes(tmp_path / "fresh" / "long")
    assert len(step_hashes(folder)) == 300
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_dump_sigterm_to_the_group_is_130_without_traceback(tmp_path: Path) -> None:
    scenario = tmp_path / "long.toml"
    scenario.write_text('name = "long"\ntau = 0.001\nduration = 10.0\nN = 5\nNu = 5\n')
    folder = tmp_path / "dumps" / "long"
    proc = popen("dump", str(scenario), "--out", str(tmp_path / "dumps"), "--no-progress")
    wait_for(lambda: len(list(folder.glob("step_*.npz"))) >= 50, 120, proc)
    os.killpg(proc.pid, signal.SIGTERM)  # the dump and its writer, as a service manager does
    _, err = finish(proc, timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err
    manifest = json.loads((folder / MANIFEST).read_text())
    hashes = step_hashes(folder)
    assert manifest["files"]
    assert all(hashes[f["name"]] == f["sha256"] for f in manifest["files"])
    wait_for(lambda: session_members(proc.pid) == [], 10)


def hanging_solve(dump: Path, out: Path, solvers_py: Path, marker: Path) -> subprocess.Popen:
    """``qpbench solve`` with a solver that writes ``marker`` and then hangs."""
    args = ["solve", str(dump), "--solvers", f"hang={solvers_py}:hang", "--settings"]
    args += ["default", "--start", "cold", "--time-limit", "200", "--no-progress"]
    return popen(*args, "--out", str(out), env={"QPBENCH_TEST_MARKER": str(marker)})


@pytest.mark.slow
def test_solve_killed_during_a_hang_leaves_no_process(tmp_path: Path, solvers_py: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    marker = tmp_path / "hanging"
    proc = hanging_solve(dump, tmp_path / "res", solvers_py, marker)
    wait_for(marker.exists, 120, proc)
    assert len(session_members(proc.pid)) >= 2  # the runner, the worker (and a tracker)
    os.kill(proc.pid, signal.SIGKILL)
    finish(proc, timeout=30)
    time.sleep(5)
    assert session_members(proc.pid) == []


@pytest.mark.slow
def test_solve_sigterm_is_130(tmp_path: Path, solvers_py: Path) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    marker = tmp_path / "hanging"
    proc = hanging_solve(dump, tmp_path / "res", solvers_py, marker)
    wait_for(marker.exists, 120, proc)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = finish(proc, timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err
    wait_for(lambda: session_members(proc.pid) == [], 10)


@pytest.mark.slow
def test_loop_killed_leaves_no_process_and_sigterm_is_130(tmp_path: Path) -> None:
    scenario = tmp_path / "long.toml"
    scenario.write_text('name = "long"\ntau = 0.001\nduration = 10.0\nN = 5\nNu = 5\n')
    for sig in (signal.SIGKILL, signal.SIGTERM):
        out = tmp_path / f"res-{sig.name}"
        proc = popen(
            "loop", str(scenario), "--configs", "reference", "--out", str(out), "--no-progress"
        )
        wait_for(lambda p=proc: len(session_members(p.pid)) >= 2, 120, proc)
        time.sleep(1.0)
        if sig == signal.SIGKILL:
            os.kill(proc.pid, sig)
        else:
            os.killpg(proc.pid, sig)
        _, err = finish(proc, timeout=60)
        if sig == signal.SIGTERM:
            assert proc.returncode == EXIT_INTERRUPTED, err
            assert "Traceback" not in err
        time.sleep(5)
        assert session_members(proc.pid) == []


# ------------------------------------------------------------- dump resumes


def test_dump_interrupted_then_resumed_equals_one_run(
    tmp_path: Path, short_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = load_scenario(short_toml)
    one = dump_scenario(scenario, tmp_path / "one", LoopSolver())
    assert one.loop.complete and len(one.files) == 100

    real_submit = writer_module.InstanceWriter.submit

    def submit(self, k, problem, meta):
        if k == 37:
            raise KeyboardInterrupt
        real_submit(self, k, problem, meta)

    monkeypatch.setattr(writer_module.InstanceWriter, "submit", submit)
    cut = dump_scenario(scenario, tmp_path / "two", LoopSolver())
    assert not cut.loop.complete and len(cut.files) == 37
    monkeypatch.setattr(writer_module.InstanceWriter, "submit", real_submit)

    folder = tmp_path / "two" / "short"
    (folder / ".step_00040.npz.99999.tmp").write_bytes(b"")  # a killed writer's leftovers
    (folder / "step_00041.npz.tmp").write_bytes(b"")
    (folder / "step_00090.npz").write_bytes(b"not listed in the manifest")
    again = dump_scenario(scenario, tmp_path / "two", LoopSolver())
    assert again.loop.complete and len(again.files) == 100
    assert step_hashes(folder) == step_hashes(one.folder)
    assert record_without_times(folder).equals(record_without_times(one.folder))
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["complete"] is True
    assert manifest["files"] == json.loads((one.folder / MANIFEST).read_text())["files"]
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_dump_on_a_full_disk_keeps_a_manifest_and_resumes(
    tmp_path: Path, short_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = load_scenario(short_toml)
    real_write = writer_module.write_atomic
    calls = {"n": 0}

    def full_disk(path: Path, data: bytes) -> None:  # runs in the (forked) writer
        calls["n"] += 1
        if calls["n"] > 30:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real_write(path, data)

    monkeypatch.setattr(writer_module, "write_atomic", full_disk)
    with pytest.raises(OSError, match="No space left") as info:
        dump_scenario(scenario, tmp_path / "d", LoopSolver())
    assert info.value.filename and "step_" in info.value.filename
    monkeypatch.setattr(writer_module, "write_atomic", real_write)

    folder = tmp_path / "d" / "short"
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["complete"] is False
    assert [f["k"] for f in manifest["files"]] == list(range(30))
    assert set(step_hashes(folder)) == {f["name"] for f in manifest["files"]}
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]

    again = dump_scenario(scenario, tmp_path / "d", LoopSolver())
    assert len(again.files) == 100
    fresh = dump_scenario(scenario, tmp_path / "fresh", LoopSolver())
    assert step_hashes(folder) == step_hashes(fresh.folder)


def test_dump_of_another_scenario_restarts_cleanly(tmp_path: Path, short_toml: Path) -> None:
    scenario = load_scenario(short_toml)
    dump_scenario(scenario, tmp_path / "d", LoopSolver(), stop=0.3)
    short_toml.write_text(SHORT.replace("N = 5", "N = 6"))
    changed = load_scenario(short_toml)
    result = dump_scenario(changed, tmp_path / "d", LoopSolver(), stop=0.2)
    fresh = dump_scenario(changed, tmp_path / "fresh", LoopSolver(), stop=0.2)
    assert len(result.files) == 20
    assert step_hashes(result.folder) == step_hashes(fresh.folder)


def test_dump_writes_its_manifest_before_the_first_solve(
    tmp_path: Path, short_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A solver that aborts the process at step 0 must not cost the manifest."""
    scenario = load_scenario(short_toml)
    seen: list[bool] = []

    def simulate(*args, **kwargs):
        seen.append((tmp_path / "d" / "short" / MANIFEST).exists())
        raise KeyboardInterrupt  # stands for the abort; nothing after this runs

    monkeypatch.setattr(dump_module, "simulate", simulate)
    with pytest.raises(KeyboardInterrupt):
        dump_scenario(scenario, tmp_path / "d", LoopSolver())
    assert seen == [True]


def test_two_dumps_into_one_folder_are_refused(tmp_path: Path, short_toml: Path) -> None:
    scenario = load_scenario(short_toml)
    with FolderLock(tmp_path / "d" / "short"), pytest.raises(FolderBusyError, match="in use"):
        dump_scenario(scenario, tmp_path / "d", LoopSolver())


# ------------------------------------------------------- sizes that cannot work


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("name = 'big'\nN = 10000\n", "N"),
        ("name = 'big'\ntau = 1e-12\n", "tau"),
        ("name = 'big'\nN = 99999999999999999999\n", "N"),
        ("name = 'big'\nduration = 1e308\n", "duration"),
        ("name = 'big'\n[trajectory]\nkind = [1, 2]\n", "trajectory.kind"),
        (f"name = '{'a' * 300}'\n", "name"),
        ("name = 'big'\nQ = 1e300\n", "Q"),
        ("name = 'big'\nscheme = 'man'\n[man]\nalpha_p = 1e300\n", "man.alpha_p"),
    ],
)
def test_scenario_that_cannot_work_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, field: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    code, _, err = run_main(["dump", str(path), "--out", str(out), "--no-progress"], capsys)
    assert code == EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and f"field '{field}'" in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "data",
    [
        b"name = 'caf\xe9'\n",  # Latin-1
        "name = 'x'\n".encode("utf-16"),  # with a BOM
        bytes(range(256)) * 4,
    ],
    ids=["latin-1", "utf-16", "random"],
)
def test_scenario_not_utf8_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], data: bytes
) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    out = tmp_path / "out"
    code, _, err = run_main(["dump", str(path), "--out", str(out)], capsys)
    assert code == EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and "not UTF-8" in err, err
    assert not out.exists()


def test_n_10000_is_refused_by_the_cli_before_anything_runs(tmp_path: Path) -> None:
    path = tmp_path / "big.toml"
    path.write_text("name = 'big'\nN = 10000\n")
    result = cli("dump", str(path), "--out", str(tmp_path / "out"))
    line = assert_one_line(result)
    assert "field 'N'" in line and "GiB" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("stop", ["-1", "nan", "0", "1e-9", "inf"])
def test_dump_bad_stop_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], short_toml: Path, stop: str
) -> None:
    out = tmp_path / "out"
    code, _, err = run_main(["dump", str(short_toml), "--stop", stop, "--out", str(out)], capsys)
    assert code == EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and "stop" in err, err
    assert not out.exists()


# --------------------------------------------------------------- solve input


def test_solver_module_that_raises_on_import_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    bodies = ("raise RuntimeError('broken\\nmodule')", "raise SystemExit(3)", "import nosuchmod")
    for body in bodies:
        module = tmp_path / "broken.py"
        module.write_text(body + "\n")
        code, _, err = run_main(
            ["solve", str(dump), "--solvers", f"x={module}:f", "--out", str(tmp_path / "r")],
            capsys,
        )
        assert code == EXIT_BAD_INPUT
        assert len(err.strip().splitlines()) == 1 and "cannot load solver" in err, err


def test_negative_reference_time_limit_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_main(
        ["solve", str(SAMPLES / "fig1"), "--reference-time-limit", "-1"], capsys
    )
    assert code == EXIT_BAD_INPUT and len(err.strip().splitlines()) == 1


def _solve_args(dump: Path, out: Path, *extra: str) -> list[str]:
    return [
        "solve",
        str(dump),
        "--solvers",
        "quadprog",
        "--repeats",
        "1",
        "--no-progress",
        "--out",
        str(out),
        *extra,
    ]


def test_corrupt_reference_cache_entry_is_recomputed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=2)
    out = tmp_path / "res"
    code, _, err = run_main(_solve_args(dump, out, "--settings", "default"), capsys)
    assert code == EXIT_OK, err
    entry = out / "references" / "toy" / "step_00000.npz"
    good = entry.read_bytes()
    entry.write_bytes(good[: len(good) // 2])  # truncated
    (out / "references" / "toy" / "step_00001.npz").write_text("garbage")
    n_default = len(load_results(out))
    code, _, err = run_main(_solve_args(dump, out, "--settings", "low"), capsys)
    assert code == EXIT_OK, err
    df = load_results(out)
    assert len(df) == 2 * n_default and df["reference_solver"].notna().all()
    ref = reference_cache.load_cached(
        out, "toy/step_00000.npz", sha256_file(dump / "toy" / "step_00000.npz")
    )
    assert ref is not None and ref.accepted


def test_corrupt_results_table_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    out = tmp_path / "res"
    code, _, err = run_main(_solve_args(dump, out, "--settings", "default"), capsys)
    assert code == EXIT_OK, err
    table = out / RESULTS_FILE
    data = table.read_bytes()
    for broken in (data[: len(data) // 2], b"garbage, not parquet"):
        table.write_bytes(broken)
        code, _, err = run_main(_solve_args(dump, out, "--settings", "low"), capsys)
        assert code == EXIT_BAD_INPUT and len(err.strip().splitlines()) == 1, err
        assert RESULTS_FILE in err and "unreadable results table" in err
        code, _, err = run_main(["report", str(out), "--out", str(tmp_path / "rep")], capsys)
        assert code == EXIT_BAD_INPUT and len(err.strip().splitlines()) == 1, err
        assert RESULTS_FILE in err
    line = assert_one_line(cli(*_solve_args(dump, out, "--settings", "low")))
    assert "unreadable results table" in line
    assert table.read_bytes() == b"garbage, not parquet"  # left for the user to look at


def test_journal_line_of_the_wrong_type_is_skipped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=2)
    out = tmp_path / "res"
    code, _, err = run_main(_solve_args(dump, out, "--settings", "default"), capsys)
    assert code == EXIT_OK, err
    n_default = len(load_results(out))
    row = load_results(out).iloc[0].to_dict()
    bad = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in row.items()}
    bad.update(step="abc", settings="low")
    with open(out / JOURNAL_FILE, "a") as f:
        f.write(json.dumps(bad, default=str) + "\n")
    with open(out / JOURNAL_FILE, "ab") as f:
        f.write(b'{"instance": "\xff\xfe"}\n\x00\x00\x00\n')  # not UTF-8, then zeros
    code, _, err = run_main(_solve_args(dump, out, "--settings", "default", "low"), capsys)
    assert code == EXIT_OK, err
    df = load_results(out)
    assert len(df) == 2 * n_default and df["step"].dtype.kind == "i"


def test_nonsense_solutions_are_invalid_solution(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], solvers_py: Path
) -> None:
    assert "invalid_solution" in STATUSES
    dump = make_dump(tmp_path / "dump", steps=2)
    out = tmp_path / "res"
    names = ("nan_x", "short_x", "matrix_x", "string_x", "huge_x")
    specs = [f"{name}={solvers_py}:{name}" for name in names]
    code, _, err = run_main(
        [
            "solve",
            str(dump),
            "--solvers",
            *specs,
            "--settings",
            "default",
            "--repeats",
            "1",
            "--no-progress",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == EXIT_OK, err
    df = load_results(out)
    assert set(df["solver"]) == set(names)
    assert (df["status"] == "invalid_solution").all(), df[["solver", "status", "error"]]
    assert not df["found"].any() and not df["success"].any()
    assert df["x"].isna().all()


def test_solution_problem_reasons() -> None:
    problem = qpsolvers.Problem(np.eye(3), np.ones(3), np.eye(3), np.ones(3))
    assert validity.solution_problem(problem, np.zeros(3)) is None
    assert "NaN" in validity.solution_problem(problem, np.array([0, np.nan, 0]))
    assert "shape" in validity.solution_problem(problem, np.zeros(4))
    assert "shape" in validity.solution_problem(problem, np.zeros((3, 1)))
    assert "str" in validity.solution_problem(problem, "abc")
    assert "overflows" in validity.solution_problem(problem, np.full(3, 1e308))
    assert "missing" in validity.solution_problem(problem, None)


def test_failed_reference_is_retried_under_a_larger_limit(tmp_path: Path) -> None:
    failed = reference_cache.judge(qpsolvers.Problem(np.eye(2), np.ones(2)), None, note="timeout")
    failed.time_limit = 1.0
    reference_cache.store_cached(tmp_path, "toy/step_00000.npz", "abc", failed)
    assert reference_cache.load_cached(tmp_path, "toy/step_00000.npz", "abc", 1.0) is not None
    assert reference_cache.load_cached(tmp_path, "toy/step_00000.npz", "abc", 0.5) is not None
    assert reference_cache.load_cached(tmp_path, "toy/step_00000.npz", "abc", 120.0) is None
    assert reference_cache.load_cached(tmp_path, "toy/step_00000.npz", "xyz", 1.0) is None


@pytest.mark.parametrize("content", [b"just some text\n", b"", b"\x93NUMPY fake"])
def test_a_file_that_is_not_npz_is_named_so(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "step_00000.npz"
    path.write_bytes(content)
    with pytest.raises(InstanceError, match=r"not an \.npz file") as info:
        read_instance(path)
    assert "allow_pickle" not in str(info.value)


def test_dev_zero_is_not_an_npz_file() -> None:
    with pytest.raises(InstanceError, match="not a regular file") as info:
        read_instance("/dev/zero")
    assert "allow_pickle" not in str(info.value)


def test_os_errors_name_their_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    store = ResultsStore(tmp_path / "res")

    class FullDisk:
        closed = False

        def write(self, text: str) -> int:
            raise OSError(errno.ENOSPC, "No space left on device")

        def flush(self) -> None:
            pass

    real, store._journal = store._journal, FullDisk()
    with pytest.raises(OSError) as info:
        store.append({"instance": "a", "solver": "s", "settings": "default", "start": "cold"})
    assert info.value.filename == str(store.journal_path)
    store._journal = real
    store.close()

    import qpbench.cli.solve as solve_cmd

    def run(args):
        raise info.value

    monkeypatch.setattr(solve_cmd, "run", run)
    code, _, err = run_main(["solve", str(tmp_path)], capsys)
    assert code == EXIT_BAD_INPUT
    assert err.strip() == f"qpbench: error: No space left on device ({store.journal_path})"


def test_all_stops_when_its_dump_is_interrupted(
    tmp_path: Path, short_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from qpbench import pipeline

    real = pipeline.dump_scenario

    def interrupted(scenario, out, *args, **kwargs):
        kwargs["stop"] = 0.1
        result = real(scenario, out, *args, **kwargs)
        result.loop.complete = False  # as after a Ctrl-C in the loop
        return result

    monkeypatch.setattr(pipeline, "dump_scenario", interrupted)
    monkeypatch.setattr(pipeline, "load_scenario", lambda name: load_scenario(short_toml))
    plan = pipeline.QUICK
    with pytest.raises(KeyboardInterrupt):
        pipeline.run_dumps(plan, tmp_path / "dumps", progress=False)


def test_resume_keeps_only_files_the_manifest_vouches_for(tmp_path: Path, short_toml: Path) -> None:
    from qpbench.instances.resume import prepare_folder

    scenario = load_scenario(short_toml)
    result = dump_scenario(scenario, tmp_path / "d", LoopSolver(), stop=0.05)
    folder = result.folder
    manifest = json.loads((folder / MANIFEST).read_text())
    entries = manifest["files"]
    entries[0]["k"] = 3  # names step 0, claims step 3
    entries[1]["sha256"] = "0" * 64  # the file no longer matches
    entries.append({"name": "../../outside.npz", "k": 9, "sha256": "0" * 64})
    (folder / MANIFEST).write_text(json.dumps(manifest))
    state = prepare_folder(folder, manifest["scenario"], manifest["solver"], manifest["versions"])
    assert sorted(state.kept) == ["step_00002.npz", "step_00003.npz", "step_00004.npz"]
    assert sorted(p.name for p in list_instances(folder)) == sorted(state.kept)
    other = prepare_folder(folder, {**manifest["scenario"], "N": 7}, manifest["solver"], {})
    assert other.kept == {} and other.reason == "the scenario changed"
    assert list_instances(folder) == []


def test_a_pickled_member_is_never_loaded_nor_advised(tmp_path: Path) -> None:
    path = tmp_path / "step_00000.npz"
    write_qp(path, 0, k=np.array([{"payload": 1}], dtype=object))
    with pytest.raises(InstanceError, match="pickled object array") as info:
        read_instance(path)
    assert "allow_pickle" not in str(info.value)


def test_sparse_dump_resumes_to_the_same_files(
    tmp_path: Path, short_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = load_scenario(short_toml)
    fresh = dump_scenario(scenario, tmp_path / "one", LoopSolver(), stop=0.3, sparse=True)
    real_submit = writer_module.InstanceWriter.submit

    def submit(self, k, problem, meta):
        if k == 12:
            raise KeyboardInterrupt
        real_submit(self, k, problem, meta)

    monkeypatch.setattr(writer_module.InstanceWriter, "submit", submit)
    dump_scenario(scenario, tmp_path / "two", LoopSolver(), stop=0.3, sparse=True)
    monkeypatch.setattr(writer_module.InstanceWriter, "submit", real_submit)
    folder = tmp_path / "two" / "short"
    (folder / "step_00005.sparse.npz").unlink()  # a step whose second file is missing
    again = dump_scenario(scenario, tmp_path / "two", LoopSolver(), stop=0.3, sparse=True)
    assert step_hashes(folder) == step_hashes(fresh.folder)
    assert len(again.files) == 30 and len(again.sparse_files) == 30
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["files"] == json.loads((fresh.folder / MANIFEST).read_text())["files"]
    plain = dump_scenario(scenario, tmp_path / "two", LoopSolver(), stop=0.3)  # not resumed
    assert plain.sparse_files == [] and len(step_hashes(folder)) == 30


def test_journal_lines_read_back_as_written() -> None:
    """The fast (orjson) and the exact (json) journal paths give the same row back."""
    import math

    from qpbench.bench.results import _parse_line, journal_line

    finite = {
        "instance": "fig1/step_00001",
        "runtime": np.float64(1.5e-4),
        "n_iter": np.int64(7),
        "found": True,
        "error": None,
        "x": np.array([1.0, -2.5e-300, 3.0]),
        "primal_residual": float("nan"),
    }
    back = _parse_line(journal_line(finite))
    assert back["x"] == [1.0, -2.5e-300, 3.0]
    assert back["runtime"] == 1.5e-4 and back["n_iter"] == 7 and back["found"] is True
    assert back["primal_residual"] is None  # a scalar NaN is null
    odd = dict(finite, dual_residual=float("inf"), x=np.array([np.nan, np.inf, 1.0]))
    back = _parse_line(journal_line(odd))
    assert back["dual_residual"] == math.inf
    assert math.isnan(back["x"][0]) and back["x"][1:] == [math.inf, 1.0]
    strided = dict(finite, x=np.arange(6.0)[::2])  # not contiguous: json writes it
    assert _parse_line(journal_line(strided))["x"] == [0.0, 2.0, 4.0]
