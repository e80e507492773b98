"""The ``tuned`` level: settings files, the choice rule, and ``qpbench tune`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from qpbench.bench import tune
from qpbench.bench.runner import SolveConfig
from qpbench.cli.app import main
from qpbench.solvers.settings import LEVELS, SOLVERS, SettingsLevel
from qpbench.solvers.settings_file import (
    FORMAT,
    SettingsFileError,
    read_settings_file,
    write_settings_file,
)
from tests.test_runner import make_dump

pytestmark = pytest.mark.filterwarnings("ignore")


def test_settings_file_round_trip(tmp_path: Path) -> None:
    level = SettingsLevel("tuned", 1e-9, 1e-9, {"osqp": {"rho": 1.0, "polishing": True}})
    path = tmp_path / "tuned.json"
    write_settings_file(path, level, {"grid": "test"})
    back = read_settings_file(path)
    assert (back.name, back.eps_abs, back.success_tol) == ("tuned", 1e-9, 1e-9)
    assert back.solver_options == {"osqp": {"rho": 1.0, "polishing": True}}
    # the tolerance first, then the tuned options on top
    options = SOLVERS["osqp"].settings(back)
    assert options["eps_abs"] == 1e-9 and options["eps_rel"] == 0.0 and options["rho"] == 1.0
    assert "rho" not in SOLVERS["osqp"].settings(LEVELS["high"])


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"format": "other"}, "format"),
        ({"tolerance": 2.0}, "tolerance"),
        ({"solvers": {"nosuch": {}}}, "solvers.nosuch"),
        ({"solvers": {"osqp": {"rho": [1]}}}, "solvers.osqp"),
    ],
)
def test_bad_settings_file_names_the_field(tmp_path: Path, change: dict, field: str) -> None:
    data = {"format": FORMAT, "level": "tuned", "tolerance": 1e-9, "solvers": {}, **change}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SettingsFileError, match=field):
        read_settings_file(path)


def test_choice_is_the_fastest_of_the_most_reliable() -> None:
    names = [c.name for c in tune.candidates("clarabel")]  # 0.95, 0.99 (default), 0.995
    table = pd.DataFrame(
        {
            "solver": "clarabel",
            "settings": names,
            "steps": 10,
            "successes": [9, 10, 10],
            "median_runtime": [0.001, 0.003, 0.002],
        }
    )
    assert tune.choose(table, "clarabel") == {"max_step_fraction": 0.995}
    table.loc[2, "successes"] = 9
    assert tune.choose(table, "clarabel") == {}  # the defaults win: no options written
    table.loc[2, "successes"] = 10
    table.loc[2, "median_runtime"] = 0.00295
    assert tune.choose(table, "clarabel") == {}  # within the noise margin of the defaults


def test_tune_runs_resumes_and_feeds_solve(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(tune.SEARCH, "proxqp", {"rho": (1e-6, 1e-5)})
    dumps = make_dump(tmp_path / "dumps", steps=4)
    out = tmp_path / "tune"
    config = tune.TuneConfig(
        SolveConfig(dirs=(dumps,), out=out, progress=False), solvers=("proxqp",)
    )
    result = tune.run_tune(config)
    assert set(result.table["settings"]) == {c.name for c in tune.candidates("proxqp")}
    assert (result.table["steps"] == 4).all()
    rows = len(pd.read_parquet(out / "results.parquet"))
    tune.run_tune(config)  # resumes: nothing new
    assert len(pd.read_parquet(out / "results.parquet")) == rows
    level = read_settings_file(out / "tuned.json")
    assert set(level.solver_options) <= {"proxqp"}
    code = main(
        [
            "solve", str(dumps), "--solvers", "proxqp", "--settings", "tuned", "--start", "hot",
            "--tuned", str(out / "tuned.json"), "--out", str(tmp_path / "res"), "--no-progress",
        ]
    )  # fmt: skip
    assert code == 0
    solved = pd.read_parquet(tmp_path / "res" / "results.parquet")
    assert set(solved["settings"]) == {"tuned"} and solved["success"].all()
    capsys.readouterr()
