"""``qpbench report`` on a small fixed results table and hand-made loop records."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from qpbench.bench.results import RESULTS_FILE, SCHEMA
from qpbench.errors import QPBenchError
from qpbench.loop.metrics import joint_columns, loop_metrics
from qpbench.model.robot import PANDA, THETA0
from qpbench.report import (
    ReportError,
    add_effective_runtime,
    shifted_geometric_mean,
    solver_stats,
)
from qpbench.report.stats import has_reference, no_reference_stats


def main(argv: list[str]) -> int:
    """``qpbench report ARGV`` in this process, errors raised rather than printed."""
    from qpbench.cli.app import build_parser

    args = build_parser().parse_args(["report", *argv])
    return args.func(args)


TIME_LIMIT = 2.0
#: solver → (status, runtime [s], residual) of every row with a reference.
SOLVERS = {
    "fast": ("solved", 1e-4, 1e-12),
    "slow": ("solved", 1e-2, 1e-10),
    "crashy": ("crashed", None, None),
}
LEVELS = {"default": 1e-3, "high": 1e-9}
STEPS = 120
TAU = 0.01
#: Acceleration margin of one loop run of the fixture: a limit violation [rad/s²].
VIOLATION = -2.5


#: The instance of the fixture without an accepted reference (an infeasible QP):
#: "fast" says not found (correct), "slow" claims found (wrong), "crashy" crashes.
NO_REF = "fig8/step_00050.npz"


def _row(scenario: str, n: int, step: int, solver: str, level: str, start: str) -> dict:
    status, runtime, res = SOLVERS[solver]
    tol = LEVELS[level]
    ok = status == "solved"
    return {
        "instance": f"{scenario}/step_{step:05d}.npz",
        "scenario": scenario,
        "step": step,
        "n": n,
        "n_eq": 3,
        "n_ineq": 6 * n,
        "solver": solver,
        "settings": level,
        "start": start,
        "found": ok,
        "status": status,
        "runtime": runtime,
        "primal_residual": res if ok else math.inf,
        "dual_residual": res if ok else math.inf,
        "duality_gap": res if ok else math.inf,
        # "fast" made the reference: its x_error is 0 by construction.
        "x_error": (0.0 if solver == "fast" else 10 * res) if ok else math.inf,
        "obj_rel_error": res if ok else math.inf,
        "x": [0.0] * n if ok else None,
        "success": ok and res <= tol,
        "success_tol": tol,
        "time_limit": TIME_LIMIT,
        "warm_started": start == "warm" and step > 0,
        "reference_solver": "fast",
        "error": None if ok else "worker died with signal 11",
    }


def _result_rows(with_no_ref: bool = True) -> list[dict]:
    rows = []
    for scenario, n in (("fig1", 35), ("fig8", 56)):
        for step in range(0, 50, 10):
            for solver in SOLVERS:
                for level in LEVELS:
                    for start in ("cold", "warm"):
                        rows.append(_row(scenario, n, step, solver, level, start))
    if with_no_ref:
        for solver in SOLVERS:
            for level in LEVELS:
                for start in ("cold", "warm"):
                    row = _row("fig8", 56, 50, solver, level, start)
                    row["reference_solver"] = None
                    row["x_error"] = row["obj_rel_error"] = None
                    if solver == "fast":  # says "not found": correct
                        row.update(found=False, status="not_solved", x=None, success=False)
                        row.update(primal_residual=math.inf, dual_residual=math.inf)
                        row.update(duality_gap=math.inf)
                    elif solver == "slow":  # claims a solution far from feasible: wrong
                        row.update(primal_residual=0.5, success=False)
                    rows.append(row)
    return rows


def _record(disturbance: float | None, recovers: bool = True) -> pd.DataFrame:
    """A closed-loop record of a slowly moving arm (no solver involved).

    After the disturbance the error jumps by 1 cm and decays in 50 ms if
    ``recovers``, else stays.
    """
    t = np.arange(STEPS) * TAU
    theta = THETA0 + 0.2 * np.sin(np.outer(t, np.arange(1, 8)))
    u = np.gradient(theta, TAU, axis=0)
    dd = np.gradient(u, TAU, axis=0)
    f = np.array([PANDA.fk(th) for th in theta])
    r_d = f + 1e-4 * np.cos(t)[:, None]
    if disturbance is not None:
        after = t >= disturbance
        decay = np.exp(-(t[after] - disturbance) / 0.05) if recovers else 1.0
        r_d[after, 0] += 0.01 * decay
    rec = pd.DataFrame({"k": np.arange(STEPS), "t": t})
    for prefix, values in (("theta", theta), ("u", u), ("ddtheta", dd)):
        rec[joint_columns(prefix)] = values
    for i, axis in enumerate("xyz"):
        rec[f"r_d_{axis}"] = r_d[:, i]
        rec[f"f_{axis}"] = f[:, i]
    rec["error"] = np.linalg.norm(f - r_d, axis=1)
    rec["status"] = "solved"
    rec["accepted"] = True
    rec["fallback"] = ""
    rec.loc[5, "fallback"] = "relaxed"
    rec["solver_used"] = "x"
    rec["solve_time"] = 1e-4 * (1 + np.arange(STEPS) % 3)
    rec["iterations"] = 3.0
    return rec


def _loop(folder: Path) -> None:
    rows = []
    plan = {
        ("fig1", "rhc"): ("reference", "rnn-realtime", "dnn-realtime-g100"),
        ("fig8", "rhc"): ("rnn-realtime",),
        ("fig8-man", "man"): ("reference",),
        ("fig8-mvn", "mvn"): ("reference",),
    }
    for (scenario, scheme), configs in plan.items():
        t_d = 0.5 if scenario.startswith("fig8") else None
        for config in configs:
            rec = _record(t_d, recovers=scheme != "mvn")
            path = folder / "loop" / scenario / f"{config}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            rec.to_csv(path, index=False)
            m = loop_metrics(rec, PANDA.limits, t_d).as_dict()
            if (scenario, config) == ("fig1", "dnn-realtime-g100"):
                m["margin_ddtheta"] = VIOLATION
            rows.append(
                {
                    "scenario": scenario,
                    "scheme": scheme,
                    "config": config,
                    "solver": config.split("-")[0],
                    "settings": json.dumps({}),
                    "status": "ok",
                    "complete": True,
                    **m,
                    "disturbance_time": math.nan if t_d is None else t_d,
                    "record": f"{scenario}/{config}.csv",
                }
            )
    rows.append(
        {"scenario": "fig1", "scheme": "rhc", "config": "osqp", "status": "crashed",
         "complete": False, "record": "", "error": "child exit code -11"}
    )  # fmt: skip
    pd.DataFrame(rows).to_csv(folder / "loop" / "summary.csv", index=False)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    results = tmp_path_factory.mktemp("results")
    pq.write_table(pa.Table.from_pylist(_result_rows(), schema=SCHEMA), results / RESULTS_FILE)
    _loop(results)
    out = tmp_path_factory.mktemp("report")
    assert main([str(results), "--out", str(out)]) == 0
    return results, out, (out / "report.md").read_text(encoding="utf-8")


def test_sections_present(report: tuple[Path, Path, str]) -> None:
    results, _, text = report
    for heading in (
        "# qpbench report",
        "## Details at a glance",
        "**Package and solver versions**",
        "## Instance families",
        "## Solvers per family and settings level",
        "### Winner per metric, per family",
        "**`fig1`: winner per metric",
        "**`fig8`: winner per metric",
        "### Settings `default`",
        "### Settings `high`",
        "**`fig1` at `default`",
        "**`fig8` at `high`",
        "### Pooled overview",
        "## Instances without an accepted reference",
        "## Closed loop",
        "**Closed loop `fig1`",
        "## Table II: schemes",
        "paper's numbers on the paper's own path",
        "## Figures",
    ):
        assert heading in text, heading
    order = [
        text.index(h)
        for h in ("## Details at a glance", "## Run and inputs", "## Instance families")
    ]
    assert order == sorted(order)
    digest = hashlib.sha256((results / RESULTS_FILE).read_bytes()).hexdigest()
    assert digest in text
    assert "shift s = 1 ms" in text
    assert "2.789e-04" in text and "3.315e-03" in text and "3.142e-04" in text


def test_figures_present(report: tuple[Path, Path, str]) -> None:
    _, out, text = report
    for name in (
        "fig1_fig1",
        "fig8_fig8",
        "fig7_dnn",
        "fig9_mvn",
        "fig10_man",
        "schemes_fig8_error",
        "loop_runtime_fig1",
        "runtime_by_step_fig1",
        "performance_profile_fig1",
        "residuals_default_fig1",
        "residuals_high_fig8",
    ):
        path = out / "figures" / f"{name}.png"
        assert path.stat().st_size > 1000, name
        assert f"figures/{name}.png" in text
    assert "could not be drawn" not in text
    assert "The 1 instances without an accepted reference are left out." in text


def test_missing_parts_are_noted(report: tuple[Path, Path, str]) -> None:
    text = report[2]
    assert "Fig. 2: no record of `fig2`; skipped." in text
    assert "Fig. 3: no record of `fig3a` or `fig3b`; skipped." in text
    assert "not run" in text  # fig1-man / fig1-mvn in Table II


def _section(text: str, start: str, end: str) -> str:
    a = text.index(start)
    return text[a : text.index(end, a + len(start))]


def _table_lines(text: str, title: str, first: str) -> list[str]:
    """Lines starting with ``first`` of the table under the bold ``title``."""
    block = text[text.index(title) :].split("\n\n")[1]
    return [line for line in block.splitlines() if line.startswith(first)]


def test_failing_solver_is_reported_as_failing(report: tuple[Path, Path, str]) -> None:
    text = report[2]
    levels = _section(text, "## Solvers per family", "### Pooled overview")
    crashy = [line for line in levels.splitlines() if line.startswith("| crashy")]
    assert len(crashy) == 8  # 2 families × 2 levels × cold/warm
    for line in crashy:
        assert "| 0.0 " in line  # success rate
        assert "crashed 5" in line  # the 5 instances with a reference of the family
        assert "| >limit " in line and "| fail " in line  # at the time limit, not a time
    winners = _table_lines(text, "**`fig8`: winner per metric", "| high")
    assert all("fast/slow (100.0)" in line for line in winners)
    loop_osqp = [line for line in text.splitlines() if line.startswith("| osqp ")]
    assert any("| crashed" in line for line in loop_osqp)
    assert "child exit code -11" in text


def test_no_reference_instance_is_left_out_of_runtimes(report: tuple[Path, Path, str]) -> None:
    text = report[2]
    assert "**1 of the 11 instances have no accepted reference**" in text
    fig8 = _table_lines(text, "**`fig8` at `high`", "| fast ")
    assert len(fig8) == 2
    for line in fig8:
        # 5 instances, all solved in 0.1 ms: the infeasible one is not at the limit.
        assert "| 5 " in line and "100.0" in line and f"{1e3 * TIME_LIMIT:.3g}" not in line
    assert "5 of 6 instances (with reference)" in text
    families = next(line for line in text.splitlines() if line.startswith("| fig8 "))
    assert "| 5 " in families and "| 1 " in families and "fast (5)" in families


def test_no_reference_table(report: tuple[Path, Path, str]) -> None:
    text = report[2]
    section = _section(text, "## Instances without an accepted reference", "## Closed loop")
    assert "`fig8`: 1 (steps 50)" in section
    assert "**Claimed a solution (wrong): `slow` at `default` cold (1 of 1)" in section
    lines = section.splitlines()
    slow = [line for line in lines if line.startswith("| slow")]
    fast = [line for line in lines if line.startswith("| fast")]
    crashy = [line for line in lines if line.startswith("| crashy")]
    assert len(slow) == len(fast) == len(crashy) == 4
    assert all("**1 (wrong)**" in line for line in slow)
    assert all("| 1 " in line.split("| 0 ")[0] for line in fast)  # said not found
    assert all("(wrong)" not in line for line in fast + crashy)
    assert all("crashed 1" in line for line in crashy)


def test_reference_solver_marked(report: tuple[Path, Path, str]) -> None:
    text = report[2]
    assert "reference by fast (its `x_error` is 0 by construction)" in text
    fast = _table_lines(text, "**`fig1` at `default`", "| fast ")
    assert all("0.0e+00 (ref.)" in line and "**0.0e+00" not in line for line in fast)
    winners = _table_lines(text, "**`fig1`: winner per metric", "| default")
    assert all(line.rstrip(" |").endswith("slow (1.0e-09)") for line in winners)


def test_at_a_glance(report: tuple[Path, Path, str]) -> None:
    glance = _section(report[2], "## Details at a glance", "## Run")
    assert "`fig1` at `high`: fastest **fast** (cold, over 5 instances)" in glance
    assert "100.00× ahead of slow" in glance
    assert "claimed a solution on them (wrong): slow" in glance
    assert "Closed loop `fig1`: MSRE of rnn-realtime" in glance and "vs reference" in glance
    assert "Closed loop `fig8`: no `ok` run of reference." in glance
    assert f"`fig1`/`dnn-realtime-g100` ddθ {VIOLATION:.3g} rad/s²" in glance
    assert "`fig1`/`osqp` (crashed)" in glance


def test_scheme_table_returns_to_path(report: tuple[Path, Path, str]) -> None:
    lines = report[2].splitlines()
    mvn = next(line for line in lines if line.startswith("| MVN (16)"))
    man = next(line for line in lines if line.startswith("| MAN (15)"))
    assert "| no " in mvn
    assert "| yes (" in man


def test_failures_count_at_time_limit() -> None:
    df = add_effective_runtime(pd.DataFrame(_result_rows(with_no_ref=False)))
    stats = solver_stats(df[df["settings"] == "default"])
    assert stats.loc[("crashy", "cold"), "median"] == TIME_LIMIT
    assert stats.loc[("crashy", "cold"), "success"] == 0.0
    assert stats.loc[("fast", "cold"), "shgeom_ratio"] == 1.0


def test_no_reference_stats() -> None:
    df = add_effective_runtime(pd.DataFrame(_result_rows()))
    assert int((~has_reference(df)).sum()) == 12
    table = no_reference_stats(df[~has_reference(df)]).set_index(["solver", "settings", "start"])
    assert table.loc[("fast", "high", "cold"), "not_found"] == 1
    assert table.loc[("slow", "high", "cold"), "found"] == 1
    assert table.loc[("slow", "high", "cold"), "found_within_tol"] == 0
    assert table.loc[("crashy", "high", "cold"), "no_answer"] == 1
    assert table.loc[("crashy", "high", "cold"), "time_median"] == TIME_LIMIT


def test_shifted_geometric_mean() -> None:
    assert shifted_geometric_mean(np.array([2e-3, 2e-3])) == pytest.approx(2e-3)
    value = shifted_geometric_mean(np.array([0.0, 3e-3]), shift=1e-3)
    assert value == pytest.approx(1e-3)  # sqrt(1e-3 * 4e-3) - 1e-3


def test_corrupt_parquet_is_a_clean_error(tmp_path: Path) -> None:
    (tmp_path / RESULTS_FILE).write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(ReportError) as info:
        main([str(tmp_path), "--out", str(tmp_path / "out"), "--no-figures"])
    assert isinstance(info.value, QPBenchError)
    assert "unreadable results table" in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_directory_is_a_clean_error(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="no such results directory"):
        main([str(tmp_path / "nope"), "--out", str(tmp_path / "out")])


def test_empty_directory_gives_a_report(tmp_path: Path) -> None:
    assert main([str(tmp_path), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    assert "no `results.parquet`" in text
    assert "No closed-loop results" in text


def test_corrupt_loop_summary_is_a_clean_error(tmp_path: Path) -> None:
    (tmp_path / "loop").mkdir()
    (tmp_path / "loop" / "summary.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ReportError, match="loop summary"):
        main([str(tmp_path), "--out", str(tmp_path / "out"), "--no-figures"])


def test_records_without_summary(tmp_path: Path) -> None:
    path = tmp_path / "loop" / "fig8" / "rnn-realtime.csv"
    path.parent.mkdir(parents=True)
    _record(0.5).to_csv(path, index=False)
    assert main([str(tmp_path), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    text = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    assert "metrics recomputed from the records" in text
    assert "**Closed loop `fig8`" in text
