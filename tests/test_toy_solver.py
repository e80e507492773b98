"""Adding a solver = one module + one registry entry: it runs in solve, loop and report."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "problems" / "samples" / "fig8"


@pytest.mark.slow
def test_a_toy_solver_runs_in_solve_loop_and_report(tmp_path: Path) -> None:
    dump = tmp_path / "dump" / "fig8"
    dump.mkdir(parents=True)
    for name in ("manifest.json", "step_00195.npz", "step_00196.npz", "step_00197.npz"):
        shutil.copy(SAMPLES / name, dump / name)
    env = {
        **os.environ,
        "QPBENCH_SOLVER_MODULES": "tests.toy.toy_solver",
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        "MPLBACKEND": "Agg",
    }
    results = tmp_path / "results"

    def qpbench(*args: str) -> str:
        done = subprocess.run(
            [sys.executable, "-m", "qpbench", *args],
            capture_output=True,
            text=True,
            env=env,
            cwd=tmp_path,
            timeout=240,
        )
        assert done.returncode == 0, done.stdout + done.stderr
        return done.stdout

    qpbench(
        "solve",
        str(dump.parent),
        "--solvers",
        "toy",
        "quadprog",
        "--settings",
        "high",
        "--start",
        "cold",
        "hot",
        "--out",
        str(results),
        "--no-progress",
    )
    table = pd.read_parquet(results / "results.parquet", columns=["solver", "start", "success"])
    toy = table[table["solver"] == "toy"]
    assert set(toy["start"]) == {"cold", "hot"} and toy["success"].all()
    qpbench(
        "loop", "fig1", "--configs", "toy", "--stop", "0.05", "--out", str(results), "--no-progress"
    )
    summary = pd.read_csv(results / "loop" / "summary.csv")
    assert (summary.loc[summary["config"] == "toy", "status"] == "ok").all()
    qpbench("report", str(results), "--out", str(tmp_path / "report"), "--no-figures")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| toy " in text


def test_the_toy_entry_gives_its_colour(monkeypatch) -> None:
    import importlib

    from qpbench.report.figures.style import solver_style
    from qpbench.solvers import settings

    monkeypatch.setitem(settings.SOLVERS, "toy", None)  # removed again at teardown
    importlib.reload(importlib.import_module("tests.toy.toy_solver"))
    assert settings.SOLVERS["toy"].solve == "tests.toy.toy_solver:toy_solve_problem"
    assert solver_style("toy").color == "#117733" and solver_style("toy").marker == "X"
