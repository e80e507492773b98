"""Child processes that never outlive their parent.

Every helper process of qpbench (the dump's instance writer, the solve worker,
the closed-loop runs of ``qpbench loop``) calls :func:`die_with_parent` first
thing. However the parent ends (return, exception, SIGTERM, SIGKILL, the OOM
killer), the child then ends too, instead of living on under PID 1:

- on Linux, ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` makes the kernel kill the
  child when its parent dies;
- everywhere, a daemon thread polls :func:`os.getppid` and ends the process
  once the parent is gone (this also covers the moment between the fork and
  the ``prctl`` call, and systems without ``prctl``).

The child ignores SIGINT and SIGTERM: a Ctrl-C or a ``kill`` of the whole
process group reaches the parent as well, and the parent decides how to stop
(finish the files in flight, write the manifest, kill the child).

Processes that run solvers start with :func:`start_solver_child`, which also
sends their stdout to the null device (:func:`silence_stdout`).

No traceback of a child reaches the user: a child writing to a parent that is
gone dies of SIGPIPE quietly (the default action, restored by
:func:`die_with_parent`), and :func:`run_child` ends a child's work on any other
error with one line (sent to the parent, or on stderr) and exit status 1.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

logger = logging.getLogger(__name__)

#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1
#: Seconds between two looks at the parent's PID [s].
POLL_SECONDS = 0.5


def _set_pdeathsig(sig: int) -> bool:
    """Ask the Linux kernel to send ``sig`` to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _parent_pid() -> int:
    """PID of the process that started this one (as multiprocessing recorded it)."""
    parent = multiprocessing.parent_process()
    if parent is not None and parent.pid is not None:
        return int(parent.pid)
    return os.getppid()


def _watch(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        threading.Event().wait(POLL_SECONDS)


def run_child(target: Callable[..., object], report: Any, *args: object) -> None:
    """Run ``target(*args)`` as the whole work of a child process, with no traceback.

    A lost parent (``BrokenPipeError``, ``ConnectionResetError``, ``EOFError``)
    or an interruption (a signal to the process group) ends the child quietly;
    any other error (a full disk, a bug) with one line, ``Type: message``, sent
    through ``report`` (a :class:`multiprocessing.connection.Connection`) if
    given, else printed on stderr. Either way the exit status is 1.
    """
    try:
        target(*args)
    except (BrokenPipeError, ConnectionResetError, EOFError, KeyboardInterrupt):
        os._exit(1)  # the parent is gone, or stops the run (a signal to the group)
    except Exception as exc:
        line = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        with contextlib.suppress(Exception):
            if report is not None:
                report.send(line)
            else:
                print(f"qpbench: child process {os.getpid()}: {line}", file=sys.stderr, flush=True)
        os._exit(1)


def die_with_parent(parent: int | None = None, ignore_signals: bool = True) -> None:
    """Make this (child) process end when its parent process ends.

    Parameters
    ----------
    parent
        PID of the parent (default: the process that started this one).
    ignore_signals
        Ignore SIGINT and SIGTERM, leaving the stopping to the parent.
    """
    parent = _parent_pid() if parent is None else parent
    # A write to a parent that is gone: die quietly, not with a BrokenPipeError.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    if ignore_signals:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _set_pdeathsig(signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the prctl call
        os._exit(1)
    watcher = threading.Thread(target=_watch, args=(parent,), name="qpbench-watch", daemon=True)
    watcher.start()


def silence_stdout() -> None:
    """Send this process's file descriptor 1 to the null device.

    For solver subprocesses: some solvers' C code prints to stdout (qpalm's
    factorization, for instance, writes ``LADEL ERROR`` when a matrix is not of
    full rank), which would break into the parent's progress bar. Outcomes
    travel by pipe and errors by stderr, so nothing is lost.
    """
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
    finally:
        os.close(devnull)


def start_solver_child() -> None:
    """Start-up of a process that runs solvers: :func:`die_with_parent`, then
    :func:`silence_stdout` (the solve worker, the closed-loop runs)."""
    die_with_parent()  # ignores SIGINT and SIGTERM: the parent decides when to stop
    silence_stdout()  # solvers' C printouts would break into the progress bar


def close_fds(*handles: object) -> None:
    """Close inherited connection or file objects that this process must not hold.

    A forked child inherits the parent's end of every pipe; holding it, the
    child would never see end-of-file when the parent goes away.
    """
    for handle in handles:
        close = getattr(handle, "close", None)
        if close is None:
            continue
        try:
            close()
        except OSError:
            logger.debug("could not close an inherited handle", exc_info=True)
