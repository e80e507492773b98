"""The figures section: which records and tables feed which figure, and captions."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import pandas as pd
from matplotlib.figure import Figure

from qpbench.errors import one_line
from qpbench.model.robot import PANDA
from qpbench.procs import run_child
from qpbench.report import figures
from qpbench.report.fig7 import GAMMAS, Fig7, Reading
from qpbench.report.figures.style import (
    ACTUAL_COLOR,
    SCHEME_COLORS,
    config_style,
    linestyle_name,
)
from qpbench.report.inputs import CONFIG_ORDER, LEVELS, PAPER_CONFIGS, Inputs, config_key
from qpbench.report.sections import SCHEMES
from qpbench.report.stats import (
    add_effective_runtime,
    families,
    family_key,
    has_reference,
    solver_stats,
)

logger = logging.getLogger(__name__)


#: Figures drawn at once by forked processes, at the most (one per core).
DRAW_PROCESSES = min(2, os.cpu_count() or 1)
#: Fewer pending figures than this are drawn in this process.
FORK_FROM = 4

#: A figure to draw: its index in ``parts``, name, caption and builder.
_Job = tuple[int, str, str, Callable[[], Figure]]


def _draw(jobs: list[_Job], out: Path) -> dict[str, str]:
    """Draw and save ``jobs``; return the error of each figure that failed, by name."""
    errors: dict[str, str] = {}
    for _, name, _, build in jobs:
        try:
            figures.save(build(), out / "figures" / f"{name}.png")
        except Exception as exc:  # a figure must not take the whole report down
            # one line (a full disk fails every figure: no traceback for each)
            errors[name] = one_line(f"{type(exc).__name__}: {exc}")
            logger.warning("figure %s could not be drawn: %s", name, errors[name])
            logger.debug("figure %s", name, exc_info=True)
    return errors


def _draw_in_child(jobs: list[_Job], out: Path, errors_file: Path, counter: Any) -> None:
    """Draw the next job not taken yet until none is left (a shared counter balances)."""
    errors: dict[str, str] = {}
    done: list[str] = []
    while True:
        with counter.get_lock():
            i = counter.value
            counter.value += 1
        if i >= len(jobs):
            break
        errors.update(_draw([jobs[i]], out))
        done.append(jobs[i][1])
    try:
        errors_file.write_text(json.dumps({"errors": errors, "done": done}))
    except OSError:  # a full disk: the parent marks these figures as not drawn
        os._exit(1)


def _draw_forked(jobs: list[_Job], out: Path) -> dict[str, str]:
    """:func:`_draw` over :data:`DRAW_PROCESSES` forked processes (no pickling), each
    taking the next figure not taken yet.

    Drawing is the report's slowest part and is not timed: every core may do it.
    A process that dies leaves its figures marked as not drawn.
    """
    context = multiprocessing.get_context("fork")
    counter = context.Value("i", 0)
    errors: dict[str, str] = {}
    done: set[str] = set()
    with tempfile.TemporaryDirectory(prefix="qpbench-figures-") as scratch:
        children = []
        for i in range(DRAW_PROCESSES):
            errors_file = Path(scratch) / f"errors-{i}.json"
            args = (jobs, out, errors_file, counter)
            # run_child: a child's error (a full disk) is one line, not a traceback
            child = context.Process(target=run_child, args=(_draw_in_child, None, *args))
            child.start()
            children.append((child, errors_file))
        for child, errors_file in children:
            child.join()
            if child.exitcode == 0 and errors_file.exists():
                report = json.loads(errors_file.read_text())
                errors.update(report["errors"])
                done.update(report["done"])
    for _, name, _, _ in jobs:
        if name not in done and name not in errors:
            errors[name] = "its drawing process died"
    return errors


@dataclass
class FigureWriter:
    """Writes figures under ``out/figures`` and collects their Markdown.

    :meth:`add` only queues a figure; :meth:`flush` draws the queued ones (over
    the cores, in forked processes, when there are several) and fills in their
    Markdown. Read ``parts`` after :meth:`flush`.
    """

    out: Path
    parts: list[str] = field(default_factory=list)
    _pending: list[_Job] = field(default_factory=list)

    def add(self, name: str, caption: str, build: Callable[[], Figure]) -> None:
        """Queue one figure; a failure to draw is noted in its place, not raised."""
        self.parts.append("")  # its Markdown, once drawn
        self._pending.append((len(self.parts) - 1, name, caption, build))

    def flush(self) -> None:
        """Draw the queued figures and put their Markdown (or why not) in ``parts``."""
        jobs, self._pending = self._pending, []
        if not jobs:
            return
        (self.out / "figures").mkdir(parents=True, exist_ok=True)
        forked = len(jobs) >= FORK_FROM and DRAW_PROCESSES > 1
        errors = _draw_forked(jobs, self.out) if forked else _draw(jobs, self.out)
        for index, name, caption, _ in jobs:
            if name in errors:
                self.parts[index] = f"- Figure `{name}` could not be drawn: {errors[name]}\n"
            else:
                self.parts[index] = f"![{name}](figures/{name}.png)\n\n*{caption}*\n"

    def note(self, text: str) -> None:
        """A line saying what was skipped."""
        self.parts.append(f"- {text}\n")


def _shown(config: str) -> str:
    return f"loop config `{config}`" + (
        "" if config == PAPER_CONFIGS[0] else f" (`{PAPER_CONFIGS[0]}` record absent)"
    )


def _dnn_caption(
    scenario: str, dnn: dict[str, pd.DataFrame], inputs: Inputs, reading: Reading
) -> str:
    """Fig. 7's caption, saying what is drawn (fallback ticks only if there are any)."""
    rows = ", ".join(
        f"`{c}` γ = {GAMMAS[reading.configs.index(c)]}, {linestyle_name(config_style(c).linestyle)}"
        for c in dnn
    )
    reference = inputs.record(scenario, "reference")
    third = "; no `reference` record, so no distance panel"
    if reference is not None:
        third = (
            "; right: distance of the end-effector from the `reference` run's, "
            "‖f(θ) − f_ref‖ [m] (below 1e-12 m drawn at 1e-12), which tells the settings "
            "apart where the errors look alike"
        )
        far = max(float(figures.path_distance(r, reference).max(initial=0.0)) for r in dnn.values())
        if far <= 1e-9:
            third += (
                f". Here every row stays within {far:.1g} m of the reference run (while no "
                "inequality of (10) is active, the DNN's output at z = 0 is already the "
                "solution, whatever γ)"
            )
    fallbacks = sum(
        int((r["fallback"] != "").sum()) for r in dnn.values() if "fallback" in r.columns
    )
    ticks = (
        f"; {fallbacks} fallback steps are ticked on the error (orange: relaxed, red: brake)"
        if fallbacks
        else "; no step fell back"
    )
    t_d = inputs.disturbance_time(scenario)
    dist = f", disturbance at t = {t_d:g} s (red dotted)" if t_d is not None else ""
    return (
        f"Fig. 7: `{scenario}` with the DNN solver in real-time mode, {reading.label}, one "
        f"row per γ ({rows}){dist}. Left: top view, desired dashed black; "
        f"middle: tracking error, grey dashed 1e-3 m{third}{ticks}."
    )


