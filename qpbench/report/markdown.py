"""Markdown helpers: titled tables and cell formatting."""

from __future__ import annotations

import logging
import math

import pandas as pd

logger = logging.getLogger(__name__)

#: A limit margin below this counts as a violation [rad, rad/s, rad/s²].
MARGIN_TOL = -1e-9


#: Cells that say "no value".
EMPTY_CELLS = ("—", "", "—/—/—", "nan")


def drop_empty_columns(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` without the columns in which no cell has a value (all in :data:`EMPTY_CELLS`)."""
    keep = [c for c in df.columns if not df[c].astype(str).str.strip().isin(EMPTY_CELLS).all()]
    return df[keep] if len(df) else df


def markdown_table(df: pd.DataFrame, title: str, index: bool = True) -> str:
    """A one-line bold title, then the table (``df.to_markdown``, which needs tabulate).

    Columns without any value are dropped.
    """
    body = drop_empty_columns(df).to_markdown(index=index, disable_numparse=True)
    return f"**{title}**\n\n{body}\n"


def number(v: object, fmt: str) -> str:
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "—"
    if math.isnan(x):
        return "—"
    if math.isinf(x):
        return "never"
    return format(x, fmt)


def eps_text(eps: float) -> str:
    """A tolerance as ``1e-9`` rather than ``1e-09``."""
    mantissa, _, exponent = f"{eps:.0e}".partition("e")
    return f"{mantissa}e{int(exponent)}"


def margin_cell(v: object) -> str:
    text = number(v, ".3g")
    try:
        bad = float(v) < MARGIN_TOL  # type: ignore[arg-type]
    except (TypeError, ValueError):
        bad = False
    return f"**{text} (violated)**" if bad else text
