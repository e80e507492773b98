"""Shared fixtures: short scenarios written to temporary TOML files."""

from __future__ import annotations

from pathlib import Path

import pytest

SHORT_FIG1 = """
name = "short"
tau = 0.01
duration = 1.0
N = 5
Nu = 5
"""


def write_scenario(folder: Path, text: str, name: str = "scenario.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture
def short_scenario_file(tmp_path: Path) -> Path:
    """A 1-second version of fig1 (100 steps)."""
    return write_scenario(tmp_path, SHORT_FIG1, "short.toml")
