"""The report's opening: "Which solver for a τ loop", in plain sentences.

One sentence per instance family, from the hot rows (each step in order through one
solver session, as an MPC loop runs it) at the headline level: the solver with the
fewest deadline misses at the family's sampling interval τ (success ≥
:data:`~qpbench.report.stats.MIN_SUCCESS`, then the lowest p99 step time), its misses
and worst step, and the runner-up; then one sentence on the RNN against the best
other solver. The ranking is :func:`~qpbench.report.mpc.mpc_best`; the details
follow in the report. Then the strongest peer (best solver other than the RNN) at
each τ, pooled over the families sampled at that τ, with what tuning did for it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import pandas as pd

from qpbench.report.levels import level_order, level_tolerances
from qpbench.report.markdown import eps_text
from qpbench.report.mpc import HEADLINE_LEVEL, deadline_stats, rank_for_loop
from qpbench.report.stats import MIN_SUCCESS, family_key
from qpbench.report.tuned import searched_solvers, tuned_options
from qpbench.solvers.settings import TUNED

logger = logging.getLogger(__name__)

#: The solver whose standing the last sentence gives.
FOCUS = "rnn"


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3g} ms"


def _misses(r: pd.Series) -> str:
    if math.isnan(r["miss_share"]):
        return "deadline misses unknown (no τ: give `--tau`)"
    if int(r["misses"]) == 0:
        return f"no deadline missed in {int(r['steps'])} steps"
    return (
        f"{int(r['misses'])} of {int(r['steps'])} deadlines missed ({100 * r['miss_share']:.1f} %)"
    )


def _head(family: str, rows: pd.DataFrame, level: str, eps: float | None) -> str:
    tau = rows["tau"].dropna()
    tau_text = f"τ = {_ms(float(tau.iloc[0]))}" if len(tau) else "no τ"
    level_text = f"`{level}`" + (f": ε = {eps_text(eps)}" if eps else "")
    return f"**`{family}`** ({tau_text}, {level_text})"


@dataclass
class LoopEvidence:
    """The hot rows and their deadline statistics at the headline level, computed once.

    Attributes
    ----------
    hot : the ``hot`` rows of the results.
    level : the headline level (``high`` if present, else the last level).
    stats : :func:`~qpbench.report.mpc.deadline_stats` rows at ``level``.
    ranked : the eligible ones, best first per family (:func:`~qpbench.report.mpc.mpc_best`).
    """

    hot: pd.DataFrame
    level: str
    stats: pd.DataFrame
    ranked: pd.DataFrame

    @classmethod
    def of(cls, df: pd.DataFrame) -> LoopEvidence | None:
        """From the results table; None without hot rows."""
        hot = df[df["start"] == "hot"] if "start" in df else df.iloc[:0]
        if hot.empty:
            return None
        levels = level_order(hot)
        level = HEADLINE_LEVEL if HEADLINE_LEVEL in levels else levels[-1]
        every = deadline_stats(hot)
        return cls(hot, level, every[every["settings"] == level], rank_for_loop(every, level))


def family_sentences(df: pd.DataFrame, ev: LoopEvidence) -> tuple[list[str], str]:
    """One sentence per family with hot rows, and the sentence on :data:`FOCUS`."""
    level, stats, ranked = ev.level, ev.stats, ev.ranked
    eps = level_tolerances(df).get(level)
    sentences, focus = [], []
    for family in sorted(stats["scenario"].unique(), key=family_key):
        rows = stats[stats["scenario"] == family]
        head = _head(family, rows, level, eps)
        best = ranked[ranked["scenario"] == family]
        infeasible = int(rows["infeasible_steps"].max())
        steps = int(rows["steps"].max())
        why = (
            f"; {infeasible} of its {steps} steps are infeasible by design (the right "
            'answer there is "not found", and the loop falls back)'
            if infeasible
            else ""
        )
        if best.empty:
            sentences.append(
                f"{head}: no solver succeeds on {100 * MIN_SUCCESS:.0f} % of the feasible "
                f"steps{why}."
            )
            continue
        first = best.iloc[0]
        worst = "without an answer" if first["worst_failed"] else _ms(first["worst"])
        text = f"{head}: use **{first['solver']}**, {_misses(first)}, worst step {worst}"
        if len(best) > 1:
            second = best.iloc[1]
            text += f"; runner-up {second['solver']}, {_misses(second)}"
        sentences.append(text + why + ".")
        mine = rows[rows["solver"] == FOCUS]
        peers = best[best["solver"] != FOCUS]
        if len(mine) and len(peers) and not math.isnan(mine.iloc[0]["miss_share"]):
            m, p = mine.iloc[0], peers.iloc[0]
            focus.append(
                f"`{family}` {100 * m['miss_share']:.1f} % against "
                f"{100 * p['miss_share']:.1f} % for {p['solver']}"
            )
    focus_text = (
        f"The RNN against the best other solver, deadline misses at `{level}`: "
        + "; ".join(focus)
        + "."
        if focus
        else ""
    )
    return sentences, focus_text


def peers_by_tau(ranked: pd.DataFrame, families: dict[str, float]) -> pd.DataFrame:
    """Per τ, the solvers other than :data:`FOCUS` that are eligible on every family at τ.

    ``ranked`` is :func:`~qpbench.report.mpc.mpc_best` (eligible rows only);
    ``families`` maps each family with hot rows to its τ [s]. Pooled over those
    families: ``misses`` and ``steps`` summed, ``p99`` and ``worst`` [s] the largest
    of the families'. Ordered per τ by miss share, then p99, then name.
    """
    out = []
    for tau in sorted({t for t in families.values() if not math.isnan(t)}):
        at_tau = sorted((f for f, t in families.items() if t == tau), key=family_key)
        rows = ranked[ranked["scenario"].isin(at_tau) & (ranked["solver"] != FOCUS)]
        for solver, mine in rows.groupby("solver"):
            if set(mine["scenario"]) != set(at_tau):
                continue  # not eligible on one of the families sampled at τ
            out.append(
                {
                    "tau": tau,
                    "families": at_tau,
                    "solver": solver,
                    "misses": float(mine["misses"].sum()),
                    "steps": int(mine["steps"].sum()),
                    "p99": float(mine["p99"].max()),
                    "worst": float(mine["worst"].max()),
                }
            )
    table = pd.DataFrame(out)
    if table.empty:
        return table
    table["miss_share"] = table["misses"] / table["steps"]
    return table.sort_values(["tau", "miss_share", "p99", "solver"]).reset_index(drop=True)


def _tuning_text(solver: str, hot: pd.DataFrame) -> str:
    """What ``qpbench tune`` did for ``solver``, with its held-out deadline misses."""
    base = solver.removesuffix("-sparse")
    chosen = tuned_options()
    if base in chosen and solver == base:
        tuned = hot[(hot["solver"] == solver) & (hot["settings"] == TUNED)]
        opts = ", ".join(f"{k} = {v}" for k, v in chosen[base].items())
        if tuned.empty:
            return f"tuned options ({opts}) not run here"
        same = hot[
            (hot["solver"] == solver)
            & (hot["settings"] == HEADLINE_LEVEL)
            & hot["instance"].isin(tuned["instance"])
        ]
        t_stats = deadline_stats(tuned)
        h_stats = deadline_stats(same)
        if t_stats.empty or h_stats.empty:
            return f"tuned options ({opts})"
        t_miss, h_miss = t_stats["misses"].sum(), h_stats["misses"].sum()
        return (
            f"tuned ({opts}): {int(t_miss)} misses on {len(tuned)} held-out steps, "
            f"against {int(h_miss)} at its defaults on the same steps"
        )
    if base in searched_solvers():
        return (
            "`qpbench tune` kept its defaults (no candidate as reliable and faster "
            "on the training steps)"
        )
    return "not searched by `qpbench tune` (no option of it trades speed against the result)"


def peer_sentences(ev: LoopEvidence) -> list[str]:
    """One sentence per τ: the strongest peer there, the next one and its tuning."""
    families = {f: float(r["tau"].max()) for f, r in ev.stats.groupby("scenario")}
    table = peers_by_tau(ev.ranked, families)
    hot = ev.hot
    sentences = []
    for tau, rows in table.groupby("tau", sort=True):
        first = rows.iloc[0]
        names = ", ".join(f"`{f}`" for f in first["families"])
        text = (
            f"τ = {_ms(tau)} ({names}): **{first['solver']}**, {_misses(first)}, "
            f"p99 step {_ms(first['p99'])}"
        )
        if len(rows) > 1:
            second = rows.iloc[1]
            text += f"; next {second['solver']}, {_misses(second)}"
        sentences.append(text + f"; {_tuning_text(str(first['solver']), hot)}.")
    return sentences


def section_answer(df: pd.DataFrame | None) -> str:
    """The opening section (Markdown)."""
    parts = ["## Which solver for a τ loop\n"]
    if df is None or not len(df):
        parts.append("No instance results: no loop verdict.\n")
        return "\n".join(parts)
    ev = LoopEvidence.of(df)
    if ev is None:
        parts.append("No `hot` rows (`qpbench solve --start hot`): no loop verdict.\n")
        return "\n".join(parts)
    sentences, focus = family_sentences(df, ev)
    parts.append(
        "Each family's steps in order through one solver session, warm-started from the "
        "previous step, as an MPC loop runs them; a deadline is missed when a step takes "
        "longer than τ or gives no answer. Best: fewest misses among the solvers that "
        f"succeed on ≥ {100 * MIN_SUCCESS:.0f} % of the feasible steps, then the lowest p99 "
        "step time.\n"
    )
    parts.append("\n".join(f"- {s}" for s in sentences) + "\n")
    if focus:
        parts.append(focus + "\n")
    peers = peer_sentences(ev)
    if peers:
        parts.append(
            "**Strongest peer at each τ** (the best solver other than the RNN, by the "
            "same ranking, its steps pooled over the families sampled at that τ; every "
            "session runs its solver as the solver's documentation recommends for a "
            "sequence of QPs, checked against native loops by "
            "`problems/bench_native_loops.py`):\n"
        )
        parts.append("\n".join(f"- {s}" for s in peers) + "\n")
    return "\n".join(parts)
