"""The command line's signal handling: a signal in an import's callback is not lost."""

from __future__ import annotations

import signal
import time
from types import SimpleNamespace

import pytest

from qpbench.cli import signals


def _frame(name: str, filename: str, back: object = None) -> SimpleNamespace:
    return SimpleNamespace(f_code=SimpleNamespace(co_name=name, co_filename=filename), f_back=back)


@pytest.fixture
def interrupting() -> object:
    saved = signals.save()
    signals.interrupting()
    yield
    signals.restore(saved)


def test_first_signal_raises_at_once(interrupting: object) -> None:
    with pytest.raises(KeyboardInterrupt):
        signals._raise_once(signal.SIGTERM, _frame("run", "qpbench/cli/main.py"))
    signals._raise_once(signal.SIGTERM, None)  # a second one is only noted
    assert signals.received == [signal.SIGTERM, signal.SIGTERM]


def test_signal_in_importlib_callback_is_raised_a_moment_later(interrupting: object) -> None:
    """Raised inside importlib's weakref callback it would be printed and dropped."""
    callback = _frame("cb", "<frozen importlib._bootstrap>", _frame("f", "x.py"))
    signals._raise_once(signal.SIGINT, _frame("helper", "y.py", callback))  # no raise here
    assert signals.received == [signal.SIGINT]
    with pytest.raises(KeyboardInterrupt):
        time.sleep(2.0)  # the deferred raise comes after about 1 ms


def test_deferred_raise_is_dropped_once_only_noting(interrupting: object) -> None:
    """After note_only() (the cleanup), a deferred raise does not fire."""
    signals._raise_once(signal.SIGINT, _frame("cb", "<frozen importlib._bootstrap>"))
    signals.note_only()
    time.sleep(0.05)
    assert signals.received == [signal.SIGINT]
