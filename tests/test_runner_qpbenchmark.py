"""problems/qpbench_rhc.py: qpbenchmark loads qpbench instances as a test set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from .test_runner import make_dump, write_instance

pytest.importorskip("qpbenchmark")

TEST_SET = Path(__file__).resolve().parents[1] / "problems" / "qpbench_rhc.py"


def test_qpbenchmark_loads_instances(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from qpbenchmark.benchmark import load_test_set

    dump = make_dump(tmp_path / "dump", scenario="fig1", steps=3)
    make_dump(dump, scenario="fig8", steps=2)
    write_instance(dump / "fig8" / "step_00002.npz", 2, q=np.full(6, np.nan))
    monkeypatch.setenv("QPBENCH_DUMP_DIR", str(dump))
    test_set = load_test_set(str(TEST_SET))
    problems = list(test_set)
    assert [p.name for p in problems] == [
        "fig1_step_00000",
        "fig1_step_00001",
        "fig1_step_00002",
        "fig8_step_00000",
        "fig8_step_00001",
    ]  # the NaN file is skipped
    assert test_set.count_problems() == 5
    assert problems[0].P.shape == (6, 6) and problems[0].G.shape == (12, 6)
    assert test_set.tolerances["default"].primal == 1e-3
    assert set(test_set.tolerances) == set(test_set.solver_settings)
    assert {"rnn", "dnn"} <= set(test_set.solvers)
    high = test_set.solver_settings["high_accuracy"]
    assert high["rnn"]["eps_abs"] == 1e-9 and high["rnn"]["eps_rel"] == 0

    monkeypatch.setenv("QPBENCH_ONLY_SCENARIOS", "fig8")
    monkeypatch.setenv("QPBENCH_MAX_STEPS", "1")
    assert [p.name for p in test_set] == ["fig8_step_00000"]
