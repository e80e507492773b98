"""Each session adapter gives its native loop's solutions (``problems/bench_native_loops.py``).

The native loops are written against each solver's own API; on 30 consecutive
fig1 steps (the condensed QP (10), and the sparse form (9) for the sparse
sessions) at the ``high`` level, every adapter's x must match its native
loop's within :data:`TOL_X`. Timings are not asserted.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import qpsolvers

from qpbench.loop.simulate import simulate
from qpbench.model.scenario import load_scenario

TOL_X = 1e-8
FIRST, STEPS = 100, 30
SCRIPT = Path(__file__).resolve().parents[1] / "problems" / "bench_native_loops.py"


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_native_loops", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


NATIVE = _script()


def _window(formulation: str) -> list[qpsolvers.Problem]:
    problems: list[qpsolvers.Problem] = []

    def keep(k, problem, controller, theta, u_prev):
        if FIRST <= k <= FIRST + STEPS:  # the first one sets the loops up
            problems.append(problem)

    scenario = load_scenario("fig1")
    simulate(
        scenario, on_step=keep, stop=(FIRST + STEPS + 1) * scenario.tau, formulation=formulation
    )
    return problems


@pytest.fixture(scope="module")
def windows() -> dict[bool, list[qpsolvers.Problem]]:
    return {False: _window("condensed"), True: _window("sparse")}


@pytest.mark.parametrize("label", sorted(NATIVE.NATIVES))
def test_adapter_matches_its_native_loop(windows, label: str) -> None:
    native = NATIVE.NATIVES[label]
    problems = windows[native.sparse]
    options = NATIVE.options_for(native.solver, "high")
    ours = NATIVE.adapter_loop(native.solver, problems, options)
    theirs = native.loop(problems, options)
    assert len(ours) == len(theirs) == STEPS
    for k, ((_, x_ours), (_, x_theirs)) in enumerate(zip(ours, theirs, strict=True)):
        gap = float(np.max(np.abs(x_ours - x_theirs)))
        assert gap <= TOL_X, f"{label}: step {FIRST + 1 + k}: |x - x_native| = {gap:.2e}"
