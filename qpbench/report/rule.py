"""The report's statement of the settings rule (:mod:`qpbench.solvers.rule`)."""

from __future__ import annotations

import logging

from qpbench.solvers.rule import settings_rule_markdown

logger = logging.getLogger(__name__)


def section_settings_rule() -> str:
    """``## Settings rule``: what each level gives each solver, and every extra option."""
    return "## Settings rule\n\n" + settings_rule_markdown()
