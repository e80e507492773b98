"""``qpbench solve`` (qpbench.bench.runner) on small synthetic dump directories."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import qpsolvers

from qpbench.bench import reference_cache
from qpbench.bench.results import (
    JOURNAL_FILE,
    REQUIRED_COLUMNS,
    ResultsStore,
    check_schema,
    load_results,
    recompute_metrics,
)
from qpbench.cli.app import build_parser
from qpbench.errors import QPBenchError
from qpbench.fileio import sha256_file
from qpbench.instances.format import read_instance
from qpbench.solvers import kkt

pytestmark = pytest.mark.filterwarnings("ignore")

N_VARS = 6


def qp_arrays(step: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A small feasible QP shaped like an RHC step: box rows in G, one equality."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((N_VARS, N_VARS))
    q = np.random.default_rng(seed + 100 + step).standard_normal(N_VARS)
    return {
        "P": M @ M.T + np.eye(N_VARS),
        "q": q,
        "G": np.vstack([np.eye(N_VARS), -np.eye(N_VARS)]),
        "h": np.full(2 * N_VARS, 0.3),
        "A": np.ones((1, N_VARS)),
        "b": np.array([0.1]),
    }


def write_instance(path: Path, step: int, **override: object) -> None:
    """Write one step file as `problems/README.md` lays it out (lb, ub stored as None)."""
    arrays: dict[str, object] = {
        **qp_arrays(step),
        "lb": np.array(None),
        "ub": np.array(None),
        "k": np.array(step),
        "t": np.array(0.01 * step),
        "tau": np.array(0.01),
        "N": np.array(1),
        "Nu": np.array(1),
    }
    arrays.update(override)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def make_dump(root: Path, scenario: str = "toy", steps: int = 3) -> Path:
    for k in range(steps):
        write_instance(root / scenario / f"step_{k:05d}.npz", k)
    (root / scenario / "manifest.json").write_text(json.dumps({"scenario": scenario}))
    return root


TEST_SOLVERS = """
import os, signal, time
from qpsolvers.solvers import solve_function

def segfault(problem, initvals=None, verbose=False, **options):
    os.kill(os.getpid(), signal.SIGSEGV)

def hang(problem, initvals=None, verbose=False, **options):
    time.sleep(60)

def boom(problem, initvals=None, verbose=False, **options):
    raise RuntimeError("boom")

def slow(problem, initvals=None, verbose=False, **options):
    time.sleep(0.1)
    return solve_function["quadprog"](problem, verbose=verbose)

def chatty(problem, initvals=None, verbose=False, **options):
    os.write(1, b"SOLVER NOISE ON FD 1 ")  # as C code prints, past sys.stdout
    return solve_function["quadprog"](problem, verbose=verbose)
