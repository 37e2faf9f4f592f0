"""Exception types of tdcr_nlp (layer 0)."""

from __future__ import annotations


class TdcrError(Exception):
    """Base class of every error raised on purpose by tdcr_nlp."""


class ModelError(TdcrError):
    """A robot, load or model option that cannot be modelled (programming-level input checks)."""


class ScenarioError(TdcrError):
    """An invalid scenario file; ``problems`` lists every problem, one line each."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = list(problems)
        count = len(self.problems)
        header = f"{source}: {count} problem{'s' if count != 1 else ''}"
        super().__init__("\n".join([header] + ["  " + p for p in self.problems]))


class ConvergenceError(TdcrError):
    """Raised by ``raise_for_status`` on a result that did not converge."""
