"""``## Tuned level on held-out steps``: ``high`` against ``tuned``, hot, same steps.

The ``tuned`` options were chosen by ``qpbench tune`` on training steps
(experiment 0-199 and fig1 100-299 for the committed file); the rows here are on
other steps (held out), and each solver's ``high`` rows are taken on exactly
the instances where it has ``tuned`` rows.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pandas as pd

from qpbench.bench.tune import DEFAULTS, MARGIN
from qpbench.report.markdown import markdown_table
from qpbench.solvers.settings import TUNED
from qpbench.solvers.settings_file import DEFAULT_TUNED_FILE, SettingsFileError, read_settings_file

logger = logging.getLogger(__name__)


def searched_solvers() -> set[str]:
    """The solvers ``qpbench tune`` searched for ``problems/tuned.json``."""
    return {str(c.get("solver")) for c in _search().get("candidates", []) if isinstance(c, dict)}


def tuned_options() -> dict[str, dict]:
    """The options of ``problems/tuned.json`` per solver (``{}`` if it cannot be read)."""
    try:
        return {
            k: dict(v) for k, v in read_settings_file(DEFAULT_TUNED_FILE).solver_options.items()
        }
    except SettingsFileError:
        return {}


def _search(path: Path = DEFAULT_TUNED_FILE) -> dict:
    """The ``search`` record of the settings file (``{}`` if absent or unreadable)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    search = data.get("search") if isinstance(data, dict) else None
    return search if isinstance(search, dict) else {}


def search_table(search: dict, chosen: dict[str, dict]) -> pd.DataFrame:
    """Per searched solver, on the training steps: its defaults against its best candidate.

    From the candidates ``qpbench tune`` recorded (steps, successes and median hot
    runtime of each): the defaults' candidate is the one whose options are the
    defaults of :data:`qpbench.bench.tune.DEFAULTS`; "best" is the most successes,
    then the smallest median. ``chosen`` is the file's options per solver (a solver
    absent from it kept its defaults).
    """
    rows = []
    candidates = [c for c in search.get("candidates", []) if isinstance(c, dict)]
    for solver in sorted({str(c.get("solver")) for c in candidates}):
        mine = [c for c in candidates if c.get("solver") == solver]
        try:
            best = min(mine, key=lambda c: (-int(c["successes"]), float(c["median_runtime_ms"])))
        except (KeyError, TypeError, ValueError):
            continue
        default = next((c for c in mine if c.get("params") == DEFAULTS.get(solver)), None)
        rows.append(
            {
                "solver": solver,
                "candidates": len(mine),
                "defaults: success": _share(default),
                "defaults: median [ms]": _median(default),
                "best: options": _options(best.get("params")),
                "best: success": _share(best),
                "best: median [ms]": _median(best),
                "chosen": _options(chosen[solver]) if solver in chosen else "defaults kept",
            }
        )
    return pd.DataFrame(rows)


def _share(c: dict | None) -> str:
    if not c:
        return "—"
    return f"{int(c['successes'])}/{int(c['steps'])}"


def _median(c: dict | None) -> str:
    return "—" if not c else f"{float(c['median_runtime_ms']):.3g}"


def _options(params: object) -> str:
    if not isinstance(params, dict):
        return "—"
    return ", ".join(f"{k} = {v}" for k, v in params.items()) or "defaults"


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
    params = tuned_options()
    lines = [
        "## Tuned level on held-out steps",
        "",
        "Hot rows (one session per chain, steps in order) at `high` (each solver's "
        "defaults + ε = 1e-9) and at `tuned` (the same plus the options `qpbench tune` "
        "chose on training steps, `problems/tuned.json`), on held-out steps only. "
        "`high / tuned` is the ratio of the medians (> 1: tuning pays). The two are "
        "timed in different stages of the run (the tuned rows after the hot ones), so a "
        "change of the machine's load between them shows in the ratio: see the range of "
        "the noise floor in the header.",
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
    search = _search()
    searched = search_table(search, params)
    if len(searched):
        training = ", ".join(
            f"{w[0]} {w[1]}-{w[2]}"
            for w in search.get("training", {}).get("windows", [])
            if isinstance(w, list) and len(w) == 3
        )
        lines += [
            "The search that chose them, on the training steps"
            + (f" ({training})" if training else "")
            + ", hot at ε = 1e-9: each solver's defaults against its best candidate "
            "(most successes, then the smallest median). A solver keeps its defaults "
            "unless a candidate is as reliable and at least "
            f"{100 * MARGIN:.0f} % faster; only the solvers with chosen options have "
            "`tuned` rows above.",
            "",
            markdown_table(searched, "Search on training steps (qpbench tune)", index=False),
            "",
        ]
    return "\n".join(lines)
