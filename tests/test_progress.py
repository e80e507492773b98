"""Progress off a terminal: one plain line per bar, no carriage return."""

from __future__ import annotations

from qpbench.progress import LineBar, progress_bar


def test_off_a_terminal_one_line_per_stage(capsys) -> None:
    bar = progress_bar(total=3, desc="qpbench solve", unit="solve", disable=None)
    assert isinstance(bar, LineBar)  # pytest's captured stderr is no terminal
    for _ in range(3):
        bar.update(1)
    bar.set_postfix_str("ignored")
    bar.close()
    bar.close()
    for _ in progress_bar(["a", "b"], desc="closed loop", unit="run"):
        pass
    progress_bar(total=1, desc="inner", leave=False).close()
    progress_bar(total=1, desc="off", disable=True).close()
    err = capsys.readouterr().err
    assert "\r" not in err
    assert err.splitlines() == ["qpbench solve: 3/3 solves in 0 s", "closed loop: 2 runs in 0 s"]
