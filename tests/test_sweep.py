"""``qpbench sweep``: grids from sweep files, their one-line errors, and a small run end to end."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qpbench.cli.app import main
from qpbench.errors import ScenarioError
from qpbench.loop.sweep import deadline_misses, load_sweep, sweep_from_dict

REPO = Path(__file__).resolve().parents[1]

BASE = {"name": "grid", "tau": 0.01, "duration": 1.0}


def _sweep(**fields: object):
    return sweep_from_dict({**BASE, **fields}, "grid.toml")


def test_grid_is_the_product_in_file_order() -> None:
    s = _sweep(N=[3, 6], Q=[100.0, 2000.0, 20000.0], Nu=2)
    assert list(s.axes) == ["N", "Q"]
    assert [(p.scenario.N, p.scenario.Q) for p in s.points] == [
        (3, 100.0),
        (3, 2000.0),
        (3, 20000.0),
        (6, 100.0),
        (6, 2000.0),
        (6, 20000.0),
    ]
    assert [p.name for p in s.points][:2] == ["grid-n3-q100", "grid-n3-q2000"]
    assert all(p.scenario.Nu == 2 for p in s.points)
    assert s.configs == ("reference", "rnn-realtime")


def test_scalar_nu_is_clipped_to_n() -> None:
    s = _sweep(N=[2, 5, 8], Nu=5)
    assert [(p.scenario.N, p.scenario.Nu) for p in s.points] == [(2, 2), (5, 5), (8, 5)]
    assert s.columns == ["N", "Nu"]
    assert dict(s.points[0].values) == {"N": 2, "Nu": 2}
    assert not s.dropped


def test_listed_nu_drops_the_points_with_nu_above_n() -> None:
    s = _sweep(N=[2, 5], Nu=[2, 5])
    assert [(p.scenario.N, p.scenario.Nu) for p in s.points] == [(2, 2), (5, 2), (5, 5)]
    assert s.dropped == [{"N": 2, "Nu": 5}]
    assert s.columns == ["N", "Nu"]


def test_tables_and_vectors_can_be_axes() -> None:
    d1, d2 = [0.01] * 7, [0.03] * 7
    s = _sweep(
        N=2,
        Nu=2,
        trajectory={"kind": "flower", "radius": [0.05, 0.1]},
        disturbance={"time": 0.5, "delta": [d1, d2]},
    )
    assert list(s.axes) == ["trajectory.radius", "disturbance.delta"]
    assert len(s.points) == 4
    assert s.points[1].scenario.disturbance.delta == tuple(d2)
    # one 7-vector is a value, not an axis
    s = _sweep(N=[2, 3], Nu=2, disturbance={"time": 0.5, "delta": d1})
    assert list(s.axes) == ["N"]


@pytest.mark.parametrize(
    ("fields", "field", "words"),
    [
        (
            {"N": [2, 5], "Nu": 2, "disturbance": {"time": [0.5, 3.0], "delta": [0.0] * 7}},
            "disturbance.time",
            "at grid point N=2, disturbance.time=3.0",
        ),
        ({"N": [2, "x"]}, "N", "at grid point N='x'"),
        ({"N": [2, 3], "Q": [100.0, -1.0]}, "Q", "at grid point N=2, Q=-1.0"),
        ({"N": []}, "N", "empty list"),
        ({"N": [2, 2]}, "N", "listed twice"),
        ({"name": ["a", "b"], "N": [2]}, "name", "cannot be a list"),
        ({"N": [2, 3], "bogus": 1}, "bogus", "unknown key"),
        ({"N": 2, "Nu": 2}, "file", "no field is a list"),
        ({"N": [2], "Nu": [5]}, "Nu", "every grid point has Nu > N"),
        ({"N": [2], "sweep": {"configs": ["nope"]}}, "sweep.configs", "unknown nope"),
        ({"N": [2], "sweep": {"stop": -1}}, "sweep.stop", "> 0"),
        ({"N": [2], "sweep": {"what": 1}}, "sweep.what", "unknown key"),
    ],
)
def test_bad_sweeps_name_the_field_and_the_point(
    fields: dict[str, object], field: str, words: str
) -> None:
    with pytest.raises(ScenarioError) as info:
        _sweep(**fields)
    assert info.value.field == field
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_cli_bad_sweep_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nN = [2, 5]\nNu = 2\nduration = [1.0, 0.001]\ntau = 0.01\n')
    code = main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert "field 'duration'" in err[0] and "grid point N=2, duration=0.001" in err[0]
    assert not (tmp_path / "out").exists()


def test_shipped_fig3_sweep_generalizes_fig3() -> None:
    s = load_sweep(REPO / "problems" / "sweeps" / "fig3.toml")
    with open(REPO / "problems" / "sweeps" / "fig3.toml", "rb") as f:
        assert tomllib.load(f)["name"] == "fig3"
    pairs = {(p.scenario.N, p.scenario.Nu, p.scenario.Q) for p in s.points}
    assert (2, 2, 100.0) in pairs  # Fig. 3b: N = Nu = 2
    assert (5, 5, 20000.0) in pairs  # Fig. 3a: Q = 20000
    assert s.points[0].scenario.disturbance is not None  # recovery time is measured


def test_deadline_misses_counts_steps_over_tau() -> None:
    record = pd.DataFrame({"solve_time": [0.001, 0.02, 0.005, 0.011]})
    assert deadline_misses(record, 0.01) == 0.5
    assert deadline_misses(record, 0.1) == 0.0


SMALL = """
name = "small"
tau = 0.01
duration = 10.0
N = [2, 4]
Nu = 4
Q = [100.0, 20000.0]

