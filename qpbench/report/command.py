"""``qpbench report [RESULTS...] [--out DIR]``: the command and its driver."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from qpbench.fileio import FolderLock, write_atomic
from qpbench.report.answer import section_answer
from qpbench.report.beyond import section_beyond
from qpbench.report.formulations import section_formulations
from qpbench.report.glance import section_glance
from qpbench.report.header import section_header
from qpbench.report.inputs import Inputs, load_inputs
from qpbench.report.levels import section_levels, section_no_reference
from qpbench.report.mpc import section_mpc
from qpbench.report.plots import FigureWriter, paper_figures, solver_figures
from qpbench.report.rule import section_settings_rule
from qpbench.report.sections import section_families, section_loop, section_schemes
from qpbench.report.stats import SHIFT
from qpbench.report.sweep import section_sweeps
from qpbench.report.tuned import section_tuned

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReportConfig:
    """What ``qpbench report`` reads and writes.

    Attributes
    ----------
    results
        Results directories (``results.parquet``, ``loop/summary.csv``).
    out
        Report directory: ``report.md`` and ``figures/``.
    shift
        Shift of the shifted geometric mean [s].
    figures
        Draw the figures.
    """

    results: tuple[Path, ...] = (Path("results"),)
    out: Path = Path("results") / "report"
    shift: float = SHIFT
    figures: bool = True


def build_report(config: ReportConfig) -> Path:
    """Write the report of ``config``; return the path of ``report.md``."""
    return write_report(config.results, config.out, config.shift, config.figures)


def write_report(
    dirs: Sequence[Path], out: Path, shift: float = SHIFT, with_figures: bool = True
) -> Path:
    """Read ``dirs``, write ``out/report.md`` and ``out/figures/*.png``; return the report."""
    inputs = load_inputs(dirs)
    with FolderLock(out, "qpbench report", shared=True):  # one command at a time into out
        return _write_locked(inputs, dirs, out, shift, with_figures)


def _write_locked(
    inputs: Inputs, dirs: Sequence[Path], out: Path, shift: float, with_figures: bool
) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    body: list[str] = [section_settings_rule()]
    if inputs.results is not None and len(inputs.results):
        body.append(section_families(inputs.results))
        body.append(section_levels(inputs.results, shift))
        body.append(section_formulations(inputs.results))
        body.append(section_mpc(inputs.results))
        if tuned := section_tuned(inputs.results):
            body.append(tuned)
        body.append(section_no_reference(inputs.results))
    else:
        body.append("## Instances\n\nNo instance results (`results.parquet`): skipped.\n")
    if inputs.loop is not None and len(inputs.loop):
        body.append(section_loop(inputs.loop))
    else:
        body.append("## Closed loop\n\nNo closed-loop results (`loop/summary.csv`): skipped.\n")
    body.append(section_schemes(inputs.loop))
    if with_figures:
        # figures of a previous report are overwritten by name, never deleted: a
        # folder may hold figures this run did not write (another run's sweep)
        w = FigureWriter(out)
        w.parts.append("### Paper figures\n")
        paper_figures(inputs, w)
        w.parts.append("### Solver comparisons\n")
        solver_figures(inputs, w)
        w.flush()
        body.append("## Figures\n\n" + "\n".join(w.parts))
    if sweeps := section_sweeps(dirs, out, with_figures):
        body.append(sweeps)
    beyond, read = section_beyond(dirs, out, with_figures)
    body.append(beyond)
    inputs.files.extend(read)
    # The header comes last so that it lists every file read, records included.
    # the answer first, then the details
    glance = (
        section_answer(inputs.results) + "\n" + section_glance(inputs.results, inputs.loop, shift)
    )
    text = section_header(inputs, dirs, shift, glance) + "\n" + "\n".join(body)
    path = out / "report.md"
    write_atomic(path, text.encode("utf-8"))
    logger.info("wrote %s", path)
    return path
