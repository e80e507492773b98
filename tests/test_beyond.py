"""qpbench beyond: the committed dense Maros-Meszaros subset, its runner and its report section."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io as spio

from qpbench.bench.beyond import BeyondConfig, run_beyond
from qpbench.bench.beyond_results import read_results
from qpbench.bench.results import ResultsStore, load_results
from qpbench.errors import QPBenchError
from qpbench.instances.dense_sets import DENSE_DIR, load_dense_set, read_mat_problem
from qpbench.report.beyond import section_beyond

SLEEPY = """
import time

import numpy as np
from qpsolvers import Solution


def sleepy(problem, initvals=None, verbose=False, **options):
    time.sleep(0.7)
    solution = Solution(problem)
    solution.found = False
    return solution
"""


def test_loader_matches_the_mat_file() -> None:
    path = DENSE_DIR / "QAFIRO.mat"  # equalities, two-sided rows and a box
    problem = read_mat_problem(path)
    mat = spio.loadmat(str(path))
    n, m = int(mat["n"][0, 0]), int(mat["m"][0, 0])
    P, A = mat["P"].toarray(), mat["A"].toarray()
    low, up = mat["l"].ravel(), mat["u"].ravel()
    assert np.array_equal(problem.P, 0.5 * (P + P.T))
    assert np.array_equal(problem.q, mat["q"].ravel())
    assert np.array_equal(A[m - n :], np.eye(n))
    box_lo, box_up = low[m - n :], up[m - n :]
    assert np.array_equal(problem.lb, np.where(box_lo < -9e19, -np.inf, box_lo))
    assert np.array_equal(problem.ub, np.where(box_up > 9e19, np.inf, box_up))
    C, lc, uc = A[: m - n], low[: m - n], up[: m - n]
    eq = uc - lc < 1e-10
    assert np.array_equal(problem.A, C[eq]) and np.array_equal(problem.b, uc[eq])
    G = np.vstack([C[~eq], -C[~eq]])
    h = np.concatenate([uc[~eq], -lc[~eq]])
    keep = h < 9e19
    assert np.array_equal(problem.G, G[keep]) and np.array_equal(problem.h, h[keep])


def test_committed_subset_is_the_listed_62() -> None:
    listed = {}
    for line in (DENSE_DIR / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split()
        listed[name] = digest
    assert len(listed) == 62
    for name, digest in listed.items():
        assert hashlib.sha256((DENSE_DIR / name).read_bytes()).hexdigest() == digest
    names = [name for name, _ in load_dense_set()]
    assert sorted(f"{name}.mat" for name in names) == sorted(listed)


@pytest.mark.slow
def test_runner_records_failures_and_resumes(tmp_path: Path) -> None:
    module = tmp_path / "sleepy.py"
    module.write_text(SLEEPY)
    config = BeyondConfig(
        out=tmp_path / "res",
        only=("HS21", "TAME", "QPTEST"),
        levels=("high",),
        solvers=("daqp", f"sleepy={module}:sleepy"),
        time_limit=0.5,
        progress=False,
    )
    summary = run_beyond(config)
    assert summary.exit_status == 0 and summary.problems == 3
    folder = tmp_path / "res" / "beyond"
    df = read_results(folder)
    assert len(df) == 6 and set(df.problem) == {"HS21", "TAME", "QPTEST"}
    slow = df[df.solver == "sleepy"]
    assert (slow.status == "timeout").all() and not slow.success.any()  # recorded, not dropped
    assert (df[df.solver == "daqp"].success).all()
    assert (df.success_tol == 1e-9).all() and (df.time_limit == 0.5).all()
    # the rows are those of qpbench solve: same store, same row function, same columns
    rows = load_results(folder)
    assert set(rows.start) == {"cold"} and set(rows.scenario) == {"maros_meszaros_dense"}
    assert not np.isfinite(rows.x_error).any() and rows.deadline_miss.isna().all()

    again = run_beyond(config)  # nothing left to do
    assert sum(again.new_rows.values()) == 0 and again.present_rows == 6
    assert len(read_results(folder)) == 6

    with (folder / "journal.jsonl").open("a") as f:
        f.write('{"instance": "maros_meszaros_dense/HS21", "solver": "da')  # cut by a kill
    more = run_beyond(
        BeyondConfig(
            out=config.out, only=config.only, levels=("high", "mid"), solvers=("daqp",),
            time_limit=0.5, progress=False,
        )
    )  # fmt: skip
    assert sum(more.new_rows.values()) == 3 and more.present_rows == 3
    df = read_results(folder)
    keys = list(zip(df.problem, df.solver, df.level, strict=True))
    assert len(keys) == len(set(keys)) == 9

    # every run into the folder is listed, and the report says its rows mix runs
    from qpbench.bench.beyond_results import read_meta

    assert len(read_meta(folder)["commands"]) == 3
    text, _ = section_beyond([tmp_path / "res"], tmp_path / "rep", False)
    assert "Produced by 3 runs into one folder" in text and "different times" in text

    # rows at another time limit are not resumed as if they were comparable
    with pytest.raises(QPBenchError, match=r"time limit of 0\.5 s, not 2 s"):
        run_beyond(replace(config, time_limit=2.0))
    assert len(read_results(folder)) == 9  # nothing lost
    from qpbench.versions import read_runs

    assert len(read_runs(tmp_path / "res")) == 3  # and the refused run is not recorded


def _synthetic(folder: Path) -> None:
    """A small beyond table, written as qpbench beyond writes it."""
    with ResultsStore(folder, "qpbench beyond") as store:
        # (solver, level, problem, status, success, runtime)
        for solver, level, problem, status, success, runtime in [
            ("rnn", "low", "P1", "solved", True, 1.0),
            ("rnn", "low", "P2", "solved", False, 2.0),  # inaccurate
            ("dnn", "low", "P1", "timeout", False, None),
            ("dnn", "low", "P2", "timeout", False, 10.2),
            ("osqp", "low", "P1", "solved", True, 1.0),
            ("osqp", "low", "P2", "solved", True, 3.0),
            ("osqp", "high", "P1", "error", False, None),
            ("osqp", "high", "P2", "solved", True, 0.5),
        ]:
            store.append(
                {
                    "instance": f"maros_meszaros_dense/{problem}",
                    "scenario": "maros_meszaros_dense", "step": 0, "n": 3, "n_eq": 1,
                    "n_ineq": 2, "solver": solver, "settings": level, "start": "cold",
                    "found": status == "solved", "status": status, "runtime": runtime,
                    "success": success, "success_tol": 1e-3 if level == "low" else 1e-9,
                    "time_limit": 10.0,
                }
            )  # fmt: skip


def test_report_section_from_a_small_table(tmp_path: Path) -> None:
    _synthetic(tmp_path / "res" / "beyond")
    text, read = section_beyond([tmp_path / "res"], tmp_path / "rep", with_figures=True)
    assert len(read) == 1 and read[0][0].endswith("results.parquet")
    summary = text[: text.index("**Failures by status")].splitlines()
    lines = {line.split("|")[1].strip(): line for line in summary if line.startswith("|")}
    # osqp at low: shgeom of 1 s and 3 s with shift 10 s = sqrt(11 * 13) - 10 = 1.96 s, the best
    assert "2/2 (100%)" in lines["osqp"] and "| 1958 (×1)" in lines["osqp"]  # in ms
    assert "shgeom [ms]" in summary[next(i for i, x in enumerate(summary) if "| solver" in x)]
    assert "1/2 (50%)" in lines["rnn"]
    assert "0/2 (0%)" in lines["dnn"] and "| fail " in lines["dnn"]  # failures at the limit
    failures = text[text.index("**Failures by status") :].splitlines()
    table = [[c.strip() for c in line.split("|")[1:-1]] for line in failures if "|" in line]
    counts = {row[0]: dict(zip(table[0], row, strict=True)) for row in table[2:]}
    assert counts["rnn"]["inaccurate"] == "1" and counts["rnn"]["failed"] == "1"
    assert counts["dnn"]["timeout"] == "2" and counts["osqp"]["error"] == "1"
    assert "qpbench beyond" in text
    assert (tmp_path / "rep" / "figures" / "beyond_profile.png").exists()


def test_report_section_without_results(tmp_path: Path) -> None:
    text, read = section_beyond([tmp_path / "nothing"], tmp_path / "rep")
    assert "qpbench beyond --out RESULTS" in text and read == []


@pytest.mark.parametrize("bad", ["missing", "corrupt"])
def test_bad_input_is_one_line_and_status_2(
    tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from qpbench.cli.app import main

    folder = tmp_path / "mm"
    if bad == "corrupt":
        folder.mkdir()
        (folder / "HS21.mat").write_bytes(b"MATLAB 5.0 MAT-file, truncated")
    out = str(tmp_path / "res")
    assert main(["beyond", "--problems", str(folder), "--out", out, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(folder) in err


def test_qpbenchmark_test_set_reads_the_subset() -> None:
    pytest.importorskip("qpbenchmark")
    from qpbenchmark.benchmark import load_test_set

    path = Path(__file__).resolve().parents[1] / "problems" / "qpbench_maros_meszaros.py"
    test_set = load_test_set(str(path))
    problems = {p.name: p for p in test_set}
    assert len(problems) == 62 and problems["QAFIRO"].P.shape == (32, 32)
    high = test_set.solver_settings["high_accuracy"]
    assert high["rnn"]["eps_abs"] == 1e-9 and "max_iter" not in high["rnn"]
    assert {"rnn", "dnn"} <= set(test_set.solvers)


def test_command_names_the_cluster_as_asked_not_its_transient_address(monkeypatch) -> None:
    from qpbench import cluster

    address = "tcp://127.0.0.1:40123"
    config = BeyondConfig(cluster=address, workers=2)
    # a scheduler this process did not start: its address is how to reach it again
    assert config.command() == f"qpbench beyond --out results --cluster {address} --workers 2"
    # a local cluster this process started (as ``qpbench beyond`` or ``qpbench all``
    # with --workers K do): its address is transient
    monkeypatch.setattr(cluster, "_STARTED_HERE", {address})
    assert config.command() == "qpbench beyond --out results --workers 2"


def test_run_commands_reads_both_run_json_forms() -> None:
    from qpbench.bench.beyond_results import run_commands

    assert run_commands({"commands": ["qpbench beyond --out a", "qpbench beyond --out b"]}) == [
        "qpbench beyond --out a",
        "qpbench beyond --out b",
    ]
    assert run_commands({"command": "qpbench beyond --out a"}) == ["qpbench beyond --out a"]
    assert run_commands({}) == []


def test_rows_of_a_changed_problem_file_are_computed_again(tmp_path: Path) -> None:
    import shutil

    problems = tmp_path / "set"
    problems.mkdir()
    for name in ("HS21", "TAME"):
        shutil.copy(DENSE_DIR / f"{name}.mat", problems / f"{name}.mat")
    config = BeyondConfig(
        out=tmp_path / "res", problems=problems, levels=("high",), solvers=("daqp",),
        time_limit=5.0, progress=False,
    )  # fmt: skip
    first = run_beyond(config)
    assert sum(first.new_rows.values()) == 2 and first.stale_rows == 0
    rows = load_results(tmp_path / "res" / "beyond")
    digest = hashlib.sha256((problems / "TAME.mat").read_bytes()).hexdigest()
    assert rows.set_index("instance").loc["maros_meszaros_dense/TAME", "sha256"] == digest
    # TAME's file now holds another problem (HS21's): its row is stale, HS21's is not
    shutil.copy(problems / "HS21.mat", problems / "TAME.mat")
    again = run_beyond(config)
    assert again.stale_rows == 1 and sum(again.new_rows.values()) == 1
    assert again.present_rows == 1 and "1 stale rows dropped" in again.line()
    assert len(load_results(tmp_path / "res" / "beyond")) == 2
