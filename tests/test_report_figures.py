"""Figure style (one colour and marker per solver) and the broken step axis."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qpbench.loop.compare import CONFIGS
from qpbench.report.figures import dnn_figure, instance_runtime_figure, loop_runtime_figure
from qpbench.report.figures.solvers import StepAxis, step_runs
from qpbench.report.figures.style import (
    SOLVER_STYLES,
    config_style,
    solver_style,
)
from qpbench.solvers.settings import SOLVERS

FIGURES = Path(__file__).resolve().parents[1] / "qpbench" / "report" / "figures"
#: Solvers being added beside the benchmark's own.
COMING = ("hpipm", "qpoases", "qpalm", "highs")


def test_every_solver_has_its_own_colour_and_marker() -> None:
    names = sorted({*SOLVERS, *COMING, "reference"})
    missing = [name for name in names if name not in SOLVER_STYLES]
    assert not missing
    colours = [SOLVER_STYLES[name].color.lower() for name in names]
    markers = [SOLVER_STYLES[name].marker for name in names]
    assert len(set(colours)) == len(names)
    assert len(set(markers)) == len(names)


def test_loop_configs_take_their_solvers_colour() -> None:
    for name, config in CONFIGS.items():
        style = config_style(name)
        assert (style.color, style.marker) == (
            solver_style(config.solver).color,
            solver_style(config.solver).marker,
        )
    variants = ["rnn-realtime", "rnn-converged"]
    assert len({config_style(c).linestyle for c in variants}) == 2
    dnn = [c for c in CONFIGS if c.startswith("dnn-")]
    assert len({config_style(c).linestyle for c in dnn}) == len(dnn) == 5


def test_unknown_solver_gets_a_stable_style() -> None:
    assert solver_style("my_solver") == solver_style("my_solver")
    assert solver_style("my_solver") not in SOLVER_STYLES.values()


def test_no_colour_is_hard_coded_outside_style() -> None:
    colour = r"tab:\w+|#[0-9a-fA-F]{6}|[rgbk][-:.o x|]*-*|-o"
    literal = re.compile(rf"""["']({colour})["']|color=["']|color=str\(""")
    offenders = []
    for path in [*sorted(FIGURES.glob("*.py")), FIGURES.parent / "plots.py"]:
        if path.name == "style.py":
            continue
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if literal.search(line):
                offenders.append(f"{path.name}:{lineno}: {line.strip()}")
    assert not offenders


def test_step_runs() -> None:
    assert step_runs([52, 0, 50, 51, 7, 53]) == [(0, 0), (7, 7), (50, 53)]
    assert step_runs([]) == []


def test_step_axis_compresses_the_gaps() -> None:
    axis = StepAxis.of([0, *range(400, 550)])
    x = axis.position([0, 400, 549])
    assert x[0] == 0.0
    assert x[2] - x[1] == 149
    # the break is a tenth of the data width, not 400 steps
    assert x[1] - x[0] == pytest.approx(0.1 * 151)
    _, labels = axis.ticks()
    assert labels[0] == "0" and "400" in labels and int(labels[-1]) <= 549
    assert len(axis.breaks()) == 1 and x[0] < axis.breaks()[0] < x[1]


def _results(steps: list[int]) -> pd.DataFrame:
    rows = []
    for solver in ("osqp", "rnn"):
        for start in ("cold", "warm"):
            for k in steps:
                rows.append(
                    {
                        "scenario": "fig1",
                        "step": k,
                        "solver": solver,
                        "settings": "high",
                        "start": start,
                        "effective_runtime": 1e-3 * (1 + k % 3),
                        "success": k != 55,
                        "reference_solver": "quadprog",
                    }
                )
    return pd.DataFrame(rows)


def test_runtime_by_step_draws_no_line_across_a_break() -> None:
    steps = [0, *range(50, 60)]
    fig = instance_runtime_figure(_results(steps), "high", "t", "fig1")
    ax = fig.axes[0]
    lines = [line for line in ax.get_lines() if line.get_linestyle() in ("-", "--", ":")]
    assert lines
    for line in lines:
        x = np.asarray(line.get_xdata(), dtype=float)
        if x.size > 1:
            assert np.max(np.diff(x)) <= 1.0 + 1e-12
    spans = [float(np.ptp(line.get_xdata())) for line in lines]
    assert max(spans) == 9.0  # the window 50-59; step 0 stands alone
    xmin, xmax = ax.get_xlim()
    assert xmax - xmin < 20  # not 60 steps wide


def _record(n: int, offset: float) -> pd.DataFrame:
    t = np.arange(n) * 0.01
    data = {"t": t, "solve_time": np.full(n, 1e-3), "fallback": [""] * n}
    for axis, base in zip("xyz", (0.3, 0.0, 0.59), strict=True):
        data[f"r_d_{axis}"] = base + 0.01 * np.sin(t)
        data[f"f_{axis}"] = data[f"r_d_{axis}"] + offset
    data["error"] = np.full(n, abs(offset) * np.sqrt(3))
    return pd.DataFrame(data)


def test_fig7_rows_differ_and_show_the_distance_to_the_reference() -> None:
    records = {"dnn-realtime-g100": _record(50, 1e-4), "dnn-realtime-g5e4": _record(50, 1e-8)}
    fig = dnn_figure(records, "t", _record(50, 0.0))
    axes = fig.axes
    assert len(axes) == 6  # two rows of top view, error, distance
    distances = [axes[2], axes[5]]
    tops = [float(np.max(ax.get_lines()[0].get_ydata())) for ax in distances]
    assert tops[0] == pytest.approx(1e-4 * np.sqrt(3))
    assert tops[1] == pytest.approx(1e-8 * np.sqrt(3))
    styles = {ax.get_lines()[1].get_linestyle() for ax in (axes[0], axes[3])}
    assert len(styles) == 2  # γ = 100 dashed, γ = 5e4 dotted


def test_loop_runtime_uses_the_config_styles() -> None:
    records = {"rnn-realtime": _record(30, 0.0), "osqp": _record(30, 0.0)}
    fig = loop_runtime_figure(records, "t")
    lines = {line.get_label().split(" ")[0]: line for line in fig.axes[0].get_lines()}
    assert lines["rnn-realtime"].get_color() == solver_style("rnn").color
    assert lines["osqp"].get_marker() == solver_style("osqp").marker


def test_every_line_style_drawn_is_in_the_legend() -> None:
    from qpbench.report.figures import profile_figure

    df = _results([0, *range(50, 60)])
    hot = df[df["start"] == "cold"].assign(start="hot")
    df = pd.concat([df, hot], ignore_index=True).assign(runtime=df["effective_runtime"].iloc[0])
    df["time_limit"] = 1.0
    df["instance"] = df["step"].astype(str)
    fig = profile_figure(df, ["high"], "t", ["fig1"])
    drawn = {line.get_linestyle() for ax in fig.axes for line in ax.get_lines()}
    legend = {h.get_linestyle() for h in fig.legends[0].legend_handles}
    assert drawn <= legend and len(fig.axes) <= 6


def test_a_record_without_fallbacks_reads_without_warning(tmp_path) -> None:
    import warnings

    from qpbench.report.inputs import read_record

    cols = ["t", "error", "f_x", "f_y", "f_z", "r_d_x", "r_d_y", "r_d_z", "solve_time"]
    path = tmp_path / "r.csv"
    path.write_text(",".join([*cols, "fallback"]) + "\n" + ",".join(["0"] * len(cols)) + ",\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_record(path)["fallback"].tolist() == [""]
