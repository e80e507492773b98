"""Progress bars: tqdm on a terminal, nothing but the stage lines elsewhere.

A tqdm bar redraws itself with carriage returns, which in a log file or a CI
transcript become one long line of fragments. :func:`progress_bar` gives a tqdm
bar when standard error is a terminal and otherwise a :class:`QuietBar`, which
only counts: every command already prints one line per stage (``qpbench solve
done in 24.3 s: ...``, ``[2/4] solving instances``), so a log gets exactly those
lines and no carriage return. Both bars take the same calls (``update``,
``reset``, ``set_postfix_str``, ``close``, iteration, ``with``).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable, Iterator
from typing import Any

logger = logging.getLogger(__name__)


class QuietBar:
    """A progress counter that writes nothing (standard error is not a terminal).

    Parameters
    ----------
    iterable
        Iterated through, counting each item (optional).
    total
        The expected count (optional).
    """

    def __init__(
        self, iterable: Iterable[Any] | None = None, total: float | None = None, **_: Any
    ) -> None:
        self.iterable = iterable
        self.total = total
        self.n = 0

    def __iter__(self) -> Iterator[Any]:
        for item in self.iterable or ():
            yield item
            self.n += 1

    def __enter__(self) -> QuietBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: float = 1) -> None:
        """Count ``n`` more items."""
        self.n += int(n)

    def reset(self, total: float | None = None) -> None:
        """Start counting again, optionally with a new total."""
        self.n = 0
        if total is not None:
            self.total = total

    def set_postfix_str(self, *_: Any, **__: Any) -> None:
        """Ignored: nothing is drawn."""

    def set_description(self, *_: Any, **__: Any) -> None:
        """Ignored: nothing is drawn."""

    def close(self) -> None:
        """Nothing to release."""


def progress_bar(iterable: Iterable[Any] | None = None, **kwargs: Any) -> Any:
    """A tqdm bar (tqdm's arguments) on a terminal, else a :class:`QuietBar`."""
    if not sys.stderr.isatty():
        return QuietBar(iterable, **kwargs)
    from tqdm import tqdm

    return tqdm(iterable, **kwargs)
