"""The MPC tables of the report (cold / warm / hot, deadline misses), on hand-built frames."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from qpbench.report.mpc import (
    deadline_stats,
    mpc_best,
    mpc_lines,
    section_mpc,
    start_comparison,
)

TAU = 0.01
LIMIT = 1.0


def _rows(solver: str, start: str, times: list[float | None], **kw) -> list[dict]:
    out = []
    for step, t in enumerate(times):
        ok = t is not None
        out.append(
            {
                "instance": f"fam/step_{step:05d}.npz",
                "scenario": kw.get("scenario", "fam"),
                "step": step,
                "solver": solver,
                "settings": kw.get("settings", "high"),
                "start": start,
                "found": ok,
                "status": "solved" if ok else "crashed",
                "runtime": t,
                "success": ok and kw.get("success", True),
                "time_limit": LIMIT,
                "x_error": kw.get("x_error", 1e-10) if ok else np.nan,
                "reference_solver": "quadprog",
                "tau": TAU,
                "deadline_miss": (not ok) or t > TAU,
                "setup_time": 0.003 if start == "hot" and step == 0 else None,
                "session_reopens": 0 if start == "hot" else None,
                "session_native": kw.get("native") if start == "hot" else None,
                "warm_mode": "unshifted" if start == "hot" else None,
            }
        )
    return out


@pytest.fixture
def frame() -> pd.DataFrame:
    rows = []
    # fast: slow cold, quick hot, never late
    rows += _rows("fast", "cold", [0.008] * 10)
    rows += _rows("fast", "hot", [0.001] * 10, native=True)
    # late: quick cold, hot mostly quick but 2 steps over tau and one crash
    rows += _rows("late", "cold", [0.002] * 10)
    rows += _rows("late", "warm", [0.002] * 10)
    late = [0.0005] * 10
    late[3], late[7], late[8] = 0.02, 0.05, None
    rows += _rows("late", "hot", late, native=False)
    # wrong: never late but inaccurate: not eligible for the MPC verdict
    rows += _rows("wrong", "cold", [0.0001] * 10)
    rows += _rows("wrong", "hot", [0.0001] * 10, native=True, success=False)
    return pd.DataFrame(rows)


def test_deadline_shares_and_worst_step(frame: pd.DataFrame) -> None:
    stats = deadline_stats(frame).set_index("solver")
    assert stats.loc["fast", "miss_share"] == 0.0
    # two late steps and a crash (no answer in time: a miss) out of ten
    assert stats.loc["late", "misses"] == 3
    assert stats.loc["late", "miss_share"] == pytest.approx(0.3)
    # the crash counts at its time limit, so it is the worst step
    assert stats.loc["late", "worst"] == LIMIT and stats.loc["late", "worst_step"] == 8
    assert stats.loc["fast", "worst"] == pytest.approx(0.001)
    assert (stats["tau"] == TAU).all()
    assert bool(stats.loc["fast", "native"]) and not bool(stats.loc["late", "native"])


def test_mpc_best_ranks_misses_then_accuracy_gate(frame: pd.DataFrame) -> None:
    # "wrong" is never late but fails the success gate, and so does "late" (a crash)
    assert mpc_best(frame)["solver"].tolist() == ["fast"]
    # without its crash, "late" is eligible: it has the faster cold time but misses
    # deadlines hot, so it comes after "fast"
    mended = frame.copy()
    crash = (mended.solver == "late") & (mended.start == "hot") & (mended.step == 8)
    mended.loc[crash, ["runtime", "success", "deadline_miss"]] = [0.0005, True, False]
    assert mpc_best(mended)["solver"].tolist() == ["fast", "late"]


def test_start_comparison_ratio_and_native(frame: pd.DataFrame) -> None:
    table = start_comparison(frame).set_index("solver")
    # every hot step of "fast" took 1 ms, every cold one 8 ms
    assert table.loc["fast", "hot_cold"] == pytest.approx(0.001 / 0.008)
    assert np.isnan(table.loc["fast", "median_warm"])  # no warm rows for it
    # a failed hot step counts at the time limit in the median's sample
    assert table.loc["late", "success_hot"] == pytest.approx(0.9)
    assert table.loc["fast", "native"] and not table.loc["late", "native"]
    assert table.loc["fast", "setup"] == pytest.approx(0.003)


def test_section_and_glance_lines(frame: pd.DataFrame) -> None:
    text = section_mpc(frame)
    assert "`fam`, settings `high`" in text and "deadline misses" in text
    assert "30.0 (3/10)" in text  # late's share, with the counts
    assert "as it is, unshifted" in text  # the warm mode the rows record
    lines = mpc_lines(frame)
    assert "**fast**" in lines[0] and "native session" in lines[0]
    assert "late per call" in lines[-1] and "fast native" in lines[-1]


def test_without_hot_rows_says_so(frame: pd.DataFrame) -> None:
    old = frame[frame["start"] != "hot"].drop(
        columns=[
            "tau",
            "deadline_miss",
            "setup_time",
            "session_reopens",
            "session_native",
            "warm_mode",
        ]
    )
    assert "No `hot` rows" in section_mpc(old)
    assert mpc_lines(old)[0].startswith("No `hot` rows")
    assert deadline_stats(old).empty


def test_the_answer_opens_with_one_sentence_per_family(frame: pd.DataFrame) -> None:
    from qpbench.report.answer import section_answer

    rnn = pd.DataFrame(_rows("rnn", "hot", [0.002] * 9 + [0.02], native=True))
    text = section_answer(pd.concat([frame, rnn], ignore_index=True))
    assert text.startswith("## Which solver for a τ loop")
    line = next(x for x in text.splitlines() if x.startswith("- **`fam`**"))
    assert "(τ = 10 ms, `high`" in line and "use **fast**, no deadline missed in 10 steps" in line
    assert "runner-up rnn, 1 of 10 deadlines missed (10.0 %)" in line
    assert "The RNN against the best other solver" in text and "for fast" in text


def test_failures_show_as_limit_not_as_the_limit_value(frame: pd.DataFrame) -> None:
    crashed = pd.DataFrame(
        _rows("crashy", "cold", [None] * 10) + _rows("crashy", "hot", [None] * 10)
    )
    text = section_mpc(pd.concat([frame, crashed], ignore_index=True))
    line = next(x for x in text.splitlines() if x.startswith("| crashy"))
    assert ">limit" in line and f"| {1e3 * LIMIT:.3g} " not in line


def test_strongest_peer_pools_the_families_at_each_tau() -> None:
    from qpbench.report.answer import FOCUS, LoopEvidence, peer_sentences, peers_by_tau

    rows = []
    # at τ = 10 ms, two families: "steady" never late on either, "spiky" misses on b
    for family in ("a", "b"):
        rows += _rows("steady", "hot", [0.004] * 10, scenario=family, native=True)
        spiky = [0.001] * 10
        if family == "b":
            spiky[2] = 0.02
        rows += _rows("spiky", "hot", spiky, scenario=family, native=True)
        rows += _rows(FOCUS, "hot", [0.0001] * 10, scenario=family, native=True)
    # "only_a" is not run on b: it is no candidate for τ = 10 ms
    rows += _rows("only_a", "hot", [0.0001] * 10, scenario="a", native=True)
    df = pd.DataFrame(rows)
    table = peers_by_tau(mpc_best(df), {"a": TAU, "b": TAU})
    assert list(table["solver"]) == ["steady", "spiky"]  # FOCUS and only_a left out
    assert table.iloc[0]["steps"] == 20 and table.iloc[1]["misses"] == 1
    (sentence,) = peer_sentences(LoopEvidence.of(df))
    assert sentence.startswith("τ = 10 ms (`a`, `b`): **steady**, no deadline missed in 20")
    assert "next spiky, 1 of 20 deadlines missed" in sentence


def test_tuning_search_table_names_kept_defaults() -> None:
    from qpbench.bench.tune import DEFAULTS
    from qpbench.report.tuned import search_table

    search = {
        "candidates": [
            {"solver": "osqp", "params": DEFAULTS["osqp"], "steps": 4, "successes": 4,
             "median_runtime_ms": 2.0},
            {"solver": "osqp", "params": {"rho": 1.0}, "steps": 4, "successes": 3,
             "median_runtime_ms": 1.0},
            {"solver": "piqp", "params": DEFAULTS["piqp"], "steps": 4, "successes": 4,
             "median_runtime_ms": 2.0},
            {"solver": "piqp", "params": {"rho_init": 1e-4}, "steps": 4, "successes": 4,
             "median_runtime_ms": 1.0},
        ]
    }  # fmt: skip
    table = search_table(search, {"piqp": {"rho_init": 1e-4}}).set_index("solver")
    # the less reliable candidate is not "best", however fast
    assert table.loc["osqp", "best: median [ms]"] == "2"
    assert table.loc["osqp", "chosen"] == "defaults kept"
    assert table.loc["piqp", "chosen"] == "rho_init = 0.0001"
    assert table.loc["piqp", "defaults: success"] == "4/4"


def test_hot_cold_ratio_is_taken_on_the_common_instances() -> None:
    from qpbench.report.mpc import start_comparison

    rows = _rows("s", "cold", [0.001] * 4)  # a cold sample of 4 easy steps
    hot = _rows("s", "hot", [0.001] * 4 + [0.1] * 8, native=True)  # the chain goes on
    table = start_comparison(pd.DataFrame(rows + hot)).set_index("solver")
    assert table.loc["s", "median_hot"] == pytest.approx(0.1)  # over all its steps
    assert table.loc["s", "hot_cold"] == pytest.approx(1.0)  # on the 4 shared steps