def _dnn_build(
    scenario: str, dnn: dict[str, pd.DataFrame], inputs: Inputs, reading: Reading
) -> Figure:
    return figures.dnn_figure(
        dnn,
        f"Fig. 7 — DNN in the loop, {scenario}, {reading.label}",
        inputs.record(scenario, "reference"),
        inputs.disturbance_time(scenario),
        {c: f"{c} [{reading.key}]" for c in dnn},
    )


def _fig7(inputs: Inputs, w: FigureWriter, scenario: str, name: str) -> None:
    """Fig. 7 of ``scenario``: the reading that shows the paper's pattern as ``name``,
    the other as ``name_<reading>``, then the table of the four runs and the verdict."""
    fig7 = Fig7.measure(inputs, scenario)
    shown = fig7.shown()
    if not shown:
        w.note(f"Fig. 7: no DNN real-time record of `{scenario}`; skipped.")
        return
    for i, reading in enumerate(shown):
        dnn = {c: r for c in reading.configs if (r := inputs.record(scenario, c)) is not None}
        if not dnn:
            continue
        w.add(
            name if i == 0 else f"{name}_{reading.key}",
            _dnn_caption(scenario, dnn, inputs, reading),
            partial(_dnn_build, scenario, dnn, inputs, reading),
        )
    w.parts.append(fig7.table() + "\n" + fig7.sentence() + "\n")


