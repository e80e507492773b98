"""Fig. 7: which reading of the simplified dual network [21] reproduces the paper.

[21] solves ``min ½xᵀWx + cᵀx s.t. Bx = d, l ≤ Ex ≤ u``; the terminal equality
(9e) of the RHC QP can be its ``Bx = d``, eliminated in closed form (the
``dnn-realtime-*`` loop configs), or a two-sided row ``l = u`` of ``E`` that the
network evolves like the inequalities (``dnn-rows-realtime-*``). For each
scenario with DNN records this module tabulates the four real-time runs
(MSRE [m], ratio to the reference run's MSRE, largest distance [m] of the
end-effector from the reference run's) and states, from those numbers, which
reading shows the paper's pattern: γ = 100 far off, γ = 5·10⁴ closer but
still visibly off the reference.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import pandas as pd

from qpbench.report import figures
from qpbench.report.inputs import Inputs
from qpbench.report.markdown import markdown_table, number

logger = logging.getLogger(__name__)

#: A γ step of the paper's pattern is a factor of at least this in MSRE
#: (γ = 100 over γ = 5·10⁴, and γ = 5·10⁴ over the reference run).
PATTERN_FACTOR = 2.0


@dataclass(frozen=True)
class Reading:
    """One reading of [21] and its two loop configs.

    Attributes
    ----------
    key
        Short name (``closed_form`` or ``rows``), used in figure names.
    label
        What the reading does with (9e), for titles and tables.
    configs
        Loop configs at γ = 100 and γ = 5·10⁴, in that order.
    """

    key: str
    label: str
    configs: tuple[str, str]


#: The two readings, the first the qpbench default.
READINGS = (
    Reading(
        "closed_form",
        "(9e) in closed form (B x = d)",
        ("dnn-realtime-g100", "dnn-realtime-g5e4"),
    ),
    Reading(
        "rows",
        "(9e) as two rows l = u of E",
        ("dnn-rows-realtime-g100", "dnn-rows-realtime-g5e4"),
    ),
)
GAMMAS = ("100", "5e4")


def _summary_value(inputs: Inputs, scenario: str, config: str, column: str) -> float:
    """The last summary value of ``column`` for (scenario, config), NaN if absent."""
    if inputs.loop is None or column not in inputs.loop:
        return math.nan
    rows = inputs.loop[(inputs.loop.scenario == scenario) & (inputs.loop.config == config)]
    if not len(rows):
        return math.nan
    value = pd.to_numeric(rows[column], errors="coerce").iloc[-1]
    return float(value)


@dataclass(frozen=True)
class Fig7:
    """The measured Fig. 7 numbers of one scenario.

    Attributes
    ----------
    scenario
        Scenario name.
    msre
        Config -> MSRE [m] (NaN if not run); ``reference`` included.
    distance
        Config -> largest end-effector distance from the reference run [m]
        (NaN without both records).
    """

    scenario: str
    msre: dict[str, float]
    distance: dict[str, float]

    @classmethod
    def measure(cls, inputs: Inputs, scenario: str) -> Fig7:
        """Read the MSREs from the summary and the distances from the records."""
        configs = ["reference", *(c for r in READINGS for c in r.configs)]
        msre = {c: _summary_value(inputs, scenario, c, "msre") for c in configs}
        reference = inputs.record(scenario, "reference")
        distance = {}
        for config in configs[1:]:
            record = inputs.record(scenario, config)
            far = math.nan
            if record is not None and reference is not None:
                far = float(figures.path_distance(record, reference).max(initial=0.0))
            distance[config] = far
        return cls(scenario, msre, distance)

    def has(self, reading: Reading) -> bool:
        """Both runs of ``reading`` and the reference run have an MSRE."""
        return all(math.isfinite(self.msre[c]) for c in ("reference", *reading.configs))

    def matches(self, reading: Reading) -> bool:
        """The paper's pattern: MSRE(γ=100) and MSRE(γ=5e4) each ≥ 2× the next one down."""
        if not self.has(reading):
            return False
        g100, g5e4 = (self.msre[c] for c in reading.configs)
        ref = self.msre["reference"]
        return g100 >= PATTERN_FACTOR * g5e4 and g5e4 >= PATTERN_FACTOR * ref

    def shown(self) -> list[Reading]:
        """Readings with a record, the one that matches the paper first."""
        present = [r for r in READINGS if any(math.isfinite(self.msre[c]) for c in r.configs)]
        return sorted(present, key=lambda r: not self.matches(r))

    def ratio(self, config: str) -> float:
        """MSRE of ``config`` over the reference run's."""
        ref = self.msre["reference"]
        return self.msre[config] / ref if ref > 0 else math.nan

    def table(self) -> str:
        """Markdown table: reference row, then the four DNN runs."""
        rows = [
            {
                "config": "`reference`",
                "reading of (9e)": "exact RHC solution",
                "γ [1/s]": "",
                "MSRE [m]": number(self.msre["reference"], ".3e"),
                "MSRE / reference": "1",
                "max distance from reference [m]": "0",
            }
        ]
        for reading in READINGS:
            for gamma, config in zip(GAMMAS, reading.configs, strict=True):
                rows.append(
                    {
                        "config": f"`{config}`",
                        "reading of (9e)": reading.label,
                        "γ [1/s]": gamma,
                        "MSRE [m]": number(self.msre[config], ".3e"),
                        "MSRE / reference": number(self.ratio(config), ".3g"),
                        "max distance from reference [m]": number(self.distance[config], ".2e"),
                    }
                )
        return markdown_table(
            pd.DataFrame(rows), f"Fig. 7 on `{self.scenario}`: the DNN's two readings", index=False
        )

    def _numbers(self, reading: Reading) -> str:
        g100, g5e4 = reading.configs
        return (
            f"{reading.label}: MSRE {self.msre[g100]:.3g} m at γ = 100 "
            f"({self.ratio(g100):.3g}× the reference), {self.msre[g5e4]:.3g} m at γ = 5e4 "
            f"({self.ratio(g5e4):.3g}×)"
        )

    def sentence(self) -> str:
        """Which reading reproduces the paper, decided from the MSREs above."""
        have = [r for r in READINGS if self.has(r)]
        if not have:
            return (
                f"On `{self.scenario}` no reading of [21] has both real-time runs and a "
                "reference run: which one reproduces the paper is not measured."
            )
        pattern = (
            f"the paper's pattern (MSRE at γ = 100 at least {PATTERN_FACTOR:g}× that at "
            f"γ = 5e4, itself at least {PATTERN_FACTOR:g}× the reference's "
            f"{self.msre['reference']:.3g} m)"
        )
        match = [r for r in have if self.matches(r)]
        numbers = "; ".join(self._numbers(r) for r in have)
        missing = [r.label for r in READINGS if r not in have]
        tail = f" ({', '.join(missing)}: not run)" if missing else ""
        if len(match) == 1:
            only = "only " if len(have) > 1 else ""
            head = f"On `{self.scenario}` {only}the reading with {match[0].label} shows {pattern}"
        elif match:
            head = f"On `{self.scenario}` both readings show {pattern}"
        else:
            head = f"On `{self.scenario}` no reading measured shows {pattern}"
        return f"{head}{tail}: {numbers}."
