"""SIGINT and SIGTERM at any moment of a command: exit status 130, no traceback.

From the import of the command line on, both signals are noted
(:func:`note_only`). While a command runs, the first one raises
:class:`KeyboardInterrupt`, which the command turns into a clean stop
(:func:`interrupting`); later ones are only noted, so that they cannot cut
short the cleanup that writes the manifest or the results table. Once the
command has returned, :func:`exit_process` runs the exit handlers (tqdm's,
multiprocessing's, temporary folders') with the signals only noted and ends the
process, with status 130 if a signal came at any moment: the interpreter's
own shutdown, which restores the default handlers (death by SIGTERM, status
143), never runs.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import signal
import sys

from qpbench.errors import EXIT_INTERRUPTED

logger = logging.getLogger(__name__)

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Signals received since the command line started (numbers).
received: list[int] = []


def _note(signum: int, frame: object) -> None:
    received.append(signum)


#: Delay [s] before a deferred KeyboardInterrupt is raised (see _raise_once).
_RETRY = 1e-3
#: The SIGALRM handler before a deferral installed its own (restored by restore()).
_alarm_saved: list[object] = []


def _unraisable(frame: object) -> bool:
    """True if an exception raised in ``frame`` would be printed and dropped.

    A signal handler runs in whatever Python frame was executing, and a
    weakref callback's exception is only reported ("Exception ignored in
    ...") and lost: importlib's module-lock callback (``cb`` in
    ``_get_module_lock``) runs during every import.
    """
    depth = 0
    while frame is not None and depth < 8:
        code = frame.f_code  # type: ignore[attr-defined]
        if code.co_name == "cb" and code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back  # type: ignore[attr-defined]
        depth += 1
    return False


def _raise_deferred(signum: int, frame: object) -> None:
    """SIGALRM: raise the KeyboardInterrupt of a signal that came in a callback
    (unless the handlers have changed since: the cleanup only notes signals)."""
    if signal.getsignal(signal.SIGINT) is not _raise_once:
        return
    if _unraisable(frame):
        signal.setitimer(signal.ITIMER_REAL, _RETRY)
        return
    raise KeyboardInterrupt


def _raise_once(signum: int, frame: object) -> None:
    first = not received
    received.append(signum)
    if first:
        if _unraisable(frame):
            # raised here it would be lost: raise it a moment later, outside
            if not _alarm_saved:
                _alarm_saved.append(signal.getsignal(signal.SIGALRM))
            signal.signal(signal.SIGALRM, _raise_deferred)
            signal.setitimer(signal.ITIMER_REAL, _RETRY)
            return
        raise KeyboardInterrupt


def _install(handler: object) -> None:
    with contextlib.suppress(ValueError):  # not in the main thread
        for sig in _SIGNALS:
            signal.signal(sig, handler)  # type: ignore[arg-type]


def save() -> dict[int, object]:
    """The current handlers, and a fresh record (a call of the command line from Python)."""
    received.clear()
    return {sig: signal.getsignal(sig) for sig in _SIGNALS}


def restore(saved: dict[int, object]) -> None:
    """Give back the handlers of :func:`save`."""
    with contextlib.suppress(ValueError, TypeError):  # not in the main thread
        for sig, handler in saved.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        if _alarm_saved:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, _alarm_saved.pop())  # type: ignore[arg-type]
    received.clear()


def note_only() -> None:
    """From now on, SIGINT and SIGTERM are only noted."""
    _install(_note)


def interrupting() -> None:
    """From now on, the first SIGINT or SIGTERM raises :class:`KeyboardInterrupt`.

    One that comes while importlib runs a weakref callback, where a raised
    exception would be printed and dropped, is raised 1 ms later instead.
    """
    _install(_raise_once)


def exit_process(status: int) -> None:
    """End the process with ``status`` (130 if a signal came), after the exit handlers."""
    note_only()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(Exception):
        atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(EXIT_INTERRUPTED if received else status)
