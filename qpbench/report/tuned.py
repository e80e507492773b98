"""``## Tuned level on held-out steps``: ``high`` against ``tuned``, hot, same steps.

The ``tuned`` options were chosen by ``qpbench tune`` on training steps
(experiment 0-199 and fig1 100-299 for the committed file); the rows here are on
other steps (held out), and each solver's ``high`` rows are taken on exactly
the instances where it has ``tuned`` rows.
"""

from __future__ import annotations

import logging

import pandas as pd

from qpbench.report.markdown import markdown_table
from qpbench.solvers.settings import TUNED
from qpbench.solvers.settings_file import DEFAULT_TUNED_FILE, SettingsFileError, read_settings_file

logger = logging.getLogger(__name__)


def _params() -> dict[str, dict]:
    try:
        return {
            k: dict(v) for k, v in read_settings_file(DEFAULT_TUNED_FILE).solver_options.items()
        }
    except SettingsFileError:
        return {}


def tuned_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per (scenario, solver): steps, success and median hot runtime at high and tuned."""
    hot = df[df["start"] == "hot"]
    tuned = hot[hot["settings"] == TUNED]
    out = []
    for (scenario, solver), rows in tuned.groupby(["scenario", "solver"], sort=True):
        base = hot[
            (hot["settings"] == "high")
            & (hot["solver"] == solver)
            & (hot["formulation"] == "condensed")
            & hot["instance"].isin(rows["instance"])
        ]
        if base.empty:
            continue
        high_ms = 1e3 * float(base["runtime"].median())
        tuned_ms = 1e3 * float(rows["runtime"].median())
        out.append(
            {
                "scenario": scenario,
                "solver": solver,
                "steps": len(rows),
                "success high": f"{100 * base['success'].mean():.0f} %",
                "success tuned": f"{100 * rows['success'].mean():.0f} %",
                "median high [ms]": round(high_ms, 3),
                "median tuned [ms]": round(tuned_ms, 3),
                "high / tuned": round(high_ms / tuned_ms, 2),
            }
        )
    return pd.DataFrame(out)


def section_tuned(df: pd.DataFrame | None) -> str | None:
    """The section, or None without ``tuned`` rows."""
    if df is None or "settings" not in df or not (df["settings"] == TUNED).any():
        return None
    table = tuned_table(df)
    if table.empty:
        return None
    params = _params()
    lines = [
        "## Tuned level on held-out steps",
        "",
        "Hot rows (one session per chain, steps in order) at `high` (each solver's "
        "defaults + ε = 1e-9) and at `tuned` (the same plus the options `qpbench tune` "
        "chose on training steps, `problems/tuned.json`), on held-out steps only. "
        "`high / tuned` is the ratio of the medians (> 1: tuning pays).",
        "",
        markdown_table(table, "High against tuned, hot, held-out steps", index=False),
        "",
        "Chosen options: "
        + ("; ".join(f"{s} `{p}`" for s, p in sorted(params.items())) or "none")
        + ".",
        "",
    ]
    fastest = []
    for scenario, rows in table.groupby("scenario"):
        ok = rows[rows["success tuned"] == "100 %"]
        if len(ok):
            best = ok.loc[ok[["median high [ms]", "median tuned [ms]"]].min(axis=1).idxmin()]
            ms = min(best["median high [ms]"], best["median tuned [ms]"])
            fastest.append(f"{scenario}: {best['solver']} ({ms:g} ms)")
    if fastest:
        lines += [
            "Fastest at 100 % success among the tuned solvers, default or tuned: "
            + "; ".join(fastest)
            + ".",
            "",
        ]
    return "\n".join(lines)
