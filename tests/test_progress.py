"""Progress off a terminal: no bar and no carriage return, the commands' stage lines only."""

from __future__ import annotations

from qpbench.progress import QuietBar, progress_bar


def test_off_a_terminal_nothing_but_the_count(capsys) -> None:
    bar = progress_bar(total=3, desc="qpbench solve", unit="solve", disable=None)
    assert isinstance(bar, QuietBar)  # pytest's captured stderr is no terminal
    for _ in range(3):
        bar.update(1)
    bar.set_postfix_str("ignored")
    bar.reset(total=5)
    bar.update(2)
    assert (bar.n, bar.total) == (2, 5)
    bar.close()
    assert list(progress_bar(["a", "b"], desc="closed loop", unit="run")) == ["a", "b"]
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""
