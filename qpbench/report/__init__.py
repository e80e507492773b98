"""``qpbench report [RESULTS...] [--out DIR]``: Markdown report with PNG figures.

Each RESULTS directory may hold

- ``results.parquet`` (and ``journal.jsonl``): the instance benchmark of
  ``qpbench solve`` (:mod:`qpbench.bench.results`);
- ``loop/summary.csv`` and ``loop/<scenario>/<config>.csv``: the closed-loop
  comparison of ``qpbench loop`` (:mod:`qpbench.loop.compare`).
- ``beyond/results.parquet``: the dense Maros-Meszaros benchmark of ``qpbench
  beyond`` (:mod:`qpbench.bench.beyond`), shown in the section "Beyond RHC"
  (:mod:`.beyond`).

The report is written section by section, as qpbenchmark does: a title, the
generated answer *Which solver for a τ loop* (:mod:`.answer`), the *Details at a
glance* list (:mod:`.glance`: fastest solver per family at ``high``, closed-loop
MSRE of rnn-realtime vs reference, limit violations), a header (date, CPU,
versions, git commit, sha256 of every input file), the
instance families (with the solver that made each family's references), the
solver sections (:mod:`.levels`: a winner table per family, then per settings
level one table per family, and a pooled overview), the instances without an
accepted reference in their own table (did each solver say "not found", or
wrongly claim a solution?), the closed-loop table in the form of the paper's
Table II, the scheme comparison (Table II proper) and the figures. Whatever is
missing is said in the report and skipped. A RESULTS directory that does not
exist or a file that cannot be read raises :class:`ReportError`.

Runtime statistics (``reports/README.md``): a row that is not a success
(``success`` false, which includes ``timeout``, ``error`` and ``crashed``)
counts at its time limit, so no failing solver is dropped. They are taken per
family, over the instances with an accepted reference only
(:func:`~.stats.has_reference`); the others would count at the time limit for
every solver and are judged apart.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Where each public name lives. They are imported on first use (PEP 562), so that
#: ``qpbench.report.stats`` (the CLI's defaults) does not pull in matplotlib.
_PUBLIC = {
    "SHIFT": "stats",
    "Inputs": "inputs",
    "ReportConfig": "command",
    "ReportError": "inputs",
    "add_effective_runtime": "stats",
    "build_report": "command",
    "load_inputs": "inputs",
    "shifted_geometric_mean": "stats",
    "solver_stats": "stats",
    "write_report": "command",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