[disturbance]
time = 0.05
delta = [0.02, -0.02, 0.02, -0.02, 0.02, -0.02, 0.02]

[sweep]
configs = ["reference"]
"""


def _qpbench(*argv: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    return subprocess.run(
        [sys.executable, "-m", "qpbench", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=REPO,
    )


@pytest.mark.slow
def test_small_sweep_end_to_end_on_a_local_cluster(tmp_path: Path) -> None:
    sweep_file = tmp_path / "small.toml"
    sweep_file.write_text(SMALL)
    out = tmp_path / "out"
    args = ("sweep", str(sweep_file), "--out", str(out), "--stop", "0.8", "--no-progress")
    result = _qpbench(*args, "--cluster", "local", "--workers", "2")
    assert result.returncode == 0, result.stderr
    assert "2 workers, dashboard" in result.stderr
    folder = out / "sweep" / "small"
    table = pd.read_csv(folder / "summary.csv")
    assert len(table) == 4
    assert sorted(zip(table.N, table.Nu, table.Q, strict=True)) == [
        (2, 2, 100.0),
        (2, 2, 20000.0),
        (4, 4, 100.0),
        (4, 4, 20000.0),
    ]
    assert set(table.status) == {"ok"}
    assert (table.steps == 80).all()
    for col in ("msre", "recovery_time", "margin_theta", "time_median", "time_p99"):
        assert table[col].notna().all(), col
    assert table.deadline_misses.between(0, 1).all()
    for record in table.record:
        assert (folder / record).is_file()
    # heavier tracking weight, smaller steady-state error (Fig. 3a)
    by = table.set_index(["N", "Q"]).msre
    assert by[(4, 20000.0)] < by[(4, 100.0)]

    # a rerun, without the cluster, has nothing left to do
    again = _qpbench(*args)
    assert again.returncode == 0, again.stderr
    pd.testing.assert_frame_equal(pd.read_csv(folder / "summary.csv"), table)

    report = _qpbench("report", str(out), "--out", str(tmp_path / "report"))
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Parameter sweeps" in text and "### Sweep `small`" in text
    assert (tmp_path / "report" / "figures" / "sweep_small_msre_heatmap.png").is_file()


def test_one_deadline_rule_for_rows_report_and_sweeps() -> None:
    from qpbench.bench.rows import deadline_miss
    from qpbench.loop.metrics import missed_deadlines

    assert missed_deadlines([0.001, 0.02, None, float("nan")], 0.01).tolist() == [0, 1, 1, 1]
    assert np.isnan(missed_deadlines([0.001], None)).all()
    assert deadline_miss(None, 0.01) is True and deadline_miss(0.001, 0.01) is False
    assert deadline_miss(0.001, None) is None
    record = pd.DataFrame({"solve_time": [0.001, np.nan]})  # a step without a time: a miss
    assert deadline_misses(record, 0.01) == 0.5
