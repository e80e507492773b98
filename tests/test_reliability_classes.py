"""Classes of faults a hostile user finds, one test each (see also test_reliability.py).

Nothing wrong is kept (rows of an instance whose content changed are computed
again), every counted row is stored, one command at a time writes an ``--out``,
an export's manifest is the files on disk, bad input is one line and status 2,
and no traceback reaches the user on a fault or a signal.
"""

from __future__ import annotations

import errno
import json
import multiprocessing
import os
import random
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from qpbench import cluster
from qpbench.bench.results import JOURNAL_FILE, RESULTS_FILE, load_results
from qpbench.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, InstanceError
from qpbench.fileio import sha256_file
from qpbench.instances.discovery import manifest_hashes
from qpbench.instances.load import load_instance
from qpbench.procs import run_child
from tests.test_reliability import (
    finish,
    make_dump,
    popen,
    run_main,
    session_members,
    wait_for,
    write_qp,
)

pytestmark = pytest.mark.filterwarnings("ignore")

ONE_ROW = ["--solvers", "quadprog", "--settings", "low", "--start", "cold", "--repeats", "1"]


def _solve(dump: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    argv = ["solve", str(dump), "--out", str(out), "--no-progress", *ONE_ROW]
    return run_main(argv, capsys)


def _one_line(code: int, err: str, status: int = EXIT_BAD_INPUT) -> str:
    assert code == status, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------- nothing wrong kept


def test_rows_of_a_changed_instance_are_stale_and_recomputed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump, out = make_dump(tmp_path / "d", steps=3), tmp_path / "r"
    code, first, _ = _solve(dump, out, capsys)
    assert code == 0 and "3 new rows" in first
    changed = dump / "toy" / "step_00001.npz"
    write_qp(changed, 7)  # another valid QP under the same name
    code, again, err = _solve(dump, out, capsys)
    assert code == 0, err
    assert "1 new rows" in again and "2 already present" in again
    assert "1 stale rows dropped" in again
    df = load_results(out).set_index("instance")
    assert len(df) == 3 and df.loc["toy/step_00001.npz", "sha256"] == sha256_file(changed)
    assert set(df["sha256"]) == {sha256_file(p) for p in sorted((dump / "toy").glob("*.npz"))}


def test_every_counted_row_is_stored_and_bad_files_are_skipped_by_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A step number beyond the table's int64 and a ``tau`` of the wrong type are named."""
    dump, out = make_dump(tmp_path / "d", steps=3), tmp_path / "r"
    huge = dump / "toy" / f"step_{'9' * 20}.npz"
    write_qp(huge, 5)
    write_qp(dump / "toy" / "step_00001.npz", 1, tau=np.array("fast"))
    code, text, err = _solve(dump, out, capsys)
    assert code == EXIT_BAD_INPUT and "Traceback" not in err
    assert huge.name in err and "too large" in err
    assert "step_00001.npz" in err and "'tau'" in err
    counted = int(re.search(r"(\d+) new rows", text).group(1))
    assert counted == len(load_results(out)) == 2


# --------------------------------------------------------- bad input, one line


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (np.array("0.01"), "must be a number"),
        (np.array([0.01, 0.02]), "must be a number"),
        (np.float64(-1.0), "> 0"),
        (np.float64(np.nan), "> 0"),
        (np.float64(np.inf), "> 0"),
        (np.float64(0.0), "> 0"),
    ],
)
def test_tau_metadata_of_a_wrong_type_or_range_is_refused(
    tmp_path: Path, value: np.ndarray, reason: str
) -> None:
    path = tmp_path / "toy" / "step_00000.npz"
    write_qp(path, 0, tau=value)
    with pytest.raises(InstanceError, match=re.escape(reason)) as info:
        load_instance(path)
    assert "'tau'" in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    "argv",
    [
        ["solve", "D", "--time-limit", "1e308"],
        ["solve", "D", "--time-limit", "nan"],
        ["solve", "D", "--tau", "-1"],
        ["solve", "D", "--repeats", "100000"],
        ["loop", "fig1", "--stop", "1e308"],
        ["loop", "fig1", "--time-limit", "inf"],
        ["beyond", "--time-limit", "1e308"],
        ["dump", "fig1", "--stop", "1e308"],
        ["dump", "fig1", "--stop", "-0.5"],
        ["report", "R", "--shift", "nan"],
        ["export", "D", "--format", "qps", "--jobs", "-3"],
        ["solve", "D", "--workers", "0"],
    ],
)
def test_absurd_numbers_are_refused_up_front_naming_the_option(
    tmp_path: Path, argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = [str(tmp_path) if a in ("D", "R") else a for a in argv]
    code, _, err = run_main([*argv, "--out", str(out)], capsys)
    line = _one_line(code, err)
    option = [a for a in argv if a.startswith("--")][-1]
    assert option in line
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["dump", "fig1", "--steps", "9-3"], "--steps"),
        (["dump", "fig1", "--set", "eps_abs=banana"], "eps_abs"),
        (["dump", "fig1", "--set", "max_iter=nan"], "max_iter"),
        (["solve", "D", "--cluster", "foo://bar"], "foo"),
        (["solve", "D", "--cluster", "tcp://host:99999"], "tcp://host:99999"),
    ],
)
def test_bad_options_are_one_line(
    tmp_path: Path, argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = [str(tmp_path) if a == "D" else a for a in argv]
    code, _, err = run_main([*argv, "--out", str(out)], capsys)
    assert needle in _one_line(code, err)
    assert not out.exists()


def test_unknown_cluster_schemes_are_refused() -> None:
    for spec in ("foo://bar", "tcp://", "http://h:1", "tcp://h:0"):
        with pytest.raises(cluster.ClusterError):
            cluster.resolve(spec, None)
    assert cluster.resolve("tcp://127.0.0.1:8786", None) == "tcp://127.0.0.1:8786"


def test_duplicates_in_list_options_are_removed_with_a_note(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from qpbench.bench import beyond

    seen = []

    def fake(config):
        seen.append(config)
        return beyond.BeyondSummary(path=tmp_path)

    monkeypatch.setattr(beyond, "run_beyond", fake)
    argv = ["beyond", "--solvers", "osqp", "osqp", "--levels", "default", "default"]
    _, _, err = run_main([*argv, "--out", str(tmp_path), "--no-progress"], capsys)
    assert "--solvers: duplicate 'osqp' removed" in err
    assert "--levels: duplicate 'default' removed" in err
    assert seen[0].solvers == ("osqp",) and seen[0].levels == ("default",)


def test_duplicates_note_names_the_option(capsys: pytest.CaptureFixture[str]) -> None:
    from qpbench.cli.common import unique

    assert unique("--solvers", ["osqp", "daqp", "osqp"], "qpbench solve") == ["osqp", "daqp"]
    err = capsys.readouterr().err
    assert err.strip() == "qpbench solve: note: --solvers: duplicate 'osqp' removed"


@pytest.mark.parametrize("command", ["solve", "report"])
def test_a_foreign_results_parquet_is_refused_by_name(
    tmp_path: Path, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    out.mkdir()
    pq.write_table(pa.table({"a": [1, 2], "b": ["x", "y"]}), out / RESULTS_FILE)
    dump = make_dump(tmp_path / "d", steps=1)
    if command == "solve":
        argv = ["solve", str(dump), "--out", str(out), "--no-progress", *ONE_ROW]
    else:
        argv = ["report", str(out), "--out", str(tmp_path / "rep"), "--no-figures"]
    code, _, err = run_main(argv, capsys)
    line = _one_line(code, err)
    assert str(out / RESULTS_FILE) in line and "not a qpbench results table" in line
    assert pq.read_table(out / RESULTS_FILE).num_rows == 2  # left as it was


def test_a_foreign_sweep_summary_is_refused_by_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = tmp_path / "r" / "sweep" / "other" / "summary.csv"
    summary.parent.mkdir(parents=True)
    summary.write_text("name,value\nfoo,bar\n")
    code, _, err = run_main(
        ["report", str(tmp_path / "r"), "--out", str(tmp_path / "rep"), "--no-figures"], capsys
    )
    assert str(summary) in _one_line(code, err)


def test_unknown_journal_statuses_are_not_taken(tmp_path: Path) -> None:
    row = {
        "instance": "toy/step_00000.npz",
        "solver": "osqp",
        "settings": "low",
        "start": "cold",
        "status": "banana",
        "step": 0,
    }
    (tmp_path / JOURNAL_FILE).write_text(json.dumps(row) + "\n")
    assert len(load_results(tmp_path)) == 0


@pytest.mark.parametrize("content", [b"{not json", b"[1, 2]", b'"text"', b'{"files": 3}'])
def test_a_corrupt_or_non_object_manifest_is_reported(
    tmp_path: Path, content: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    dump = make_dump(tmp_path / "d", steps=2)
    (dump / "toy" / "manifest.json").write_bytes(content)
    with pytest.raises(InstanceError, match=r"manifest\.json"):
        manifest_hashes(dump / "toy")
    code, _, err = run_main(
        ["export", str(dump), "--format", "qps", "--out", str(tmp_path / "e")], capsys
    )
    assert code == EXIT_BAD_INPUT and "Traceback" not in err
    assert err.count("cannot check sha256") == 2  # each file named, none exported unchecked


# --------------------------------------------------------------- exports


def _manifest_matches_disk(out: Path, fmt: str) -> list[str]:
    manifest = json.loads((out / "manifest.json").read_text())
    on_disk = sorted(p.relative_to(out).as_posix() for p in out.glob(f"*/*.{fmt}"))
    listed = sorted([f["file"] for f in manifest["files"]] + manifest.get("stale", []))
    assert listed == on_disk, (listed, on_disk)
    return on_disk


def test_an_export_rerun_leaves_exactly_the_listed_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dump, out = make_dump(tmp_path / "d", steps=4), tmp_path / "e"
    argv = ["export", str(dump), "--format", "qps", "--out", str(out), "--jobs", "1"]
    assert run_main(argv, capsys)[0] == 0
    assert len(_manifest_matches_disk(out, "qps")) == 4
    (dump / "toy" / "step_00003.npz").write_bytes(b"garbage")  # now corrupt: skipped
    (dump / "toy" / "step_00002.npz").unlink()
    assert run_main(argv, capsys)[0] == EXIT_BAD_INPUT
    assert _manifest_matches_disk(out, "qps") == ["toy/step_00000.qps", "toy/step_00001.qps"]


@pytest.fixture
def solvers_py(tmp_path: Path) -> Path:
    from tests.test_reliability import SOLVERS_PY

    path = tmp_path / "fuzzy_solvers.py"
    path.write_text(SOLVERS_PY)
    return path


def test_two_different_commands_on_one_out_never_both_write(
    tmp_path: Path, solvers_py: Path
) -> None:
    """While ``solve`` runs into ``--out``, every other writing command is refused there."""
    dump, out = make_dump(tmp_path / "d", steps=2), tmp_path / "out"
    holder = popen(
        "solve", str(dump), "--out", str(out), "--no-progress",
        "--solvers", f"hang={solvers_py}:hang", "--settings", "low", "--start", "cold",
        env={"QPBENCH_TEST_MARKER": str(tmp_path / "marker")},
    )  # fmt: skip
    try:
        wait_for((tmp_path / "marker").exists, 120, holder)
        before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
        commands = [
            ["export", str(dump), "--format", "qps"],
            ["export", str(dump), "--format", "mat"],
            ["loop", "fig1", "--stop", "0.02", "--configs", "osqp"],
            ["beyond", "--only", "HS21", "--solvers", "daqp", "--levels", "low"],
            ["dump", "fig1", "--stop", "0.02"],
            ["report", str(dump), "--no-figures"],
        ]
        procs = [popen(*c, "--out", str(out)) for c in commands]
        for c, p in zip(commands, procs, strict=True):
            _, err = finish(p)
            assert p.returncode == EXIT_BAD_INPUT, (c, err)
            assert "in use by" in err and "Traceback" not in err, (c, err)
        after = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
        assert after == before  # none of them wrote anything
    finally:
        os.killpg(holder.pid, signal.SIGKILL)
        finish(holder)


# ------------------------------------------------------------ no traceback


def _raise_enospc(path: str) -> None:
    raise OSError(errno.ENOSPC, "No space left on device", path)


def test_a_child_on_a_full_disk_sends_one_line_and_no_traceback(
    capfd: pytest.CaptureFixture[str],
) -> None:
    """The closed-loop child's error comes back as one line (``run_child``)."""
    ctx = multiprocessing.get_context("fork")
    r, w = ctx.Pipe(duplex=False)
    child = ctx.Process(target=run_child, args=(_raise_enospc, w, "/full/x.csv"))
    child.start()
    w.close()
    child.join(30)
    assert child.exitcode == 1
    assert r.recv().startswith("OSError: [Errno 28] No space left on device")
    assert capfd.readouterr().err == ""


def test_a_child_whose_parent_is_gone_dies_quietly() -> None:
    ctx = multiprocessing.get_context("fork")
    r, w = ctx.Pipe(duplex=False)

    def lost() -> None:
        raise BrokenPipeError(errno.EPIPE, "Broken pipe")

    child = ctx.Process(target=run_child, args=(lost, w))
    child.start()
    child.join(30)
    assert child.exitcode == 1 and not r.poll()


def test_a_figure_that_cannot_be_saved_is_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from qpbench.report import plots

    def build():
        raise OSError(errno.ENOSPC, "No space left on device")

    errors = plots._draw([(0, "fig", "caption", build)], tmp_path)
    assert "No space left" in errors["fig"]
    assert all(r.exc_info is None for r in caplog.records if r.levelname != "DEBUG")


def _signal_at_random(argv: list[str], sigs: tuple[int, ...], seed: int) -> None:
    """``qpbench ARGV`` gets each of ``sigs`` at a random moment up to its end: 130."""
    rng = random.Random(seed)
    t0 = time.monotonic()
    finish(popen(*argv))
    full = time.monotonic() - t0
    for i, sig in enumerate(sigs):
        delay = full * (1.0 - rng.random() ** 2)  # mostly near the end
        if i == 0:
            delay = full * 0.98  # at the end, where tqdm's atexit used to fail
        proc = popen(*argv)
        time.sleep(delay)
        alive = proc.poll() is None
        if alive:
            os.kill(proc.pid, sig)
        _, err = finish(proc)
        assert "Traceback" not in err and "Exception ignored" not in err, (delay, err)
        if alive:
            assert proc.returncode in (EXIT_INTERRUPTED, 0), (delay, proc.returncode, err)
            if proc.returncode == 0:  # it ended between poll and the signal: said nothing
                assert "interrupted" not in err
        assert session_members(proc.pid) == []


def test_sigterm_and_sigint_at_any_moment_incl_the_end_give_130(tmp_path: Path) -> None:
    _signal_at_random(["scenarios"], (signal.SIGTERM, signal.SIGINT), 1)


KILL, TERM = signal.SIGKILL, signal.SIGTERM


def _killed_at_random(
    argv: list[str], rng: random.Random, delay: tuple[float, float], *signals: int
) -> Iterator[subprocess.Popen]:
    """Run the command once per signal, send it the signal after a random delay [s]
    (SIGKILL to its whole process group), check it ended quietly and left no
    process behind, and yield each finished process."""
    for sig in signals:
        proc = popen(*argv)
        time.sleep(rng.uniform(*delay))
        if proc.poll() is None:
            os.killpg(proc.pid, sig) if sig == KILL else os.kill(proc.pid, sig)
        _, err = finish(proc)
        assert "Traceback" not in err, err
        if sig == TERM:
            assert proc.returncode in (EXIT_INTERRUPTED, 0), err
        wait_for(lambda p=proc: session_members(p.pid) == [], 10)
        yield proc


def test_export_killed_at_random_moments_leaves_a_true_manifest(tmp_path: Path) -> None:
    dump, out = make_dump(tmp_path / "d", steps=40), tmp_path / "e"
    argv = ["export", str(dump), "--format", "mat", "--out", str(out), "--jobs", "2"]
    for proc in _killed_at_random(argv, random.Random(3), (0.3, 2.0), KILL, TERM, KILL):
        if (out / "manifest.json").exists() and proc.returncode != -signal.SIGKILL:
            _manifest_matches_disk(out, "mat")
    proc = popen(*argv)
    _, err = finish(proc)
    assert proc.returncode == 0, err
    assert len(_manifest_matches_disk(out, "mat")) == 40
    assert not list(out.rglob("*.tmp*"))


def test_beyond_killed_at_random_moments_resumes_without_duplicates(tmp_path: Path) -> None:
    out = tmp_path / "r"
    argv = ["beyond", "--only", "HS21", "TAME", "QPTEST", "HS35", "--solvers", "daqp",
            "quadprog", "--levels", "low", "high", "--out", str(out), "--no-progress"]  # fmt: skip
    for _ in _killed_at_random(argv, random.Random(4), (1.0, 4.0), KILL, TERM):
        pass
    proc = popen(*argv)
    _, err = finish(proc)
    assert proc.returncode == 0, err
    from qpbench.bench.beyond_results import read_results

    df = read_results(out / "beyond")
    assert len(df) == 16 and not df.duplicated(["problem", "solver", "level"]).any()
