"""Figure creation and saving (Agg canvas, no pyplot), and every colour and marker.

All figures take their colours from here, so that a solver looks the same in
every figure:

- :data:`SOLVER_STYLES`: one colour and one marker per solver, from the Okabe-Ito
  palette (https://jfly.uni-koeln.de/color/), distinguishable with the common
  colour-vision deficiencies, extended with dark colours of Paul Tol's palettes
  (https://personal.sron.nl/~pault/) for the solvers beyond the seventh; the
  markers differ too, so no two solvers rely on colour alone;
- :func:`config_style`: a closed-loop config takes its solver's colour and
  marker; variants of one solver differ by line style (converged solid,
  real-time dashed, real-time at another γ dotted);
- :data:`JOINT_COLORS`: the seven joints (only in the joint-quantity panels);
- the fixed roles: desired path, disturbance, fallback steps, thresholds.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from qpbench.loop.compare import CONFIGS
from qpbench.solvers.settings import SOLVERS

logger = logging.getLogger(__name__)

#: Resolution of the PNG files [dots per inch].
DPI = 110


#: A Matplotlib line style: a name, or ``(offset, (on, off, ...))`` in points.
LineStyle = str | tuple[int, tuple[int, ...]]


@dataclass(frozen=True)
class Style:
    """How one solver or loop config is drawn.

    Attributes
    ----------
    color
        Matplotlib colour.
    marker
        Matplotlib marker.
    linestyle
        Line style (loop configs; solvers use ``-``, and ``--`` for warm starts).
    """

    color: str
    marker: str
    linestyle: LineStyle = "-"
    #: Marker face colour: None (filled in ``color``) or ``"none"`` (hollow: the solver
    #: on the sparse scheme (9), beside the same solver on (10)).
    face: str | None = None

    @property
    def markerface(self) -> str:
        """The marker face colour for ``Axes.plot(..., mfc=...)``."""
        return self.face or self.color

    def line(self) -> dict[str, LineStyle]:
        """Keyword arguments ``color``, ``marker``, ``linestyle`` for ``Axes.plot``."""
        return {"color": self.color, "marker": self.marker, "linestyle": self.linestyle}


#: Okabe-Ito colours (their yellow, too light for lines on white, is left out).
OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "bluish green": "#009E73",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
}

#: Solver -> style. ``reference`` is the reference chain used as a loop solver.
#: Text drawn over a heatmap cell (the sweep figures, viridis colour map).
HEATMAP_TEXT = "#FFFFFF"

SOLVER_STYLES: dict[str, Style] = {
    "rnn": Style(OKABE_ITO["vermillion"], "o"),
    "dnn": Style(OKABE_ITO["reddish purple"], "s"),
    "osqp": Style(OKABE_ITO["blue"], "^"),
    "clarabel": Style(OKABE_ITO["sky blue"], "v"),
    "proxqp": Style(OKABE_ITO["bluish green"], "D"),
    "piqp": Style(OKABE_ITO["orange"], "P"),
    "daqp": Style("#332288", "8"),  # Tol indigo
    "quadprog": Style("#999933", "h"),  # Tol olive
    "hpipm": Style("#882255", "<"),  # Tol wine
    "qpoases": Style("#44AA99", ">"),  # Tol teal
    "qpalm": Style("#AA4499", "p"),  # Tol purple
    "highs": Style("#997700", "d"),  # Tol dark yellow
    "reference": Style(OKABE_ITO["black"], "*"),
}

#: Styles for solvers not in :data:`SOLVER_STYLES` (a user's own), picked by name.
_OTHER_STYLES = (
    Style("#555555", "1"),
    Style("#777777", "2"),
    Style("#999999", "3"),
    Style("#BBBBBB", "4"),
)

#: Line style of a loop config's variant: converged (or a plain solver) solid.
CONFIG_LINESTYLES = {
    "rnn-realtime": "--",
    "dnn-realtime-g100": "--",
    "dnn-realtime-g5e4": ":",
    "dnn-rows-realtime-g100": "-.",
    "dnn-rows-realtime-g5e4": (0, (3, 1, 1, 1, 1, 1)),
}
#: Words for the line styles above, for captions.
LINESTYLE_NAMES = {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dash-dotted"}

#: Colours of the joints 1-7 (joint-quantity panels only, never a solver).
JOINT_COLORS = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#CC79A7",
    "#56B4E9",
    "#000000",
)

#: Schemes of Table II -> colour (scheme comparison figures).
SCHEME_COLORS = {"rhc": OKABE_ITO["vermillion"], "man": OKABE_ITO["blue"], "mvn": "#999933"}

#: The desired path r_d (black, dashed).
DESIRED_STYLE = {"color": "black", "linestyle": "--"}
#: The actual path f(θ) of a single record.
ACTUAL_COLOR = OKABE_ITO["blue"]
#: The start point of the path.
START_STYLE = {"color": OKABE_ITO["bluish green"], "marker": "o", "linestyle": "none"}
#: The disturbance instant (vertical line) and point (cross on the path).
DISTURBANCE_STYLE = {"color": OKABE_ITO["vermillion"], "linestyle": ":", "linewidth": 1.2}
DISTURBANCE_POINT = {"color": OKABE_ITO["vermillion"], "marker": "x", "linestyle": "none"}
#: Marker of a failed instance row (drawn at its time limit, in the solver's colour).
FAILURE_MARKER = "x"
#: Marker of a fallback step on a tracking-error axis.
FALLBACK_MARKER = "|"
#: Fallback steps on a tracking-error axis: kind -> colour.
FALLBACK_COLORS = {"relaxed": OKABE_ITO["orange"], "brake": OKABE_ITO["vermillion"]}
#: Horizontal reference lines (1e-3 m, tolerance ε).
THRESHOLD_STYLE = {"color": "0.5", "linestyle": "--", "linewidth": 0.8}
TOLERANCE_STYLE = {"color": OKABE_ITO["vermillion"], "linestyle": "--", "linewidth": 0.9}
#: Break of a compressed step axis (vertical line between two windows of steps).
BREAK_STYLE = {"color": "0.5", "linewidth": 0.9, "linestyle": (0, (1, 2))}
#: The deadline of a step, the sampling interval τ (horizontal line).
DEADLINE_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.0}
#: Background of instances without an accepted reference.
NO_REFERENCE_COLOR = "0.85"


#: Line style of each start of the instance figures (cold, warm, hot).
START_LINESTYLES: dict[str, LineStyle] = {"cold": "-", "warm": "--", "hot": ":"}


def legend_handles(solvers: list[str], starts: list[str]) -> list[Line2D]:
    """Legend entries: one per solver (its colour and marker), then one per start (its
    line style, in grey), so that every line style drawn is in the legend."""
    styles = {s: solver_style(s) for s in solvers}
    handles = [
        Line2D([], [], color=st.color, marker=st.marker, mfc=st.markerface, ms=4, label=s)
        for s, st in styles.items()
    ]
    handles += [
        Line2D([], [], color="0.3", ls=START_LINESTYLES[start], lw=1.2, label=start)
        for start in starts
    ]
    return handles


def solver_style(solver: str) -> Style:
    """The colour and marker of ``solver`` (a stable grey one for an unknown name)."""
    base = solver.removesuffix("-sparse")  # on the sparse form (9): its colour, hollow
    face = "none" if base != solver else None
    style = SOLVER_STYLES.get(solver) or SOLVER_STYLES.get(base)
    if style is not None:
        return Style(style.color, style.marker, style.linestyle, face)
    info = SOLVERS.get(base)  # a solver added to the registry with its own colour
    if info is not None and info.color is not None:
        return Style(info.color, info.marker or "o", face=face)
    return _OTHER_STYLES[zlib.crc32(solver.encode()) % len(_OTHER_STYLES)]


def config_solver(config: str) -> str:
    """The solver of a loop config (``rnn-realtime`` -> ``rnn``)."""
    if config in CONFIGS:
        return CONFIGS[config].solver
    return config.split("-", 1)[0]


def config_style(config: str) -> Style:
    """A loop config's style: its solver's colour and marker, its own line style.

    Real-time variants are dashed, configs on the sparse scheme (9) dash-dotted.
    """
    base = solver_style(config_solver(config))
    default = "--" if "realtime" in config else "-." if config.endswith("-sparse") else "-"
    linestyle = CONFIG_LINESTYLES.get(config, default)
    return Style(base.color, base.marker, linestyle)


def linestyle_name(linestyle: LineStyle) -> str:
    """A word for a line style, for captions (a dash tuple is the dash-dot-dot above)."""
    if isinstance(linestyle, str):
        return LINESTYLE_NAMES.get(linestyle, linestyle)
    return "dash-dot-dotted"


def pose_color(i: int, n: int) -> str:
    """Grey of arm pose ``i`` of ``n`` in a 3-D view, light (first) to dark (last)."""
    return str(0.75 - 0.6 * i / max(n - 1, 1))


def joint_color(j: int) -> str:
    """Colour of joint ``j`` (0-based)."""
    return JOINT_COLORS[j % len(JOINT_COLORS)]


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` × ``height`` inches on its own Agg canvas."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG to ``path`` (parents created), then release it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=DPI)
    finally:
        fig.clear()
    logger.debug("wrote %s", path)
    return path
