"""The report header: date, CPU, OS, git commit, versions and input files."""

from __future__ import annotations

import datetime as dt
import logging
import os
import platform
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from qpbench.report.inputs import Inputs
from qpbench.report.markdown import markdown_table
from qpbench.solvers.settings import solver_packages
from qpbench.versions import VERSIONED_PACKAGES, describe_runs, git_commit, package_versions

logger = logging.getLogger(__name__)


def cpu_info() -> str:
    """CPU model name and logical core count."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical cores"


def describe_noise(dirs: Sequence[Path]) -> tuple[str, list[str]]:
    """The noise floor of the runs in ``dirs`` (:mod:`qpbench.noise`), and warnings.

    One clause per timed stage (``solve``, ``loop``, ``beyond``), over all its
    calibrations in ``dirs``: their count, the median of their medians [µs], the
    largest p99 [µs] and its ratio to that calibration's median, and how many
    timed processes ran side by side. One warning per stage with a calibration
    whose p99/median is above :data:`~qpbench.noise.NOISY_RATIO`, naming the
    noisiest, and one per stage whose calibrations' medians differ by more than
    :data:`~qpbench.noise.DRIFT_RATIO` (the load changed during the stage).
    """
    from statistics import median

    from qpbench import noise

    by_stage: dict[str, list[dict]] = {}
    for d in dirs:
        for e in noise.read_noise(d):
            by_stage.setdefault(str(e.get("stage", "?")), []).append(e)
    if not by_stage:
        return "not measured (results written before the noise floor was recorded)", []
    clauses, warnings = [], []
    for stage, entries in by_stage.items():
        worst = max(entries, key=lambda e: float(e["p99"]) / float(e["median"]))
        ratio = float(worst["p99"]) / float(worst["median"])
        side = max(int(e.get("side_by_side", 1) or 1) for e in entries)
        medians = [float(e["median"]) for e in entries]
        low, high = min(medians), max(medians)
        clauses.append(
            f"{stage} ({len(entries)} calibrations, {side} side by side): median "
            f"{1e6 * median(medians):.0f} µs ({1e6 * low:.0f}-{1e6 * high:.0f}), p99 up to "
            f"{1e6 * float(worst['p99']):.0f} µs (×{ratio:.2f})"
        )
        # at most one warning per stage, saying all that is wrong with it
        noisy = [e for e in entries if noise.is_noisy(e)]
        problems = []
        if noisy:
            problems.append(
                f"{len(noisy)} of its {len(entries)} noise-floor calibrations had a p99 above "
                f"×{noise.NOISY_RATIO:g} their median (the worst ×{ratio:.1f}, "
                f"{worst.get('when', '?')} the stage): its runtimes are not reliable to better "
                "than that factor"
            )
        if high > noise.DRIFT_RATIO * low:
            problems.append(
                f"the calibrations' medians ranged from {1e6 * low:.0f} to {1e6 * high:.0f} µs "
                f"(×{high / low:.2f}): the load changed during the stage, so runtimes measured "
                "at different moments of it (paced or tuned rows beside hot ones, runs side "
                "by side) differ by up to that factor whatever the solver"
            )
        if problems:
            warnings.append(f"**Noisy run (`{stage}` stage):** " + "; and ".join(problems) + ".")
    return "; ".join(clauses), warnings


def section_header(
    inputs: Inputs,
    dirs: Sequence[Path],
    shift: float,
    glance: str = "",
) -> str:
    """Title, the ``glance`` section (Markdown, may be empty), run facts, versions and
    input files with their sha256; ``shift`` in s.

    The git state is that of the code (:func:`~qpbench.versions.git_commit`), as in
    every run record: the report and results folders do not count.
    """
    noise_text, noise_warnings = describe_noise(dirs)
    facts = pd.DataFrame(
        {
            "value": [
                dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
                cpu_info(),
                f"{platform.system()} {platform.release()}",
                git_commit(),
                describe_runs(dirs),
                noise_text,
                ", ".join(f"`{d}`" for d in dirs),
                f"{1e3 * shift:g} ms",
            ]
        },
        index=[
            "date",
            "CPU",
            "OS",
            "git commit (report)",
            "results computed by",
            "noise floor (Cholesky 84×84 + 588×84 mat-vec)",
            "results",
            "shift of geometric means",
        ],
    )
    versions = pd.DataFrame(
        {"version": package_versions([*VERSIONED_PACKAGES, *solver_packages()])}
    )
    files = pd.DataFrame(inputs.files, columns=["file", "sha256"]).drop_duplicates()
    parts = [
        "# qpbench report\n",
        "Benchmark of QP solvers on the receding-horizon-control (RHC) QPs of "
        "*RNN for Receding Horizon Control of Redundant Robot Manipulators*, and the "
        "closed-loop comparison. Generated by `qpbench report`; do not edit by hand.\n",
        *[w + "\n" for w in noise_warnings],
        *([glance] if glance else []),
        "## Run and inputs\n",
        markdown_table(facts, "Run"),
        markdown_table(versions, "Package and solver versions"),
        markdown_table(files, "Input files", index=False)
        if len(files)
        else "No input files were found.\n",
    ]
    if inputs.notes:
        parts.append("**Notes**\n\n" + "\n".join(f"- {n}" for n in inputs.notes) + "\n")
    return "\n".join(parts)
