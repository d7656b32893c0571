"""The analysis' error: a bag that cannot be analysed."""

from __future__ import annotations


class AnalysisError(ValueError):
    """A bag cannot be analysed; the message names the bag, the topic and what was expected."""
