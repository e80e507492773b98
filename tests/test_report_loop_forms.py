"""The closed-loop table: each solver on its best formulation, the other still shown."""

from __future__ import annotations

import math

import pandas as pd

from qpbench.report.glance import fastest_loop_lines
from qpbench.report.loop_forms import fastest_solvers, solver_family, split_best
from qpbench.report.sections import section_loop

#: config -> (status, failed steps, median solver time [s]); fig1 summary rows.
RUNS = {
    "reference": ("ok", 0, 5e-4),
    "rnn-realtime": ("ok", 0, 1e-5),  # real time: never ranked, never paired
    "osqp": ("ok", 0, 1e-3),
    "osqp-sparse": ("ok", 0, 5e-4),  # faster: chosen
    "piqp": ("ok", 0, 8e-4),
    "piqp-sparse": ("ok", 2, 3e-4),  # faster but with failed steps: not chosen
    "highs": ("timeout", math.nan, math.nan),
    "highs-sparse": ("ok", 0, 2e-3),  # the only ok run
    "qpalm": ("error", math.nan, math.nan),
    "qpalm-sparse": ("crashed", math.nan, math.nan),  # neither: the condensed one is shown
    "hpipm-sparse": ("ok", 0, 2e-4),  # one form only, and the fastest: a peer like any other
    "qpoases": ("ok", 0, 4e-4),
}


def _summary(scenario: str = "fig1") -> pd.DataFrame:
    rows = []
    for config, (status, failed, median) in RUNS.items():
        rows.append(
            {
                "scenario": scenario,
                "scheme": "rhc",
                "config": config,
                "solver": config.split("-")[0],
                "formulation": "sparse" if config.endswith("-sparse") else "condensed",
                "status": status,
                "complete": status == "ok",
                "msre": 3e-4 if status == "ok" else math.nan,
                "failed_steps": failed,
                "relaxed_steps": failed,
                "brake_steps": 0 if status == "ok" else math.nan,
                "time_median": median,
                "time_p99": median,
                "time_max": median,
                "steps": 1000 if status == "ok" else math.nan,
                "error": "" if status == "ok" else "child exit code -11",
            }
        )
    return pd.DataFrame(rows)


def test_families_pair_the_two_forms_of_one_solver():
    assert solver_family("osqp") == solver_family("osqp-sparse") == "osqp"
    assert solver_family("rnn-converged") == "rnn"
    assert solver_family("hpipm-sparse") == "hpipm" and solver_family("qpoases") == "qpoases"
    assert solver_family("reference") is None and solver_family("rnn-realtime") is None


def test_best_formulation_rule():
    best, others = split_best(_summary())
    chosen = set(best["config"])
    assert {"osqp-sparse", "piqp", "highs-sparse", "qpalm", "hpipm-sparse", "qpoases"} <= chosen
    assert {"reference", "rnn-realtime"} <= chosen  # standing alone
    assert set(others["config"]) == {"osqp", "piqp-sparse", "highs", "qpalm-sparse"}
    osqp = best.set_index("config").loc["osqp-sparse"]
    assert osqp["formulation"] == "sparse" and osqp["other_time_median"] == 1e-3
    # a summary written before the formulation column existed: the configs say it
    old = _summary().drop(columns="formulation")
    assert set(split_best(old)[0]["config"]) == chosen


def test_table_shows_the_chosen_form_and_the_other_one():
    text = section_loop(_summary())
    assert "lowest median solver time" in text  # the rule is stated
    main = text[text.index("**Closed loop `fig1` (scheme rhc)**") :]
    main, rest = main.split("**Closed loop `fig1`: the formulation not chosen**")
    lines = {line.split("|")[1].strip(): line for line in main.splitlines() if line[:2] == "| "}
    assert "sparse (9)" in lines["osqp-sparse"] and "| 1 " in lines["osqp-sparse"]
    assert "condensed (10)" in lines["piqp"] and "osqp" not in lines
    assert "sparse (9)" in lines["hpipm-sparse"] and "condensed (10)" in lines["qpoases"]
    # osqp-sparse sits where osqp would: after the reference and the neural configs
    order = [key for key in lines if key not in ("config", ":---")]
    assert order.index("reference") < order.index("osqp-sparse") < order.index("piqp")
    others = {line.split("|")[1].strip() for line in rest.splitlines() if line[:2] == "| "}
    assert {"osqp", "piqp-sparse", "highs", "qpalm-sparse"} <= others


def test_glance_ranks_hpipm_and_qpoases_as_peers():
    ranked = fastest_solvers(_summary())
    assert list(ranked["config"][:3]) == ["hpipm-sparse", "qpoases", "osqp-sparse"]
    assert "rnn-realtime" not in set(ranked["config"]) and "reference" not in set(ranked["config"])
    (line,) = fastest_loop_lines(_summary())
    assert "fastest **hpipm-sparse** (sparse (9))" in line and "next qpoases" in line
