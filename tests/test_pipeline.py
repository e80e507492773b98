"""``qpbench all --quick`` end to end: every stage runs and the report has its parts."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest


@pytest.mark.slow
def test_quick_all_writes_results_loops_and_report(tmp_path):
    out, rep = tmp_path / "results", tmp_path / "reports"
    cmd = [sys.executable, "-m", "qpbench", "all", "--quick", "--no-progress"]
    result = subprocess.run(
        [*cmd, "--out", str(out), "--report", str(rep)],
        capture_output=True,
        text=True,
        timeout=270,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "[4/4]" in result.stdout and "done in" in result.stdout
    table = pd.read_parquet(out / "results.parquet")
    assert {"fig1", "experiment", "fig8-n5"} <= set(table.scenario)
    summary = pd.read_csv(out / "loop" / "summary.csv")
    assert (summary.status == "ok").all()
    text = next(rep.glob("*.md")).read_text()
    assert "Instance families" in text
    assert any((rep / "figures").glob("*.png"))
    # Resume: a second run redoes nothing and still succeeds (tables only, to save time).
    again = subprocess.run(
        [*cmd, "--out", str(out), "--report", str(rep / "again"), "--no-figures"],
        capture_output=True,
        text=True,
        timeout=270,
    )
    assert again.returncode == 0, again.stderr
    assert "0 new rows" in again.stdout
    assert (rep / "again" / "report.md").is_file() and not (rep / "again" / "figures").exists()


@pytest.mark.parametrize(
    ("args", "out", "report"),
    [
        ([], "results", "results/report"),
        (["--quick"], "results/quick", "results/quick/report"),
        (["--report", "reports"], "results", "reports"),  # the committed one, on purpose
        (["--out", "mine"], "mine", "mine/report"),
    ],
)
def test_qpbench_all_writes_to_the_ignored_results_folder(monkeypatch, args, out, report):
    from pathlib import Path

    from qpbench import pipeline
    from qpbench.cli.app import main

    seen = []
    monkeypatch.setattr(pipeline, "run_all", lambda config: seen.append(config) or 0)
    assert main(["all", *args]) == 0
    assert (seen[0].out, seen[0].report_dir) == (Path(out), Path(report))
    ignored = (Path(__file__).resolve().parents[1] / ".gitignore").read_text().split()
    assert "/results/" in ignored
