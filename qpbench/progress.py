"""Progress bars: tqdm on a terminal, one plain line per stage elsewhere.

A tqdm bar redraws itself with carriage returns, which in a log file or a CI
transcript become one long line of fragments. :func:`progress_bar` gives a tqdm
bar when standard error is a terminal and otherwise a :class:`LineBar`, which
counts silently and writes one line when it closes (``closed loop: 12/12 runs in
34 s``). Both take the same calls (``update``, ``set_postfix_str``, ``close``,
iteration, ``with``).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any

logger = logging.getLogger(__name__)


class LineBar:
    """A progress counter that writes one line to standard error when it closes.

    Parameters
    ----------
    iterable
        Iterated through, counting each item (optional).
    total
        The expected count (optional).
    desc
        What is counted, e.g. ``"qpbench solve"``.
    unit
        The unit of one item, e.g. ``"solve"``.
    leave
        Write the line at all (tqdm's ``leave=False`` bars are inner ones: no line).
    disable
        Count nothing and write nothing.
    """

    def __init__(
        self,
        iterable: Iterable[Any] | None = None,
        total: float | None = None,
        desc: str = "",
        unit: str = "it",
        leave: bool = True,
        disable: bool = False,
        **_: Any,
    ) -> None:
        self.iterable = iterable
        self.total = total
        self.desc = desc
        self.unit = unit
        self.leave = leave
        self.disable = disable
        self.n = 0
        self.start = time.monotonic()
        self.closed = False

    def __iter__(self) -> Iterator[Any]:
        for item in self.iterable or ():
            yield item
            self.update(1)
        self.close()  # as tqdm does at the end of its iterable

    def __enter__(self) -> LineBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: float = 1) -> None:
        """Count ``n`` more items."""
        self.n += int(n)

    def reset(self, total: float | None = None) -> None:
        """Start counting again (the clock too), optionally with a new total."""
        self.n, self.start = 0, time.monotonic()
        if total is not None:
            self.total = total

    def set_postfix_str(self, *_: Any, **__: Any) -> None:
        """Ignored: nothing is redrawn."""

    def set_description(self, *_: Any, **__: Any) -> None:
        """Ignored: nothing is redrawn."""

    def close(self) -> None:
        """Write the line (once)."""
        if self.closed:
            return
        self.closed = True
        if self.disable or not self.leave:
            return
        of = f"/{int(self.total)}" if self.total is not None else ""
        seconds = time.monotonic() - self.start
        sys.stderr.write(f"{self.desc}: {self.n}{of} {self.unit}s in {seconds:.0f} s\n")
        sys.stderr.flush()


def progress_bar(
    iterable: Iterable[Any] | None = None, *, disable: bool | None = False, **kwargs: Any
) -> Any:
    """A tqdm bar on a terminal, else a :class:`LineBar`; tqdm's arguments.

    Off a terminal, ``disable=None`` (tqdm's "only on a terminal") still gives the
    one line; ``disable=True`` gives nothing anywhere.
    """
    if not sys.stderr.isatty():
        return LineBar(iterable, disable=bool(disable) if disable is not None else False, **kwargs)
    from tqdm import tqdm

    return tqdm(iterable, disable=disable, **kwargs)