def paper_figures(inputs: Inputs, w: FigureWriter) -> None:
    """Figs. 1, 2, 3, 7, 8 and 9-10 from the loop records."""
    robot = PANDA
    for scenario, fig_no in (("fig1", "1"), ("fig8", "8")):
        config, rec = inputs.pick(scenario)
        if not config:
            w.note(f"Fig. {fig_no}: no record of `{scenario}`; skipped.")
            continue
        t_d = inputs.disturbance_time(scenario)
        extra = f", disturbance at t = {t_d:g} s (red)" if t_d is not None else ""
        w.add(
            f"fig{fig_no}_{scenario}",
            f"Fig. {fig_no}: `{scenario}`, {_shown(config)}{extra}. (a) top view, desired "
            "dashed; (b) arm configurations; (c) tracking error; (d)-(f) joint angles, "
            "velocities and accelerations, limits dashed.",
            lambda rec=rec, s=scenario, c=config, t=t_d, f=fig_no: figures.arm_figure(
                rec, robot, f"Fig. {f} — {s} ({c})", t
            ),
        )
    config, rec = inputs.pick("fig2")
    if config:
        w.add(
            "fig2",
            f"Fig. 2: `fig2` (R1 = 0), {_shown(config)}: joint angles and velocities, "
            "limits dashed.",
            lambda: figures.joint_figure(rec, robot, f"Fig. 2 — fig2, R1 = 0 ({config})"),
        )
    else:
        w.note("Fig. 2: no record of `fig2`; skipped.")
    errs: dict[str, pd.DataFrame] = {}
    labels = {"fig1": "fig1 (Q=100, N=5)", "fig3a": "fig3a (Q=20000)", "fig3b": "fig3b (N=Nu=2)"}
    used = []
    for scenario, label in labels.items():
        config, rec = inputs.pick(scenario)
        if config:
            errs[f"{label}, {config}"] = rec
            used.append(scenario)
    if {"fig3a", "fig3b"} & set(used):
        w.add(
            "fig3",
            "Fig. 3: tracking errors of `fig3a` and `fig3b` beside `fig1` (config in each "
            "panel title); dashed grey line: 1e-3 m.",
            lambda: figures.error_figure(errs, "Fig. 3 — tracking errors"),
        )
    else:
        w.note("Fig. 3: no record of `fig3a` or `fig3b`; skipped.")
    for scenario, name in (("fig1", "fig7_dnn"), ("fig8", "fig7_dnn_fig8")):
        _fig7(inputs, w, scenario, name)
    for scheme, fig_no in (("mvn", "9"), ("man", "10")):
        scenario = f"fig8-{scheme}"
        config, rec = inputs.pick(scenario, (*PAPER_CONFIGS, *CONFIG_ORDER))
        if not config:
            w.note(f"Fig. {fig_no}: no record of `{scenario}`; skipped.")
            continue
        t_d = inputs.disturbance_time(scenario)
        name = SCHEMES[scheme][0]
        if scheme == "man":  # Fig. 10 has the six panels of Fig. 1
            caption = (
                f"Fig. {fig_no} style: {name} on `{scenario}`, loop config `{config}`, under the "
                "disturbance (red): top view, arm, tracking error, joint angles, velocities "
                "and accelerations with limits dashed."
            )
            title = f"Fig. {fig_no} — {name}, {scenario} ({config})"
            build = partial(figures.arm_figure, rec, robot, title, t_d)
        else:
            caption = (
                f"Fig. {fig_no} style: {name} on `{scenario}`, loop config `{config}`, under the "
                "disturbance (red): top view, tracking error, joint angles and velocities with "
                "limits dashed."
            )
            title = f"Fig. {fig_no} — {name}, {scenario}"
            label = f"{name}, {config}"
            build = partial(
                figures.scheme_figure,
                {label: rec},
                robot,
                title,
                t_d,
                {label: SCHEME_COLORS[scheme]},
            )
        w.add(f"fig{fig_no}_{scheme}", caption, build)
    schemes = {}
    scheme_colors = {}
    for scheme, (name, *_) in SCHEMES.items():
        scenario = "fig8" if scheme == "rhc" else f"fig8-{scheme}"
        config, rec = inputs.pick(scenario, (*PAPER_CONFIGS, *CONFIG_ORDER))
        if config:
            label = f"{name} ({scenario}, {config})"
            schemes[label] = rec
            scheme_colors[label] = SCHEME_COLORS.get(scheme, ACTUAL_COLOR)
    if len(schemes) > 1:
        t_d = inputs.disturbance_time("fig8")
        w.add(
            "schemes_fig8_error",
            "Tracking error of the schemes under the same disturbance (red), one line each: "
            "the computed counterpart of Table II's 'returns to the given trajectory'.",
            lambda: figures.overlay_error_figure(
                schemes, "Schemes under the disturbance", t_d, scheme_colors
            ),
        )


#: Solvers drawn per runtime-by-step figure (the fastest; all are in the tables).
SHOWN_SOLVERS = 6
#: Settings level of the runtime-by-step figures, if present.
HEADLINE_LEVEL = "high"


def shown_solvers(df: pd.DataFrame, scenario: str, level: str) -> list[str]:
    """The :data:`SHOWN_SOLVERS` fastest solvers of ``scenario`` at ``level`` by shifted
    geometric mean (best start, instances with an accepted reference), and rnn."""
    rows = df[(df["scenario"] == scenario) & (df["settings"] == level)]
    rows = add_effective_runtime(rows[has_reference(rows)])
    if rows.empty:
        return sorted(df["solver"].unique())[:SHOWN_SOLVERS]
    stats = solver_stats(rows).reset_index().sort_values("shgeom")
    names = list(dict.fromkeys(stats["solver"]))[:SHOWN_SOLVERS]
    if "rnn" in set(stats["solver"]) and "rnn" not in names:
        names.append("rnn")
    return sorted(names)


