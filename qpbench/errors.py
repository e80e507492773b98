"""Errors raised on bad input; the CLI turns each into one line and exit status 2."""

from __future__ import annotations

from pathlib import Path

#: Exit statuses of every command (the README's table).
EXIT_OK = 0
#: Nothing could be run (no requested solver installed), or closed-loop runs failed.
EXIT_FAILED = 1
#: Bad input: one line on stderr names the file or the option and the reason.
EXIT_BAD_INPUT = 2
#: Interrupted (Ctrl-C or SIGTERM); everything finished before is kept.
EXIT_INTERRUPTED = 130


class QPBenchError(Exception):
    """Base class of the errors that mean "bad input", not "bug"."""

    #: The exit status the CLI gives this error.
    exit_status = EXIT_BAD_INPUT


class RunError(QPBenchError):
    """The run itself failed, not a solver: a worker that cannot start, a lost cluster.

    None of the rows it was computing are stored, so a rerun computes them; the CLI
    prints one line and exits with status 1.
    """

    exit_status = EXIT_FAILED


class ScenarioError(QPBenchError):
    """A scenario file is unreadable or has an invalid field.

    Parameters
    ----------
    path
        The scenario file.
    field
        Dotted name of the offending field, e.g. ``"disturbance.delta"``.
    reason
        What is wrong with it.
    """

    def __init__(self, path: Path | str, field: str, reason: str) -> None:
        self.path = Path(path)
        self.field = field
        self.reason = one_line(reason)
        super().__init__(f"{self.path}: field {_printable(field)}: {self.reason}")


def _printable(text: str, limit: int = 60) -> str:
    """``'text'``, or its escaped repr if it holds control characters, cut to ``limit``.

    A message is one line, whatever key a file has.
    """
    shown = f"'{text}'" if text.isprintable() else repr(text)
    return shown if len(shown) <= limit else shown[: limit - 4] + "...'"


class InstanceError(QPBenchError):
    """An instance file is corrupt, truncated or inconsistent.

    Parameters
    ----------
    path
        The instance file.
    reason
        What is wrong with it.
    """

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = Path(path)
        self.reason = one_line(reason)
        super().__init__(f"{self.path}: {self.reason}")


def one_line(text: str, limit: int = 300) -> str:
    """``text`` on one line (every line break a space), cut to ``limit`` characters.

    Library messages may quote whole headers of a corrupt file.
    """
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."
