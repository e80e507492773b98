"""Bad input on every subcommand: one line on stderr, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SAMPLES = Path(__file__).resolve().parents[1] / "problems" / "samples"


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "qpbench", *args],
        capture_output=True,
        text=True,
        timeout=240,
    )


@pytest.mark.parametrize(
    "args",
    [
        ("solve", "/nonexistent/dump"),
        ("solve", str(SAMPLES / "fig1"), "--solvers", "nosuch"),
        ("report", "/nonexistent/results"),
        ("loop", "no-such-scenario"),
        ("dump", "fig1", "--every", "0"),
        ("dump", "fig1", "--solver", "nosuch"),
    ],
)
def test_one_line_and_status_2(args):
    result = run(*args)
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.stderr


def test_cluster_without_dask_names_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--cluster`` on an install without Dask: one line naming the extra, status 2.

    In the ``lean`` tox environment Dask is really absent; elsewhere its import is
    made to fail here.
    """
    import builtins

    from qpbench.cli.app import main

    real_import = builtins.__import__

    def no_dask(name: str, *args: object, **kw: object) -> object:
        if name.startswith(("dask", "distributed")):
            raise ImportError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_dask)
    argv = ["solve", str(SAMPLES / "fig1"), "--out", str(tmp_path / "r"), "--no-progress"]
    code = main([*argv, "--cluster", "local", "--workers", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "pip install 'qpbench[cluster]'" in err[0], err
    assert not (tmp_path / "r" / "results.parquet").exists()
