"""The report's Fig. 7: one figure per reading of [21], a table of the four runs, a verdict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qpbench.loop.metrics import joint_columns, loop_metrics
from qpbench.model.robot import PANDA, THETA0
from qpbench.report.command import write_report
from qpbench.report.fig7 import READINGS, Fig7

STEPS = 80
TAU = 0.01
#: Tracking-error offset of each run [m]: the closed-form reading is the reference
#: run, the rows reading is 100x off at γ = 100 and 5x at γ = 5e4.
OFFSETS = {
    "reference": 1e-4,
    "dnn-realtime-g100": 1e-4,
    "dnn-realtime-g5e4": 1e-4,
    "dnn-rows-realtime-g100": 1e-2,
    "dnn-rows-realtime-g5e4": 5e-4,
}


def _record(offset: float) -> pd.DataFrame:
    """A closed-loop record whose end-effector is ``offset`` [m] off the desired path (in x)."""
    t = np.arange(STEPS) * TAU
    theta = THETA0 + 0.1 * np.sin(np.outer(t, np.arange(1, 8)))
    u = np.gradient(theta, TAU, axis=0)
    r_d = np.array([PANDA.fk(th) for th in theta])
    rec = pd.DataFrame({"k": np.arange(STEPS), "t": t})
    for prefix, values in (("theta", theta), ("u", u), ("ddtheta", np.gradient(u, TAU, axis=0))):
        rec[joint_columns(prefix)] = values
    for i, axis in enumerate("xyz"):
        rec[f"r_d_{axis}"] = r_d[:, i]
        rec[f"f_{axis}"] = r_d[:, i] + (offset if axis == "x" else 0.0)
    rec["error"] = offset
    rec["status"] = "realtime"
    rec["accepted"] = True
    rec["fallback"] = ""
    rec["solver_used"] = "dnn"
    rec["solve_time"] = 1e-3
    rec["iterations"] = 10.0
    return rec


@pytest.fixture(scope="module")
def fig7_report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    results = tmp_path_factory.mktemp("results")
    rows = []
    for config, offset in OFFSETS.items():
        rec = _record(offset)
        path = results / "loop" / "fig1" / f"{config}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.to_csv(path, index=False)
        rows.append(
            {
                "scenario": "fig1",
                "scheme": "rhc",
                "config": config,
                "solver": "reference" if config == "reference" else "dnn",
                "settings": json.dumps({}),
                "status": "ok",
                "complete": True,
                **loop_metrics(rec, PANDA.limits, None).as_dict(),
                "disturbance_time": math.nan,
                "record": f"fig1/{config}.csv",
            }
        )
    pd.DataFrame(rows).to_csv(results / "loop" / "summary.csv", index=False)
    out = tmp_path_factory.mktemp("report")
    path = write_report([results], out)
    return out, path.read_text(encoding="utf-8")


def test_fig7_table_has_the_four_dnn_runs_and_the_verdict(fig7_report: tuple[Path, str]) -> None:
    out, text = fig7_report
    start = text.index("**Fig. 7 on `fig1`")
    section = text[start : text.index("### Solver comparisons", start)]
    table = [line for line in section.splitlines() if line.startswith("| `")]
    dnn = [line for line in table if "`dnn-" in line]
    assert len(dnn) == 4, table
    assert any(line.startswith("| `reference`") for line in table)
    rows_g100 = next(line for line in dnn if "`dnn-rows-realtime-g100`" in line)
    assert "1.000e-02" in rows_g100 and "100 " in rows_g100
    verdict = "only the reading with (9e) as two rows l = u of E shows the paper's pattern"
    assert verdict in section
    # the reading that matches is Fig. 7 itself, the other one its companion
    assert "![fig7_dnn](figures/fig7_dnn.png)" in text
    assert "![fig7_dnn_closed_form](figures/fig7_dnn_closed_form.png)" in text
    caption = text[text.index("figures/fig7_dnn.png") :].split("\n\n")[1]
    assert "(9e) as two rows" in caption and "`dnn-rows-realtime-g100` γ = 100" in caption
    for name in ("fig7_dnn", "fig7_dnn_closed_form"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000
    assert "could not be drawn" not in text


def _fig7(msre: dict[str, float]) -> Fig7:
    configs = [c for r in READINGS for c in r.configs]
    return Fig7("fig1", msre, dict.fromkeys(configs, math.nan))


def test_fig7_verdict_follows_the_numbers() -> None:
    """The sentence is computed: swap the readings' MSREs and it swaps too."""
    closed, rows = READINGS
    both = {"reference": 1e-4, closed.configs[0]: 1e-2, closed.configs[1]: 5e-4}
    both |= {rows.configs[0]: 1e-4, rows.configs[1]: 1e-4}
    fig = _fig7(both)
    assert fig.matches(closed) and not fig.matches(rows)
    assert [r.key for r in fig.shown()] == ["closed_form", "rows"]
    assert "only the reading with (9e) in closed form" in fig.sentence()
    fig = _fig7({**both, rows.configs[0]: 1e-2, rows.configs[1]: 1e-3})
    assert "both readings show" in fig.sentence()
    fig = _fig7({**both, closed.configs[0]: 1e-4, closed.configs[1]: 1e-4})
    assert "no reading measured shows" in fig.sentence()
    missing = _fig7(
        {"reference": 1e-4, **dict.fromkeys([*closed.configs, *rows.configs], math.nan)}
    )
    assert "not measured" in missing.sentence() and not missing.shown()
