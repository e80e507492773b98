"""The report header's git state: the run's own output does not make the tree dirty."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from qpbench.versions import _changed_paths, git_commit

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git not installed")


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@example.org", *args],
        cwd=repo,
        check=True,
        capture_output=True,
        text=True,
    ).stdout


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A checkout with tracked ``src.py``, ``reports/report.md`` and ``results/x.csv``."""
    root = tmp_path / "repo"
    (root / "reports").mkdir(parents=True)
    (root / "results").mkdir()
    (root / "src.py").write_text("x = 1\n")
    (root / "reports" / "report.md").write_text("# old\n")
    (root / "results" / "x.csv").write_text("a\n1\n")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-qm", "init")
    return root


def _sha(repo: Path) -> str:
    return _git(repo, "rev-parse", "HEAD").strip()


def test_clean_tree_is_the_bare_commit(repo: Path) -> None:
    assert git_commit(where=repo) == _sha(repo)


def test_only_the_code_folders_count(repo: Path) -> None:
    """One rule for the report header and the run records: only code changes count."""
    (repo / "reports" / "report.md").write_text("# new\n")
    (repo / "results" / "x.csv").write_text("a\n2\n")
    assert git_commit(where=repo, code=[repo / "src.py"]) == _sha(repo)
    assert git_commit(where=repo) == f"{_sha(repo)} (with uncommitted changes)"
    (repo / "src.py").write_text("x = 2\n")
    assert (
        git_commit(where=repo, code=[repo / "src.py"]) == f"{_sha(repo)} (with uncommitted changes)"
    )


def test_a_rename_into_the_code_counts(repo: Path) -> None:
    _git(repo, "mv", "reports/report.md", "moved.md")
    assert "with uncommitted changes" in git_commit(where=repo, code=[repo / "moved.md"])


def test_porcelain_parsing() -> None:
    out = " M reports/a b.md\0R  new.md\0reports/old.md\0M  src.py\0"
    assert _changed_paths(out) == ["reports/a b.md", "new.md", "reports/old.md", "src.py"]


def test_not_a_checkout(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert git_commit(where=tmp_path) == "unknown"


def test_the_header_and_the_run_records_use_one_rule(tmp_path: Path, monkeypatch) -> None:
    from qpbench import versions
    from qpbench.report import header, write_report

    calls: list[tuple] = []

    def fake(*args, **kwargs) -> str:
        calls.append((args, kwargs))
        return "sha"

    monkeypatch.setattr(header, "git_commit", fake)
    monkeypatch.setattr(versions, "git_commit", fake)
    results, out = tmp_path / "results", tmp_path / "out"
    versions.record_run(results, "qpbench solve")
    write_report([results], out, with_figures=False)
    assert calls == [((), {}), ((), {})]
    assert "| git commit" in (out / "report.md").read_text()


def test_runs_are_recorded_and_named_in_the_header(tmp_path: Path) -> None:
    from qpbench.report import write_report
    from qpbench.versions import RUNS_FILE, git_commit, read_runs, record_run

    results, out = tmp_path / "results", tmp_path / "out"
    record_run(results, "qpbench solve")
    record_run(results, "qpbench loop")
    (results / RUNS_FILE).open("a").write("{not json\n")  # a torn line is skipped
    runs = read_runs(results)
    assert [r["command"] for r in runs] == ["qpbench solve", "qpbench loop"]
    # a run records the state of the code that ran (qpbench/, problems/), as the
    # report header does: a report written into the checkout does not make it "uncommitted"
    commit = git_commit()
    assert {r["commit"] for r in runs} == {commit} and all(r["started"] for r in runs)
    text = write_report([results], out, with_figures=False).read_text()
    line = next(x for x in text.splitlines() if x.startswith("| results computed by"))
    assert f"{commit} (solve, loop; 2 runs)" in line


def test_results_older_than_the_first_record_are_named(tmp_path: Path) -> None:
    import os

    from qpbench.versions import describe_runs, record_run

    results = tmp_path / "results"
    (results / "loop").mkdir(parents=True)
    (results / "loop" / "summary.csv").write_text("config\n")
    os.utime(results / "loop" / "summary.csv", (1e9, 1e9))  # written in 2001
    record_run(results, "qpbench beyond")
    text = describe_runs([results])
    assert "(beyond; 1 run)" in text and text.endswith("earlier results: not recorded")
    os.utime(results / "loop" / "summary.csv")  # now: after the record
    assert "not recorded" not in describe_runs([results])


def test_results_without_run_records_say_so(tmp_path: Path) -> None:
    from qpbench.report import write_report

    (tmp_path / "results").mkdir()
    report = write_report([tmp_path / "results"], tmp_path / "out", with_figures=False)
    text = report.read_text()
    assert "| results computed by" in text and "not recorded" in text


def test_noise_floor_is_one_clause_and_at_most_one_warning_per_stage(tmp_path: Path) -> None:
    from qpbench import noise
    from qpbench.report.header import describe_noise

    quiet = [40e-6] * 99 + [60e-6]
    loaded = [40e-6] * 90 + [400e-6] * 10
    for stage, when, times, side in [
        ("solve", "before", quiet, 1),
        ("solve", "after", quiet, 1),
        ("loop", "before", quiet, 2),
        ("loop", "before", loaded, 2),  # the second process of the same moment
        ("loop", "after", loaded, 2),
    ]:
        noise.record(tmp_path, stage, when, times, side)
    text, warnings = describe_noise([tmp_path])
    assert text.count("solve (2 calibrations, 1 side by side)") == 1
    assert "loop (3 calibrations, 2 side by side)" in text and "×10.00" in text
    assert len(warnings) == 1 and "2 of its 3" in warnings[0] and "`loop` stage" in warnings[0]


def test_noise_floor_warns_when_the_load_changed_during_a_stage(tmp_path: Path) -> None:
    from qpbench import noise
    from qpbench.report.header import describe_noise

    noise.record(tmp_path, "solve", "before", [40e-6] * 100, 1)
    noise.record(tmp_path, "solve", "after", [41e-6] * 100, 1)
    _, steady = describe_noise([tmp_path])
    assert steady == []  # ×1.03 between calibrations: the same load
    noise.record(tmp_path, "solve", "before", [70e-6] * 100, 1)  # another tenant came
    text, warnings = describe_noise([tmp_path])
    assert "(40-70)" in text
    (warning,) = warnings  # one per stage, however many things are wrong with it
    assert "`solve` stage" in warning and "the load changed during the stage" in warning
    assert "×1.75" in warning