def solver_figures(inputs: Inputs, w: FigureWriter) -> None:
    """Runtime per step, performance profile and residual distributions."""
    if inputs.loop is not None:
        for scenario in sorted(inputs.loop["scenario"].unique()):
            configs = sorted(
                inputs.loop.loc[inputs.loop.scenario == scenario, "config"], key=config_key
            )
            recs = {c: r for c in configs if (r := inputs.record(scenario, c)) is not None}
            if len(recs) < 2:
                continue
            absent = [c for c in configs if c not in recs]
            status = inputs.loop.set_index(["scenario", "config"])["status"]
            lost = ", ".join(f"`{c}` ({status.get((scenario, c), '?')})" for c in absent)
            t_d = inputs.disturbance_time(scenario)
            w.add(
                f"loop_runtime_{scenario}",
                f"Solver time per step along `{scenario}` in closed loop, one line per config in "
                "its solver's colour and marker (real-time variants dashed or dotted, the sparse "
                "scheme (9) dash-dotted); all "
                "solver calls of the step, fallbacks included."
                + (f" No record: {lost}." if lost else ""),
                lambda recs=recs, s=scenario, t=t_d: figures.loop_runtime_figure(
                    recs, f"Closed loop {s}: solver time per step", t
                ),
            )
    df = inputs.results
    if df is None:
        w.note("Instance figures: no `results.parquet`; skipped.")
        return
    levels = [lv for lv in LEVELS if lv in set(df["settings"])]
    order = sorted((str(s) for s in df["scenario"].unique()), key=family_key)
    headline = HEADLINE_LEVEL if HEADLINE_LEVEL in levels else levels[-1]
    for scenario in order:
        shown = shown_solvers(df, scenario, headline)
        w.add(
            f"runtime_by_step_{scenario}",
            f"Runtime of each stored instance of `{scenario}` by step at settings "
            f"`{headline}`, one panel per start, one colour and marker per solver: the "
            f"{len(shown)} fastest by shifted geometric mean ({', '.join(shown)}; every "
            "solver is in the tables); x = failure, drawn at its time limit; grey band: "
            "instance without an accepted reference. The stored steps are separate "
            "windows: each has its own stretch of the x axis, and a dotted line marks "
            "each break.",
            lambda s=scenario, names=shown: figures.instance_runtime_figure(
                df, headline, f"{s}: runtime by step, settings {headline}", s, names
            ),
        )
    if "start" in df and (df["start"] == "hot").any():
        is_hot = df["start"] == "hot"
        hot_levels = [lv for lv in levels if (is_hot & (df["settings"] == lv)).any()]
        for scenario in order:
            if not (is_hot & (df["scenario"] == scenario)).any():
                continue
            w.add(
                f"hot_runtime_{scenario}",
                f"Hot step time (session update + solve) of each solver along `{scenario}`, "
                "one colour and marker per solver, one panel per settings level; dashed black: "
                "the sampling interval τ, the deadline of a step; x = no answer, drawn at the "
                "time limit.",
                lambda s=scenario, lv=hot_levels: figures.hot_runtime_figure(
                    df, s, lv, f"{s}: hot step time vs the deadline τ"
                ),
            )
    feasible = df[has_reference(df)]
    fams = families(df)
    n_out = int(df["instance"].nunique() - feasible["instance"].nunique())
    left_out = (
        f" The {n_out} instances without an accepted reference are left out." if n_out else ""
    )
    if fams:
        for fam in fams:
            w.add(
                f"performance_profile_{fam}",
                f"Performance profile of `{fam}`: share of instances solved (success at the "
                "level's ε) within time t; one panel per settings level; solid cold, dashed "
                "warm, dotted hot." + left_out,
                lambda f=fam: figures.profile_figure(
                    feasible, levels, f"{f}: share of instances solved vs time", [f]
                ),
            )
        for level in levels:
            for fam in fams:
                w.add(
                    f"residuals_{level}_{fam}",
                    f"Distribution of the primal residual, dual residual and duality gap on "
                    f"`{fam}` at settings `{level}` (cold and warm pooled; boxes: quartiles, "
                    "whiskers: min-max; red dashed: ε)." + left_out,
                    lambda lv=level, f=fam: figures.residual_figure(
                        feasible, lv, f"{f}: residuals, settings {lv}", f
                    ),
                )
    else:
        w.note("Performance profile and residuals: no instance has an accepted reference.")