"""


@pytest.fixture
def test_solvers(tmp_path: Path) -> Path:
    path = tmp_path / "test_solvers.py"
    path.write_text(textwrap.dedent(TEST_SOLVERS))
    return path


def solve_cli(argv: list[str]) -> int:
    """``qpbench solve ARGV`` in this process, errors raised rather than printed."""
    args = build_parser().parse_args(["solve", *argv])
    return args.func(args)


def solve(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = solve_cli([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_results_table_recomputes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dump = make_dump(tmp_path / "dump")
    out = tmp_path / "res"
    code, stdout, _ = solve(
        [
            dump,
            "--solvers",
            "quadprog",
            "osqp",
            "--settings",
            "default",
            "high",
            "--repeats",
            "2",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0
    assert "18 new rows" in stdout
    df = pd.read_parquet(out / "results.parquet")
    check_schema(df)
    assert list(df.columns[: len(REQUIRED_COLUMNS)]) == list(REQUIRED_COLUMNS)
    # quadprog takes no initial values: cold only; osqp: cold and warm.
    counts = df.groupby(["solver", "start"]).size().to_dict()
    assert counts == {("osqp", "cold"): 6, ("osqp", "warm"): 6, ("quadprog", "cold"): 6}
    assert set(df["instance"]) == {f"toy/step_{k:05d}.npz" for k in range(3)}
    assert (df["status"] == "solved").all() and df["found"].all()
    assert (df["n"] == N_VARS).all() and (df["n_eq"] == 1).all()
    assert (df["n_ineq"] == 2 * N_VARS).all()
    assert (df["n_repeats"] == 2).all() and (df["runtime"] > 0).all()
    assert (df["runtime_min"] <= df["runtime"]).all()
    assert df.loc[df.solver == "osqp", "solver_time"].notna().all()
    assert df.loc[df.solver == "osqp", "iterations"].notna().all()
    assert df["reference_solver"].notna().all()
    warm = df[df.start == "warm"].set_index("step")["warm_started"]
    assert not warm.loc[0].any() and warm.loc[[1, 2]].all()

    for row in df.itertuples():
        problem = read_instance(dump / row.instance).problem
        sha = sha256_file(dump / row.instance)
        ref = reference_cache.load_cached(out, row.instance, sha)
        assert ref is not None and ref.accepted and max(ref.residuals) <= 1e-9
        m = kkt.kkt_metrics(problem, row.x, row.y, row.z, x_ref=ref.x)
        for name, value in m.as_dict().items():
            assert getattr(row, name) == pytest.approx(value, rel=1e-12, abs=1e-300), name
        assert row.success == (m.within(row.success_tol))
    recomputed = recompute_metrics(df, dump, out)
    pd.testing.assert_frame_equal(recomputed, df[list(recomputed.columns)], check_exact=True)
    high = df[df.settings == "high"]
    assert (high[["primal_residual", "dual_residual", "duality_gap"]] <= 1e-9).all().all()

    # Same command again: everything is there already.
    code, stdout, _ = solve(
        [
            dump,
            "--solvers",
            "quadprog,osqp",
            "--settings",
            "default,high",
            "--repeats",
            "2",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0 and "0 new rows" in stdout and "18 already present" in stdout
    assert len(pd.read_parquet(out / "results.parquet")) == 18


def test_missing_solver_is_a_notice(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    installed = [s for s in qpsolvers.available_solvers if s != "daqp"]
    monkeypatch.setattr(qpsolvers, "available_solvers", installed)
    code, stdout, stderr = solve(
        [dump, "--solvers", "daqp", "quadprog", "--settings", "default", "--out", tmp_path / "res"],
        capsys,
    )
    assert code == 0 and "1 new rows" in stdout
    assert stderr.count("\n") == 1
    assert "skipping solver daqp: not installed" in stderr
    with pytest.raises(QPBenchError, match="unknown solver 'nosuchsolver'"):
        solve_cli([str(dump), "--solvers", "nosuchsolver"])


@pytest.mark.slow
def test_crash_timeout_error_isolated(
    tmp_path: Path, test_solvers: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=2)
    out = tmp_path / "res"
    specs = [f"{name}={test_solvers}:{name}" for name in ("segfault", "hang", "boom")]
    t0 = time.monotonic()
    code, stdout, _ = solve(
        [
            dump,
            "--solvers",
            *specs,
            "quadprog",
            "--settings",
            "default",
            "--start",
            "cold",
            "--repeats",
            "1",
            "--time-limit",
            "0.5",
            "--out",
            out,
        ],
        capsys,
    )
    assert time.monotonic() - t0 < 40
    assert code == 0, stdout
    df = load_results(out).set_index(["solver", "step"])
    for step in (0, 1):
        assert df.loc[("segfault", step), "status"] == "crashed"
        assert "SIGSEGV" in df.loc[("segfault", step), "error"]
        assert df.loc[("hang", step), "status"] == "timeout"
        assert df.loc[("boom", step), "status"] == "error"
        assert "boom" in df.loc[("boom", step), "error"]
        assert df.loc[("quadprog", step), "status"] == "solved"
    failed = df.drop(index="quadprog", level="solver")
    assert not failed["found"].any() and failed["runtime"].isna().all()
    assert (failed["time_limit"] == 0.5).all()
    assert all(math.isinf(v) for v in failed["primal_residual"])


def test_solver_printouts_stay_out_of_the_output(
    tmp_path: Path, test_solvers: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=1)
    out = tmp_path / "res"
    argv = [dump, "--solvers", f"chatty={test_solvers}:chatty", "--settings", "default"]
    code = solve_cli([str(a) for a in [*argv, "--start", "cold", "--out", out]])
    captured = capfd.readouterr()
    assert code == 0
    assert "SOLVER NOISE" not in captured.out + captured.err
    assert (load_results(out)["status"] == "solved").all()


BAD_FILES = {
    "nan": ({"q": np.array([np.nan, *np.zeros(N_VARS - 1)])}, "nan"),
    "shape": ({"G": np.ones((3, N_VARS + 1))}, "shape"),
    "asym": ({"P": np.triu(np.ones((N_VARS, N_VARS))) + np.eye(N_VARS)}, "symmetric"),
    "missing": ({"h": None}, "missing"),
}


def test_invalid_instances_skipped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dump = make_dump(tmp_path / "dump", steps=2)
    bad = tmp_path / "dump" / "bad"
    for i, (override, _) in enumerate(BAD_FILES.values()):
        write_instance(bad / f"step_{i:05d}.npz", i, **override)
    good = bad / "step_00004.npz"
    write_instance(good, 4)
    truncated = bad / "step_00005.npz"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    (bad / "step_00006.npz").write_bytes(b"not a zip file")
    with zipfile.ZipFile(bad / "step_00007.npz", "w") as zf:
        zf.writestr("P.npy", b"\x93NUMPY garbage")

    code, stdout, stderr = solve(
        [
            dump,
            "--solvers",
            "quadprog",
            "--settings",
            "default",
            "--out",
            tmp_path / "res",
        ],
        capsys,
    )
    assert code == 2
    lines = [line for line in stderr.splitlines() if "skipped" in line]
    assert len(lines) == 7, stderr
    for i, (_, reason) in enumerate(BAD_FILES.values()):
        line = next(line for line in lines if f"bad/step_{i:05d}.npz" in line)
        assert reason in line.lower(), line
    for k in (5, 6, 7):
        assert any(f"bad/step_{k:05d}.npz" in line for line in lines)
    df = load_results(tmp_path / "res")
    assert set(df["instance"]) == {
        "toy/step_00000.npz",
        "toy/step_00001.npz",
        "bad/step_00004.npz",
    }
    assert "7 invalid instance files skipped" in stdout


def test_journal_survives_truncated_line(tmp_path: Path) -> None:
    out = tmp_path / "res"
    out.mkdir()
    row = {
        "instance": "toy/step_00000.npz",
        "scenario": "toy",
        "step": 0,
        "n": 1,
        "n_eq": 0,
        "n_ineq": 0,
        "solver": "s",
        "settings": "default",
        "start": "cold",
        "found": True,
        "status": "solved",
        "runtime": 1e-3,
        "primal_residual": 0.0,
        "dual_residual": 0.0,
        "duality_gap": 0.0,
        "x_error": 0.0,
        "obj_rel_error": 0.0,
        "x": [1.0],
        "y": None,
        "z": None,
    }
    with open(out / JOURNAL_FILE, "w") as f:
        f.write(json.dumps(row) + "\n")
        f.write(json.dumps({**row, "step": 1})[:40])  # killed mid-write
    df = load_results(out)
    assert len(df) == 1 and list(df["x"].iloc[0]) == [1.0]
    with ResultsStore(out) as store:
        assert store.has(("toy/step_00000.npz", "s", "default", "cold"))
    assert (out / JOURNAL_FILE).read_text() == ""
    assert len(pd.read_parquet(out / "results.parquet")) == 1


@pytest.mark.slow
def test_resume_after_kill(
    tmp_path: Path, test_solvers: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "dump", steps=4)
    out = tmp_path / "res"
    argv = [
        str(dump),
        "--solvers",
        f"slow={test_solvers}:slow",
        "--settings",
        "default",
        "low",
        "--repeats",
        "1",
        "--out",
        str(out),
    ]
    n_rows = 4 * 2 * 2  # steps x settings x (cold, warm)
    proc = subprocess.Popen(
        [sys.executable, "-m", "qpbench", "solve", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        journal = out / JOURNAL_FILE
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if journal.exists() and journal.read_text().count("\n") >= 3:
                break
            assert proc.poll() is None, "run finished before it could be killed"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)  # the runner and its worker
    finally:
        proc.wait(timeout=10)
    kept = load_results(out)
    assert 3 <= len(kept) < n_rows
    stamps = kept.set_index(["instance", "settings", "start"])["finished_at"]

    code, stdout, _ = solve(argv, capsys)
    assert code == 0
    assert f"{len(kept)} already present" in stdout
    df = pd.read_parquet(out / "results.parquet")
    check_schema(df)
    assert len(df) == n_rows
    again = df.set_index(["instance", "settings", "start"])["finished_at"]
    assert (again.loc[stamps.index] == stamps).all()  # kept rows were not redone
    warm = df[(df.start == "warm") & (df.step > 0)]
    assert warm["warm_started"].all()  # initial values found across the restart
